"""Perception time per view on the simulated cell, and its accuracy with oracle masks.

Targets (issue 6): a full view (every visible instance) under 1.5 s; buffer update + scene
build under 50 ms. Sample part A onboarded by the real pipeline (ingest + symmetry), a bin
of it dropped by pybullet and seen from three viewpoints by the simulated D435i. Printed:
SGBM depth per view, pose estimation per instance and per view, buffer update, scene build
(wall clock, and CPU time of this process: the machine may be shared), then the errors of
the buffer's targets after the last view against the simulator's ground truth. As in the
pick loop, a view's pose estimates start from the buffer's confirmed tracks (seen in two
views: from the third view on); each view's line says how many masks were refined from one.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from pickalo.cli.perceive import match, view_poses, visible_fraction
from pickalo.runtime import rejection
from pickalo.runtime.bundle import load_bundle
from pickalo.runtime.buffer import PoseBuffer, ViewEvidence
from pickalo.runtime.collision import cell_geometry
from pickalo.runtime.config import compose
from pickalo.runtime.depth import DepthInput, make_depth_estimator
from pickalo.runtime.geometry import inverse
from pickalo.runtime.partmodel import PartModel
from pickalo.runtime.pick.pipeline import stereo_rig
from pickalo.runtime.pose import make_pose_estimator
from pickalo.runtime.scene import SceneBuilder, Target
from pickalo.runtime.sim.cell import SimCell
from pickalo.runtime.sim.oracle import OracleSegmenter
from pickalo.tooling.bundle import write_bundle
from pickalo.tooling.parts import write_sample_parts
from pickalo.tooling.pipeline import run_stages

PARTS, VIEWS = 40, 4


class Clock:
    """Wall and process CPU seconds of a block, accumulated under a name."""

    def __init__(self) -> None:
        self.wall: dict[str, list[float]] = {}
        self.cpu: dict[str, list[float]] = {}

    def __call__(self, name: str, fn, *args):
        w, c = time.perf_counter(), time.process_time()
        out = fn(*args)
        self.wall.setdefault(name, []).append(time.perf_counter() - w)
        self.cpu.setdefault(name, []).append(time.process_time() - c)
        return out

    def line(self, name: str, per: str = "view", n: int | None = None) -> str:
        w, c = np.asarray(self.wall[name]), np.asarray(self.cpu[name])
        if n:
            return f"{name:<28} {w.sum() / n * 1e3:8.1f} ms wall {c.sum() / n * 1e3:8.1f} ms cpu  per {per}"
        return f"{name:<28} {w.mean() * 1e3:8.1f} ms wall {c.mean() * 1e3:8.1f} ms cpu  per {per} (max {w.max() * 1e3:.0f} ms wall)"


def bundle_a(root: Path):
    src = write_sample_parts(root / "parts")["part_a"]
    cfg = compose("object", [f"obj={src}", f"work_dir={root / 'work'}", f"bundle_dir={root / 'bundles'}", "stages=[ingest,symmetry]"])
    cfg.name = "part_a"
    _, metas = run_stages(cfg, src, log=lambda *a, **k: None)
    return load_bundle(write_bundle(cfg.name, src, root / "work" / cfg.name, metas, root / "bundles" / cfg.name))


def main() -> None:
    with tempfile.TemporaryDirectory() as d:
        bundle = bundle_a(Path(d))
        cfg = compose("perceive", [f"bundle={bundle.root}", f"parts={PARTS}", f"cell.cache_dir={Path(d) / 'sim'}"])
        pc = cfg.perception
        model = PartModel.from_bundle(bundle)
        clock = Clock()
        cell = SimCell(cfg, bundle, seed=0, parts=PARTS)
        try:
            static, T_world_bin = cell_geometry(cfg.cell)[:2]
            K, rig = cell.camera.intrinsics.K, stereo_rig(cell.camera)
            sgbm = make_depth_estimator(compose("perceive", ["depth=sgbm"]).perception.depth)
            raw = make_depth_estimator(pc.depth)
            t = time.perf_counter()
            poses = make_pose_estimator(model, pc.pose)
            print(f"part_a (symmetry order {model.symmetry.order:g}), {PARTS} parts in the bin; pose estimator built in {time.perf_counter() - t:.2f} s")
            buffer, builder = PoseBuffer(model, pc.buffer), SceneBuilder(model, pc.scene)
            n_inst = 0
            for T_world_cam in view_poses(cfg, T_world_bin, VIEWS):
                frame, truth = cell.camera.render(T_world_cam)
                inp = DepthInput(frame.depth, frame.ir_left, frame.ir_right, rig, frame.rgb)
                clock("sgbm depth", sgbm.estimate, inp)
                depth = raw.estimate(inp).depth
                masks = list(OracleSegmenter(lambda: truth.mask, cfg.oracle_min_pixels).segment(frame.rgb).masks)
                n_inst += len(masks)
                priors = [inverse(T_world_cam) @ t.pose for t in buffer.confirmed()]
                est = clock("pose, full view", poses.estimate, frame.rgb, depth, K, masks, priors)
                print(f"  view {len(clock.wall['pose, full view'])}: {len(masks)} masks, {len(priors)} confirmed tracks, "
                      f"{sum(e.info['prior'] for e in est)} estimates refined from one, pose "
                      f"{clock.wall['pose, full view'][-1]:.2f} s wall {clock.cpu['pose, full view'][-1]:.2f} s cpu")
                kept = [e for e in est if rejection.check(e.T_cam_obj, model.centroid, masks[e.instance], depth, K, pc.rejection).keep
                        and not rejection.in_static(T_world_cam @ e.T_cam_obj, model.mesh.vertices, static, pc.rejection)]
                tracks = clock("buffer update", buffer.update, [T_world_cam @ e.T_cam_obj for e in kept], [e.score for e in kept],
                               ViewEvidence(depth, K, T_world_cam))
                scene = clock("scene build", builder.build, depth, K, T_world_cam, [Target(t.id, t.pose, t.confidence) for t in tracks], static)
            print(f"{VIEWS} views, {n_inst / VIEWS:.0f} visible instances (oracle masks) per view, raw depth for the poses")
            print(clock.line("sgbm depth"))
            print(clock.line("pose, full view"))
            clock.wall["pose, per instance"], clock.cpu["pose, per instance"] = clock.wall["pose, full view"], clock.cpu["pose, full view"]
            print(clock.line("pose, per instance", "instance", n_inst))
            print(clock.line("buffer update"))
            print(clock.line("scene build"))
            both = np.asarray(clock.wall["buffer update"]) + np.asarray(clock.wall["scene build"])
            print(f"{'buffer + scene':<28} {both.mean() * 1e3:8.1f} ms wall per view (target < 50 ms)")
            full = np.asarray(clock.wall["pose, full view"])
            print(f"{'full view':<28} {full.mean():8.2f} s wall per view (target < 1.5 s)")
            visib = visible_fraction(model, truth.part_poses, truth.mask, T_world_cam, K)
            gt = {p for p, v in visib.items() if v >= cfg.min_visible}
            m = match(model, scene.targets, {p: truth.part_poses[p] for p in visib})
            errs = np.array([(np.rad2deg(m[p][1]), m[p][2] * 1e3) for p in gt if p in m]).reshape(-1, 2)
            ok = (errs[:, 0] <= cfg.correct_deg) & (errs[:, 1] <= cfg.correct_mm)
            print(f"accuracy after {VIEWS} views (buffer on): {len(gt)} parts >= 50% visible, {len(errs)} targets matched, "
                  f"{ok.sum()} correct; median te {np.median(errs[:, 1]):.2f} mm, median re {np.median(errs[:, 0]):.2f} deg")
        finally:
            cell.close()


if __name__ == "__main__":
    main()
