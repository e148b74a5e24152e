"""The masked-time worker: perception and planning in a thread while the robot moves.

What the two threads share is explicit and small: a `Job` goes from the robot (main)
thread to the worker through a queue and is not touched by the main thread afterwards; a
`JobResult` comes back through another queue. A job's `cancel` event is the one flag both
threads see: the main thread sets it when the robot's situation no longer matches the job
(a failed grasp changed the bin), the worker checks it between its stages. Everything
else has one owner: the cell (camera, robot, gripper) belongs to the main thread; the pose
buffer, scene, collision world and planner belong to the worker (they are built before it
starts and never used by the main thread after that).

A failure in the worker is never swallowed: its traceback comes back as the job's result,
and the loop stops the robot where it stands (at rest, at a viewpoint) and logs it.

Compute is measured with `timer` (wall time by default; tests pass a clock they advance).
The loop turns it into cell-clock time: a job submitted at cell time t that cost c seconds
is ready at t + c, and only the part of it that outlasts the robot's motion is waited for.
"""

from __future__ import annotations

import queue
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pickalo.runtime.cell import Frame
from pickalo.runtime.geometry import F64
from pickalo.runtime.motion import Motion
from pickalo.runtime.viewpoints import Viewpoint


@dataclass(frozen=True)
class Blocked:
    """A protective stop in an approach: the joints the arm stood at, and the grasp it was heading for. What
    stopped it lies in the fingers' way between the two, whether the view showed it or not."""

    q: F64  # rad, where the arm stopped
    T_world_tcp: F64  # the planned grasp
    opening: float  # m, the fingers' opening during the approach
    t: float  # cell clock (s)


@dataclass
class Job:
    """Perceive one frame and plan the next pick."""

    seq: int
    frame: Frame | None  # None: plan only the motion from q_start to next_view
    view: Viewpoint | None  # where the frame was taken (the camera pose)
    q_start: F64  # where the robot will stand when it uses the result
    next_view: Viewpoint  # where it goes after the pick (its next acquisition)
    busy: F64 | None = None  # (3,) world centroid of a part being picked meanwhile: it will be gone, not a target
    outcomes: list[tuple[int, str]] = field(default_factory=list)  # (track id, reason) for the pose buffer
    stops: list[Blocked] = field(default_factory=list)  # approaches stopped since the last frame job: for the scene
    submitted: float = 0.0  # cell clock (s)
    cancel: threading.Event = field(default_factory=threading.Event)
    recheck: Any | None = None  # a Pick planned from an earlier frame: check it against this frame, plan nothing


@dataclass
class StepResult:
    """What a step (perception + planning) produced for a job."""

    pick: Any | None  # a Pick (pipeline.py), or None: nothing feasible (an early exit)
    move: Motion | None  # without a pick: the motion to the job's next viewpoint
    info: dict[str, Any] = field(default_factory=dict)  # figures for the run log
    stale: str | None = None  # a recheck: why the pick no longer holds in the job's frame (None: it still does)


@dataclass
class JobResult:
    seq: int
    result: StepResult | None  # None when cancelled or failed
    compute_s: float  # what the job cost (timer seconds)
    error: str | None = None  # the worker's traceback
    cancelled: bool = False
    cpu_s: float = 0.0  # the worker thread's CPU time for it (libraries' own threads not included)


Step = Callable[[Job], StepResult]


class WorkerFailure(RuntimeError):
    """The worker raised: the message carries its traceback."""


class Worker:
    """One thread running `step` on jobs, one job at a time."""

    def __init__(self, step: Step, timer: Callable[[], float] = time.perf_counter) -> None:
        self.step, self.timer = step, timer
        self._jobs: queue.Queue[Job | None] = queue.Queue()
        self._results: queue.Queue[JobResult] = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="pickalo-worker", daemon=True)
        self.in_flight = 0

    def start(self) -> Worker:
        self._thread.start()
        return self

    def submit(self, job: Job) -> None:
        if not self._thread.is_alive():
            raise WorkerFailure("the worker thread is not running")
        self.in_flight += 1
        self._jobs.put(job)

    def collect(self, poll: float = 0.1) -> JobResult:
        """The oldest unanswered job's result (blocks; Ctrl-C still gets through)."""
        if self.in_flight <= 0:
            raise WorkerFailure("collect() with no job in flight")
        while True:
            try:
                r = self._results.get(timeout=poll)
                break
            except queue.Empty:
                if not self._thread.is_alive():
                    raise WorkerFailure("the worker thread died without answering its job") from None
        self.in_flight -= 1
        return r

    def stop(self, timeout: float = 30.0) -> bool:
        """Ask the thread to finish after its current job; whether it did within `timeout`."""
        if self._thread.is_alive():
            self._jobs.put(None)
            self._thread.join(timeout)
        return not self._thread.is_alive()

    def _run(self) -> None:
        while (job := self._jobs.get()) is not None:
            t0, c0 = self.timer(), time.thread_time()
            try:
                if job.cancel.is_set():
                    r = JobResult(job.seq, None, 0.0, cancelled=True)
                else:
                    out = self.step(job)
                    r = JobResult(job.seq, None if job.cancel.is_set() else out, self.timer() - t0, cancelled=job.cancel.is_set())
            except BaseException:  # everything, KeyboardInterrupt included, goes back to the robot thread
                r = JobResult(job.seq, None, self.timer() - t0, error=traceback.format_exc())
            r.cpu_s = time.thread_time() - c0
            self._results.put(r)
