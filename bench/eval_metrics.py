"""Speed of the BOP evaluation itself: images scored per second on one core.

A generated XYZ-IBD-layout val split at the xyz sensor's full resolution (1440 x 1080), the
three sample parts, 8 per scene; the estimates are the GT poses disturbed by ~2 mm / 2 deg
plus one false positive per image. Scored twice: MSSD / MSPD / ADD / ADI only (what BOP
scores on XYZ-IBD), and with VSD (depth rendering of both poses per pair).
"""

from __future__ import annotations

import os

os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import trimesh  # noqa: E402

from pickalo.tooling.parts import SAMPLE_SYMMETRIES  # noqa: E402
from pickalo.datasets.bop import BopDataset, Estimate  # noqa: E402
from pickalo.datasets.generate import Part, generate_from_config  # noqa: E402
from pickalo.datasets.metrics import Evaluator, Params  # noqa: E402
from pickalo.runtime.config import compose  # noqa: E402
from pickalo.runtime.geometry import axis_angle, transform  # noqa: E402
from pickalo.tooling.parts import write_sample_parts  # noqa: E402

SCENES, VIEWS = 3, 5


def main() -> None:
    with tempfile.TemporaryDirectory() as d:
        parts = []
        for obj_id, (name, path) in zip((1, 2, 4), write_sample_parts(Path(d) / "parts").items()):
            mesh = trimesh.load(path, force="mesh")
            mesh.apply_scale(1e-3)
            parts.append(Part(obj_id, mesh, SAMPLE_SYMMETRIES[name]))
        cfg = compose("generate", [f"out={Path(d) / 'xyzibd'}", f"scenes={SCENES}", f"views={VIEWS}", "sensors=[xyz]"])
        t0 = time.perf_counter()
        ds = BopDataset(generate_from_config(cfg, parts), "val", "xyz")
        t_gen = time.perf_counter() - t0
        rng = np.random.default_rng(0)
        ests = []
        for s, i in ds.images():
            for g in ds.scene(s).gt[i]:
                noise = transform(axis_angle(rng.normal(size=3), np.deg2rad(2.0)), rng.normal(size=3) * 0.002 / np.sqrt(3))
                ests.append(Estimate(s, i, g.obj_id, float(rng.uniform(0.5, 1)), g.T_cam_obj @ noise, 0.1))
            g = ds.scene(s).gt[i][0]
            ests.append(Estimate(s, i, g.obj_id, 0.3, transform(t=[0.03, 0.0, 0.0]) @ g.T_cam_obj, 0.1))
        params = Params.from_config(compose("metrics/bop").metrics)
        n_images = len(list(ds.images()))
        print(f"dataset: {SCENES} scenes x {VIEWS} views at {ds.image_size[0]}x{ds.image_size[1]}, "
              f"{len(ests)} estimates; generated in {t_gen:.1f} s ({n_images / t_gen:.2f} images/s, xyz sensor only)")
        for vsd in (False, True):
            ev = Evaluator(ds, params, vsd=vsd)
            ev.evaluate(ests[:1])  # load the models once
            t0 = time.perf_counter()
            s = ev.evaluate(ests).summary
            dt = time.perf_counter() - t0
            what = "with VSD" if vsd else "MSSD/MSPD/ADD/ADI (BOP's XYZ-IBD scores)"
            print(f"evaluation {what}: {n_images / dt:.2f} images/s, {len(ests) / dt:.1f} estimates/s  "
                  f"(AR {s['AR']:.3f}, mAP {s['bop24_mAP']:.3f}, mean re {s['mean_re_deg']:.2f} deg, te {s['mean_te_mm']:.2f} mm)")


if __name__ == "__main__":
    main()
