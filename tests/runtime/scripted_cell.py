"""A scripted cell and worker step for the pick loop's scheduling tests.

Everything runs on one simulated clock the test controls, so the expected cycle times are
sums the test can compute: a motion takes what runtime/timing.py gives for the UR5e's
limits, the gripper's close and open take fixed times, and a perception + planning job
costs exactly `cost` seconds on the worker's timer (the step advances a `FakeTimer`). The
robot, gripper and camera implement the cell protocols; what each grasp does (held, empty,
slips) is scripted per attempt.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np
from omegaconf import OmegaConf

from pickalo.runtime import timing
from pickalo.runtime.cell import Collision, Frame, Intrinsics, MotionResult
from pickalo.runtime.config import RECIPES
from pickalo.runtime.geometry import transform
from pickalo.runtime.grasp_planning import PickPlan
from pickalo.runtime.motion import Motion
from pickalo.runtime.pick.loop import LoopConfig
from pickalo.runtime.pick.pipeline import Pick
from pickalo.runtime.pick.verify import Verification
from pickalo.runtime.pick.worker import Job, StepResult
from pickalo.runtime.scene import Target
from pickalo.runtime.viewpoints import Viewpoint

ROBOT = OmegaConf.load(RECIPES / "robot" / "ur5e.yaml")
VMAX, AMAX = np.array(ROBOT.speed, dtype=float), np.array(ROBOT.acceleration, dtype=float)
HOME = np.array(ROBOT.home, dtype=float)
CLOSE_S, OPEN_S = 0.4, 0.3  # s the scripted gripper takes (it opens twice a pick: to the plan's opening while the
# arm moves to the pre-grasp, and to release)
WIDTH = 0.024  # m, the scripted part
TRANSPORT_EVENT_S = 0.5  # s after the close: past the lift (~0.25 s), within the transport
LIFT_EVENT_S = 0.1  # s after the close: within the lift
PRE, GRASP, PLACE = HOME + [0.3, 0.2, 0.1, 0, 0, 0.5], HOME + [0.3, 0.35, 0.05, 0, 0, 0.5], HOME + [-1.2, 0, 0, 0, 0, 0]
VIEWS = [Viewpoint(i, np.eye(4), HOME + [0.15 * (i - 2), 0.0, 0.0, 0.0, 0.0, 0.0]) for i in range(5)]


def motion(phase: str, *qs, speed: float = 1.0) -> Motion:
    W = np.stack([np.asarray(q, dtype=float) for q in qs])
    return Motion(phase, W, speed, timing.duration(W, VMAX, AMAX, speed))


def config(masked: bool, minutes: float = 1.0, **over) -> LoopConfig:
    c = dict(masked=masked, recheck=True, minutes=minutes, grip_force=100.0, verify=Verification(1e-4, 1e-4, 0.1),
             on_fault={"collision": "stop", "planning_timeout": "continue", "camera": "continue"},
             max_faults_in_row=3, max_early_exits_in_row=5, window_s=30.0, start_tolerance=1e-6,
             release_margin=0.01, release_on_the_move=False, disturb_radius=0.0, recover_speed=1.0, recover_tries=3)
    c.update(over)
    return LoopConfig(**c)


class Clock:
    def __init__(self) -> None:
        self.t = 0.0


class FakeTimer:
    """The worker's timer: only `advance` moves it (the cost a step declares)."""

    def __init__(self) -> None:
        self.t = 0.0
        self.lock = threading.Lock()

    def __call__(self) -> float:
        with self.lock:
            return self.t

    def advance(self, s: float) -> None:
        with self.lock:
            self.t += s


class Robot:
    def __init__(self, clock: Clock, collide_on: set[int] = frozenset(), interrupt_on: int | None = None,
                 halt_on: set[int] = frozenset(), stuck: int = 0) -> None:
        """`halt_on`: motions (by index) a protective stop halts halfway; the `stuck` motions after
        such a stop halt at once (the fingers still pressed into the heap)."""
        self.clock, self.q = clock, HOME.copy()
        self.executed: list[tuple[float, float, str]] = []  # (start, duration, first waypoint's phase tag)
        self.waits: list[float] = []
        self.collide_on, self.interrupt_on = collide_on, interrupt_on
        self.halt_on, self.stuck, self.pressed = halt_on, stuck, 0

    def joints(self):
        return self.q.copy()

    def flange_pose(self):
        return np.eye(4)

    def now(self) -> float:
        return self.clock.t

    def wait(self, seconds: float) -> None:
        self.waits.append(seconds)
        self.clock.t += seconds

    def execute(self, waypoints, speed: float = 1.0) -> MotionResult:
        n = len(self.executed)
        if self.interrupt_on == n:
            raise KeyboardInterrupt  # what Ctrl-C does to the main thread mid-motion
        W = np.vstack([self.q[None], np.asarray(waypoints, dtype=float)])
        d = timing.duration(W, VMAX, AMAX, speed)
        halted = n in self.halt_on or self.pressed > 0
        if halted:  # a protective stop: halfway along the first segment, or at once while still pressed
            self.pressed = self.stuck if n in self.halt_on else self.pressed - 1
            d = d / 2 if n in self.halt_on else 0.05
            self.q = self.q + (0.5 * (W[1] - W[0]) if n in self.halt_on else 0.0)
        else:
            self.q = W[-1].copy()
        self.executed.append((self.clock.t, d, ""))
        self.clock.t += d
        hits = [Collision(d / 2, "link4", "bin", 0.002)] if n in self.collide_on else []
        if halted:  # what the cell stopped on: a finger pressed into a part
            hits.append(Collision(d, "finger_left", "part:7", 0.001, force=180.0))
        return MotionResult(d, not halted, hits, self.q.copy())


class Gripper:
    """Closes on the scripted part unless the attempt's script says `empty`; `slip` makes the fingers creep;
    `turns` and `falls` act TRANSPORT_EVENT_S after the close (in the transport), `jolts` and `drops` LIFT_EVENT_S
    after it (in the lift): the part turns in the pads (the fingers snap 6 mm closer and hold it) or falls out
    (they shut)."""

    def __init__(self, clock: Clock, script: list[str]) -> None:
        self.clock, self.script, self.closes = clock, list(script), 0
        self.w, self.v = 0.085, 0.0
        self.ready = 0.0  # clock time the fingers reach their last commanded width
        self.t_closed, self.event = 0.0, None  # event: (s after the close, the width from then on)

    def open(self, width: float | None = None, wait: bool = True) -> None:
        """Takes OPEN_S; without waiting the fingers move while the clock runs on (the arm moves)."""
        target = 0.085 if width is None else width
        if target != self.w or self.v:
            self.ready = self.clock.t + OPEN_S
        self.w, self.v, self.event = target, 0.0, None
        if wait:
            self.clock.t = max(self.clock.t, self.ready)

    def close(self, force: float) -> None:
        what = self.script[self.closes] if self.closes < len(self.script) else "held"
        self.closes += 1
        self.clock.t += CLOSE_S
        self.t_closed = self.clock.t
        self.w, self.v = (0.0, 0.0) if what == "empty" else (WIDTH, 0.02 if what == "slip" else 0.0)
        self.event = {"turns": (TRANSPORT_EVENT_S, WIDTH - 0.006), "falls": (TRANSPORT_EVENT_S, 0.0),
                      "jolts": (LIFT_EVENT_S, WIDTH - 0.006), "drops": (LIFT_EVENT_S, 0.0)}.get(what)

    def _at(self, t: float) -> float:
        if self.event is not None and self.w > 0 and t >= self.t_closed + self.event[0]:
            return self.event[1]
        return max(0.0, self.w - self.v * (t - self.t_closed)) if self.v else self.w

    def width(self) -> float:
        """A slipping part lets the fingers creep shut at `v`."""
        return self._at(self.clock.t)

    def velocity(self) -> float:
        return self.v if self.width() > 0 else 0.0

    def trace(self, since: float):
        ts = np.arange(since, self.clock.t + 1e-9, 0.01)
        return np.column_stack([ts, [self._at(t) for t in ts], np.full(len(ts), self.v)])


class Camera:
    intrinsics = Intrinsics(8, 6, 10.0, 10.0, 3.5, 2.5)
    baseline = 0.05
    T_flange_cam = np.eye(4)

    def __init__(self, fail_on: set[int] = frozenset()) -> None:
        self.captures, self.fail_on = 0, fail_on

    def capture(self) -> Frame:
        self.captures += 1
        if self.captures in self.fail_on:
            raise RuntimeError("USB: frame timeout")
        z = np.zeros((6, 8), np.uint8)
        return Frame(np.zeros((6, 8, 3), np.uint8), np.ones((6, 8), np.float32), z, z, 0.0)


class Views:
    """Viewpoints handed out in turn (the real ones are farthest-first)."""

    def __init__(self) -> None:
        self.k = -1
        self.heights: list[float | None] = []  # what the loop passed to follow()

    def __len__(self) -> int:
        return len(VIEWS)

    def follow(self, height: float | None) -> None:
        self.heights.append(height)

    def aim(self, view: Viewpoint) -> int:
        return view.index % 2  # two aims: even and odd views

    def next(self, aim: int | None = None) -> Viewpoint:
        self.k += 1
        while aim is not None and self.aim(VIEWS[self.k % len(VIEWS)]) != aim:
            self.k += 1
        return VIEWS[self.k % len(VIEWS)]


@dataclass
class Step:
    """The worker's step: each frame costs `cost` timer seconds and yields a pick from job.q_start."""

    timer: FakeTimer
    cost: float
    fail_on: int | None = None  # job seq that raises
    early: set[int] = field(default_factory=set)  # frame jobs (1-based count) with nothing feasible
    unvalidated: set[int] = field(default_factory=set)  # frame jobs (1-based) whose poses none validated yet: no target
    unreachable: set[int] = field(default_factory=set)  # viewpoint indices no motion of a frameless job reaches
    stale: set[int] = field(default_factory=set)  # rechecks (1-based count) that refute their pick, nothing feasible ...
    again: set[int] = field(default_factory=set)  # ... or planned again in the recheck's frame
    recheck_cost: float = 0.0  # timer seconds a recheck costs
    carry: bool = False  # plans blend the lift into the transport (one motion, as the planner's where it is free)
    jobs: list[Job] = field(default_factory=list)
    frames: int = 0
    rechecks: int = 0

    def __call__(self, job: Job) -> StepResult:
        self.jobs.append(job)
        if job.frame is None:
            reached = job.next_view.index not in self.unreachable
            return StepResult(None, motion("to_view", job.q_start, job.next_view.q) if reached else None)
        if job.recheck is not None:
            self.rechecks += 1
            self.timer.advance(self.recheck_cost)
            why = "stage1: gripper in collision" if self.rechecks in self.stale | self.again else None
            return StepResult(self.pick(job) if self.rechecks in self.again else None, None,
                              {"recheck_ms": self.recheck_cost * 1e3}, stale=why)
        self.frames += 1
        self.timer.advance(self.cost)
        if job.seq == self.fail_on:
            raise ValueError("pose estimator: singular matrix")
        info = {"planning_ms": 4.0, "targets": 3, "tried": 2}
        if self.frames in self.unvalidated:
            info.update(targets=0, poses=4)
        if self.frames in self.early | self.unvalidated:
            return StepResult(None, motion("to_view", job.q_start, job.next_view.q), info)
        return StepResult(self.pick(job), None, info)

    def pick(self, job: Job) -> Pick:
        """The pick from job.q_start; each job's target (track id: its seq) lies 1 m from the last one's, their
        centroids at the same place."""
        lift, to_place = motion("lift", GRASP, PRE), motion("to_place", PRE, PLACE)
        if self.carry:
            W = np.stack([GRASP, PRE, PLACE])
            d = timing.duration(W, VMAX, AMAX, 1.0)
            to_place = Motion("carry", W, 1.0, d, (("lift", lift.duration), ("to_place", d)))
        plan = PickPlan(0, job.seq, "g001", 0.9, np.eye(4), WIDTH, WIDTH + 0.004, np.eye(4), (
            motion("to_pregrasp", job.q_start, PRE), motion("approach", PRE, GRASP, speed=0.5), lift, to_place), 0)
        return Pick(plan, motion("to_view", PLACE, job.next_view.q), motion("retreat", PRE, job.next_view.q), job.next_view,
                    (Target(job.seq, transform(t=(float(job.seq), 0.0, 0.0)), 0.8),), np.zeros(3), np.zeros((0, 3)), None)

