"""The cell seams: `Camera`, `Robot` and `Gripper`, as small protocols.

The simulated cell (pickalo.runtime.sim) and the real drivers (RealSense, UR, Robotiq)
implement exactly these, so the pick loop cannot tell which cell it talks to. What a real
cell cannot know (part poses, clean depth, masks) is not here: the simulated cell hands its
ground truth out separately, for tests and evaluation only.

Frames: world == the robot's base frame; `cam` is the optical frame (x right, y down,
z forward) of the colour stream, to which depth and the left IR image are registered.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from pickalo.runtime.errors import ConfigError
from pickalo.runtime.geometry import F64, axis_angle, transform


def pose_from_recipe(cfg: Mapping[str, Any]) -> F64:
    """A 4x4 pose from a recipe's {xyz: [m], rpy: [rad]} (URDF order R = Rz(y) Ry(p) Rx(r))."""
    try:
        xyz = [float(v) for v in cfg["xyz"]]
        r, p, y = (float(v) for v in cfg.get("rpy", (0.0, 0.0, 0.0)))
    except (KeyError, TypeError, ValueError) as e:
        raise ConfigError(f"a pose in a recipe needs xyz: [x, y, z] (m) and rpy: [r, p, y] (rad); got {dict(cfg)}") from e
    if len(xyz) != 3:
        raise ConfigError(f"pose xyz needs 3 numbers, got {xyz}")
    R = axis_angle((0, 0, 1), y) @ axis_angle((0, 1, 0), p) @ axis_angle((1, 0, 0), r)
    return transform(R, xyz)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics; pixel (u, v) integer at pixel centres, u right, v down."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_recipe(cls, cfg: Mapping[str, Any]) -> Intrinsics:
        return cls(int(cfg["width"]), int(cfg["height"]), float(cfg["fx"]), float(cfg["fy"]), float(cfg["cx"]), float(cfg["cy"]))

    @property
    def K(self) -> F64:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass
class Frame:
    """One acquisition: what a D435i streams, registered to the colour camera.

    rgb (H, W, 3) uint8; depth (H, W) float32 metres, 0 where the sensor gave none;
    ir_left / ir_right (H, W) uint8, rectified, the right camera `baseline` along +x;
    stamp: the cell clock (s) at capture.
    """

    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32]
    ir_left: NDArray[np.uint8]
    ir_right: NDArray[np.uint8]
    stamp: float


@dataclass
class Collision:
    """A contact of the arm or gripper with something during a motion."""

    time: float  # s after the motion started
    link: str  # robot link (e.g. "link3", "finger_left", "camera")
    other: str  # "table", "bin", "part:<id>"
    depth: float  # penetration (m, >= 0)
    position: F64 = field(default_factory=lambda: np.zeros(3))  # world (m)
    force: float = 0.0  # N: the hardest this pair pushed in one step (what a protective stop stopped on)


@dataclass
class MotionResult:
    """How a joint trajectory went: its (simulated or measured) duration and contacts."""

    duration: float  # s
    completed: bool  # False: stopped early (protective stop on a collision)
    collisions: list[Collision]
    joints: F64  # joint angles at the end (rad)


@runtime_checkable
class Camera(Protocol):
    intrinsics: Intrinsics
    baseline: float  # m, IR stereo baseline (right camera along +x of cam)
    T_flange_cam: F64  # hand-eye calibration

    def capture(self) -> Frame: ...


@runtime_checkable
class Robot(Protocol):
    def joints(self) -> F64: ...  # (6,) rad

    def flange_pose(self) -> F64: ...  # T_world_flange

    def execute(self, waypoints: NDArray[np.float64], speed: float = 1.0) -> MotionResult:
        """Move through (N, 6) joint waypoints (the first may be the current joints) without
        stopping at them (blended, runtime/timing.py), every joint synchronised, at `speed`
        times the recipe's limits; blocking."""
        ...

    def now(self) -> float: ...  # the cell clock (s): simulated in simulation, monotonic on hardware

    def wait(self, seconds: float) -> None:
        """Stand still while the cell clock advances by `seconds` (the robot waiting for a plan):
        simulation steps its physics, hardware sleeps."""
        ...


@runtime_checkable
class Gripper(Protocol):
    def open(self, width: float | None = None, wait: bool = True) -> None:
        """To `width` (m) between the pads, fully by default; wait=False returns at once and the
        fingers move while the arm does (a later blocking call waits for the rest)."""
        ...

    def close(self, force: float) -> None: ...  # N, clamped to the gripper's range

    def width(self) -> float: ...  # encoder: distance between the finger pads (m)

    def velocity(self) -> float: ...  # encoder: finger speed (m/s), > 0 while closing

    def trace(self, since: float) -> NDArray[np.float64]:
        """Encoder log since clock time `since`: (N, 3) rows (t, width, velocity)."""
        ...
