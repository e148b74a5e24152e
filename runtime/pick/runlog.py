"""The run log and the paper's metrics (Experiments: MPPH, SR, EER, per 5-minute window).

`DIR/run.jsonl` holds one JSON object per line, written and flushed to disk (fsync) one at
a time, so a crash or Ctrl-C loses nothing already done. Every record has `kind` and `t`
(seconds of the cell clock since the run started, at the record's end):

- `start`: the run's recipe and the cell;
- `attempt`: one executed grasp: its phase times, viewpoint, pose confidence, grasp id and
  score, outcome (`picked`, `empty`, `slip`, `collision`), failure reason; in simulation also
  `truth`: the target pose's error against the simulator's part nearest to it (te_mm, re_deg)
  and how many parts the physics simulates then (awake), and where that part is after the attempt
  (left_bin; landed: tray, table, or null: the bin) and which parts reached the tray since the attempt before
  (to_tray: the target, or a neighbour the fingers took instead), for the reader (the loop never sees it);
  `touches` counts the contacts of robot links with other parts, `touched` names those links per phase and
  `touched_parts` those parts (`part:N`, the simulator's part N; the attempt's own target is `truth.part`);
  `tried` counts the candidates its plan tried, `failures` why the ones before the chosen grasp failed; a plan a
  recheck made again resumed after the refuted plan's candidate (`after`), passing over `skipped` of the cut;
- `early_exit`: an iteration whose top fraction held no feasible grasp (or whose planning
  timed out): nothing was executed and the next viewpoint is used; when every candidate
  tried collided, `blockers` says how many of a sample of them each collision category
  (static, targets, voxels) blocks, and which gripper piece meets which part of the cell
  (`static: body vs bin_wall_y-`);
- `fault`: a camera fault, a collision, a planning timeout, a worker failure, an
  interruption; with the action taken (`continue` or `stop`);
- `replan`: a plan made while the last pick ran was dropped (its target lay next to the
  part just picked) and is made again from a fresh frame;
- `recheck`: such a plan checked against the frame taken after that pick: `held`, or (`stale`: why not, the
  target gone or something now in the gripper's way) `planned again` in that frame (its attempt has the plan's
  figures), or `refuted` (nothing feasible there: made again from a fresh frame);
- `unreachable`: a viewpoint the robot had to move to (after a fault) with no collision-free motion
  from where it stood; the next one is tried, and the run stops only when none can be reached;
- `aborted`: the attempt under way when Ctrl-C came (not counted as an attempt);
- `end`: why the run stopped.

With `save_scenes`, an attempt, early exit or recheck whose job planned in a scene kept under DIR/scenes/ names
it (`scene`, relative to DIR: Scene.load reads it back with the planner's start joints and the camera pose).

`compute_s` is what a job cost on the run's compute clock (wall time, or the worker
thread's CPU time with compute_clock=thread), `compute_cpu_s` the worker thread's CPU time,
`wait_s` what the robot waited for it; `depth_s`, `segment_s`, `pose_s` and `buffer_scene_s` the
wall seconds its perception spent on depth, masks, pose estimates, and the buffer and scene model.

Metrics: SR = picked / attempts; EER = early exits / iterations (attempts + early exits);
MPPH = picks per hour of the cell clock.
"""

from __future__ import annotations

import json
import math
import os
from collections import Counter
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pickalo.runtime.errors import InputError

RUNLOG = "run.jsonl"
SUMMARY = "summary.json"


def _plain(x: Any) -> Any:
    """JSON for numpy scalars and arrays."""
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")


class RunLog:
    """Appends records to DIR/run.jsonl, each flushed and synced before `write` returns."""

    def __init__(self, directory: Path) -> None:
        self.path = Path(directory) / RUNLOG
        if self.path.exists():
            raise InputError(f"{self.path} already holds a run; choose another out= directory or delete it")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "x", encoding="utf-8")
        self.records: list[dict[str, Any]] = []

    def write(self, record: dict[str, Any]) -> None:
        line = json.dumps(record, default=_plain, allow_nan=False)
        self._f.write(line + "\n")
        self._f.flush()
        os.fsync(self._f.fileno())
        self.records.append(json.loads(line))

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_runlog(path: Path) -> list[dict[str, Any]]:
    """The records of a run log (a DIR or its run.jsonl); a torn last line (a kill mid-write) is skipped."""
    path = Path(path)
    if path.is_dir():
        path = path / RUNLOG
    if not path.is_file():
        raise InputError(f"no run log at {path}: pass a run directory (out= of `make run`) or its {RUNLOG}")
    lines = path.read_text(encoding="utf-8").splitlines()
    out = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError as e:
            if i == len(lines) - 1:
                break  # the write that was cut short
            raise InputError(f"{path}:{i + 1} is not a JSON record ({e}); the file is damaged") from e
    return out


def _ratio(num: int, den: int) -> float | None:
    return num / den if den else None


def counts(records: Iterable[dict[str, Any]]) -> dict[str, Any]:
    """attempts, picks, early exits, iterations, SR and EER of some records."""
    rs = list(records)
    attempts = [r for r in rs if r["kind"] == "attempt"]
    picks = sum(r["outcome"] == "picked" for r in attempts)
    early = sum(r["kind"] == "early_exit" for r in rs)
    iterations = len(attempts) + early
    return {"attempts": len(attempts), "picks": picks, "early_exits": early, "iterations": iterations,
            "sr": _ratio(picks, len(attempts)), "eer": _ratio(early, iterations)}


def windows(records: Sequence[dict[str, Any]], duration_s: float, window_s: float) -> list[dict[str, Any]]:
    """The metrics of each `window_s` slice [k w, (k+1) w) of the run (by each record's end time)."""
    if window_s <= 0:
        raise InputError(f"the metrics window must be positive, got {window_s} s")
    n = max(1, math.ceil(duration_s / window_s - 1e-9))
    out = []
    for k in range(n):
        lo, hi = k * window_s, min((k + 1) * window_s, duration_s)
        inside = [r for r in records if lo <= r["t"] < hi or (k == n - 1 and r["t"] == hi)]
        c = counts(inside)
        span = hi - lo
        c.update(window=k, start_min=lo / 60, minutes=span / 60, mpph=c["picks"] / (span / 3600) if span > 0 else None)
        out.append(c)
    return out


def percentile(values: Sequence[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def summary(records: Sequence[dict[str, Any]], wall_s: float, window_s: float) -> dict[str, Any]:
    """summary.json: overall and per-window metrics, collisions, faults, planning and timing figures."""
    end = [r for r in records if r["kind"] == "end"]
    duration = end[-1]["t"] if end else max((r["t"] for r in records), default=0.0)
    c = counts(records)
    plans = [r["planning_ms"] for r in records if r.get("planning_ms") is not None]
    cpu_plans = [r["planning_cpu_ms"] for r in records if r.get("planning_cpu_ms") is not None]
    rechecks = [r for r in records if r["kind"] == "recheck"]
    jobs = [r for r in records if r["kind"] != "recheck"]  # a frame's perception and plan (a recheck costs tens of ms)
    compute = [r["compute_s"] for r in jobs if r.get("compute_s") is not None]
    attempts = [r for r in records if r["kind"] == "attempt"]
    faults = Counter(r["fault"] for r in records if r["kind"] == "fault")
    return {
        "mpph": c["picks"] / (duration / 3600) if duration > 0 else None,
        "sr": c["sr"], "eer": c["eer"],
        "attempts": c["attempts"], "picks": c["picks"], "early_exits": c["early_exits"], "iterations": c["iterations"],
        "collisions": faults.get("collision", 0),  # motions that touched the static cell or were stopped
        "touches": sum(int(r.get("touches", 0)) for r in attempts),
        "outcomes": dict(Counter(r["outcome"] for r in attempts)),
        "faults": dict(faults),
        "sim_minutes": duration / 60, "wall_minutes": wall_s / 60,
        "planning_ms_p50": percentile(plans, 50), "planning_ms_p95": percentile(plans, 95),
        # the planning thread's CPU time: what the wall time would be with a core to itself
        "planning_cpu_ms_p50": percentile(cpu_plans, 50), "planning_cpu_ms_p95": percentile(cpu_plans, 95),
        "compute_s_p50": percentile(compute, 50), "compute_s_p95": percentile(compute, 95),
        "compute_cpu_s_p50": percentile([r["compute_cpu_s"] for r in jobs if r.get("compute_cpu_s") is not None], 50),
        "load_average": [r.get("load_average") for r in records if r["kind"] in ("start", "end")],
        "robot_wait_s": float(sum(r.get("wait_s", 0.0) for r in records)),
        "rechecks": dict(Counter(r["outcome"] for r in rechecks)),
        "recheck_ms_p50": percentile([r["recheck_ms"] for r in rechecks], 50),
        "recheck_ms_p95": percentile([r["recheck_ms"] for r in rechecks], 95),
        "motion_s": float(sum(r.get("motion_s", 0.0) for r in records)),
        "stopped": end[-1].get("reason") if end else "no end record (the run was killed)",
        "window_minutes": window_s / 60,
        "windows": windows(records, duration, window_s),
        "truth": truth_by_outcome(attempts),
        "early_exit_blockers": blockers(records),
        "plan_failures": plan_failures(records),
    }


def plan_failures(records: Sequence[dict[str, Any]]) -> dict[str, int]:
    """Why plans failed, pooled over every plan (attempts and early exits), most frequent first: the reasons of
    the candidates tried, and an early exit's own (`budget`: stage-2 attempts or time spent; no motion to the next
    viewpoint), with `tried`: the candidates tried in all (where planning time goes)."""
    total, tried = Counter(), 0
    for r in records:
        if r["kind"] in ("attempt", "early_exit") and "failures" in r:
            total.update(r["failures"])
            tried += int(r.get("tried", 0))
    return {"tried": tried, **dict(total.most_common())} if total or tried else {}


def blockers(records: Sequence[dict[str, Any]]) -> dict[str, float]:
    """Over the early exits where every candidate collided: the fraction of the sampled candidates each
    collision category blocks (one candidate may be blocked by several), and each pair of a gripper piece and a
    part of the cell that meet in the static ones ("static: body vs bin_wall_x-")."""
    total = Counter()
    for r in records:
        if r["kind"] == "early_exit":
            total.update(r.get("blockers", {}))
    n = total.pop("sampled", 0)
    return {k: v / n for k, v in sorted(total.items())} if n else {}


def truth_by_outcome(attempts: Sequence[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Simulated runs: median pose error (mm, deg) of the picks' targets against the simulator, how many of
    those parts left the bin, and how many attempts brought another part to the tray (a neighbour), per outcome."""
    out = {}
    for outcome in sorted({r["outcome"] for r in attempts if "truth" in r}):
        rs = [r["truth"] for r in attempts if r["outcome"] == outcome and "truth" in r]
        out[outcome] = {"n": len(rs), "te_mm_p50": percentile([g["te_mm"] for g in rs], 50),
                        "re_deg_p50": percentile([g["re_deg"] for g in rs], 50),
                        "te_mm_p90": percentile([g["te_mm"] for g in rs], 90),
                        "left_bin": sum(bool(g.get("left_bin")) for g in rs),
                        "on_tray": sum(g.get("landed") == "tray" for g in rs),
                        "other_to_tray": sum(any(p != g["part"] for p in g.get("to_tray", ())) for g in rs)}
    return out
