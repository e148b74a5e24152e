"""Planning time per pick (rank + stage 1 + stage 2) on a realistic bin, in milliseconds.

Targets (issue 8): p50 <= 20 ms and p95 <= 100 ms on this CPU.

The planner is the run's (make_planner: its gripper carries the wrist camera's housing); the scene is
what the pick loop would hand it: sample part B onboarded by the real pipeline (its grasp database and
symmetry), a heap of it dropped into the simulated cell's bin by pybullet (runtime/sim/world.py), a
depth image ray-cast from the next viewpoint,
the highest parts seen well enough as validated targets (their true poses perturbed like estimates),
and every depth point no target or static box explains as occupied voxels (runtime/scene.py).
After each plan the picked part is taken out of the simulation and the heap settles; a scene
with no feasible grasp in the top fraction is an early exit and the next viewpoint is used.
A run's plans try more candidates than these do (its heap is deeper, its voxels come from noisy depth):
`make bench ONLY=replan RUN=DIR` times a run's own scenes (save_scenes=all).
"""

from __future__ import annotations

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"  # planning is single-threaded; BLAS threads only contend on a busy CPU

import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pybullet as pb  # noqa: E402
import trimesh  # noqa: E402

from pickalo.runtime.bundle import load_bundle  # noqa: E402
from pickalo.runtime.config import compose  # noqa: E402
from pickalo.runtime.geometry import axis_angle, transform  # noqa: E402
from pickalo.runtime.partmodel import PartModel  # noqa: E402
from pickalo.runtime.pick.build import make_planner  # noqa: E402
from pickalo.runtime.render import SceneCaster, image_pixels  # noqa: E402
from pickalo.runtime.scene import SceneBuilder, Target  # noqa: E402
from pickalo.runtime.sim.world import World  # noqa: E402
from pickalo.runtime.viewpoints import Viewpoints  # noqa: E402
from pickalo.tooling.bundle import write_bundle  # noqa: E402
from pickalo.tooling.parts import write_sample_parts  # noqa: E402
from pickalo.tooling.pipeline import run_stages  # noqa: E402

PARTS = 150  # dropped into the bin
PICKS = 40  # plans measured
WIDTH, HEIGHT, FOCAL = 640, 480, 615.0  # D435i colour stream at 640 x 480 (depth registered to it)
MIN_PIXELS = 600  # a part seen on fewer pixels is not validated (left to the voxels)
MAX_TARGETS = 35  # ... nor is one below the highest this many: the pick loop validates ~25-35 (60 masks estimated, each
#   track seen twice), and the rest of the heap is voxels, thousands of them
FULL_PIXELS = 1500  # pixels of a fully visible part at the working distance: confidence 1
POSE_NOISE = (0.002, np.deg2rad(2.0))  # m, rad: the estimate's error


def bundle_b(root: Path):
    src = write_sample_parts(root / "parts")["part_b"]
    cfg = compose("object", [f"obj={src}", f"work_dir={root / 'work'}", f"bundle_dir={root / 'bundles'}",
                             "stages=[ingest,symmetry,grasps]"])  # planning needs no detector or templates
    cfg.name = "part_b"
    _, metas = run_stages(cfg, src, log=lambda *a, **k: None)
    return load_bundle(write_bundle(cfg.name, src, root / "work" / cfg.name, metas, root / "bundles" / cfg.name))


def main() -> None:
    t_all = time.perf_counter()
    rng = np.random.default_rng(0)
    cfg = compose("run", [])
    planning, robot, cell, perception = cfg.planning, cfg.robot, cfg.cell, cfg.perception
    with tempfile.TemporaryDirectory() as d:
        bundle = bundle_b(Path(d))
        print(f"bundle part_b: {len(bundle.grasps)} grasps, symmetry order {bundle.symmetry.order}")
        world = World(cell, bundle.mesh, float(bundle.part["mass"]), cache_dir=Path(d) / "sim")
        t = time.perf_counter()
        world.reset(seed=0, parts=PARTS)
        print(f"heap of {PARTS} parts settled in {time.perf_counter() - t:.1f} s")

        planner = make_planner(cfg, bundle)  # the run's: its gripper carries the wrist camera
        kin, cw, cand, static = planner.kin, planner.world, planner.candidates, planner.world.static
        home = np.array(robot.home, dtype=float)
        mesh = bundle.mesh
        views = Viewpoints(kin, cw, planner.T_world_bin, planning.viewpoints, home)
        print(f"{len(cand)} grasp candidates per pose, {len(views)} viewpoints")
        builder = SceneBuilder(PartModel.from_bundle(bundle), perception.scene)
        K = np.array([[FOCAL, 0, (WIDTH - 1) / 2], [0, FOCAL, (HEIGHT - 1) / 2], [0, 0, 1.0]])
        boxes = [trimesh.creation.box(b.extents) for b in static]

        plan_ms, cpu_ms, scene_ms, tried, early = [], [], [], [], 0
        while len(plan_ms) < PICKS and world.parts:
            vp = views.next()
            ids = list(world.parts)
            poses = [world.part_pose(i) for i in ids]
            caster = SceneCaster([mesh] * len(ids) + boxes, poses + [b.T_world_box for b in static])
            depth, index, _ = caster.cast(vp.T_world_cam, K, image_pixels(WIDTH, HEIGHT))
            depth, index = depth.reshape(HEIGHT, WIDTH), index.reshape(HEIGHT, WIDTH)
            counts = np.bincount(index[index >= 0].ravel(), minlength=len(ids))[: len(ids)]
            targets = []
            seen = np.flatnonzero(counts >= MIN_PIXELS)
            for k in seen[np.argsort([-poses[i][2, 3] for i in seen])][:MAX_TARGETS]:
                noise = transform(axis_angle(rng.normal(size=3), rng.normal(0, POSE_NOISE[1])), rng.normal(0, POSE_NOISE[0] / np.sqrt(3), 3))
                targets.append(Target(ids[k], poses[k] @ noise, float(min(1.0, counts[k] / FULL_PIXELS))))
            t = time.perf_counter()
            scene = builder.build(depth, K, vp.T_world_cam, targets, static)
            t_build = time.perf_counter() - t
            plan, stats = planner.plan(scene, vp.q)
            plan_ms.append(stats.t_planning * 1e3)
            cpu_ms.append(stats.cpu_planning * 1e3)
            scene_ms.append((t_build + stats.t_scene) * 1e3)
            tried.append(stats.tried)
            if plan is None:
                early += 1
                print("    early exit:", dict(stats.failures))
                continue
            pid = int(plan.track_id)
            pb.removeBody(world.parts.pop(pid), physicsClientId=world.client)
            world.settle(1.0)
            print(f"  pick {len(plan_ms):2d}: {len(targets):3d} targets, {len(scene.voxels):5d} voxels, "
                  f"{stats.tried:3d} tried, {plan_ms[-1]:6.1f} ms (s1 {stats.t_stage1 * 1e3:5.1f}, s2 {stats.t_stage2 * 1e3:5.1f}), "
                  f"motion {plan.duration:.2f} s {dict(stats.failures) if stats.t_planning > 0.05 else ''}", flush=True)
        world.close()
    p, c = np.asarray(plan_ms), np.asarray(cpu_ms)
    print(f"planning per pick (rank + stage 1 + stage 2), {len(p)} plans, {early} early exits (targets: p50 <= 20 ms, p95 <= 100 ms):")
    print(f"  wall time  p50 {np.percentile(p, 50):6.1f} ms   p95 {np.percentile(p, 95):6.1f} ms   max {p.max():6.1f} ms")
    print(f"  CPU time   p50 {np.percentile(c, 50):6.1f} ms   p95 {np.percentile(c, 95):6.1f} ms   max {c.max():6.1f} ms"
          "   (the planning thread's own CPU: wall time on an otherwise idle core)")
    print(f"  scene model + collision world per pick: p50 {np.percentile(scene_ms, 50):.1f} ms (not in the figure above)")
    print(f"  candidates tried per plan: median {int(np.median(tried))}, max {max(tried)}")
    print(f"  CPU load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; bench took {time.perf_counter() - t_all:.0f} s")


if __name__ == "__main__":
    main()
