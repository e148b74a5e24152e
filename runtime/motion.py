"""Collision-free joint motions: free ones (the straight joint path, else one via point over it, else OMPL
RRTConnect's path), straight TCP lines by IK.

A motion is what the cell's `Robot.execute` plays: joint waypoints joined by straight
joint-space segments, blended at each waypoint (runtime/timing.py gives its timing), at a
fraction `speed` of the arm's limits. The planner checks its own edges at a coarse
resolution; every motion handed out has been re-checked densely along exactly the
path the robot will follow, blends included.

A straight TCP line (approach, lift) becomes the fewest waypoints whose joint-space
segments stay within `cartesian_tolerance` of the line: IK at the ends, then bisection
where a segment's midpoint strays too far.
"""

from __future__ import annotations

import time
import weakref
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import lru_cache, partial
from typing import Any

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from pickalo.runtime.collision import CollisionWorld
from pickalo.runtime.config import to_plain
from pickalo.runtime.errors import ConfigError
from pickalo.runtime.geometry import F64, rotation_angle
from pickalo.runtime.kinematics import Kinematics
from pickalo.runtime.timing import path_points, path_times, trajectory

ou.setLogLevel(ou.LOG_NONE)
_SEEDED = False


@dataclass(frozen=True)
class MotionConfig:
    planner_time: float
    planner_checks: float
    planner_queries: float
    via_rise: float
    range: float
    check_resolution: float
    validate_resolution: float
    cartesian_tolerance: float
    lift_tolerance: float
    approach_speed: float
    lift_speed: float
    shallow_carry_speed: float
    carry_via_first: bool

    @classmethod
    def from_recipe(cls, cfg: Any) -> MotionConfig:
        c = to_plain(cfg)
        try:
            out = cls(**{k: c[k] if f.type == "bool" else float(c[k]) for k, f in cls.__dataclass_fields__.items()})
        except KeyError as e:
            raise ConfigError(f"planning recipe section motion lacks {e}; see recipes/planning/default.yaml") from e
        if not isinstance(out.carry_via_first, bool):
            raise ConfigError(f"planning motion: carry_via_first is true or false, got {out.carry_via_first!r}")
        speeds = {k: getattr(out, k) for k in ("approach_speed", "lift_speed", "shallow_carry_speed")}
        if bad := {k: v for k, v in speeds.items() if not 0 < v <= 1}:
            raise ConfigError(f"planning motion: speeds are fractions of the arm's limits, in (0, 1]; got {bad}")
        if out.planner_queries < 1 or out.planner_queries != int(out.planner_queries):
            raise ConfigError(f"planning motion: planner_queries is a count of at least 1, got {c['planner_queries']}")
        if out.via_rise < 0:
            raise ConfigError(f"planning motion: via_rise is a height in m, >= 0 (0: no via point), got {c['via_rise']}")
        return out


@dataclass(frozen=True)
class Motion:
    """One phase of a pick for `Robot.execute(waypoints, speed)`."""

    phase: str  # to_pregrasp, approach, lift, to_place, or the caller's name
    waypoints: F64  # (K, 6) rad, the first the start
    speed: float  # fraction of the arm's speed limits (acceleration scales with its square)
    duration: float  # s, as the cell times it (runtime/timing.py)
    marks: tuple[tuple[str, float], ...] = ()  # a joined motion (MotionPlanner.joined): each phase it plays, and the
    #   time (s from its start) at which that phase ends

    @property
    def start(self) -> F64:
        return self.waypoints[0]

    @property
    def end(self) -> F64:
        return self.waypoints[-1]


class MotionPlanner:
    """Plans joint motions for the arm in a CollisionWorld."""

    def __init__(self, kin: Kinematics, world: CollisionWorld, cfg: MotionConfig, v_max: F64, a_max: F64, seed: int = 0):
        global _SEEDED
        if not _SEEDED:  # OMPL's generator can be seeded once per process, before any planner exists
            ou.RNG.setSeed(int(seed) + 1)  # OMPL refuses seed 0
            _SEEDED = True
        self.kin, self.world, self.cfg = kin, world, cfg
        self.v_max, self.a_max = np.asarray(v_max, dtype=np.float64), np.asarray(a_max, dtype=np.float64)
        self.check: frozenset = frozenset()
        self.space = ob.RealVectorStateSpace(6)
        bounds = ob.RealVectorBounds(6)
        for i in range(6):
            bounds.setLow(i, float(kin.lower[i]))
            bounds.setHigh(i, float(kin.upper[i]))
        self.space.setBounds(bounds)
        self.si = ob.SpaceInformation(self.space)
        # OMPL keeps the checker; a weak reference back avoids a cycle through C++ that
        # Python's collector cannot see (it would keep both alive until exit).
        me = weakref.ref(self)
        self.si.setStateValidityChecker(lambda s: me().valid(np.array([s[0], s[1], s[2], s[3], s[4], s[5]])))
        self.si.setStateValidityCheckingResolution(cfg.check_resolution / self.space.getMaximumExtent())
        self.si.setup()
        self.planner = og.RRTConnect(self.si)
        self.planner.setRange(cfg.range)
        self.simplifier = og.PathSimplifier(self.si)
        self.checks = 0  # collision queries made (for the benchmark)

    def valid(self, q: F64) -> bool:
        self.checks += 1
        return not self.world.robot_collides(q, self.check)

    def checked(self, phase: str, waypoints: F64, check: Iterable[str], speed: float = 1.0) -> Motion | None:
        """The motion through the waypoints if what the robot plays (its blends included) is free,
        checked at most `validate_resolution` apart (max-norm); None if not."""
        W = np.asarray(waypoints, dtype=np.float64)
        tr = trajectory(W, self.v_max, self.a_max, speed)
        self.check = frozenset(check)
        if not self._all_valid(path_points(tr, self.cfg.validate_resolution)):
            return None
        return Motion(phase, W, speed, tr.duration)

    def _all_valid(self, P: F64) -> bool:
        """Whether every configuration is free: those the arm's bounding boxes clear (CollisionWorld.robot_screen, all
        in one call), the others by coal, ends first, then ever finer midpoints (a blocked stretch shows early)."""
        known = self.world.robot_screen(P, self.check)
        return all(known[k] or self.valid(P[k]) for k in _bisection_order(len(P)))

    def joined(self, phase: str, first: Motion, waypoints: F64, second: str, check: Iterable[str], then: Callable[[], None]
               ) -> Motion | None:
        """`first` then the path through `waypoints` (phase `second`, from first's end at first's speed) as one motion,
        blended through the waypoint they share instead of stopping there, and checked as `first` was up to where the
        blend leaves its path, in the world as it is; from there on after `then()` changed it (the part now held).
        None where that fails."""
        W2 = np.asarray(waypoints, dtype=np.float64)
        if np.max(np.abs(first.end - W2[0])) > 1e-9:
            return None
        W = np.vstack([first.waypoints, W2[1:]])
        tr = trajectory(W, self.v_max, self.a_max, first.speed)
        j = int(np.argmin(np.max(np.abs(tr.W - first.end), axis=1)))  # the shared waypoint
        t = path_times(tr, self.cfg.validate_resolution)
        P, late = tr.state(t)[0], t >= tr.tau[j] - tr.b[j] / 2
        self.check = frozenset(check)
        if not self._all_valid(P[~late]):
            return None
        then()
        if not self._all_valid(P[late]):
            return None
        return Motion(phase, W, first.speed, tr.duration, ((first.phase, float(tr.tau[j])), (second, tr.duration)))

    def free(self, phase: str, q_from: F64, q_to: F64, check: Iterable[str], speed: float = 1.0,
             accept: Callable[[F64], Motion | None] | None = None, via_first: bool = False) -> Motion | None:
        """A collision-free motion between two configurations at `speed` (None: none found in time): the straight
        joint path, else through one via point above it (`via`; `via_first`: that one first), else RRTConnect's.
        `accept`: what a path found becomes (None: refused); by default the path itself, checked densely."""
        accept = accept or partial(self.checked, phase, check=check, speed=speed)
        check = frozenset(check)
        q_from, q_to = np.asarray(q_from, dtype=np.float64), np.asarray(q_to, dtype=np.float64)
        self.check = check
        if not (self.valid(q_from) and self.valid(q_to)):
            return None

        def over() -> F64 | None:
            q_via = self.via(q_from, q_to)
            return None if q_via is None else np.stack([q_from, q_via, q_to])

        paths = (over, lambda: np.stack([q_from, q_to]))
        for path in paths if via_first else reversed(paths):
            if (W := path()) is not None and (motion := accept(W)) is not None:
                return motion
        for _ in range(int(self.cfg.planner_queries)):  # a path the planner's coarse checks passed may fail the dense ones
            path = self._rrt(q_from, q_to, check)
            if path is None:
                return None
            if (motion := accept(path)) is not None:
                return motion
        return None

    def via(self, q_from: F64, q_to: F64) -> F64 | None:
        """The joints halfway between two configurations with the TCP raised by `via_rise` (None: none, or
        unreachable). A joint-space line dips between its ends; what it then grazes is mostly the bin's wall, and a
        path over it, blended through, is about as quick."""
        if self.cfg.via_rise <= 0:
            return None
        mid = (q_from + q_to) / 2
        T = self.kin.fk(mid)
        T[2, 3] += self.cfg.via_rise  # world z is up
        return self.kin.ik(T, mid, restarts=False)

    def _rrt(self, q_from: F64, q_to: F64, check: frozenset) -> F64 | None:
        self.check = check
        start, goal = self.space.allocState(), self.space.allocState()
        for i in range(6):
            start[i], goal[i] = float(q_from[i]), float(q_to[i])
        pdef = ob.ProblemDefinition(self.si)
        pdef.setStartAndGoalStates(start, goal)
        self.planner.clear()
        self.planner.setProblemDefinition(pdef)
        self.planner.setup()
        # Stop on a budget of collision checks, so a seed gives the same path however busy
        # the CPU; the time limit is only a safety net.
        first, t_end = self.checks, time.perf_counter() + self.cfg.planner_time
        status = self.planner.solve(ob.PlannerTerminationCondition(
            lambda: self.checks - first > self.cfg.planner_checks or time.perf_counter() > t_end))
        if str(status) != "Exact solution":
            return None
        path = pdef.getSolutionPath()
        self.simplifier.reduceVertices(path)
        self.simplifier.ropeShortcutPath(path)
        out = np.array([[path.getState(k)[i] for i in range(6)] for k in range(path.getStateCount())])
        out[0], out[-1] = q_from, q_to
        return out

    def straight(self, phase: str, q_from: F64, T_to: F64, check: Iterable[str], speed: float, frame: str = "tcp",
                 tolerance: float | None = None, q_to: F64 | None = None) -> Motion | None:
        """Translate `frame` in a straight line from where q_from puts it to T_to's position, orientation
        held, within `tolerance` of the line (default: cartesian_tolerance); `q_to`: the joints there where
        already known (stage 1's grasp), else IK's nearest to q_from."""
        tol = self.cfg.cartesian_tolerance if tolerance is None else float(tolerance)
        q_from = np.asarray(q_from, dtype=np.float64)
        T_from = self.kin.fk(q_from, frame)
        p0, p1 = T_from[:3, 3].copy(), np.asarray(T_to, dtype=np.float64)[:3, 3]
        if q_to is None:
            q_end = self.kin.ik(_at(T_from, p1), q_from, frame, restarts=False)
        else:
            q_end = np.asarray(q_to, dtype=np.float64)
        if q_end is None:
            return None
        knots = self._subdivide(q_from, q_end, 0.0, 1.0, p0, p1, T_from, frame, tol, 0)
        if knots is None:
            return None
        W = np.stack([q_from, *knots])
        return self.checked(phase, W, check, speed)

    def _subdivide(self, qa: F64, qb: F64, sa: float, sb: float, p0: F64, p1: F64, T_from: F64, frame: str,
                   tol: float, depth: int) -> list[F64] | None:
        """Knots after qa up to qb whose joint segments keep `frame` within tolerance of the line p0 -> p1."""
        sm = (sa + sb) / 2
        target = p0 + sm * (p1 - p0)
        q_lin = (qa + qb) / 2
        F = self.kin.fk(q_lin, frame)
        # Position and orientation both held (a wrist spinning about the tool axis moves no
        # point of it): the orientation error counts at a lever of the gripper's size.
        if np.linalg.norm(F[:3, 3] - target) <= tol and rotation_angle(F, T_from) * _LEVER <= tol:
            return [qb]
        if depth >= _MAX_DEPTH:
            return None  # a branch flip (the joints jump however short the step), or a line the arm cannot follow
        q_mid = self.kin.ik(_at(T_from, target), q_lin, frame, restarts=False)
        if q_mid is None:
            return None
        left = self._subdivide(qa, q_mid, sa, sm, p0, p1, T_from, frame, tol, depth + 1)
        right = None if left is None else self._subdivide(q_mid, qb, sm, sb, p0, p1, T_from, frame, tol, depth + 1)
        return None if right is None else left + right


_MAX_DEPTH = 6  # at most 64 segments on one straight line
_LEVER = 0.1  # m: an orientation error of e rad moves the gripper's far end by about e * _LEVER


def _at(T: F64, p: F64) -> F64:
    """T moved to position p."""
    out = np.array(T, dtype=np.float64)
    out[:3, 3] = p
    return out


@lru_cache(maxsize=512)
def _bisection_order(n: int) -> tuple[int, ...]:
    """0 .. n-1, ends first, then midpoints of ever finer halves (a blocked segment shows early)."""
    if n <= 2:
        return tuple(range(n))
    out, seen, queue = [0, n - 1], {0, n - 1}, [(0, n - 1)]
    while queue:
        nxt = []
        for a, b in queue:
            m = (a + b) // 2
            if m not in seen:
                seen.add(m)
                out.append(m)
            if m - a > 1:
                nxt.append((a, m))
            if b - m > 1:
                nxt.append((m, b))
        queue = nxt
    return tuple(out)
