# Grasp and motion planning (runtime/kinematics.py, collision.py, grasp_planning.py,
# motion.py, viewpoints.py). Metres, radians, seconds. The arm's limits and hand-eye come
# from recipes/robot/, the gripper from recipes/gripper/, the cell from recipes/cell/.
seed: 0                    # restarts of IK and the OMPL sampler draw from this

ik:                        # damped least squares on the flange (runtime/kinematics.py)
  damping: 1.0e-6          # lambda^2 of (J J^T + lambda^2 I)
  max_iterations: 60       # per seed
  max_step: 0.4            # rad, largest joint step of one iteration
  tol_position: 1.0e-4     # m
  tol_rotation: 1.0e-3     # rad
  restarts: 8              # random seeds tried when the nearest seed does not converge
  restart_spread: 1.5      # rad, restarts: first half around the nearest seed (+- this), then uniform
  solutions: 2             # restarts stop once this many solutions are found; the nearest wins

ranking:                   # S(g) = w1 S_align + w2 S_yaw + w3 S_conf + w4 S_height (paper, Grasp Ranking)
  weights: {align: 0.4, yaw: 0.15, conf: 0.25, height: 0.2}
  top_fraction: 0.5        # only the best 50 % of the ranked candidates are checked (the paper: 18 %). A view from 0.45 m
                           #   over the heap's top (viewpoints.follow_heap) offers targets along the walls, whose grasps
                           #   crowd the top 18 % and fail against them: early exits 18 % in minutes 10-15 of a 0.6 m run
                           #   (s20_wd60_30); with 0.3, 3.0 % over 15 minutes (s20_wd60_top30). Part B, 30 min at 0.3:
                           #   s31_new30 25 early exits (4.5 %), 21 of them after minute 19, each with ~35 accurate targets
                           #   half of them within 5 cm of a wall; planned again at 0.5, 11 of its 23 such scenes had a
                           #   pick (1.0: the same 11). s31_top50 at 0.5: 6 early exits (1.2 %, 4 after the first view),
                           #   98.6 % success. On s31_base30's 543 scenes planning CPU p50 / p95 13.2 / 34.6 -> 15.2 / 52.0 ms
  symmetry_step_deg: 12    # continuous symmetry axes are instantiated this finely: the grasp database's own resolution
                           #   (grasps within 25 deg are one grasp, recipes/grasps nms.angle_deg). 12 deg found grasps in a
                           #   sinking heap's late views: part B, full bin, 30 simulated minutes (s20_sym12): early exits
                           #   9.5 -> 2.7 %, 788 -> 899 MPPH (that run also had the sim gripper's stall fix and the carry's
                           #   verdict), planning CPU p95 119 -> 223 ms
  unseen_last: true        # grasps whose pads (and seen_margin around them) leave the image of the frame the scene was built from
                           #   are tried after every other one of the cut, the shallow and doubtful ones too: a fallback (told
                           #   as the gripper screen lets each through, ~20 us; a (targets x grasps) mask cost ~2 ms a plan). The
                           #   fingers would enter space that view did not see. Part B, three 30-minute runs (s31_base30, s31_new30,
                           #   s31_final30): 5 of the 8 approaches stopped by a part met one beyond the image's edge, its
                           #   neighbour target at the edge; of s31_new30's attempts, 4 of the 53 whose fingers reached > 50 px
                           #   beyond the image ended in a protective stop, 1 of the 403 within it
  seen_margin: 0.02        # m around each pad centre (the pad's half diagonal is 19 mm): the ball this big around it must project
                           #   within the image (~30 px at the 0.45 m working distance)
  hidden_grasps: refuse    # grasps whose fingers' way (pads and finger links over the approach, hidden_step apart) lies, more
                           #   than hidden_max of it, more than hidden_margin behind the surfaces the scene's view saw (its depth
                           #   at their pixels; the target's own surface aside) are: defer: tried after every other one of the
                           #   cut, a fallback | refuse: not tried | ignore: tried as any other. That space the view did not
                           #   see: a part hidden behind the bin's wall or a neighbour may lie there. Part B, two 30-minute
                           #   runs (s32_pre30, s32_rep30): 2 of their 4 stops sent the fingers 37-39 % of their way behind the
                           #   wall nearest the camera, 2 3-4 % behind parts in front (the true scene rendered, work/occluded.py).
                           #   Their 1079 scenes planned again, the true depth standing in for the unsaved one (work/hiddenab.py):
                           #   hidden grasps in 56 scenes' search; 3 of the 4 stops' plans changed (one to another part), the
                           #   fourth's only feasible grasp was hidden: defer kept it, refuse made it an early exit, the one plan
                           #   refuse lost of s32_pre30's 541 scenes (and the one scene where defer took its fallback). Planning
                           #   CPU p50 +1-2 ms
  hidden_margin: 0.01      # m: a point this much behind what the view saw there (depth noise, a finger grazing an edge: no)
  hidden_max: 0.02         # the fraction of the fingers' points that may lie behind (a point stands for ~8 mm of finger)
  hidden_step: 0.008       # m between the fingers' points (536 of them: ~0.13 ms a candidate, of the candidates stage 1 takes)
  chunk: 64                # candidates sorted and screened (static cell, voxels: one batch each) at a time, best first ...
  chunk_max: 512           # ... each chunk twice the last up to this: a plan tries ~2500 candidates in a crowded bin, and
                           #   each chunk costs ~0.5 ms whatever its size (one batch per opening and category; an
                           #   implementation detail of the cut)
  shallow_last: true       # the cut's shallow grasps (a more negative grasps.depth_offset: part B's 3 mm of pad across its flange
                           #   rim) are tried only after every deeper one in it fails: a fallback, not a rival (within
                           #   max_stage2 and the timeout, which may end the plan first)
  doubtful_below: 0.2      # the grasps of targets whose pose-buffer confidence is below this (0: none) are tried only after
                           #   every other one of the cut fails, as the shallow ones: a fallback. Part B, four 30-minute runs
                           #   (s23_aa30 .. s25_rep30): 8 of 77 attempts below 0.2 failed (10 %, 5 of them poses flipped end
                           #   for end), 39 of 1785 above it (2.2 %); of the targets in s25_rep30's scenes under 0.2, 12 %
                           #   were > 5 mm or > 10 deg off, 1-3 % above it

grasp:
  pre_grasp: 0.05          # m, pre-grasp pose: back along the approach axis from the grasp (and the approach corridor checked
                           #   against the static cell in stage 1). The straight approach is the
                           #   slowest motion (approach_speed): 8 cm cost ~0.17 s a pick more (part B, 10 min, oracle:
                           #   696 -> 720 MPPH; success and early exits the same within the runs' noise)
  clearance: 0.004         # m per finger: the gripper opens to width + 2 * clearance (at most its stroke). The simulated
                           #   part is its convex pieces, up to 3.4 mm (p90 1.6 mm) outside the mesh, plus Bullet's 1 mm
                           #   margin: at 2 mm the fingers pushed the part on the way down (part B, 10 min: success 77 ->
                           #   85 %, grasps across the 5 mm flange rim 61 -> 77 %; the feasible grasps fell 6 %)
  lift: 0.05               # m, straight up (against gravity) after closing, at least ...
  rim_clearance: 0.02      # m ... and until the part's lowest point is this far above the bin's rim
  carry_clearance: 0.01    # m the carried part (its convex hull, at the planned grasp) keeps from the bin, table and tray in
                           #   the transport (checked from the top of the lift on). The part turns a few degrees in the
                           #   pads during the lift, and a rim grasp's part hangs lower still: with a 3 mm graze allowed
                           #   instead, 3 of 5 transport drops in 8 simulated minutes (exact poses) were the part striking
                           #   the bin's rim on the tray side (~110 N) and swinging out of the pads. Part B, exact poses,
                           #   8 min, same bin: success 92.2 -> 96.6 %, rim grasps 87 -> 97 %, transport drops 5 -> 0,
                           #   798 -> 834 MPPH, early exits 1.7 -> 0.9 %
  part_clearance: 0.0      # m the gripper keeps, in stage 1, from the targets and voxels around the part it grasps. The
                           #   approach's protective stops are parts hidden from the view (not in the model: 4 of 5 overlapped
                           #   the planned gripper already), which a margin does not find; 0.002 cost early exits
                           #   (see perception.scene.behind)
  static_clearance: 0.001  # m the arm and gripper keep from the bin, table and tray (their boxes grown by it): plans
                           #   grazed the bin by 0.01 mm (the simulator's shapes are not the planner's); 2 mm may cost
                           #   early exits (mixed evidence), 1 mm covers the grazes. A real cell sets its bin
                           #   calibration's uncertainty here
  diagnose: 32             # when every candidate tried collides: this many of them (0: none) are checked per collision
                           #   category, logged as the early exit's `blockers` (voxels, targets, static)
  max_stage2: 12           # candidates taken through stage 2 per plan before giving up (re-acquire)
  timeout: 1.0             # s of the planning thread's CPU time (a busy machine's other load does not count), then
                           #   planning gives up (a planning timeout, logged by the pick loop)
  place:                   # TCP pose for the release (world frame), tool pointing down; its yaw follows the TCP
    xyz: [-0.05, -0.50, 0.05]  # over the sim cell's tray (recipes/cell/sim.yaml, place.center), 25 cm above its top
    rpy: [3.141592653589793, 0.0, 0.0]

motion:                    # stage 2: joint waypoints the robot plays blended, from rest to rest (runtime/timing.py)
  planner_checks: 2000     # collision checks per OMPL RRTConnect query (the budget: a seed gives one path)
  planner_time: 0.3        # s per query at most (a safety net on a very busy CPU)
  planner_queries: 3       # queries per motion: a path RRTConnect found (checked at check_resolution) that the dense
                           #   re-check (validate_resolution) refuses is planned again (one query: a shallow grasp's
                           #   transport failed so in one order of the test suite)
  via_rise: 0.10           # m: where a free motion's straight joint path collides, one path through the joints halfway
                           #   with the TCP raised this much is tried before RRTConnect (0: none). The carry's straight
                           #   path grazes the bin's wall with the part in 27 of 40 plans (make bench ONLY=planning); over
                           #   it, the transport is checked in 162 instead of 470 collision queries, and is 1.8 % quicker
  carry_via_first: true    # the transport tries the path over the via point before its straight joint path, which grazes
                           #   the bin's wall with the part in 86 of 97 plans of a run (make bench ONLY=replan
                           #   RUN=work/runs/s18_unmasked, 98 plans): planning p50 -2 ms (5 interleaved pairs on a busy
                           #   host, p50s 25-37 ms: -1.1, -5.9, -2.5, +1.8, -2.0), the same outcomes (98 of 98), motion
                           #   time 2.270 -> 2.271 s a pick
  range: 1.0               # rad, RRTConnect's extension length
  check_resolution: 0.03   # rad, motion checks while planning (joint-space)
  validate_resolution: 0.01  # rad (max-norm), every motion handed out is re-checked this densely
  cartesian_tolerance: 0.001 # m, the straight approach: joint segments stay this close to the line
  lift_tolerance: 0.005    # m, the same for the lift (the part rises in free space above its place)
  approach_speed: 0.7      # fraction of the arm's limits for the approach into the bin (time scaling: accelerations
                           #   x 0.7^2). 0.35 took 0.72 s for 5 cm, 0.5 0.50 s, 0.7 0.37 s. 0.5 once rammed parts into the heap
                           #   (4 protective stops in ~50 simulated minutes) while frozen parts did not give way (cell
                           #   physics.wake_force); since, at 0.7, none in an approach over 40 minutes (s22_aims_appr07,
                           #   s23_aa30: 991 / 99.4 % and 839 / 97.7 %; their 3 stops came in moves to the pre-grasp)
  lift_speed: 1.0          # ... and for the lift out of it
  shallow_carry_speed: 1.0 # ... and for the lift and the transport of a shallow grasp (grasps.depth_offset's later entries:
                           #   part B's 3 mm of pad across its 5 mm flange rim): 0.5 makes such a pick ~1.2 s longer. Part B,
                           #   exact poses (poses=oracle), 10 min: with the sim gripper that sank its pads into the part, 1.0
                           #   -> shallow grasps 74 %, SR 83 %, 687 MPPH; 0.5 -> 91 %, 96 %, 721. With the pads squeezing from
                           #   first contact (cell.gripper.contact_fraction): 1.0 -> 85 %, 93.1 %, 808; 0.5 -> 86 %, 94.0 %, 756
  relaxed: [targets, voxels]  # not checked in stage 2 (paper: voxels relaxed, neighbours may be touched) ...
  pregrasp_relaxed: []     # ... but in the move to the pre-grasp (a free motion: it need touch nothing), these only; a recheck
                           #   checks that move again in its later view. Checked against the static cell only, an RRTConnect
                           #   path (where the straight and via paths meet the bin) may run through the heap: part B,
                           #   s32_new30's stop at minute 12.5 (the gripper through 8 parts, 4 of them targets) and
                           #   s31_final30's at 18.0 were such paths, 4-5 waypoints; planned again relaxed, 8 of s31_final30's
                           #   533 moves to the pre-grasp met its scene model

viewpoints:                # camera poses on a hemisphere over the bin (paper, Pose Camera selection)
  working_distance: 0.45   # m, camera origin to the aim point: the bin's floor centre, or with follow_heap the heap's top
                           #   over it (D435i depth is best near 0.3-0.6 m)
  follow_heap: true        # the aim point rises to the heap's top over the bin centre and sinks with it. Aimed at the
                           #   floor from 0.6 m, the sinking heap drew away from the camera and the pose estimator's poses per
                           #   view fell 38 -> 16 (s21_wd60_top30: early exits 27 % after minute 20); following, 40 -> 42
                           #   (s21_follow, 30 minutes with
                           #   the top 30 %: 851 MPPH, 96.2 %, 3.9 % early exits; 1.4 and 4.1 % in minutes 20-30). From 0.45 m over the floor the camera saw a third of a
                           #   full heap's top, and most true neighbours failed grasps ran into lay outside it (s19_30)
  follow_quantile: 0.9     # the heap's top: this quantile of the last scene's voxel and target heights (logged: heap_z)
  follow_step: 0.02        # m: ... in levels this high (each level's viewpoints are solved once, ~0.1 s)
  aims: [[-0.12, 0.0], [0.12, 0.0]]  # m, bin frame xy: a cap of viewpoints over each (at the heap's top with follow_heap), taken
                           #   in turn. The view from 0.45 m covers ~0.46 x 0.35 m of a 0.58 m long bin. With one aim at the
                           #   centre, early exits rose to 25 % after minute 20 (s22_def30: 843 MPPH, 98.4 %, 9.3 % over 30
                           #   minutes); in all 44 the truth had a free grasp, 28 on parts outside the image (0.2-0.26 m
                           #   along x). Two aims at +-0.12 m: 886 / 95.9 % / 4.7 % (s22_aims30), 839 / 97.7 % / 4.0 % with
                           #   approach_speed 0.7 (s23_aa30, its robot waiting 330 s for compute), no late rise in either
  samples: 48              # points sampled (Fibonacci) on the spherical cap
  max_tilt_deg: 35         # cap half-angle from the vertical
  rolls_deg: [0, 90, 180, 270]  # camera rolls about its optical axis tried per point; nearest IK wins
