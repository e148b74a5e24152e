# The simulated cell (pybullet, DIRECT mode, CPU only): a table, a eurobox filled with one
# bundle's part, the UR5e with the gripper and the wrist D435i. Frames: world == robot base
# (z up); the robot stands on a pedestal beside the table, so the table top is below it.
name: sim
seed: 0                  # same seed, same bin; reset() without a seed moves to the next one
parts: null              # parts to drop; null: enough to fill the bin to `fill_height`
fill_height: 0.7         # of the bin's inner height: a full bin (the paper's held ~350 small parts). Part B: 642 parts, dropped
                         #   in ~4 min. At 0.5 (400 parts, the heap's top 130 mm over the floor) a 30-minute run emptied the
                         #   bin by minute 25, and the last ~30 parts, pressed against the walls, were most of its early exits
packing: 0.3             # solid fraction of a random heap of hard parts (sets the auto count)
max_parts: 700           # cap of the automatic count (700 part B fill the bin to its rim)
cache_dir: work/cache/sim  # convex decompositions, one per part mesh and decomposition setting

physics:
  timestep: 0.0041666667 # s (240 Hz)
  solver_iterations: 20
  gravity: 9.81          # m/s^2, along -z
  rest_speed: 0.05       # m/s: a part slower than this ...
  rest_spin: 1.0         # rad/s: ... and turning slower than this is at rest
  freeze_after: 0.1      # s at rest before a part is frozen (made static until motion reaches it)
  wake_margin: 0.005     # m: motion wakes frozen parts within this (+ its travel) of its bounding box
  wake_speed: 0.1        # m/s: parts slower than this wake no others (jiggles stay local) ...
  wake_force: 5.0        # N: ... unless they press on a frozen one harder than this (part B weighs 1.1 N): a part
                         #   a finger pushes slowly into the heap moves its neighbours
  tick_steps: 5          # physics steps between wake / freeze checks
  settle_time: 4.0       # s simulated at most per dropped batch
  final_settle_time: 3.0 # s simulated at most after the last batch

table:
  top_z: -0.20           # m, table top in the world (robot base) frame
  center: [-0.40, 0.10]  # m, xy
  size: [1.0, 1.4]       # m, xy
  thickness: 0.04
  friction: 0.5
  color: [0.55, 0.47, 0.38, 1.0]

bin:                     # eurobox standing on the table; bin frame: inner floor centre, x along the long side
  center: [-0.45, 0.0]   # m, xy of the centre in the world
  yaw: 1.5707963         # rad: long side along world y
  outer: [0.60, 0.40, 0.22]  # m, outer length, width, height
  wall: 0.012            # m
  floor: 0.012           # m
  friction: 0.4
  restitution: 0.1
  color: [0.22, 0.36, 0.58, 1.0]

part:
  friction: 0.45         # steel on steel / on the plastic bin
  rolling_friction: 0.0002
  restitution: 0.0
  color: [0.66, 0.67, 0.70, 1.0]
  metal: true            # the raw-depth model treats metal as specular

drop:
  spacing: 1.1           # spawn grid pitch, in part diameters
  clearance: 0.03        # m above the heap's top for the next layer
  layers_per_batch: 3    # layers spawned at once before settling

robot:
  stop_force: 150.0      # N: contacts pushing harder than this in all ...
  stop_window: 0.05      # s ... on average over this long stop the arm (a UR protective stop; its force limit
                         #   takes up to 250 ms to detect a violation)
  motor_torque: 2000.0   # N m: position-controlled joints track the timed path stiffly
  position_gain: 0.3     # pybullet position-control gains
  velocity_gain: 1.0

gripper:                 # the simulated fingers (geometry, stroke and force: the gripper recipe)
  pad_friction: 1.0      # rubber pads on steel
  pad_patch_radius: 0.005  # m: a pressed pad touches the part over a patch this big (its torsional friction)
  coupling_force: 10000.0  # N: the linkage coupling the fingers (a gear constraint) holds them level up to this
  speed: 0.15            # m/s opening / closing speed (Robotiq 2F-85: 0.02-0.15)
  contact_fraction: 0.25 # closing fingers that slow below this fraction of that speed have met the part: from then on
                         #   the grip force itself squeezes (a velocity motor left pushing sank the pads 1.5 mm into it)
  stall_speed: 0.005     # m/s: fingers whose width moved slower than this on average over settle_time have stopped (on
                         #   a part or closed). On average: squeezing a part in a heap, the speed samples jitter by tens of
                         #   mm/s while the width holds within ~0.1 mm (held to each sample, 40 % of a run's closes ran
                         #   to the ~0.9 s time limit)
  settle_time: 0.05      # s the fingers must stay stalled before close() / open() returns
  at_target: 0.0005      # m: an open() to a width the fingers already hold (and rest at) returns at once

place:                   # a tray beside the bin: a part released over it leaves the bin
  center: [-0.05, -0.50] # m, xy on the table
  size: [0.30, 0.25]     # m
  height: 0.05           # m, rim height
  color: [0.35, 0.35, 0.35, 1.0]

decomposition:           # coacd, computed once per part and cached under cache_dir (10-30 s a part)
  threshold: 0.1         # concavity. The hulls are the simulated part: where they bulge past the mesh, the pads press
  max_convex_hull: 12    #   on faces the real part does not have. Part B at 0.15 / 10 hulls / a shallow search (10
  mcts_iterations: 100   #   iterations, depth 1, resolution 300): hulls filled the corner between the flange and the
  mcts_nodes: 20         #   body, up to 2.6 mm over the flange's inner face, and grasps across the 5 mm rim dropped the
  mcts_max_depth: 3      #   part in the transport (77-84 % success). These settings: 12 hulls, none past that face, at
  resolution: 2000       #   most 2.6 mm (p90 1.1 mm, was 2.0) past the mesh anywhere; rim grasps 92 %, the rest 99 %
  max_ch_vertex: 32      #   (10 min, default perception); physics no slower (200 awake parts, 240 steps: 0.8 s CPU, was 1.1)
