"""How many of the parts a view shows clearly the run's detector finds: `make bench ONLY=detector_recall RUN=DIR`.

Early exits in a simulated run had, in the truth, a graspable part in the view's image that was no target
(bench/early_exits.py). A run made with `save_scenes=all` keeps each view's truth (every part's pose, the camera).
This puts the simulated cell's parts there again, renders the view as the run's camera did (its noise drawn anew),
and runs the run's detector (its bundle, perceive.score_threshold and proposals) on it: of the parts at least VISIBLE of
whose silhouette shows, on at least MIN_PX pixels, the fraction a mask covers with IoU >= IOU, at the run's
threshold and at each lower one of THRESHOLDS, and the masks a view. Every STRIDE-th saved view and every early
exit's. Without RUN it says so and measures nothing.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

from pickalo.cli.perceive import visible_fraction
from pickalo.runtime.config import compose
from pickalo.runtime.partmodel import PartModel
from pickalo.runtime.pick.build import bundle_for, detection_threshold, make_planner, proposal_count
from pickalo.runtime.pick.runlog import read_runlog
from pickalo.runtime.scene import Scene
from pickalo.runtime.segmenter import CONFIG, MaskRCNNSegmenter
from pickalo.runtime.sim.cell import SimCell

VISIBLE, MIN_PX, IOU = 0.8, 400, 0.5
THRESHOLDS = (0.5, 0.4, 0.3, 0.2)
STRIDE = 60


def found(masks: np.ndarray, part: np.ndarray) -> bool:
    """Whether a mask covers the part's pixels with IoU >= IOU."""
    inter = (masks & part).sum(axis=(1, 2))
    return bool(len(masks)) and bool((inter / np.maximum((masks | part).sum(axis=(1, 2)), 1) >= IOU).any())


def main(run: Path) -> None:
    cfg = OmegaConf.merge(compose("run", []), OmegaConf.load(run / "run.yaml"))  # keys newer than the run: today's
    bundle = bundle_for(cfg.bundle, "maskrcnn")
    model = PartModel.from_bundle(bundle)
    own = detection_threshold(cfg.perceive.score_threshold)
    own = float(bundle.json(CONFIG)["score_threshold"]) if own is None else own
    ths = sorted({own, *(t for t in THRESHOLDS if t < own)}, reverse=True)
    proposals = proposal_count(cfg.perceive.proposals)
    seg = MaskRCNNSegmenter.from_bundle(bundle, min(ths), "cpu", proposals)
    static = make_planner(cfg, bundle).world.static
    logged = [r for r in read_runlog(run) if r.get("scene")]
    views = [r for k, r in enumerate(logged) if k % STRIDE == 0 or r["kind"] == "early_exit"]
    if not views:
        print(f"bench/detector_recall.py: {run} kept no scene (run it with save_scenes=all); not measured")
        return
    sim = SimCell(cfg, bundle, seed=cfg.seed, parts=cfg.parts)
    try:
        K = sim.camera.intrinsics.K
        hits, masks, parts = np.zeros(len(ths)), np.zeros(len(ths)), 0
        for r in views:
            _, extra = Scene.load(run / r["scene"], static)
            if "truth_poses" not in extra:
                sys.exit(f"bench/detector_recall.py: {r['scene']} holds no truth (not a simulated run)")
            truth = dict(zip(extra["truth_ids"].tolist(), extra["truth_poses"]))
            for pid in list(sim.world.parts):  # the parts where the view saw them; the ones delivered before it, gone
                if pid in truth:
                    sim.world.place(pid, truth[pid])
                else:
                    sim.world.remove(pid)
            frame, tr = sim.camera.render(extra["T_world_cam"])
            inst = seg.segment(frame.rgb)
            frac = visible_fraction(model, truth, tr.mask, extra["T_world_cam"], K)
            clear = [pid for pid, f in frac.items() if f >= VISIBLE and (tr.mask == pid).sum() >= MIN_PX]
            parts += len(clear)
            kept = [inst.masks[inst.scores >= t] for t in ths]
            masks += [len(m) for m in kept]
            hits += [sum(found(m, tr.mask == pid) for pid in clear) for m in kept]
            print(f"  {r['scene']} ({r['kind']}, minute {r['t'] / 60:.1f}): {len(clear)} clear parts, "
                  + ", ".join(f"{len(m)} masks at {t}" for m, t in zip(kept, ths)), flush=True)
    finally:
        sim.close()
    label = "the bundle config's" if proposals is None else proposals
    print(f"{run}: {len(views)} views, {parts} parts >= {VISIBLE:.0%} visible; found by a mask (IoU >= {IOU}), "
          f"{label} region proposals:")
    for i, t in enumerate(ths):
        print(f"  score >= {t}{' (the run)' if t == own else ''}: {hits[i] / max(parts, 1):.0%}, {masks[i] / len(views):.0f} masks a view")


if __name__ == "__main__":
    where = sys.argv[1] if len(sys.argv) > 1 else os.environ.get("RUN")
    if not where:
        print("bench/detector_recall.py: pass RUN=DIR, a simulated run made with save_scenes=all; not measured")
    elif not (Path(where) / "run.yaml").is_file():
        sys.exit(f"bench/detector_recall.py: {where} is not a run directory (no run.yaml)")
    else:
        main(Path(where))
