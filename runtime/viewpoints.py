"""Camera viewpoints over the bin (paper: Pose Camera selection).

Camera positions are sampled (Fibonacci lattice, nearly uniform) on the spherical cap of
a hemisphere centred at the bin origin, radius the camera's working distance, within
`max_tilt_deg` of the vertical; the optical axis (camera z, OpenCV convention) looks at
the bin origin. Each position is tried at a few rolls about the optical axis; a viewpoint
is kept if the wrist camera can reach it (IK of the `cam` frame through the hand-eye
transform) without collision, at the roll whose joints are nearest the reference
configuration. `next()` hands them out farthest-first: each is the one farthest from every
viewpoint used so far, so consecutive acquisitions see the bin from far-apart directions.
With `follow_heap`, the cap's centre rises to the heap's top over the bin centre and sinks with it. With several
`aims` (points over the bin's floor, bin frame xy) there is one cap over each, and the handout takes them in turn,
farthest-first within each: a camera over the centre of a bin longer than its view never sees the ends' parts.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from pickalo.runtime.collision import CollisionWorld
from pickalo.runtime.config import to_plain
from pickalo.runtime.errors import ConfigError
from pickalo.runtime.geometry import F64, axis_angle, transform
from pickalo.runtime.kinematics import Kinematics


@dataclass(frozen=True)
class Viewpoint:
    index: int  # aim x samples + the sampled cap direction (stable for the run log)
    T_world_cam: F64
    q: F64  # joints that put the camera there


def cap_directions(n: int, max_tilt: float) -> F64:
    """(n, 3) unit vectors on the cap within max_tilt of +z, nearly uniform (Fibonacci), top first."""
    if n < 1 or not 0 <= max_tilt <= math.pi / 2:
        raise ConfigError(f"viewpoints: need samples >= 1 and 0 <= max_tilt <= 90 deg, got {n}, {math.degrees(max_tilt):.1f}")
    k = np.arange(n) + 0.5
    z = 1.0 - (1.0 - math.cos(max_tilt)) * k / n  # equal-area bands of the cap
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def look_at(eye: F64, target: F64, x_hint: F64, roll: float) -> F64:
    """T_world_cam with the camera at `eye`, z toward `target`, x near `x_hint` turned by `roll`."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.asarray(x_hint, float) - np.dot(x_hint, z) * z
    if np.linalg.norm(x) < 1e-6:
        x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z])
    return transform(axis_angle(z, roll) @ R, eye)


class Viewpoints:
    """Reachable, collision-free camera poses over the bin, handed out farthest-first.

    With `follow_heap` the cap's centre is the heap's top over the bin centre (`follow`, in `follow_step` levels): a
    sinking heap stays at the working distance from the camera. Each level's poses are solved once, when first used."""

    def __init__(self, kin: Kinematics, world: CollisionWorld, T_world_bin: F64, cfg: Any, q_ref: F64,
                 check: Iterable[str] = ("static",)):
        c = to_plain(cfg)
        try:
            self.distance, n = float(c["working_distance"]), int(c["samples"])
            tilt, self._rolls = math.radians(float(c["max_tilt_deg"])), [math.radians(float(r)) for r in c["rolls_deg"]]
            self.following, self.step = c["follow_heap"], float(c["follow_step"])
            self._aims = np.asarray(c["aims"], dtype=np.float64)
        except (KeyError, TypeError, ValueError) as e:
            raise ConfigError(f"planning recipe section viewpoints lacks or mistypes {e}; see recipes/planning/default.yaml") from e
        if self._aims.ndim != 2 or self._aims.shape[1] != 2 or not len(self._aims):
            raise ConfigError(f"planning recipe viewpoints.aims is a list of [x, y] points (m, bin frame), got {c['aims']!r}")
        if not isinstance(c["follow_heap"], bool):
            raise ConfigError(f"planning recipe viewpoints.follow_heap must be true or false, got {c['follow_heap']!r}")
        if not self.step > 0:
            raise ConfigError(f"planning recipe viewpoints.follow_step is a height step (m) > 0, got {self.step}")
        self._kin, self._world, self._check = kin, world, tuple(check)
        self._T_bin, self._q_ref = np.asarray(T_world_bin, dtype=np.float64), np.asarray(q_ref, dtype=np.float64)
        self._dirs = cap_directions(n, tilt)
        self._levels: dict[int, list[Viewpoint]] = {}
        self.level = 0  # the caps' centres: this many follow_steps over the bin's floor
        self.all = self._at(0)
        if not self.all:
            raise ConfigError(f"no camera pose at {self.distance} m over the bin is reachable and collision-free; "
                               "check the cell layout and viewpoints.working_distance in the planning recipe")
        self.used: list[list[int]] = [[] for _ in self._aims]  # per aim, its cap directions in the order handed out
        self._turn = 0  # the aim of the next viewpoint

    def _at(self, level: int) -> list[Viewpoint]:
        """The viewpoints around each aim point raised `level` steps over the floor (solved once per level)."""
        if level not in self._levels:
            out = []
            for a, (x, y) in enumerate(self._aims):
                out += self._cap(a, self._T_bin[:3, :3] @ [x, y, level * self.step] + self._T_bin[:3, 3])
            self._levels[level] = out
        return self._levels[level]

    def _cap(self, a: int, aim: F64) -> list[Viewpoint]:
        """The reachable, collision-free viewpoints of the cap around `aim` (the a-th), each at its nearest roll."""
        out = []
        for i, u in enumerate(self._dirs):
            best = None
            for roll in self._rolls:
                T = look_at(aim + self.distance * u, aim, self._T_bin[:3, 0], roll)
                q = self._kin.ik(T, self._q_ref, frame="cam")
                if q is None or self._world.robot_collides(q, self._check):
                    continue
                if best is None or np.max(np.abs(q - self._q_ref)) < np.max(np.abs(best.q - self._q_ref)):
                    best = Viewpoint(a * len(self._dirs) + i, T, q)
            if best is not None:
                out.append(best)
        return out

    def follow(self, height: float | None) -> None:
        """Raise the caps' centres to the heap's top, `height` m over the bin's floor (the last scene's; None: unknown),
        where `follow_heap` is on and that level has viewpoints: later ones are handed out there."""
        if not self.following or height is None:
            return
        level = max(0, int(math.floor(float(height) / self.step)))
        if level != self.level and (views := self._at(level)):
            self.all, self.level = views, level

    def __len__(self) -> int:
        return len(self.all)

    def aim(self, view: Viewpoint) -> int:
        """The index of the aim whose cap `view` is on."""
        return view.index // len(self._dirs)

    def next(self, aim: int | None = None) -> Viewpoint:
        """The next aim's unused viewpoint farthest from all it used (the topmost first); a new round of an aim when
        all of its are used. An aim without a reachable viewpoint at this level is passed over. `aim`: that aim's
        instead, the turn left where it was (a second look at the parts a view of it estimated)."""
        n = len(self._dirs)
        if aim is not None and (mine := [v for v in self.all if self.aim(v) == aim]):
            a = aim
        else:
            for _ in range(len(self._aims)):
                a, self._turn = self._turn, (self._turn + 1) % len(self._aims)
                if mine := [v for v in self.all if self.aim(v) == a]:
                    break
        used = self.used[a]
        fresh = [v for v in mine if v.index % n not in used]
        if not fresh:  # a new round, away from the last one
            del used[:-1]
            fresh = [v for v in mine if v.index % n not in used] or mine
        if not used:
            v = fresh[0]  # the sample nearest the zenith comes first
        else:
            d = np.linalg.norm(self._dirs[[v.index % n for v in fresh]][:, None] - self._dirs[used][None], axis=2).min(axis=1)
            v = fresh[int(np.argmax(d))]
        used.append(v.index % n)
        return v
