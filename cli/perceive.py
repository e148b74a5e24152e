"""`pickalo perceive bundle=bundles/<name> out=DIR [views=N] [segmenter=maskrcnn|oracle]
[depth=raw|sgbm|bridgedepth] [buffer=on|off] [parts=N] [seed=S]`: perception on the simulated cell.

A bin of the bundle's part is dropped in the simulated cell and seen from `views` camera
poses over it (the planning recipe's hemisphere cap, farthest-first; the camera is placed
directly, no arm motion). Each view runs the pick loop's perception (depth, segmentation,
poses, rejection filter, pose buffer, scene model). After the last view the scene's
targets are matched to the simulator's ground truth. Written to `out`: poses.png (the
targets' model contours on the last image: green correct, red wrong, yellow unmatched; magenta
outlines: parts at least `min_visible` visible without a target),
scene.glb (targets, static boxes, voxels), errors.csv (one row per visible part) and
summary.json (n_instances, median_te_mm, median_re_deg (symmetry-aware), seconds_per_view, ...).
"""

from __future__ import annotations

import csv
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np

from pickalo.runtime.buffer import PoseBuffer
from pickalo.runtime.bundle import load_bundle
from pickalo.runtime.collision import cell_geometry
from pickalo.runtime.config import compose, to_plain
from pickalo.runtime.depth import make_depth_estimator
from pickalo.runtime.errors import InputError
from pickalo.runtime.files import atomic_dir, write_json
from pickalo.runtime.geometry import F64, inverse
from pickalo.runtime.partmodel import PartModel
from pickalo.runtime.pick.pipeline import Perception, stereo_rig
from pickalo.runtime.pose import make_pose_estimator
from pickalo.runtime.render import render_scene
from pickalo.runtime.scene import SceneBuilder
from pickalo.runtime.sim.cell import SimCell
from pickalo.runtime.sim.oracle import OracleSegmenter
from pickalo.runtime.symmetric import centre, pose_error
from pickalo.runtime.viewpoints import cap_directions, look_at

USAGE = "usage: pickalo perceive bundle=bundles/<name> out=DIR [views=N] [segmenter=maskrcnn|oracle] [depth=raw|sgbm] [buffer=on|off]"
SWITCH = {"on": "true", "off": "false", "true": "true", "false": "false"}


def view_poses(cfg: Any, T_world_bin: F64, n: int) -> list[F64]:
    """n camera poses on the viewpoint cap over the bin, each the farthest from those before."""
    v = cfg.planning.viewpoints
    c, x = T_world_bin[:3, 3], T_world_bin[:3, 0]
    cands = [look_at(c + float(v.working_distance) * u, c, x, 0.0) for u in cap_directions(int(v.samples), np.deg2rad(v.max_tilt_deg))]
    pos = np.array([T[:3, 3] for T in cands])
    chosen = [0]
    while len(chosen) < min(n, len(cands)):
        d = np.linalg.norm(pos[:, None] - pos[chosen][None], axis=2).min(axis=1)
        chosen.append(int(np.argmax(d)))
    return [cands[i] for i in chosen]


def visible_fraction(model: PartModel, poses: dict[int, F64], mask: np.ndarray, T_world_cam: F64, K: F64) -> dict[int, float]:
    """Visible pixels / pixels the part would cover alone (inside the image), per part id in view."""
    h, w = mask.shape
    ids, counts = np.unique(mask[mask > 0], return_counts=True)
    out = {}
    for pid, vis in zip(ids.tolist(), counts.tolist()):
        T = inverse(T_world_cam) @ poses[pid]
        p = model.mesh.bounding_box.vertices @ T[:3, :3].T + T[:3, 3]
        uv = p[:, :2] / p[:, 2:] * np.diag(K)[:2] + K[:2, 2]
        u0, v0 = np.maximum(np.floor(uv.min(axis=0)).astype(int), 0)
        u1, v1 = np.minimum(np.ceil(uv.max(axis=0)).astype(int) + 1, (w, h))
        vv, uu = np.mgrid[v0:v1, u0:u1]
        d = model.raycaster.depths(T, K, np.stack([uu.ravel(), vv.ravel()], axis=1))[0]
        out[pid] = vis / max(int((d > 0).sum()), 1)
    return out


def match(model: PartModel, targets: list, gt: dict[int, F64]) -> dict[int, tuple[int, float, float]]:
    """GT part id -> (target index, re rad, te m): nearest centroids first, one-to-one, within a radius."""
    if not targets or not gt:
        return {}
    ids = list(gt)
    c_gt = centre(np.stack([gt[i] for i in ids]), model.centroid)
    c_est = centre(np.stack([t.T_world_obj for t in targets]), model.centroid)
    d = np.linalg.norm(c_est[:, None] - c_gt[None], axis=2)
    out, used = {}, set()
    for k in np.argsort(d, axis=None):
        e, g = np.unravel_index(k, d.shape)
        if d[e, g] > model.diameter / 2:
            break
        if e in used or ids[g] in out:
            continue
        used.add(e)
        re, te = pose_error(targets[e].T_world_obj, gt[ids[g]], model.symmetry, model.centroid)
        out[ids[g]] = (int(e), re, te)
    return out


def draw(rgb: np.ndarray, model: PartModel, targets: list, status: list[str], missed: np.ndarray, T_world_cam: F64, K: F64) -> np.ndarray:
    """The targets' model silhouettes' contours on the image; parts without a target in magenta."""
    img = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    contours, _ = cv2.findContours(missed.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(img, contours, -1, (230, 60, 230), 1, cv2.LINE_AA)
    if not targets:
        return img
    h, w = rgb.shape[:2]
    _, index, _ = render_scene([model.mesh] * len(targets), [inverse(T_world_cam) @ t.T_world_obj for t in targets], K, w, h)
    colour = {"correct": (60, 200, 60), "wrong": (40, 40, 230), "unmatched": (0, 210, 230)}
    for i, s in enumerate(status):
        contours, _ = cv2.findContours((index == i).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(img, contours, -1, colour[s], 2, cv2.LINE_AA)
    return img


def run(cfg: Any, log=print) -> dict[str, Any]:
    """Perceive a simulated bin; returns the summary (and writes the outputs to cfg.out)."""
    if not cfg.bundle or not cfg.out:
        raise InputError(f"perceive needs bundle= and out=; {USAGE}")
    if cfg.segmenter not in ("oracle", "maskrcnn"):
        raise InputError(f"segmenter={cfg.segmenter!r}: use maskrcnn (the bundle's detector) or oracle (the simulator's masks)")
    if int(cfg.views) < 1:
        raise InputError(f"views={cfg.views}: at least one view")
    bundle = load_bundle(Path(cfg.bundle))
    model = PartModel.from_bundle(bundle)
    pc = cfg.perception
    current: dict[str, Any] = {}  # the ground truth of the frame being perceived (oracle only)
    if cfg.segmenter == "oracle":
        segmenter = OracleSegmenter(lambda: current["truth"].mask, int(cfg.oracle_min_pixels))
    else:
        from pickalo.runtime.segmenter import MaskRCNNSegmenter

        segmenter = MaskRCNNSegmenter.from_bundle(bundle)
    cell = SimCell(cfg, bundle, seed=cfg.seed, parts=cfg.parts)
    try:
        static, T_world_bin = cell_geometry(cfg.cell)[:2]
        K = cell.camera.intrinsics.K
        perception = Perception(
            make_depth_estimator(pc.depth), segmenter, make_pose_estimator(model, pc.pose, int(cfg.seed)),
            PoseBuffer(model, pc.buffer), SceneBuilder(model, pc.scene), static, stereo_rig(cell.camera), model.centroid,
            SimpleNamespace(rejection=pc.rejection, max_instances=10**6, wall_margin=0.0, ring=pc.instances.ring, busy_distance=0.0),
        )
        log(f"bin of {len(cell.world.part_poses())} x {bundle.name}; {cfg.views} view(s), segmenter={cfg.segmenter}, "
            f"depth={pc.depth.method}, buffer={'on' if pc.buffer.enabled else 'off'}")
        infos, walls = [], []
        for k, T_world_cam in enumerate(view_poses(cfg, T_world_bin, int(cfg.views))):
            frame, current["truth"] = cell.camera.render(T_world_cam)
            t0 = time.perf_counter()
            scene, info = perception.perceive(frame, T_world_cam)
            walls.append(time.perf_counter() - t0)
            infos.append(info)
            log(f"view {k + 1}: {info['instances']} segments, {info['poses']} poses, {info['rejected']} rejected, "
                f"{info['targets']} targets, {info['voxels']} voxels in {walls[-1]:.2f} s")
        truth = current["truth"]
        visib = visible_fraction(model, truth.part_poses, truth.mask, T_world_cam, K)
        gt = {p: truth.part_poses[p] for p, v in visib.items() if v >= cfg.min_visible}
        matched = match(model, scene.targets, {p: truth.part_poses[p] for p in visib})
        ok = lambda re, te: np.rad2deg(re) <= cfg.correct_deg and te * 1000 <= cfg.correct_mm  # noqa: E731
        status = ["unmatched"] * len(scene.targets)
        for e, re, te in matched.values():
            status[e] = "correct" if ok(re, te) else "wrong"
        errs = np.array([(np.rad2deg(matched[p][1]), matched[p][2] * 1000) for p in gt if p in matched]).reshape(-1, 2)
        timing = {k: float(np.mean([i[k] for i in infos])) for k in ("depth_s", "segment_s", "pose_s", "buffer_scene_s")}
        summary = {
            "bundle": bundle.name,
            "settings": {"views": int(cfg.views), "segmenter": cfg.segmenter, "depth": pc.depth.method,
                         "buffer": "on" if pc.buffer.enabled else "off", "parts": len(truth.part_poses), "seed": int(cfg.seed)},
            "n_instances": len(gt),
            "n_targets": len(scene.targets),
            "n_matched": int(len(errs)),
            "n_correct": int(sum(ok(np.deg2rad(r), t / 1000) for r, t in errs)),
            "recall": float(sum(ok(np.deg2rad(r), t / 1000) for r, t in errs) / max(len(gt), 1)),
            "false_targets": status.count("unmatched"),
            "median_te_mm": float(np.median(errs[:, 1])) if len(errs) else None,
            "median_re_deg": float(np.median(errs[:, 0])) if len(errs) else None,
            "mean_te_mm": float(np.mean(errs[:, 1])) if len(errs) else None,
            "mean_re_deg": float(np.mean(errs[:, 0])) if len(errs) else None,
            "seconds_per_view": float(np.mean(walls)),
            "stage_seconds_per_view": timing,
            "voxels": len(scene.voxels),
            "correct_if": {"re_deg": cfg.correct_deg, "te_mm": cfg.correct_mm, "min_visible": cfg.min_visible},
            "recipe": {"perception": to_plain(pc)},
        }
        with atomic_dir(Path(cfg.out)) as out:
            missed = np.isin(truth.mask, [p for p in gt if p not in matched])
            cv2.imwrite(str(out / "poses.png"), draw(frame.rgb, model, scene.targets, status, missed, T_world_cam, K))
            scene.export_glb(out / "scene.glb", model)
            with open(out / "errors.csv", "w", newline="") as f:
                wr = csv.writer(f)
                wr.writerow(["part_id", "visible", "target", "re_deg", "te_mm", "confidence"])
                for p, v in sorted(visib.items(), key=lambda x: -x[1]):
                    m = matched.get(p)
                    wr.writerow([p, f"{v:.3f}"] + ([m[0], f"{np.rad2deg(m[1]):.3f}", f"{m[2] * 1000:.3f}", f"{scene.targets[m[0]].confidence:.3f}"] if m else ["", "", "", ""]))
            write_json(out / "summary.json", summary)
        return summary
    finally:
        cell.close()


def main(args: list[str]) -> int:
    overrides = []
    for a in args:
        key, eq, value = a.partition("=")
        if not eq:
            raise InputError(f"argument {a!r} is not key=value; {USAGE}")
        if key == "buffer":
            if value not in SWITCH:
                raise InputError(f"buffer={value!r}: use on or off")
            value = SWITCH[value]
        overrides.append(f"{key}={value}")
    cfg = compose("perceive", overrides)
    s = run(cfg)
    te, re = s["median_te_mm"], s["median_re_deg"]
    print(f"{s['n_instances']} parts >= {cfg.min_visible:.0%} visible: {s['n_matched']} matched, {s['n_correct']} correct "
          f"(recall {s['recall']:.2f}), median te {te if te is None else round(te, 2)} mm, median re {re if re is None else round(re, 2)} deg; "
          f"{s['seconds_per_view']:.2f} s per view; wrote {cfg.out}")
    return 0
