"""The pick cycle on a cell's `Camera`, `Robot` and `Gripper` (the loop cannot tell sim from real).

One iteration, the robot at rest at a viewpoint with an empty gripper:

1. acquire: the wrist camera takes a frame where the robot stands (an eye-in-hand camera
   must be still and its pose known: the flange pose times the hand-eye transform);
2. the worker perceives it and plans the next pick from where the robot will then stand;
3. execute open-loop: to the pre-grasp (the fingers opening on the way), straight approach, close; position check (empty
   grasp); lift with the velocity check (slip), transport with the position check (the part
   fell): where the plan has it, lift and transport are one blended motion (the carry, no stop at the
   lift's top), with the position check only, over the tray (no velocity verdict could stop it any more);
   release over the tray; move to the next viewpoint, where the next iteration acquires;
4. on a failed check: retract (the lift; a carry has reached the tray: released there), open, go to the
   next viewpoint, tell the pose buffer; with no feasible grasp in the top fraction: an early exit, next viewpoint.

Masked time (paper): with `masked`, the frame taken at the end of the release phase (at
the viewpoint where the next pick starts) is handed to the worker *before* the robot
executes the pick planned from the previous frame; perception and planning of cycle k+1
run while the robot executes cycle k. The frame is therefore one pick old when its plan
is used: the part being picked meanwhile is passed as `busy`, and neither it nor its
neighbours within `disturb_radius` (the fingers may push them) are targets: their points
stay voxels. With `recheck`, before an overlapped plan
runs it is checked against the frame taken after the pick before it (the worker's stage-1
check of its grasp in that frame's voxels, ~45 ms on the critical path in a full bin); a plan the frame
refutes is dropped unexecuted and planned again in that frame (the earlier scene's targets,
the new voxels), or, where nothing is feasible there, from a fresh frame. That check also
covers a failed grasp (empty, or the part slipped), which may have disturbed the bin: the
robot is back at the viewpoint the overlapped plan starts from. A protective stop (the arm
stands elsewhere), or a failed grasp without `recheck`, discards the overlapped job and
restarts from a fresh frame, and so does (a guard) a plan whose target still lies within
`disturb_radius` of the part just picked. When the pipeline is empty (the start, after a
stop or an early exit) the robot waits for the plan of a fresh frame and then
takes one more frame at the same spot to overlap the next job.

The clock is the cell's (`Robot.now()`): simulated motion time in simulation. A job
submitted at cell time t that cost c seconds of compute is ready at t + c (after the
worker's previous job); the robot waits (`Robot.wait`) only for what is left of it when
it needs the result, so overlapped compute is off the critical path.

Faults: a collision reported by the cell, a planning timeout and a camera fault are logged
with their reason; the recipe says `continue` or `stop` for each. Ctrl-C and a worker
failure stop the robot where it stands; the log is complete either way.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from pickalo.runtime.cell import Camera, Frame, Gripper, MotionResult, Robot
from pickalo.runtime.config import to_plain
from pickalo.runtime.errors import ConfigError
from pickalo.runtime.files import write_json
from pickalo.runtime.geometry import F64
from pickalo.runtime.motion import Motion
from pickalo.runtime.pick.pipeline import Pick
from pickalo.runtime.pick.runlog import SUMMARY, RunLog, counts, summary
from pickalo.runtime.pick.verify import Verification
from pickalo.runtime.pick.worker import Blocked, Job, JobResult, Worker, WorkerFailure
from pickalo.runtime.viewpoints import Viewpoint, Viewpoints

FAULTS = ("collision", "planning_timeout", "camera")
STEP_TIMES = ("depth_s", "segment_s", "pose_s", "buffer_scene_s")  # where a job's perception time went (wall s), logged
ACTIONS = ("continue", "stop")


@dataclass(frozen=True)
class LoopConfig:
    masked: bool
    recheck: bool  # masked time: check an overlapped plan against the frame taken after the pick before it
    minutes: float | None  # cell-clock minutes to run (None: until stopped)
    grip_force: float  # N
    verify: Verification
    on_fault: dict[str, str]  # fault -> continue | stop
    max_faults_in_row: int  # this many faults in a row stop the run whatever the policy
    max_early_exits_in_row: int  # this many early exits in a row: nothing pickable is left
    window_s: float  # metrics window
    start_tolerance: float  # rad: a plan must start where the robot stands
    release_margin: float  # m: the fingers open this much wider than the part to let it go
    release_on_the_move: bool  # the arm leaves as the fingers open (it does not wait for them)
    disturb_radius: float  # m: an overlapped plan whose target lies this close to the part just picked is redone
    recover_speed: float  # fraction of the arm's limits for backing out after a protective stop
    recover_tries: int  # tries at it (each from where the last stopped) before the run stops

    @classmethod
    def from_recipe(cls, cfg: Any) -> LoopConfig:
        c = to_plain(cfg)
        try:
            switches = {k: c[k] for k in ("masked", "recheck", "release_on_the_move")}
            on_fault = {k: str(c["faults"][k]) for k in FAULTS}
            out = cls(bool(c["masked"]), bool(c["recheck"]), None if c["minutes"] is None else float(c["minutes"]), float(c["grip_force"]),
                      Verification.from_recipe(c["verify"]), on_fault, int(c["faults"]["max_in_row"]),
                      int(c["stop"]["early_exits_in_row"]), float(c["window_minutes"]) * 60.0, float(c["start_tolerance"]),
                      float(c["release_margin"]), bool(c["release_on_the_move"]), float(c["disturb_radius"]),
                      float(c["faults"]["recover_speed"]), int(c["faults"]["recover_tries"]))
        except (KeyError, TypeError, ValueError) as e:
            raise ConfigError(f"run recipe lacks or mistypes {e}; see recipes/run.yaml") from e
        if odd := {k: v for k, v in switches.items() if not isinstance(v, bool)}:
            raise ConfigError(f"run recipe: {', '.join(odd)} is true or false (on / off), got {odd}")
        bad = {k: v for k, v in on_fault.items() if v not in ACTIONS}
        if bad:
            raise ConfigError(f"run recipe faults: each of {FAULTS} is one of {ACTIONS}, got {bad}")
        if not (0 < out.recover_speed <= 1 and out.recover_tries >= 1):
            raise ConfigError(f"run recipe faults: recover_speed in (0, 1] and recover_tries >= 1, "
                              f"got {out.recover_speed}, {out.recover_tries}")
        return out


class Stop(Exception):
    """End the run (the robot stays where it is); the message is the reason."""


class Halted(Exception):
    """The cell stopped a motion (a protective stop)."""

    def __init__(self, motion: Motion, result: MotionResult) -> None:
        super().__init__(motion.phase)
        self.motion, self.result = motion, result


def _collision(c) -> dict[str, Any]:
    return {"link": c.link, "other": c.other, "depth": float(c.depth), "time": float(c.time), "force": float(c.force),
            "position": [float(v) for v in c.position]}


def retrace(m: Motion, q: F64) -> F64:
    """Waypoints back from q (stopped somewhere on m) along the path m came by, to its start."""
    W = m.waypoints
    best, k = math.inf, 0
    for i in range(len(W) - 1):  # the segment q lies nearest to
        d = W[i + 1] - W[i]
        s = float(np.clip(np.dot(q - W[i], d) / max(float(np.dot(d, d)), 1e-12), 0.0, 1.0))
        dist = float(np.linalg.norm(W[i] + s * d - q))
        if dist < best:
            best, k = dist, i
    return np.vstack([q[None], W[k::-1]])


class PickLoop:
    def __init__(self, camera: Camera, robot: Robot, gripper: Gripper, views: Viewpoints, worker: Worker, log: RunLog,
                 cfg: LoopConfig, status: Callable[[dict[str, Any]], None] | None = None,
                 wall: Callable[[], float] = time.monotonic, info: dict[str, Any] | None = None,
                 truth: Callable[[F64], dict[str, Any] | None] | None = None,
                 landed: Callable[[], dict[int, str]] | None = None) -> None:
        self.camera, self.robot, self.gripper, self.views = camera, robot, gripper, views
        self.worker, self.log, self.cfg, self.wall = worker, log, cfg, wall
        self.status = status or (lambda s: None)
        self.info = info or {}  # the run's settings, for the start record
        self.truth = truth  # simulation: the pick pose's error against the simulator, logged, never used
        self.landed = landed  # simulation: the parts out of the bin and where they went (tray, table), logged, never used
        self.out_of_bin: set[int] = set()  # those already logged with an attempt
        self.pending: tuple[Pick, Job, JobResult, float] | None = None  # a planned pick, its job, result and wait
        self.here: Viewpoint | None = None  # the viewpoint the robot stands at (None: elsewhere)
        self.outcomes: list[tuple[int, str]] = []  # for the pose buffer, sent with the next job
        self.stops: list[Blocked] = []  # approaches the cell stopped, for the scene model, sent with the next frame job
        self.worker_free = -math.inf  # cell time at which the worker finishes its last job
        self.seq = 0
        self.iteration = 0
        self.faults_in_row = 0
        self.early_in_row = 0
        self.phase = "start"

    # -- bookkeeping ----------------------------------------------------------------------
    def clock(self) -> float:
        return self.robot.now() - self.t0

    def write(self, record: dict[str, Any]) -> None:
        record.setdefault("t", self.clock())
        self.log.write(record)
        c = counts(self.log.records)
        t = max(self.clock(), 1e-9)
        self.status({**c, "t": t, "mpph": c["picks"] / (t / 3600), "wall": self.wall() - self.wall0,
                     "last": record.get("outcome") or record["kind"]})

    def fault(self, kind: str, reason: str, **extra: Any) -> None:
        """Log a fault; stop if the recipe (or the run of faults) says so."""
        action = self.cfg.on_fault.get(kind, "stop")
        self.faults_in_row += 1
        if self.faults_in_row >= self.cfg.max_faults_in_row:
            action = "stop"
            reason += f" ({self.faults_in_row} faults in a row)"
        self.write({"kind": "fault", "fault": kind, "reason": reason, "action": action, "phase": self.phase, **extra})
        if action == "stop":
            raise Stop(f"{kind}: {reason}")

    # -- the run ----------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Pick until the time is up, nothing pickable is left, a fault stops it, or Ctrl-C."""
        self.t0, self.wall0 = self.robot.now(), self.wall()
        self.write({"kind": "start", "t": 0.0, "masked": self.cfg.masked, "minutes": self.cfg.minutes,
                    "viewpoints": len(self.views), "load_average": os.getloadavg()[0], **self.info})
        self.worker.start()
        reason = "done"
        try:
            self.goto(self.views.next())
            while self.cfg.minutes is None or self.clock() < self.cfg.minutes * 60.0:
                try:
                    self.cycle()
                except Halted as h:  # outside an attempt (a move to a viewpoint)
                    self.recover(h, {})
            reason = f"time: {self.cfg.minutes:g} simulated minutes"
        except Stop as e:
            reason = str(e)
        except KeyboardInterrupt as e:
            why = str(e) or "Ctrl-C"  # or the signal that cli/run.py turns into one
            reason = f"interrupted ({why}): the robot stopped where it was"
            self.write({"kind": "fault", "fault": "interrupted", "reason": why, "action": "stop", "phase": self.phase})
        except WorkerFailure as e:
            reason = "worker failure: the robot stopped at rest"
            self.write({"kind": "fault", "fault": "worker", "reason": str(e), "action": "stop", "phase": self.phase})
        finally:
            self.worker.stop(timeout=5.0)
            self.write({"kind": "end", "reason": reason, "load_average": os.getloadavg()[0]})
            out = summary(self.log.records, self.wall() - self.wall0, self.cfg.window_s)
            write_json(self.log.path.parent / SUMMARY, out)
        return out

    def cycle(self) -> None:
        if self.here is None:  # after a fault the robot may stand anywhere: acquire from a viewpoint
            self.goto(self.views.next())
        got = self.capture()
        if got is None:  # a camera fault: a pending plan started here, so it goes too
            self.pending = None
            self.goto(self.views.next())
            return
        if self.pending is None:  # the pipeline is empty: wait for this frame's plan
            job = self.submit(*got, self.robot.joints(), None)
            res, wait = self.collect(job)
            if res.result.pick is None:
                return self.early_exit(job, res, wait)
            self.pending = (res.result.pick, job, res, wait)
            got = self.capture() if self.cfg.masked else None  # the next job's frame, from the same spot
        planned, self.pending = self.pending, None
        if got is not None and planned[1].busy is not None and self.cfg.recheck:  # planned before the last pick moved things
            planned = self.recheck(planned, *got)
            if planned is None:
                return
        pick, job, res, wait = planned
        nxt = self.submit(*got, pick.view.q, pick.centre) if got is not None else None
        outcome = self.execute(pick, job, res, wait)
        if nxt is None:
            return
        if outcome == "collision" or (outcome != "picked" and not self.cfg.recheck):
            # the arm stands where a stop left it, or the bin changed in a way the overlapped job did not see and
            # nothing will check its plan against a later frame: start again
            nxt.cancel.set()
            self.discard(nxt)
            return
        res, wait = self.collect(nxt)
        if res.result.pick is None:
            return self.early_exit(nxt, res, wait)
        gap = float(np.linalg.norm(res.result.pick.centre - pick.centre))
        if gap < self.cfg.disturb_radius:  # the pick just made may have moved it: look again first (a guard
            # for any worker step: PickPipeline already offers no target this near the part being picked)
            self.write({"kind": "replan", "reason": f"the next target lay {gap * 100:.1f} cm from the part just picked",
                        "compute_s": res.compute_s, "wait_s": wait})
            return
        self.pending = (res.result.pick, nxt, res, wait)

    # -- acquisition and the worker ----------------------------------------------------------
    def capture(self) -> tuple[Frame, Viewpoint] | None:
        """A frame where the robot stands and the camera pose, or None after a camera fault (logged)."""
        self.phase = "acquire"
        try:
            frame = self.camera.capture()
            h, w = self.camera.intrinsics.height, self.camera.intrinsics.width
            if frame.rgb.shape != (h, w, 3) or frame.depth.shape != (h, w):
                raise ValueError(f"frame of shape rgb {frame.rgb.shape}, depth {frame.depth.shape}; the camera says {w}x{h}")
        except Exception as e:  # a driver's failure is a camera fault, whatever its type
            self.fault("camera", f"{type(e).__name__}: {e}")
            return None
        T = self.robot.flange_pose() @ self.camera.T_flange_cam
        return frame, Viewpoint(self.here.index if self.here is not None else -1, T, self.robot.joints())

    def submit(self, frame: Frame | None, view: Viewpoint | None, q_start: F64, busy: F64 | None) -> Job:
        """Hand a frame (or, without one, a motion to plan) to the worker, with the attempts' outcomes so far."""
        self.seq += 1
        outcomes, self.outcomes = (self.outcomes, []) if frame is not None else ([], self.outcomes)
        stops, self.stops = (self.stops, []) if frame is not None else ([], self.stops)
        job = Job(self.seq, frame, view, np.asarray(q_start, dtype=np.float64), self.views.next(), busy, outcomes,
                  stops, self.robot.now())
        self.worker.submit(job)
        return job

    def recheck(self, planned: tuple[Pick, Job, JobResult, float], frame: Frame, view: Viewpoint
                ) -> tuple[Pick, Job, JobResult, float] | None:
        """Masked time: a pick planned from a frame taken before the last pick, checked against the frame taken after
        it (logged): the same pick if it still holds, else the one the worker planned again in that frame, or None:
        none there (made again from a fresh frame)."""
        pick = planned[0]
        self.seq += 1
        job = Job(self.seq, frame, view, self.robot.joints(), pick.view, submitted=self.robot.now(), recheck=pick)
        self.worker.submit(job)
        res, wait = self.collect(job)
        again, why = res.result.pick, res.result.stale
        self.write({"kind": "recheck", "track": pick.plan.track_id, "stale": why,
                    "outcome": "held" if why is None else "planned again" if again is not None else "refuted",
                    "compute_s": res.compute_s, "compute_cpu_s": res.cpu_s, "wait_s": wait,
                    "recheck_ms": res.result.info.get("recheck_ms"),
                    **({"scene": res.result.info["scene"]} if "scene" in res.result.info else {})})
        if why is None:
            return planned
        return None if again is None else (again, job, res, 0.0)  # its compute: waited for in this record

    def _answer(self, job: Job) -> JobResult:
        r = self.worker.collect()
        if r.error is not None:
            raise WorkerFailure(f"job {r.seq} failed in the worker:\n{r.error}")
        if r.seq != job.seq:
            raise WorkerFailure(f"the worker answered job {r.seq}, expected {job.seq}")
        self.worker_free = max(job.submitted, self.worker_free) + r.compute_s
        if r.cancelled:
            self.outcomes = job.outcomes + self.outcomes  # resent: invalidating twice is harmless
            self.stops = job.stops + self.stops
        return r

    def collect(self, job: Job) -> tuple[JobResult, float]:
        """The job's result; the robot waits for whatever compute outlasts its motion."""
        self.phase = "wait"
        r = self._answer(job)
        self.views.follow(r.result.info.get("heap_z"))  # later viewpoints around the heap's top, as this frame saw it
        wait = self.worker_free - self.robot.now()
        if wait > 0:
            self.robot.wait(wait)
        return r, max(wait, 0.0)

    def discard(self, job: Job) -> None:
        """Let a cancelled job finish (the worker is busy until then) and drop its result."""
        self._answer(job)

    def goto(self, view: Viewpoint) -> None:
        """Move to a viewpoint along a motion the worker plans; where it finds none (e.g. from where a protective
        stop left the arm), to the next viewpoint: the run stops only when none can be reached."""
        for _ in range(len(self.views)):
            self.seq += 1
            job = Job(self.seq, None, None, self.robot.joints(), view, submitted=self.robot.now())
            self.worker.submit(job)
            res, _ = self.collect(job)
            if res.result.move is not None:
                self.move(res.result.move, {})
                self.here = view
                return
            self.write({"kind": "unreachable", "viewpoint": view.index, "reason": "no collision-free motion to it"})
            view = self.views.next()
        raise Stop(f"no collision-free motion to any of the {len(self.views)} viewpoints")

    # -- execution -----------------------------------------------------------------------------
    def move(self, m: Motion, rec: dict[str, Any]) -> None:
        """Execute one motion; contacts with anything but parts are collisions (faults)."""
        self.phase = m.phase
        t = self.clock()
        r = self.robot.execute(m.waypoints, m.speed)
        phases, start, end = rec.setdefault("phases", {}), t, self.clock()
        for name, t1 in m.marks:  # a joined motion: each phase it played
            phases[name] = [t, min(start + t1, end)]
            t = phases[name][1]
        if not m.marks:
            phases[m.phase] = [start, end]
        rec["motion_s"] = rec.get("motion_s", 0.0) + r.duration
        hits = [_collision(c) for c in r.collisions if not c.other.startswith("part:")]
        rec["touches"] = rec.get("touches", 0) + len(r.collisions) - len(hits)
        if parts := [c for c in r.collisions if c.other.startswith("part:")]:
            # the links that brushed parts, and which parts (the target or its neighbours: why a grasp failed)
            rec.setdefault("touched", {})[m.phase] = sorted({c.link for c in parts})
            rec.setdefault("touched_parts", {})[m.phase] = sorted({c.other for c in parts})
        rec.setdefault("collisions", []).extend(hits)
        if hits or not r.completed:
            what = ", ".join(f"{h['link']}-{h['other']}" for h in hits) or "a contact"
            extra: dict[str, Any] = {"collisions": hits}
            if not r.completed:  # what pushed (parts included), hardest first, and how the fingers stood
                extra.update(pushed=[_collision(c) for c in sorted(r.collisions, key=lambda c: -c.force)[:4]],
                             width=self.gripper.width())
            self.fault("collision", f"{m.phase}: {what}" + ("" if r.completed else " (the cell stopped the arm)"), **extra)
            if not r.completed:
                raise Halted(m, r)

    def execute(self, pick: Pick, job: Job, res: JobResult, wait: float) -> str:
        """Play a pick with the gripper's checks and log the attempt; its outcome (picked, empty, slip, collision)."""
        plan, info = pick.plan, res.result.info
        rec: dict[str, Any] = {
            "kind": "attempt", "iteration": self.iteration, "t_start": self.clock(), "masked": self.cfg.masked,
            "frame_age_s": self.robot.now() - job.submitted, "overlapped": job.busy is not None,
            "viewpoint": job.view.index, "track": plan.track_id, "confidence": pick.confidence, "grasp_id": plan.grasp_id,
            "score": plan.score, "width_planned": plan.width, "compute_s": res.compute_s, "compute_cpu_s": res.cpu_s,
            "wait_s": wait, "collisions": [],
            **{k: info[k] for k in ("planning_ms", "planning_cpu_ms", "tried", "after", "skipped", "deferred", "from_deferred", "failures", "targets", "voxels", "instances",
                                    "poses", "from_prior", "rejected", "carried", "heap_z", *STEP_TIMES, "scene") if k in info},
        }
        if self.truth is not None and (gt := self.truth(pick.T_world_obj)) is not None:
            rec["truth"] = gt
        self.iteration += 1
        off = float(np.max(np.abs(self.robot.joints() - pick.start)))
        if off > self.cfg.start_tolerance:
            raise Stop(f"the plan starts {off:.3f} rad away from the robot's joints")
        try:
            outcome, reason = self.play(pick, rec)
        except Halted as h:
            outcome, reason = "collision", f"the cell stopped the arm during {h.motion.phase}"
            rec.update(outcome=outcome, reason=reason)
            if h.motion.phase == "approach":
                self.stops.append(Blocked(self.robot.joints().copy(), plan.T_world_tcp, plan.opening, self.robot.now()))
            try:
                self.recover(h, rec)
            except Stop:  # the arm could not back out: the attempt is logged before the run ends
                self.finish(rec, plan.track_id)
                raise
        except Stop as e:  # a collision the recipe stops on
            rec.update(outcome="collision", reason=str(e))
            self.finish(rec, plan.track_id)
            raise
        except BaseException:  # Ctrl-C (or a bug) mid-attempt: logged, not counted as an attempt
            rec.update(kind="aborted", outcome=None, reason=f"interrupted during {self.phase}")
            self.write(rec)
            raise
        rec.update(outcome=outcome, reason=reason)
        self.finish(rec, plan.track_id)
        if outcome == "picked":
            self.faults_in_row = self.early_in_row = 0
        return outcome

    def finish(self, rec: dict[str, Any], track: int) -> None:
        self.outcomes.append((track, "picked" if rec["outcome"] == "picked" else "grasp_failed"))
        if self.landed is not None:  # what the encoders' verdict missed (a "slip" delivered, a neighbour picked instead)
            out = self.landed()
            new = sorted(set(out) - self.out_of_bin)
            self.out_of_bin.update(new)
            if "truth" in rec:
                landed = out.get(rec["truth"]["part"])
                rec["truth"].update(left_bin=landed is not None, landed=landed, to_tray=[p for p in new if out[p] == "tray"])
        self.write(rec)

    def play(self, pick: Pick, rec: dict[str, Any]) -> tuple[str, str | None]:
        """Approach, close, check, lift and carry with checks, release; (outcome, failure reason)."""
        plan, verify = pick.plan, self.cfg.verify
        self.gripper.open(plan.opening, wait=False)  # the opening the plan was checked with, while the arm moves
        self.move(plan.phase("to_pregrasp"), rec)
        self.phase = "open"
        t = self.clock()
        self.gripper.open(plan.opening)  # whatever of the opening the move did not cover
        rec["phases"]["open"] = [t, self.clock()]
        self.move(plan.phase("approach"), rec)
        self.phase = "close"
        t = self.clock()
        self.gripper.close(self.cfg.grip_force)
        rec["phases"]["close"] = [t, self.clock()]
        rec["width_closed"] = w = self.gripper.width()
        outcome, reason = "picked", None
        if verify.after_close(w):
            outcome, reason = "empty", f"the fingers closed to {w * 1e3:.2f} mm: nothing between them"
        carried_from = self.robot.now()
        carry = plan.get("carry") if outcome == "picked" else None
        # Lift and transport blended into one motion (the carry) end over the tray, where only the position check
        # can still change anything: the velocity check's verdict on the lift's stretch would come after the fact, and
        # a part that turned in the pads there (the fingers close fast, then stall on it again) arrives all the same
        self.move(carry if carry is not None else plan.phase("lift"), rec)  # after an empty grasp: the retreat
        if outcome == "picked" and carry is None:  # the paper's velocity check, in a lift the transport waits for
            slip, rec["finger_speed_max"] = verify.while_carrying(self.gripper.trace(carried_from))
            if slip:
                outcome, reason = slip, f"the fingers moved at {rec['finger_speed_max'] * 1e3:.2f} mm/s during the lift"
        if outcome == "picked":  # over the tray: a part that turned in the pads arrives all the same; a lost one shut them
            if carry is None:
                self.move(plan.phase("to_place"), rec)
            trace = self.gripper.trace(carried_from)
            rec["finger_speed_max"] = verify.while_carrying(trace)[1]
            rec["width_placed"] = self.gripper.width()  # over the tray
            if verify.lost(trace):
                where = "transport" if carry is None else "carry"
                outcome, reason = "slip", f"the fingers closed to {trace[-1, 1] * 1e3:.2f} mm during the {where}: the part fell"
        self.phase = "release"
        t = self.clock()
        wide = max(self.gripper.width(), plan.width) + self.cfg.release_margin
        self.gripper.open(wide, wait=not self.cfg.release_on_the_move)
        rec["phases"]["release"] = [t, self.clock()]
        self.move(pick.to_view if "to_place" in rec["phases"] else pick.retreat, rec)
        self.here = pick.view
        return outcome, reason

    def recover(self, h: Halted, rec: dict[str, Any]) -> None:
        """After a protective stop the recipe continues on: back along the path the arm came by, open; a
        viewpoint next. Briskly (the path is known free) and in a few tries, each from where the last one
        stopped: a slow start leaves the fingers pressed into the heap long enough to stop the arm again."""
        self.phase = "recover"
        for _ in range(self.cfg.recover_tries):
            r = self.robot.execute(retrace(h.motion, self.robot.joints()), self.cfg.recover_speed)
            rec["motion_s"] = rec.get("motion_s", 0.0) + r.duration
            if r.completed:
                break
        else:
            raise Stop(f"the arm could not back out of a collision in {self.cfg.recover_tries} tries")
        self.gripper.open()
        self.here, self.pending = None, None

    def early_exit(self, job: Job, res: JobResult, wait: float) -> None:
        info = res.result.info
        rec: dict[str, Any] = {
            "kind": "early_exit", "iteration": self.iteration, "viewpoint": job.view.index, "compute_s": res.compute_s,
            "compute_cpu_s": res.cpu_s,
            "wait_s": wait, "reason": "no feasible grasp in the top fraction" if info.get("targets") else "no validated pose",
            **{k: info[k] for k in ("planning_ms", "planning_cpu_ms", "failures", "blockers", "tried", "deferred", "targets", "voxels",
                                    "instances", "poses", "from_prior", "carried", "heap_z", *STEP_TIMES, "scene") if k in info},
        }
        self.iteration += 1
        self.early_in_row += 1
        if self.here is not None and job.view.index == self.here.index:  # the robot still stands where this frame was taken
            if not info.get("targets") and info.get("poses") and self.early_in_row == 1:  # parts estimated, none validated
                # yet (a run's first view: a part is a target once two views estimated it): another look at them, from
                # this view's aim (once: the next aim's after)
                self.goto(self.views.next(self.views.aim(job.view)))
            elif res.result.move is not None:  # look from elsewhere
                self.move(res.result.move, rec)
                self.here = job.next_view
        self.write(rec)
        if info.get("planning_timeout"):
            self.fault("planning_timeout", f"planning gave up after {info['planning_ms']:.0f} ms")
        if self.early_in_row >= self.cfg.max_early_exits_in_row:
            raise Stop(f"{self.early_in_row} early exits in a row: nothing pickable is left in the bin")
