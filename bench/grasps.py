"""Grasp generation speed on one core: candidates generated and collision-checked per second.

Target (issue 3): 10,000 candidates with collision checks in under 10 s for a 50k-face mesh.
The mesh is sample part C (L-bracket with rib and holes) subdivided to >= 50k faces.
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

from pickalo.runtime.config import compose, to_plain  # noqa: E402
from pickalo.runtime.gripper import Gripper  # noqa: E402
from pickalo.runtime.symmetry import SymmetryGroup  # noqa: E402
from pickalo.tooling.grasps import generate as G  # noqa: E402
from pickalo.tooling.parts import write_sample_parts  # noqa: E402

TARGET = 10_000


def main() -> None:
    with tempfile.TemporaryDirectory() as d:
        mesh = trimesh.load_mesh(write_sample_parts(Path(d))["part_c"])
    mesh.apply_scale(1e-3)
    while len(mesh.faces) < 50_000:
        mesh = mesh.subdivide()
    cfg = compose("object").grasps
    gripper = Gripper.from_recipe(compose("object").gripper)
    rng = np.random.default_rng(0)
    margin = float(cfg.width_margin)

    t0 = time.perf_counter()
    pairs, stats = G.antipodal_pairs(mesh, 3000, float(cfg.friction), lambda w: gripper.fits(w, margin),
                                     gripper.stroke_max, int(cfg.max_exits), float(cfg.ray_offset), 0)
    T, pair = G.candidate_frames(pairs, int(cfg.approach_angles), G.depth_offsets(to_plain(cfg)), mesh.center_mass, rng)
    T, pair = T[:TARGET], pair[:TARGET]
    t_gen = time.perf_counter() - t0
    width = pairs["width"][pair]
    opening = np.minimum(width + 2 * float(cfg.clearance), gripper.stroke_max)
    t0 = time.perf_counter()
    free = G.collision_free(T, opening, gripper, float(cfg.corridor), mesh)
    t_col = time.perf_counter() - t0
    t0 = time.perf_counter()
    q = cfg.quality
    G.pad_coverage(G.FirstHit(mesh), T[free], width[free], gripper, int(q.coverage_grid),
                   float(cfg.clearance) + float(q.coverage_tolerance), float(q.coverage_tolerance))
    t_cov = time.perf_counter() - t0
    t0 = time.perf_counter()
    G.nms(T[free], rng.random(int(free.sum())), SymmetryGroup(), float(cfg.nms.translation), np.deg2rad(float(cfg.nms.angle_deg)),
          int(cfg.max_grasps))
    t_nms = time.perf_counter() - t0
    n = len(T)
    print(f"mesh: part C subdivided, {len(mesh.faces)} faces; one core; {stats['samples']} samples -> {stats['fit_stroke']} pairs")
    print(f"generate  {n} candidates (sampling, rays, frames)  {t_gen:6.2f} s  {n / t_gen:9.0f} candidates/s")
    print(f"collide   {n} candidates ({free.sum()} free)             {t_col:6.2f} s  {n / t_col:9.0f} candidates/s")
    print(f"quality   {free.sum()} collision-free (pad coverage)        {t_cov:6.2f} s")
    print(f"nms       {free.sum()} -> database                          {t_nms:6.2f} s")
    total = t_gen + t_col
    print(f"TOTAL     {n} candidates generated + collision-checked in {total:.2f} s "
          f"({'meets' if n >= TARGET and total < 10 else 'MISSES'} the target of {TARGET} in < 10 s)")


if __name__ == "__main__":
    main()
