# UR5e operating limits and mounting. The arm's geometry (DH table, joint ranges, 180 deg/s
# hardware speed) is runtime/ur5e.py -> runtime/robot/ur5e.urdf, the one source of truth
# shared by the simulated cell and the kinematics. Frames: world == robot base (DH base frame).
name: ur5e
speed: [3.1416, 3.1416, 3.1416, 3.1416, 3.1416, 3.1416]   # rad/s per joint used for timing (<= 180 deg/s)
acceleration: [10.0, 10.0, 10.0, 10.0, 10.0, 10.0]         # rad/s^2 per joint (trapezoidal profiles). URScript's movej
                                                            #   accepts up to 40 (ur_rtde checks that range); 10 is brisk
                                                            #   pick-and-place; 5 costs ~25 % of the motion time
home: [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]        # rad: upright, tool pointing down
# Joints that put the wrist camera over the bin centre, looking down (found by IK once; the
# pick loop chooses its own viewpoints).
scan: [-0.2391, -1.4237, 1.25, -1.2275, -1.6119, -0.2356]
# Hand-eye calibration: the wrist D435i's colour/depth optical frame (x right, y down, z
# forward) in the flange frame. Mounted beside the gripper, tilted 10 deg toward the tool axis.
T_flange_cam:
  xyz: [0.0, 0.09, 0.04]          # m
  rpy: [0.1745, 0.0, 0.0]         # rad, URDF convention R = Rz(yaw) Ry(pitch) Rx(roll)
