"""Planning time per pick on a run's own scenes: `make bench ONLY=replan RUN=DIR`.

Issue 8 asks planning per pick (rank + stage 1 + stage 2) p50 <= 20 ms and p95 <= 100 ms. A run logs its own
figure (summary.json planning_cpu_ms_p50); bench/planning.py measures a synthetic heap instead, whose plans try
fewer candidates than a run's do. A run made with `save_scenes=all` keeps every scene it planned in (DIR/scenes/):
this plans each of them again, in the log's order, with the run's own recipe (DIR/run.yaml; a key newer than the
run takes today's default) and planner (its gripper carrying the camera), from the start joints the run planned
from, and prints the figures beside the ones the run logged for the same scenes: a speed-up can be measured on the
real workload in minutes, not in an 80-minute run. Without RUN it says so and measures nothing.
"""

from __future__ import annotations

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"  # planning is single-threaded; BLAS threads only contend on a busy CPU

import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from pickalo.runtime.bundle import load_bundle  # noqa: E402
from pickalo.runtime.config import compose  # noqa: E402
from pickalo.runtime.pick.build import make_planner  # noqa: E402
from pickalo.runtime.pick.runlog import read_runlog  # noqa: E402
from pickalo.runtime.scene import Scene  # noqa: E402


def main(run: Path) -> None:
    t_all = time.perf_counter()
    cfg = OmegaConf.merge(compose("run", []), OmegaConf.load(run / "run.yaml"))  # keys newer than the run: today's
    bundle = load_bundle(cfg.bundle)
    planner = make_planner(cfg, bundle)
    logged = [r for r in read_runlog(run) if r.get("scene") and r.get("planning_cpu_ms") is not None]
    if not logged:
        print(f"bench/replan.py: {run} logged no planned scene (run it with save_scenes=all); not measured")
        return
    cpu, tried, motion, same, split = [], [], [], 0, []
    for r in logged:
        scene, extra = Scene.load(run / r["scene"], planner.world.static)
        plan, stats = planner.plan(scene, extra["q_start"], r.get("after"))  # a recheck's plan resumed after the refuted one
        cpu.append(stats.cpu_planning * 1e3)
        tried.append(stats.tried)
        split.append((stats.t_rank, stats.t_stage1, stats.t_stage2))
        motion += [] if plan is None else [plan.duration]
        same += (plan is None) == (r["kind"] == "early_exit")
    c, was = np.asarray(cpu), np.array([r["planning_cpu_ms"] for r in logged])
    n_ee = sum(r["kind"] == "early_exit" for r in logged)
    print(f"{run}: {len(logged)} plans again ({n_ee} early exits in the run; the same outcome, a pick or none, in {same})")
    print(f"planning per pick (rank + stage 1 + stage 2), CPU (targets: p50 <= 20 ms, p95 <= 100 ms):")
    print(f"  again    p50 {np.percentile(c, 50):6.1f} ms   p95 {np.percentile(c, 95):6.1f} ms   max {c.max():6.1f} ms")
    print(f"  the run  p50 {np.percentile(was, 50):6.1f} ms   p95 {np.percentile(was, 95):6.1f} ms   max {was.max():6.1f} ms")
    print(f"  candidates tried per plan: median {int(np.median(tried))} again, {int(np.median([r['tried'] for r in logged]))} in the run")
    rank, s1, s2 = np.mean(split, axis=0) * 1e3
    print(f"  per plan on average (wall): rank {rank:.1f} ms, stage 1 {s1:.1f} ms ({s1 * 1e3 / max(1, np.mean(tried)):.1f} us a "
          f"candidate tried), stage 2 {s2:.1f} ms")
    if motion:
        print(f"  the picks planned again: {np.mean(motion):.3f} s of motion each on average (pre-grasp to the tray)")
    print(f"  CPU load average: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; bench took {time.perf_counter() - t_all:.0f} s")


if __name__ == "__main__":
    where = sys.argv[1] if len(sys.argv) > 1 else os.environ.get("RUN")
    if not where:
        print("bench/replan.py: pass RUN=DIR, a run made with save_scenes=all; not measured")
    elif not (Path(where) / "run.yaml").is_file():
        sys.exit(f"bench/replan.py: {where} is not a run directory (no run.yaml)")
    else:
        main(Path(where))
