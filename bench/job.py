"""The masked-time worker's job per view, on the full simulated bin: where its compute goes.

Issue 8: the robot waits for a job that outlasts the pick it overlaps (~3.2 s of motion), so this
CPU time is on the pick loop's critical path. The run recipe's own cell, bundle and perception
(`bundle=bundles/part_b`, its Mask R-CNN, the geometric estimator), a bin filled by the recipe,
viewpoints in the loop's order; each job is perceive + plan from the first viewpoint's joints, as
`pickalo run compute_clock=thread` measures it (the worker thread's CPU time; torch on one thread).
The first two views only fill the pose buffer (no tracks are confirmed before two views): the
figures are over the rest. Extra arguments are run-recipe overrides (e.g. `perceive.max_instances=30`).
"""

from __future__ import annotations

import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from pickalo.runtime.config import compose
from pickalo.runtime.pick.build import build
from pickalo.runtime.pick.worker import Job

VIEWS, WARM = 8, 2
STEPS = ("segment_s", "pose_s", "buffer_scene_s")


def main(overrides: list[str]) -> None:
    cfg = compose("run", ["compute_clock=thread", *overrides])
    if not (Path(cfg.bundle) / "detector").is_dir():
        print(f"bench/job.py: {cfg.bundle} has no detector: build it first (make object OBJ=work/parts/part_b.stl); not measured")
        return
    t = time.perf_counter()
    run = build(cfg)
    print(f"cell and perception built in {time.perf_counter() - t:.0f} s")
    try:
        views = [run.views.next() for _ in range(VIEWS)]
        cpu, steps = [], defaultdict(list)
        for i, v in enumerate(views):
            frame, _ = run.sim.camera.render(v.T_world_cam)
            c = time.thread_time()
            r = run.pipeline(Job(i, frame, v, views[0].q, views[(i + 1) % VIEWS]))
            cpu.append(time.thread_time() - c)
            info = r.info
            print(f"  view {i}: {cpu[-1]:.2f} s CPU; segment {info['segment_s']:.2f} s, pose {info['pose_s']:.2f} s "
                  f"({info['poses']} estimates of {info['estimated']} masks, {info['from_prior']} from a track), "
                  f"buffer + scene {info['buffer_scene_s']:.2f} s, planning {info.get('planning_cpu_ms', 0):.0f} ms; "
                  f"{info['targets']} targets, {'a pick' if r.pick is not None else 'no pick'}", flush=True)
            if i >= WARM:
                for k in STEPS:
                    steps[k].append(info[k])
                steps["planning_s"].append(info.get("planning_cpu_ms", 0) / 1e3)
    finally:
        run.sim.close()
    c = np.asarray(cpu[WARM:])
    print(f"job per view over views {WARM}-{VIEWS - 1}: CPU mean {c.mean():.2f} s, max {c.max():.2f} s "
          "(the pick it overlaps: ~3.2 s of motion)")
    print("  of which (wall s, mean): " + ", ".join(f"{k.removesuffix('_s')} {np.mean(v):.3f}" for k, v in steps.items()))


if __name__ == "__main__":
    main(sys.argv[1:])
