# Grasp database: antipodal candidates for the parallel-jaw gripper (recipes/gripper/),
# collision-checked, scored, de-duplicated under the part's symmetry, then curated.
defaults:
  - curation: none       # recipes/grasps/curation/<name>.yaml; choose with grasps/curation=NAME
  - _self_

samples: 3000            # N surface points; each casts one ray along its inverted normal
friction: 0.3            # Coulomb friction coefficient mu; friction-cone half-angle atan(mu)
width_margin: 0.002      # m of stroke to spare at both ends (stroke_min + m <= width <= stroke_max - m)
approach_angles: 12      # approach directions per closing axis, evenly over a full turn (random phase)
depth_offset: [-0.008, -0.012]  # m, TCP = contacts' midpoint + depth_offset * approach; a list: each candidate at the
                         #   first offset where the gripper clears the part (later ones only where earlier collide). Negative:
                         #   shallower grasps, the contacts 7 (3) mm above the pads' lower edge (pads 30 mm tall), the
                         #   fingers reaching less deep between a part's neighbours. Part B, simulated full bin, 10 min:
                         #   0.0 -> 79 % early exits; -0.008 -> 9-36 % (51-58 % in the second 5 minutes as the bin
                         #   empties) at 90-94 % success; -0.012 -> 1 % at 78 % (it adds grasps across the 5 mm flange
                         #   rim, which sticks up from a part lying on its side)
clearance: 0.004         # m per finger: the pre-grasp opening is width + 2 * clearance (at most the stroke); the same
                         #   as the planner's (recipes/planning grasp.clearance), which opens the fingers that wide
corridor: 0.03           # m of straight approach along +z swept by the open gripper, checked too
max_exits: 3             # a ray may leave the part several times (bores, slots): each exit is a contact
ray_offset: 1.0e-6       # m, rays start this far inside the surface (and restart past each crossing)
quality:
  weights: {friction: 0.35, coverage: 0.40, torque: 0.25}
  coverage_grid: 5       # rays per pad side (grid^2 per pad) for the contact coverage
  coverage_tolerance: 0.0005  # m, a pad ray touches if the surface is within this of the pad plane
  torque_scale: 0.5      # fraction of the diameter at which the grasp-axis-to-COM term reaches 0
nms:
  translation: 0.006     # m; two grasps closer than this in TCP position ...
  angle_deg: 25          # ... and this in rotation are the same grasp (also under symmetry)
max_grasps: 600          # database size cap after NMS (best first)
min_score: 0.0           # grasps scoring less are left out (the score: quality weights above, in [0, 1])
symmetry_step_deg: 10    # continuous symmetry axes are sampled this finely when matching curation rules
inspection:
  top_k: 12              # grippers drawn in grasps_top.png and grasps.glb
  image_size: 480        # px per view
