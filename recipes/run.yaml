# `make run` / `pickalo run out=DIR`: the pick loop (runtime/pick/) on a cell. Every number of
# the loop lives here; the cell, camera, robot, gripper, planning and perception recipes are
# the groups below. The paper's ablations are switches: depth=raw|sgbm, buffer=on|off, masked=on|off.
defaults:
  - cell: sim
  - camera: d435i
  - robot: ur5e
  - gripper: robotiq_2f85
  - planning: default
  - perception: default
  - _self_

bundle: bundles/part_b   # the object bundle (make object OBJ=work/parts/part_b.stl builds it)
out: null                # run directory: run.jsonl, summary.json, report.png (must not hold a run yet)
minutes: 30              # simulated (cell-clock) minutes to run; null: until nothing pickable is left
parts: null              # simulation: parts dropped into the bin (null: the cell recipe fills it)
seed: null               # simulation: the bin's seed (null: the cell recipe's)
segmenter: maskrcnn      # maskrcnn: the bundle's detector | oracle: the simulator's masks (sim ablations only)
oracle_min_pixels: 100   # oracle: visible parts smaller than this are not segments
poses: estimator         # estimator: perception.pose (geometric) | oracle: the simulator's pose of the part under each mask
                         #   (sim ablations only: what grasping, planning and the physics allow with exact poses)
oracle_min_overlap: 0.5  # poses=oracle: a mask is the part covering at least this fraction of it (else no pose)
depth: raw               # raw (the D435i's own depth) | sgbm (stereo on the IR pair; our CPU stand-in for BridgeDepth) | bridgedepth
buffer: true             # the pose buffer (on/off: the paper's With / No Memory)
masked: true             # masked time: perceive and plan the next pick while the robot moves
recheck: true            # masked time: that plan's frame was taken before the pick that ran meanwhile; before it runs,
                         #   check its grasp against the frame taken after that pick (the target still there, nothing
                         #   new in the gripper's way: stage 1 again in both frames' voxels, no perception, ~45 ms the
                         #   robot waits), and plan again in that frame where it fails (from a fresh frame if nothing is
                         #   feasible there). Part B, 10 min: about half the plans are planned again; success 90.5-91.4 %
                         #   at 681-717 MPPH (off: 89.6 %, 720). Made again from a fresh frame instead: 93.1 % at 566 MPPH.
                         #   30 min: plans that held 90.4 %, planned again 90.8 %: no gain in success measured yet.
                         #   After an empty grasp or a slip the overlapped plan is checked the same way instead of being
                         #   discarded (off: a fresh frame's compute, ~3 s, waited for after every failed grasp)
device: null             # maskrcnn: cpu | cuda; null: cuda when available
compute_clock: wall      # a job's compute as the robot waits for it: wall | thread (the worker thread's CPU
                         #   time: on a shared, loaded machine, what a dedicated one would take)

grip_force: 100.0        # N, closing force (the gripper recipe's range clamps it)
release_margin: 0.01     # m: to release, the fingers open this much wider than the part
release_on_the_move: true  # the arm leaves for the next viewpoint as the fingers open, 25 cm over the tray (the part
                         #   falls out of them as they part; the move was checked with them wide open). Off: it waits
                         #   the ~0.2 s the fingers take to open and stop
disturb_radius: ${perception.buffer.disturbed_radius}  # m (one number with the buffer's): masked time: the pick under
                         #   way may move the parts this close (centroids) to its own, so the worker does not offer them
                         #   as targets meanwhile, and a plan that still aims at one is made again from a fresh frame
start_tolerance: 0.01    # rad: a plan must start this close to the robot's joints
window_minutes: 5        # metrics window (paper: 5 minutes)
save_scenes: none        # none | early_exits: each frame that gave no pick leaves its scene (targets, voxels, the start
                         #   joints, the camera pose and its depth) in DIR/scenes/job_N.npz (Scene.load reads it), named by the
                         #   record's `scene`: to plan it again offline (in simulation with the frame's truth: every
                         #   part's id and pose, truth_ids / truth_poses; ~125 kB a scene in a full bin) | all: every scene
                         #   planned (each pick's too, ~55 MB in 30 minutes): `make bench ONLY=replan RUN=DIR` times the
                         #   run's own planning again. Its writing (~10 ms) counts in the job's compute

verify:                  # gripper checks from its encoders (paper: epsilon = 0.1 mm)
  empty_width: 0.0001    # m: fingers closer than this after closing (or after a carried motion) hold nothing
  slip_speed: 0.04       # m/s: fingers closing faster than this during a lift the transport waits for: the part slips or
                         #   fell. (The transport, and a lift blended into it, have only the position check: there 15 of 21
                         #   such "slips" in a 30-minute run delivered the part.)
                         #   The paper's 0.1 mm/s is a stalled real motor; the simulated contacts give a little
                         #   while the arm accelerates (held parts measured up to 15 mm/s over 0.1 s, lost
                         #   ones 110-390 mm/s), so the sim cell needs this; a real cell sets its own.
  slip_window: 0.1       # s: ... on average over this long (single-sample encoder jitter is not a slip)

perceive:                # per view, in the masked-time worker
  max_instances: 60      # masks (the most prominent first: perception.instances.ring) sent to the pose estimator; fewer give too few
                         #   validated targets in a full bin (each must be seen in two views in a row): with 30,
                         #   about 25 targets, and every grasp in their top 18% often collides (early exits ~20%).
                         #   ~20 ms each (~37 before session 30); masked time hides a job that ends before the pick it
                         #   overlaps (~3.2 s of motion).
                         #   Also for a frame the robot stands still for: 20 there gave its plan ~1.8 s sooner but
                         #   early exits in 22-45 % of such frames (1-3 % with 60), as much time lost again
                         #   (part B, 30 min, Mask R-CNN: 17 of 27 early exits)
  wall_margin: 0.0       # m: masks whose median point lies this near a bin wall go to the pose estimator after the others
                         #   (highest first among each; 0: none). Part B, s25_rep30: 16 % of the targets lay within 2 cm of
                         #   a wall, 4.6 % of the attempts' (each of those 18 scenes still had a pick with every such target
                         #   made voxels). At 0.02 with 1000 proposals (s26_c30, 30 min): 877 MPPH / 97.1 % / 9.2 % early
                         #   exits, 12.5 and 32.5 % in minutes 20-30, where parts graspable in the truth near the walls went
                         #   beyond the 60 highest (7 of 532 in its late early exits; 118 others beyond them too)
  score_threshold: null  # the Mask R-CNN's detections kept from this score (null: the bundle's detector/config.json, 0.5).
                         #   Part B's session-23 detector, 10 views of s23_aa30 re-rendered: of the parts >= 80 % visible
                         #   a mask (IoU >= 0.5) found 54 % at 0.5 (65 masks a view), 59 % at 0.4, 63 % at 0.3 (82), 66 % at 0.2;
                         #   today's (dense synthetic heaps), 27 views: 59 % at 0.5 (74), 63 %, 66 % (93), 69 %
  proposals: null        # region proposals the Mask R-CNN keeps per view, before its RPN's NMS (per level) and after it
                         #   (null: the bundle's detector/config.json, 500 and 300). A full heap shows ~150 parts: part B,
                         #   12 views of s25_rep30 re-rendered, parts >= 80 % visible found 60 % at 300, 64 % at 1000 (73 ->
                         #   91 masks a view, segmenting 0.6 -> 0.96 s of CPU). In runs 1000 gave no gain: s26_nowall30,
                         #   24 min: 880 MPPH / 97.3 % / 2.4 % (s25_rep30: 981 / 97.2 / 2.9 over 30); late views hold ~95
                         #   masks, and the 60 highest leave out more of the low parts on the floor that are graspable there

faults:                  # continue | stop, per fault; every fault is logged with its reason
  collision: continue    # a contact of the arm or gripper with the static cell, or a protective stop
  planning_timeout: continue  # planning gave up (planning.grasp.timeout): counted as an early exit
  camera: continue       # capture failed: the next viewpoint is tried
  max_in_row: 5          # this many faults in a row stop the run whatever the above says
  recover_speed: 1.0     # after a protective stop the arm backs out along its path at this fraction of its limits
                         #   (the path is known free; at 0.25 fingers pressed into the heap stopped it again, 4 of 6 times)
  recover_tries: 3       # ... in this many tries, each from where the last stopped, before the run stops

stop:
  early_exits_in_row: 24 # this many early exits in a row: nothing pickable is left (the bin is empty)

perception:
  depth:
    method: ${depth}
  buffer:
    enabled: ${buffer}
