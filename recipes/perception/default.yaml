# Perception: depth, 6D pose, rejection filter, pose buffer, scene model. Metres, radians
# (angles in degrees where the key says _deg). Every number of runtime/{depth,pose,
# rejection,buffer,scene}.py lives here.
depth:
  method: raw            # raw | sgbm | bridgedepth
  min_depth: 0.15        # m; nearer readings are dropped (below the D435's minimum range)
  max_depth: 2.0         # m
  sgbm:
    min_disparity: 16    # px; with f 430 px and 50 mm baseline: z <= 1.34 m
    num_disparities: 96  # px, multiple of 16; z >= 0.19 m
    block_size: 5        # px, odd
    p1: 200              # smoothness penalty for +-1 px disparity steps (8 * block^2)
    p2: 800              # for larger steps (32 * block^2)
    uniqueness_ratio: 10 # %
    speckle_window_size: 100  # px; smaller disparity blobs are removed
    speckle_range: 2     # px
    pre_filter_cap: 63
    mode: sgbm_3way      # sgbm | hh | sgbm_3way
    subpixel_iterations: 3  # 1-D Lucas-Kanade steps after SGBM (its own sub-pixel fit locks to integers); 0: off
    subpixel_window: 7   # px
    lr_tolerance: 1.0    # px; left-right consistency: |d_L(x) - d_R(x - d_L)| must be below
    fill_max_gap: 4      # px; only row gaps this short are filled, by linear interpolation ...
    fill_max_step: 1.0   # px; ... and only when the disparities at both ends agree this well
  bridgedepth:
    checkpoint: null     # official .pth ({model_config, model}) or .safetensors (+ .json config)
    module: bridgedepth.bridgedepth  # the official code (github.com/aeolusguan/BridgeDepth)
    cls: BridgeDepth
    device: cpu
pose:
  method: geometric      # geometric (CPU) | a SAM-6D PEM port later
  mask_erode: 2          # px; mixed pixels at the mask border are dropped
  min_points: 60         # fewer observed points: no estimate for that instance
  max_points: 700        # observed points kept for refinement (random subset)
  outlier_mad: 4.0       # points farther than this many MADs from the median depth are dropped
  ppf:
    distance_step: 0.05  # of the diameter: sampling and feature distance step
    angle_bins: 30       # over 2 pi; the alpha accumulator and the three feature angles
    scene_points: 150    # observed points sampled at distance_step, at most (random subset)
    normal_neighbours: 100  # observed points in the PCA of each sampled point's normal
    refs: 25             # of them reference points (random subset)
    max_matches: 100     # model pairs kept per feature key (a strided subset: flat parts have huge keys)
    peaks_per_ref: 2
    model_points: 700    # PPF model samples at most (subsampled further if needed)
  hypotheses: 10         # clustered PPF poses refined with ICP (the best-voted distinct ones)
  turns:
    below: 0.8           # best score below this: also try it turned 90/180/270 deg about each
                         # principal axis (inf: always, -inf: never); a prior's too (prior_min_score)
  cluster_angle_deg: 20  # coarse poses closer than this (mod symmetry) ...
  cluster_distance: 0.1  # ... and this fraction of the diameter are one hypothesis
  grid_cells: 80         # nearest-model-sample grid of the ICP: cells along the longest side
  icp:
    model_points: 3000   # dense model samples with normals
    iterations: 25
    coarse_iterations: 10  # for every hypothesis; the best gets `iterations`
    coarse_points: 250
    trim: 0.95           # fraction of correspondences kept (the nearest); lower also cuts the
                         # edge points that undo sliding on a face
    max_distance: 0.15   # of the diameter: correspondences farther are dropped
    damping: 0.1         # Marquardt damping: the diagonal of the normal equations x (1 + this)
    converged: 5.0e-5    # m: stop when a step moves no model point farther than this (its turn about a continuous symmetry axis,
                         #   which moves no surface, left out: part B's final ICP wandered about its axis and ran all 25 iterations;
                         #   now ~14, the poses within 0.2 deg and 0.07 mm at p99 of those 25 at 1e-5 rad / m)
  score:
    stride: 2            # px; every n-th pixel of the mask's box is ray cast
    max_rays: 1500
    tolerance: 0.004     # m; model and observed depth agree within this
    front_weight: 2.0    # weight of model surface seen in front of the observed depth
    margin_px: 6         # the box around the mask is grown by this
  min_score: 0.3         # estimates scoring below are dropped
  coarse_min_score: 0.1  # a mask whose best coarse hypothesis (ICP'd, turns included) scores below this gets no estimate, without
                         #   the final ICP. Part B, full bin, Mask R-CNN, 223 masks of 4 views: that ICP changed the score by at
                         #   most +0.02 at p90; 73 masks ended below min_score (31 % of the estimator's time), 59 of them below
                         #   0.1 coarse; of the 150 kept, 1 was (0.007 -> 0.315)
  prior_min_score: 0.5   # a mask the pose buffer's confirmed track explains (it covers the track's centroid) is refined
                         #   from the track's pose alone (the final ICP: ~2 ms instead of ~15; ~12 and ~55 before session
                         #   30) if that scores at least this, else estimated from scratch (inf: always from scratch). Part B, a full bin: 33 of 60 masks
                         #   had such a track; from it 0.2-3.3 mm and 0.5-3.5 deg off the truth, from scratch 0.2-2.0 mm
                         #   and 0.2-3.0 deg; of 4 the voting got wrong (flipped, 20 mm off) 1 came out right, 3 scored
                         #   below and went from scratch. Default perception, 10 min: job compute p50 3.9 -> 2.9 s
instances:               # the order in which a view's masks reach the pose estimator (a run estimates perceive.max_instances)
  ring: [0.004, 0.020]   # m: a mask's prominence (its median height less that of the band this far beyond its edge) orders
                         #   them, most prominent first (runtime/pick/pipeline.py prominent_first). Part B, the views of
                         #   s27_def30's 17 late early exits re-rendered from their truth: of 145 segmented parts with a free
                         #   gripper pose in the truth, the first 60 masks by height held 87, by prominence 139; 12 views of
                         #   its first 15 minutes: 110 and 117 of 121
rejection:
  enabled: true
  margin: 0.003          # m; reject when ||t_obj|| < ||t_BB|| - margin. Part B (a cup: seen into, its visible surface lies
                         #   behind its centroid), Mask R-CNN, 15 simulated minutes against the truth: it rejected 264 of 7523
                         #   correct estimates (3.5 %) and 32 of 449 wrong ones (7 %; most wrong ones are flips about the
                         #   centroid, which this test cannot see). At 5 / 10 / 15 mm: 147 / 45 / 13 correct, 20 / 7 / 1 wrong
  static_depth: 0.004    # m; reject a pose that puts a vertex of the part deeper than this inside a bin wall, the floor, the
                         #   table or the tray. Part B: phantoms fitted to the bin's walls reached 5.3-5.7 mm in; of 1571
                         #   targets within 5 mm of a true part (s26_all30's scenes), 1 reached 3.4 mm, the rest < 0.7 mm
buffer:
  enabled: true          # false: every estimate passes through (the paper's "No Memory")
  angle_deg: 15.0        # association: geodesic rotation distance (mod symmetry) below ...
  distance: 0.010        # m ... and centroid distance below
  min_observations: 2    # exposed tracks were seen at least this often ...
  max_samples: 3         # views fused per track, the newest (older ones dropped; `observations` counts them all): a part
                         #   nudged by the picks around it is where its track says within 3 views. Part B, s25_rep30's
                         #   scenes: of the targets >= 0.5 confident (7+ views) that were > 2 mm off, 99.8 % had moved
                         #   > 1 mm since first a target (their fused pose kept the older place). Its per-view centroids,
                         #   recovered from the fused ones and fused again: attempted targets > 3 mm off 5.0 % with 20,
                         #   3.2 % with 3 (5: 3.4 %, 2: 3.2 %; every target's median 0.62 -> 0.67 mm). 20 minutes of
                         #   runs: s27_def30 (20) 98.5 % success (323/328), s27_ms3 (3) 99.4 % (316/318), attempts > 3 mm
                         #   off 1.3 % (s25_rep30 over 30: 5.0 %)
  free_space: 0.01       # m; observed depth this far behind the part's surface is free space
  contradicted: 0.5      # fraction of the part's expected visible pixels seen as free space
  min_expected_px: 30    # a part expected to cover fewer pixels is not tested
  free_space_rays: 300   # rays cast over each track's box for the free-space test
  confidence_half: 3     # observations at which the count factor of the confidence is 1/2
  disturbed_radius: 0.06 # m between centroids: a pick (or failed grasp) also forgets the tracks this near
                         #   (their parts may have moved; their next two views make them targets again)
scene:
  voxel: 0.005           # m; octree resolution
  stride: 3              # px; depth subsampling for the occupied voxels (3 px ~ 2 mm at 0.45 m)
  explained: 0.004       # m; points this close to a target or static surface are explained
  min_points_per_voxel: 2  # fewer depth points: not occupied (noise)
  cube: 0.0025           # m: a kept voxel is solid only as the cube of this side around its points' mean (the octree's
                         #   resolution). The whole 5 mm voxel stood up to 5 mm proud of each surface: at two early exits in a
                         #   full bin of part B, 4-8 of 38 targets had a grasp free of every true part and none one free of the
                         #   voxels. 30 min, default perception: early exits to minute 25 from 14.5 to 2.1 %, but 7 protective
                         #   stops against 2 (the gripper plans closer to the parts)
  own_tolerance: 0.01     # m: a target's own mask pixels (of the view's estimate that fed its track) count as the target
                         #   where their depth lies this near its fused pose: a mask over two touching parts erased the
                         #   other one from the scene, and a finger planned through it
  stop_memory_s: 300      # s: where the cell stopped the fingers in an approach (their way from there to the grasp) stays
                         #   occupied this long (0: forgotten at once). Parts hidden from every view stopped later approaches
                         #   on the same spot (6 of 24 stops in a 30-minute run hit a part that had stopped one before).
                         #   A hidden part stays where it is until a pick nearby moves it: at 60, s31_new30's fingers met
                         #   the same hidden part on the same target's approach 67 s after the first stop
  carry: true            # the last view's own voxels join this view's scene where this view cannot see them (carried,
                         #   SceneBuilder.carried): a plan's recheck, which unions two views' voxels, refuted 55 % of the
                         #   overlapped plans (s21_wd60_top30), and 90 % of those truly ran a finger into a part the plan's
                         #   view had not seen. Part B, full bin, 10 simulated minutes with follow_heap and the top 30 %
                         #   (s21_carry2): 957 MPPH, 99.4 % (160/161), 1.8 % early exits, 60 % of rechecks held (49 % without,
                         #   s21_follow: 851, 96.2 %, 3.9 % over 30 minutes); +32 % voxels, planning CPU p50 109 ms
  carry_free_space: 0.01 # m: a carried voxel stays only where this view's depth lies more than this in front of it (hidden)
  fill_radius: 10         # px: a segmented part that is no target has its depth holes filled from its own depth this near
                         #   (the nearest to the camera: 0 turns it off). Shiny metal gave depth on 10-30 % of some parts' pixels
  fill_below: 0.5        # ... if its mask has depth on fewer than this fraction of its pixels (every mask: +45 % voxels in a
                         #   full bin, and early exits from minute 5 instead of 12). Every hole off the targets filled from
                         #   3 px around (session 34, s34_gap30: two stops' plans made clear of the true parts they met) cost
                         #   +39 % voxels and 6 early exits in minutes 4-10 (3.4 %); stopped there
  hole_radius: 2         # kept px (every stride-th): a hole in the depth this wide (2 r + 1, ~11 mm at 0.45 m) on no target's
                         #   own pixels is filled in the scene's view (what the hidden check sees; not voxels) at its ring's
                         #   hole_quantile depth (0: off). A shiny part face-on to the emitter returns depth on ~20 % of its face
                         #   and the segmenter missed it: the view saw nothing there, and s33_rep30's one stop drove the fingers
                         #   into it. Its 536 scenes and s33_hid30's 533 planned again (work/holefill.py): that stop's plan
                         #   changed to one clear of every true part, and the same number of scenes kept a pick (527, 522 vs 521)
  hole_quantile: 0.25    # of the ring's depths: a surface as near as the nearer quarter of the hole's surroundings
  behind: 0.0            # m: each occupied voxel also fills this much behind it along the camera ray (0: surfaces only).
                         #   0.01 with planning.grasp.part_clearance 0.002: 2.5x the voxels, and in a thin bin's first
                         #   2 minutes 17 picks and 5 early exits against 23 and 1 (part B, oracle)
