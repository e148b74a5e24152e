"""Speed of `pickalo eval`: images per second of the estimation and of the evaluation itself.

A generated XYZ-IBD-layout val split (2 scenes x 5 views of the three sample parts, 8 per
scene, xyz sensor at half resolution, 2 mm depth noise), one ingest+symmetry bundle per
part built from the dataset's models, oracle masks, both buffer modes, on one core.
Estimation: depth + masks + poses of the three objects + rejection, per image (the pose
buffer's updates separately); evaluation: BOP scoring of one mode's estimates (MSSD, MSPD,
VSD, ADD, ADI), per image. Also prints the ablation's AR and mean errors.
"""

from __future__ import annotations

import os

os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import trimesh  # noqa: E402

from pickalo.tooling.parts import SAMPLE_SYMMETRIES  # noqa: E402
from pickalo.datasets.evaluate import evaluate  # noqa: E402
from pickalo.datasets.generate import Part, generate_from_config  # noqa: E402
from pickalo.runtime.config import compose  # noqa: E402
from pickalo.tooling.bundle import write_bundle  # noqa: E402
from pickalo.tooling.parts import write_sample_parts  # noqa: E402
from pickalo.tooling.pipeline import run_stages  # noqa: E402

SCENES, VIEWS, SCALE = 2, 5, 0.5


def main() -> None:
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        parts = []
        for obj_id, (name, path) in zip((1, 2, 4), write_sample_parts(root / "parts").items()):
            mesh = trimesh.load(path, force="mesh")
            mesh.apply_scale(1e-3)
            parts.append(Part(obj_id, mesh, SAMPLE_SYMMETRIES[name]))
        gen = compose("generate", [f"out={root / 'xyzibd'}", f"scenes={SCENES}", f"views={VIEWS}", f"scale={SCALE}", "sensors=[xyz]", "scene.depth_noise=0.002"])
        data = generate_from_config(gen, parts)
        for p in parts:
            src = data / "models" / f"obj_{p.obj_id:06d}.ply"
            cfg = compose("object", [f"obj={src}", "units=mm", "stages=[ingest,symmetry]", f"work_dir={root / 'work'}", f"bundle_dir={root / 'bundles'}"])
            cfg.name = src.stem
            _, metas = run_stages(cfg, src, log=lambda *a, **k: None)
            write_bundle(cfg.name, src, root / "work" / cfg.name, metas, root / "bundles" / cfg.name)
        cfg = compose("eval", [f"data={data}", f"bundle_dir={root / 'bundles'}", f"out={root / 'out'}", "segmenter=oracle", "buffer=both"])
        s = evaluate(cfg).summary
        t = s["timing"]
        w, h = round(1440 * SCALE), round(1080 * SCALE)
        print(f"dataset: {SCENES} scenes x {VIEWS} views at {w}x{h}, objects {s['objects']}, {s['images']} images")
        print(f"estimation (oracle masks, 3 objects): {t['estimation_images_per_s']:.2f} images/s "
              f"({t['perception_seconds_per_image']:.2f} s per image; pose buffer {t['buffer_seconds_per_image'] * 1e3:.1f} ms per image)")
        for m, v in t["evaluation_images_per_s"].items():
            ms = s["modes"][m]
            print(f"evaluation buffer={m}: {v:.2f} images/s ({ms['n_estimates']} estimates)  "
                  f"AR {ms['AR']:.3f}, AR_VSD {ms['AR_VSD']:.3f}, mean re {ms['mean_re_deg']:.2f} deg, te {ms['mean_te_mm']:.2f} mm")


if __name__ == "__main__":
    main()
