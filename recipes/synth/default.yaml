# Synthetic bin scenes rendered with BlenderProc (BOP format + COCO), one shard per scene.
# Budgets (how many, how large, how many samples) come from the profile; the rest is the
# algorithm and is the same for every profile.
scenes: ${profile.synth.scenes}            # scenes rendered; the last val_scenes are held out
val_scenes: ${profile.synth.val_scenes}
views_per_scene: ${profile.synth.views_per_scene}
resolution_scale: ${profile.synth.resolution_scale}  # of the D435i colour image below
samples: ${profile.synth.samples}          # Cycles samples per pixel (denoised)
denoiser: null                             # INTEL (Open Image Denoise) or null; at 4-8 spp OIDN leaves speckles
light_bounces: {diffuse_bounces: 2, glossy_bounces: 4, max_bounces: 6, transmission_bounces: 0, transparent_max_bounces: 2}

camera:                  # Intel RealSense D435i colour stream, 640x480
  width: 640
  height: 480
  fx: 615.0
  fy: 615.0
  cx: 319.5
  cy: 239.5
  distance: [0.38, 0.52]   # m from the aim point (runtime: planning.viewpoints.working_distance 0.45)
  aim_quantile: 0.9        # the aim point's height: this quantile of the dropped parts' highest points (the heap's top,
                           #   as the runtime's follow_heap aims at viewpoints.follow_quantile of the surface heights)
  elevation_deg: [55, 90]  # hemisphere cap over the bin (runtime: max_tilt_deg 35)
  target_jitter: 0.14      # m; the aim point wanders this far around the heap's top over the bin's centre (runtime: two
                           #   caps over +-0.12 m along the bin, planning.viewpoints.aims)
  roll_deg: 180            # the wrist camera can be rolled freely about its axis

bin:                     # eurobox 60 x 40 x 22 cm on a table (as the simulated cell's)
  outer: [0.60, 0.40, 0.22]
  wall: 0.012
  floor: 0.012
  material: {hue: [0.0, 1.0], saturation: [0.0, 0.8], value: [0.05, 0.6], metallic: [0.0, 0.0], roughness: [0.3, 0.8], specular: [0.2, 0.6]}
table:
  size: 2.0
  material: {hue: [0.0, 1.0], saturation: [0.0, 0.4], value: [0.1, 0.9], metallic: [0.0, 0.2], roughness: [0.3, 1.0], specular: [0.1, 0.6]}

fill: [0.1, 2.5]         # parts per scene, in layers: 1.0 = the bin floor's area / the part's footprint. From above,
                         #   2.5 layers look like the runtime's full bin of part B (3.8 layers, 642 parts); the drop's
                         #   physics costs ~n^2 (part B: 361 parts 219 s, 146 parts 22 s on one core). Part B's detector
                         #   from scenes of <= 1 layer aimed at the floor found 55 % of the clearly visible parts of the
                         #   simulated cell's views (bench/detector_recall.py on s23_aa30), 59 % from these (synth 22 min,
                         #   train 36 min; 30 simulated minutes, s24_dense30: early exits 2.2 % against 4.0 %). In their
                         #   own validation views they found 85 % and 82 %: the gap left is between Cycles' images and
                         #   the simulated cell's ray-cast shading
max_instances: 450
part_density: 7850.0     # kg/m^3 for the physics (steel)
part_material:           # industrial metal: bright, metallic, rough to polished
  hue: [0.0, 1.0]
  saturation: [0.0, 0.12]
  value: [0.35, 0.95]
  metallic: [0.6, 1.0]
  roughness: [0.08, 0.55]
  specular: [0.3, 1.0]
distractors:
  count: [0, 3]
  shapes: [CUBE, CYLINDER, SPHERE, CONE]
  size: [0.3, 1.0]         # in part diameters
  material: {hue: [0.0, 1.0], saturation: [0.0, 1.0], value: [0.1, 0.9], metallic: [0.0, 1.0], roughness: [0.1, 0.9], specular: [0.2, 0.8]}

physics:
  spacing: 1.1               # spawn grid pitch over the bin, in part diameters (bounding-sphere)
  clearance: 0.01            # m between the bin rim and the lowest spawn layer
  collision_shape: CONVEX_HULL
  margin: 0.0005              # m; Bullet's collision margin
  friction: 0.5
  min_time: 1.0               # s simulated at least / at most
  max_time: 3.0
  check_interval: 0.5
  substeps: 20
  solver_iters: 20

lights:
  count: [1, 3]
  energy: [5.0, 60.0]         # W per point light
  distance: [0.4, 1.5]        # m from the bin
  elevation_deg: [20, 90]
  saturation: [0.0, 0.15]     # warm-white tint
  world_strength: [0.05, 0.6]

depth_scale: 0.1             # BOP depth PNG unit in mm
min_visib_fract: 0.1         # less visible instances are COCO `iscrowd` (ignored)
object_id: 1                 # BOP obj_id / COCO category of the part

threads_per_worker: 1        # Cycles threads per render process
retries: 2                   # a crashed shard is re-rendered this many times
launcher:                    # Hydra launcher plug-in of the shard jobs (see README)
  name: joblib
  n_jobs: 2
