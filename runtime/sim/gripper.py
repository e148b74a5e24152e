"""The simulated two-finger gripper: physical fingers under force control, and its encoders.

Each finger is a prismatic link of the robot body (sim/robot.py). Closing, velocity motors
capped at the grip force move both at the recipe's speed until the pads meet something (the
moving fingers slow below `contact_fraction` of that speed) or reach the fully closed stop;
then the grip force itself is applied as the joints' force until they stall, because a
velocity motor pressing on a part is one more row of the contact solver: at 20 iterations it
squeezed with ~45 N whatever its limit, and left pushing past contact it sank the pads ~1.5 mm
into the part's hull, which sprang back ~2.5 mm once the force took over (most of part B's
5 mm flange rim). A gear constraint couples the fingers as the 2F-85's
linkage does: uncoupled, two fingers pressing against each other through a held part let the
pair drift sideways (~5 mm/s) and the part creep out of the grip. The pads are compliant
rubber touching a part over a patch, whose torsional friction (2/3 mu N a for a disc of
radius a) Bullet's point contacts lack: it is the pads' spinning friction (Bullet combines it
with the part's lateral friction into mu * 2a/3); without it a part held by a thin rim swings
about the grasp axis. Whether a part is then held, slips while lifting or was missed follows
from contact and friction in the simulation, never from ground truth. The encoders read
what a Robotiq reports: the distance between the pads and the fingers' speed.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from pickalo.runtime.errors import ConfigError
from pickalo.runtime.gripper import Gripper
from pickalo.runtime.sim.robot import FINGERS, SimRobot
from pickalo.runtime.sim.world import World

LOG_STEPS = 240 * 600  # encoder samples kept (10 simulated minutes at 240 Hz)


class SimGripper:
    """The `Gripper` protocol on the fingers of a `SimRobot`."""

    def __init__(self, world: World, robot: SimRobot, model: Gripper, cfg: Any) -> None:
        bad = [k for k in ("pad_friction", "coupling_force", "speed", "stall_speed", "settle_time") if not float(cfg[k]) > 0]
        bad += [] if float(cfg.pad_patch_radius) >= 0 else ["pad_patch_radius"]
        bad += [] if 0 < float(cfg.contact_fraction) < 1 else ["contact_fraction"]
        if bad:
            raise ConfigError(f"cell recipe gripper: {', '.join(f'{k}={cfg[k]}' for k in bad)} out of range "
                              "(friction, coupling force, speed, stall_speed and settle_time > 0, pad_patch_radius >= 0, contact_fraction in (0, 1))")
        self.world, self.robot, self.model, self.cfg = world, robot, model, cfg
        self.closed = False
        self.squeeze = 0.0  # N per pad, applied as the motor's force while the fingers hold a part
        self._log: deque[tuple[float, float, float]] = deque(maxlen=LOG_STEPS)
        robot.holding = lambda: self.closed
        world.hooks.append(self._record)
        world.on_build.append(self.bind)

    def bind(self) -> None:
        """Set pad friction and open fully (after every world reset; no time passes)."""
        c, body = self.world.client, self.world.robot
        self.joints = [self.robot.index[name] for name in FINGERS]
        mu = float(self.cfg.pad_friction)
        for j in self.joints:
            pb.changeDynamics(body, j, lateralFriction=mu, spinningFriction=mu * 2 * float(self.cfg.pad_patch_radius) / 3,
                              frictionAnchor=1, physicsClientId=c)
            pb.resetJointState(body, j, self.model.stroke_max / 2, physicsClientId=c)
        right, left = self.joints
        link = pb.createConstraint(body, right, body, left, pb.JOINT_GEAR, [1, 0, 0], [0, 0, 0], [0, 0, 0], physicsClientId=c)
        pb.changeConstraint(link, gearRatio=-1.0, maxForce=float(self.cfg.coupling_force), erp=1.0, physicsClientId=c)
        self.closed = False
        self._log.clear()
        self._drive(+1.0, self.model.force_max)

    def _drive(self, direction: float, force: float) -> None:
        """Both fingers at the recipe's speed (the gear only evens out the solver's differences)."""
        v = direction * float(self.cfg.speed) / 2
        self.squeeze = 0.0
        pb.setJointMotorControlArray(self.world.robot, self.joints, pb.VELOCITY_CONTROL, targetVelocities=[v, v],
                                     forces=[force, force], physicsClientId=self.world.client)

    def _hold(self, force: float) -> None:
        """Squeeze with the grip force itself once the fingers stalled on a part: a stalled velocity
        motor is a row of the contact solver, which at 20 iterations delivers only ~45 N whatever its
        limit (150 iterations reach 200 N); an applied joint force is exact."""
        pb.setJointMotorControlArray(self.world.robot, self.joints, pb.VELOCITY_CONTROL, targetVelocities=[0.0, 0.0],
                                     forces=[0.0, 0.0], physicsClientId=self.world.client)
        self.squeeze = force
        self._press()

    def _press(self) -> None:
        if self.squeeze > 0:  # pybullet applies a joint force for one step only
            pb.setJointMotorControlArray(self.world.robot, self.joints, pb.TORQUE_CONTROL, forces=[-self.squeeze] * 2,
                                         physicsClientId=self.world.client)

    def _state(self) -> tuple[float, float]:
        """Encoder (width, closing speed); the width saturates at the hard stops as a real one does."""
        s = pb.getJointStates(self.world.robot, self.joints, physicsClientId=self.world.client)
        width = min(max(s[0][0] + s[1][0], self.model.stroke_min), self.model.stroke_max)
        return width, -(s[0][1] + s[1][1])

    def _record(self) -> None:
        self._press()
        w, v = self._state()
        self._log.append((self.world.time, w, v))

    def _run_until_contact(self) -> None:
        """Step while the closing fingers move freely: until, once faster than `contact_fraction` of their speed, they
        slow below it again (or never got that fast within `settle_time`: they started on the part), or a full
        stroke's time passed."""
        w, hold = self.world, float(self.cfg.settle_time)
        slow = float(self.cfg.contact_fraction) * float(self.cfg.speed)
        t0, moving = w.time, False
        limit = (self.model.stroke_max - self.model.stroke_min) / float(self.cfg.speed) + hold
        while w.time - t0 < limit:
            w.step(1)
            fast = self._state()[1] > slow
            if not fast and (moving or w.time - t0 >= hold):
                return
            moving = moving or fast

    def _run_until_stalled(self) -> None:
        """Step until the fingers have stopped: over the last `settle_time` their width moved less than `stall_speed`
        would in that time (or a full stroke's time passed). The width, not the speed samples: squeezing a part in a
        heap, the encoder's speed jitters by tens of mm/s each step while the width holds within ~0.1 mm, and a
        speed held below `stall_speed` for `settle_time` came only at the time limit (~0.9 s, 40 % of a run's closes)."""
        w = self.world
        stall, hold = float(self.cfg.stall_speed), float(self.cfg.settle_time)
        widths: deque[float] = deque(maxlen=max(1, round(hold / w.dt)) + 1)
        t0 = w.time
        limit = (self.model.stroke_max - self.model.stroke_min) / float(self.cfg.speed) + 2 * hold + 0.2
        while w.time - t0 < limit:
            w.step(1)
            widths.append(self._state()[0])
            if len(widths) == widths.maxlen and max(widths) - min(widths) < stall * hold:
                return

    # -- the Gripper protocol -----------------------------------------------------------
    def open(self, width: float | None = None, wait: bool = True) -> None:
        """Open fully, or move the fingers to `width` between the pads at the recipe's speed."""
        full = width is None or width >= self.model.stroke_max
        target = self.model.stroke_max if full else float(np.clip(width, self.model.stroke_min, self.model.stroke_max))
        w, v = self._state()
        if not self.closed and abs(w - target) < float(self.cfg.at_target) and abs(v) < float(self.cfg.stall_speed):
            return  # already there (opened while the arm moved)
        self.closed = False
        if full:
            self._drive(+1.0, self.model.force_max)
        else:
            self.squeeze = 0.0
            for j in self.joints:
                pb.setJointMotorControl2(self.world.robot, j, pb.POSITION_CONTROL, targetPosition=target / 2,
                                         force=self.model.force_max, maxVelocity=float(self.cfg.speed) / 2,
                                         physicsClientId=self.world.client)
        if wait:
            self._run_until_stalled()

    def close(self, force: float) -> None:
        f = float(np.clip(force, self.model.force_min, self.model.force_max))
        self._drive(-1.0, f)
        self.closed = True
        self._run_until_contact()
        self._hold(f)
        self._run_until_stalled()

    def width(self) -> float:
        return self._state()[0]

    def velocity(self) -> float:
        return self._state()[1]

    def trace(self, since: float) -> NDArray[np.float64]:
        rows = [r for r in self._log if r[0] >= since]
        return np.array(rows, dtype=np.float64).reshape(-1, 3)
