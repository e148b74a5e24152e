"""The simulated UR5e: the arm URDF plus the gripper and wrist camera, driven through physics.

`cell_urdf` appends to the UR5e URDF (runtime/ur5e.py) the gripper of runtime/gripper.py
(its boxes: a fixed body and two prismatic fingers along the TCP x axis, each joint value
the pad's distance from the TCP) and the camera housing at the hand-eye transform. The arm
joints are position controlled along the timed path (runtime/timing.py), so their motion
takes the time the UR5e's limits allow and a held part rides along under friction.
Contacts of any robot link during a motion are collision events; contacts pushing harder
than `stop_force` in all, on average over `stop_window`, halt the arm like a UR protective
stop (whose force limit has a detection time: a one-step impulse of a finger brushing a part
is not a stop). A part touching nothing but the robot (carried, or caught on a finger) does
not count towards it: its push is internal to what the arm moves, as a UR's own estimate of
the external force would have it.
"""

from __future__ import annotations

import hashlib
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from pickalo.runtime import timing, ur5e
from pickalo.runtime.cell import Collision, MotionResult
from pickalo.runtime.errors import ConfigError, InputError
from pickalo.runtime.geometry import F64, transform
from pickalo.runtime.gripper import Gripper
from pickalo.runtime.sim.world import World, pose_of

FINGERS = ("finger_right", "finger_left")


def _box_xml(size, T: F64, rgba: str) -> str:
    o = ur5e._origin(T)
    s = " ".join(f"{v:.6g}" for v in size)
    return (f"    <collision>{o}<geometry><box size=\"{s}\"/></geometry></collision>\n"
            f"    <visual>{o}<geometry><box size=\"{s}\"/></geometry><material name=\"m\"><color rgba=\"{rgba}\"/></material></visual>\n")


def _link_xml(name: str, mass: float, boxes: list[tuple[Any, F64]], rgba: str) -> str:
    centre = np.mean([T[:3, 3] for _, T in boxes], axis=0) if boxes else np.zeros(3)
    i = max(mass * 1e-4, 1e-7)
    return (f'  <link name="{name}">\n    <inertial><origin xyz="{" ".join(f"{v:.6g}" for v in centre)}"/><mass value="{mass:g}"/>'
            f'<inertia ixx="{i:.3g}" ixy="0" ixz="0" iyy="{i:.3g}" iyz="0" izz="{i:.3g}"/></inertial>\n'
            + "".join(_box_xml(s, T, rgba) for s, T in boxes) + "  </link>\n")


def _joint_xml(name: str, kind: str, parent: str, child: str, T: F64, extra: str = "") -> str:
    return (f'  <joint name="{name}" type="{kind}">\n    <parent link="{parent}"/><child link="{child}"/>\n'
            f"    {ur5e._origin(T)}{extra}\n  </joint>\n")


def cell_urdf(gripper: Gripper, T_flange_cam: F64, camera_body: Any) -> str:
    """The UR5e URDF with the gripper (TCP-frame boxes) and the camera housing attached."""
    arm = ur5e.urdf_text().replace("</robot>\n", "")
    out = [arm]
    out.append(_link_xml("tcp", 0.0, [], "0 0 0 0"))
    out.append(_joint_xml("tcp_fixed", "fixed", "flange", "tcp", gripper.T_flange_tcp))
    out.append(_link_xml("gripper_body", 0.9, [(b.size, b.T) for b in gripper.body_boxes()], "0.15 0.15 0.16 1"))
    out.append(_joint_xml("gripper_body_fixed", "fixed", "tcp", "gripper_body", np.eye(4)))
    boxes = gripper.finger_boxes(0.0)
    half_min, half_max = gripper.stroke_min / 2, gripper.stroke_max / 2
    for side, axis in (("right", "1 0 0"), ("left", "-1 0 0")):
        mine = [(b.size, b.T) for b in boxes if b.name.endswith(side)]
        out.append(_link_xml(f"finger_{side}", 0.1, mine, "0.25 0.25 0.27 1"))
        limit = f'<axis xyz="{axis}"/><limit lower="{half_min:.6g}" upper="{half_max:.6g}" effort="{gripper.force_max:g}" velocity="0.2"/>'
        out.append(_joint_xml(f"finger_{side}_joint", "prismatic", "tcp", f"finger_{side}", np.eye(4), limit))
    size = [float(v) for v in camera_body.size]
    out.append(_link_xml("camera", 0.07, [(size, transform(t=camera_body.center))], "0.6 0.6 0.62 1"))
    out.append(_joint_xml("camera_fixed", "fixed", "flange", "camera", T_flange_cam))
    out.append("</robot>\n")
    return "".join(out)


def write_cell_urdf(text: str, cache_dir: Path) -> Path:
    """The URDF text in the cache, named by its hash (pybullet loads URDFs from files)."""
    path = Path(cache_dir) / f"robot-{hashlib.sha256(text.encode()).hexdigest()[:16]}.urdf"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(text)
        tmp.replace(path)
    return path


class SimRobot:
    """The `Robot` protocol on the simulated UR5e of a `World`."""

    def __init__(self, world: World, robot_cfg: Any, cell_cfg: Any) -> None:
        self.world = world
        self.vmax = np.asarray(robot_cfg.speed, dtype=np.float64)
        self.amax = np.asarray(robot_cfg.acceleration, dtype=np.float64)
        self.home = np.asarray(robot_cfg.home, dtype=np.float64)
        self.cfg = cell_cfg.robot
        if not (float(self.cfg.stop_force) > 0 and float(self.cfg.stop_window) > 0):
            raise ConfigError(f"cell recipe robot.stop_force (N) and robot.stop_window (s) must be > 0, "
                              f"got {self.cfg.stop_force}, {self.cfg.stop_window}")
        self.holding: Callable[[], bool] = lambda: False  # the gripper's: fingers closed on something
        self.lower = -np.asarray(ur5e.JOINT_LIMIT)
        self.upper = np.asarray(ur5e.JOINT_LIMIT)
        world.on_build.append(self.bind)

    def bind(self) -> None:
        """Look up joint and link indices (after every world reset) and park at home."""
        w = self.world
        c, body = w.client, w.robot
        self.links: dict[int, str] = {-1: "base"}
        self.index: dict[str, int] = {}
        for j in range(pb.getNumJoints(body, physicsClientId=c)):
            info = pb.getJointInfo(body, j, physicsClientId=c)
            self.links[j] = info[12].decode()
            self.index[info[12].decode()] = j
        self.arm = [self.index[f"link{i + 1}"] for i in range(6)]
        self.flange = self.index["flange"]
        self.fingers = [self.index[name] for name in FINGERS]
        self.reset_joints(self.home)

    def reset_joints(self, q: NDArray[np.float64]) -> None:
        """Teleport the arm (no motion, no time): for setting up a scene."""
        c, body = self.world.client, self.world.robot
        for j, qi in zip(self.arm, q, strict=True):
            pb.resetJointState(body, j, float(qi), physicsClientId=c)
        self._hold(np.asarray(q, dtype=np.float64))

    def _hold(self, q: F64, qd: F64 | None = None) -> None:
        cfg = self.cfg
        pb.setJointMotorControlArray(
            self.world.robot, self.arm, pb.POSITION_CONTROL, targetPositions=q.tolist(),
            targetVelocities=(np.zeros(6) if qd is None else qd).tolist(), forces=[float(cfg.motor_torque)] * 6,
            positionGains=[float(cfg.position_gain)] * 6, velocityGains=[float(cfg.velocity_gain)] * 6,
            physicsClientId=self.world.client)

    def _carried(self, body: int) -> bool:
        """A part touching nothing but the robot rides on it (held, or caught on a finger): what it presses on
        the arm is its own weight and inertia, internal to what the arm moves, not a force a UR's limit sees."""
        return all(cp[2] == self.world.robot or float(cp[8]) > 0.0
                   for cp in pb.getContactPoints(bodyA=body, physicsClientId=self.world.client))

    # -- the Robot protocol -------------------------------------------------------------
    def joints(self) -> F64:
        states = pb.getJointStates(self.world.robot, self.arm, physicsClientId=self.world.client)
        return np.array([s[0] for s in states])

    def flange_pose(self) -> F64:
        s = pb.getLinkState(self.world.robot, self.flange, computeForwardKinematics=True, physicsClientId=self.world.client)
        return pose_of(s[4], s[5])

    def now(self) -> float:
        return self.world.time

    def wait(self, seconds: float) -> None:
        """Hold still (the arm keeps its last targets) while `seconds` of simulated time pass."""
        if seconds > 0:
            self.world.step(int(np.ceil(seconds / self.world.dt - 1e-9)))

    def execute(self, waypoints: NDArray[np.float64], speed: float = 1.0) -> MotionResult:
        W = np.asarray(waypoints, dtype=np.float64)
        if W.ndim != 2 or W.shape[1] != 6:
            raise InputError(f"a UR5e trajectory is an (N, 6) array of joint angles, got shape {W.shape}")
        if np.any(W < self.lower - 1e-9) or np.any(W > self.upper + 1e-9):
            raise InputError("trajectory leaves the UR5e joint limits (+-2 pi, elbow +-pi)")
        path = np.vstack([self.joints()[None], W])
        t, q, qd = timing.sample(path, self.vmax, self.amax, self.world.dt, speed)
        w, c = self.world, self.world.client
        t0, seen = w.time, {}
        stop = float(self.cfg.stop_force)
        window = deque(maxlen=max(1, int(round(float(self.cfg.stop_window) / w.dt))))
        completed = True
        for k in range(1, len(t)):
            self._hold(q[k], qd[k])
            w.step(1)
            pushed: dict[tuple[str, str], float] = {}
            bodies: dict[tuple[str, str], int] = {}
            for cp in pb.getContactPoints(bodyA=w.robot, physicsClientId=c):
                if float(cp[8]) > 0.0:
                    continue  # a gap within Bullet's contact margin: near, not touching
                link, other = self.links[cp[3]], w.name_of(cp[2])
                if link in FINGERS and other.startswith("part:") and self.holding():
                    continue  # the part in the closed fingers is held, not hit
                key = (link, other)
                depth = max(0.0, -float(cp[8]))
                if key not in seen:
                    seen[key] = Collision(time=w.time - t0, link=link, other=other, depth=depth, position=np.array(cp[5]))
                else:
                    seen[key].depth = max(seen[key].depth, depth)
                pushed[key] = pushed.get(key, 0.0) + float(cp[9])
                bodies[key] = int(cp[2])
            parts = {b for key, b in bodies.items() if key[1].startswith("part:")}
            carried = {b for b in parts if self._carried(b)}  # one query a part, however many links it touches
            for key, f in pushed.items():
                seen[key].force = max(seen[key].force, f)
            window.append(sum(f for key, f in pushed.items() if bodies[key] not in carried))
            if sum(window) / window.maxlen > stop:
                completed = False
                self._hold(self.joints())
                break
        return MotionResult(duration=w.time - t0, completed=completed, collisions=list(seen.values()), joints=self.joints())
