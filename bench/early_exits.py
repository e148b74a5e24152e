"""Why a simulated run's early exits found no grasp: `make bench ONLY=early_exits RUN=DIR`.

Issue 8 asks early exits <= 2 %. An early exit is a view whose scene (its targets, the static cell, its voxels) left no
feasible grasp in the top fraction. A run made with `save_scenes=all` (or `early_exits`) keeps each such scene with the
simulator's truth of that frame: every part's pose. This plans each of them again in the truth: every part in the bin
a target at its true pose, no voxels, the run's own planner and start joints. A pick there means the bin held a
graspable part the run's scene did not offer; its part was a target of the run's scene or not (a target's centroid
within 1 cm), and lay inside the view's image or not (its centroid projected). Printed: one line per early exit, then
the counts. Without RUN it says so and measures nothing.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

from pickalo.runtime.bundle import load_bundle
from pickalo.runtime.cell import Intrinsics
from pickalo.runtime.config import compose
from pickalo.runtime.geometry import inverse
from pickalo.runtime.pick.build import make_planner
from pickalo.runtime.pick.runlog import read_runlog
from pickalo.runtime.scene import Scene, Target
from pickalo.runtime.symmetric import centre

TARGET_MM = 10.0  # a truth pick's part within this of a scene target's centroid was that target


def main(run: Path) -> None:
    cfg = OmegaConf.merge(compose("run", []), OmegaConf.load(run / "run.yaml"))  # keys newer than the run: today's
    bundle = load_bundle(cfg.bundle)
    planner = make_planner(cfg, bundle)
    cam = Intrinsics.from_recipe(cfg.camera)
    c = np.asarray(bundle.part["centroid"], dtype=np.float64)
    exits = [r for r in read_runlog(run) if r["kind"] == "early_exit" and r.get("scene")]
    if not exits:
        print(f"bench/early_exits.py: {run} kept no early exit's scene (run it with save_scenes=early_exits or all); not measured")
        return
    counts = {"no pick in the truth either": 0, "a target": 0, "in the image, no target": 0, "outside the image": 0}
    for r in exits:
        scene, extra = Scene.load(run / r["scene"], planner.world.static)
        if "truth_poses" not in extra:
            sys.exit(f"bench/early_exits.py: {r['scene']} holds no truth (not a simulated run)")
        parts = [Target(int(i), T, 1.0) for i, T in zip(extra["truth_ids"], extra["truth_poses"])]  # delivered ones are gone
        plan, _ = planner.plan(Scene(parts, scene.static, np.zeros((0, 3)), scene.voxel_size, None), extra["q_start"])
        if plan is None:
            counts["no pick in the truth either"] += 1
            print(f"  {r['scene']} (minute {r['t'] / 60:.1f}): no pick in the truth either")
            continue
        at = centre(parts[plan.target].T_world_obj, c)
        near = min((np.linalg.norm(centre(t.T_world_obj, c) - at) * 1e3 for t in scene.targets), default=np.inf)
        p = inverse(extra["T_world_cam"]) @ np.r_[at, 1.0]
        u, v = cam.fx * p[0] / p[2] + cam.cx, cam.fy * p[1] / p[2] + cam.cy
        seen = p[2] > 0 and 0 <= u < cam.width and 0 <= v < cam.height
        kind = "a target" if near < TARGET_MM else "in the image, no target" if seen else "outside the image"
        counts[kind] += 1
        b = (inverse(planner.T_world_bin) @ np.r_[at, 1.0])[:3] * 1e3
        print(f"  {r['scene']} (minute {r['t'] / 60:.1f}): the truth picks part {parts[plan.target].id} at bin "
              f"({b[0]:.0f}, {b[1]:.0f}, {b[2]:.0f}) mm, pixel ({u:.0f}, {v:.0f}): {kind} (nearest target {near:.0f} mm)")
    print(f"{run}: {len(exits)} early exits planned again in the truth: " + ", ".join(f"{k} {n}" for k, n in counts.items()))


if __name__ == "__main__":
    where = sys.argv[1] if len(sys.argv) > 1 else os.environ.get("RUN")
    if not where:
        print("bench/early_exits.py: pass RUN=DIR, a simulated run made with save_scenes=early_exits or all; not measured")
    elif not (Path(where) / "run.yaml").is_file():
        sys.exit(f"bench/early_exits.py: {where} is not a run directory (no run.yaml)")
    else:
        main(Path(where))
