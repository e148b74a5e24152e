"""Synth stage: photorealistic bin scenes of the part in BOP format, plus COCO annotations.

Each scene is an independent shard (render_scene.py, run through the Hydra launcher in
render_shard.py). Finished shards live in a cache beside the stage,
`work/<object>/.synth-shards/<key>/`, keyed by everything that decides a scene's pixels
(renderer code, scene recipe, mesh, seed) but not by the scene count: a crash mid-stage
keeps every finished shard, and asking for more scenes renders only the new ones. The
stage then assembles (hard links, no copies) the BOP dataset

    bop/camera.json, bop/models/obj_000001.ply (mm), bop/models/models_info.json
    bop/train_pbr/<scene>/{rgb,depth,mask,mask_visib}/, scene_gt.json, scene_camera.json,
                          scene_gt_info.json, scene_gt_coco.json
    coco_train.json, coco_val.json   (file names relative to bop/; the last scenes are val)

and a contact sheet of images with their masks (bundle `inspection/synth_samples.png`).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import trimesh

from pickalo.runtime.config import config_hash, to_plain
from pickalo.runtime.errors import ConfigError, StageError
from pickalo.runtime.files import read_json, sha256_file, write_json
from pickalo.tooling import blender, bop_gt, render_scene
from pickalo.tooling.render_shard import is_done, shard_dir
from pickalo.tooling.stage import StageContext, code_version

NEEDS = ("ingest",)
CONFIG = ("synth", "seed")
CODE = ("pickalo.tooling.render_scene", "pickalo.tooling.render_shard", "pickalo.tooling.bop_gt", "pickalo.tooling.blender")
# Recipe keys that decide how many scenes there are and where they run, not their pixels.
NOT_PIXELS = ("scenes", "val_scenes", "launcher", "retries", "threads_per_worker")


def shard_key(cfg: dict[str, Any], mesh_sha: str, seed: int) -> str:
    scene_cfg = {k: v for k, v in cfg.items() if k not in NOT_PIXELS}
    code = [code_version(m) for m in (render_scene, bop_gt, blender)]
    blob = json.dumps({"code": code, "cfg": config_hash(scene_cfg), "mesh": mesh_sha, "seed": seed}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def launch(job_path: Path, scenes: list[int], launcher: dict[str, Any]) -> subprocess.Popen:
    """Start the Hydra multirun that renders `scenes` (one Hydra job each)."""
    opts = {k: v for k, v in launcher.items() if k != "name"}
    cmd = [
        sys.executable, "-m", "pickalo.tooling.render_shard", "--multirun",
        f"job={job_path}", f"scene={','.join(map(str, scenes))}",
        f"hydra/launcher={launcher['name']}", f"hydra.sweep.dir={job_path.parent / 'hydra'}",
        "hydra.job.chdir=False", *(f"hydra.launcher.{k}={v}" for k, v in opts.items()),
    ]
    log = open(job_path.parent / "logs" / "launcher.log", "a")
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)


def render_all(ctx: StageContext, cfg: dict[str, Any], mesh: Path) -> Path:
    """Every scene shard in the cache (rendering the missing ones); returns the cache dir."""
    n = int(cfg["scenes"])
    if n < 2 or not 1 <= int(cfg["val_scenes"]) < n:
        raise ConfigError(f"synth.scenes={n}, synth.val_scenes={cfg['val_scenes']}: need 1 <= val_scenes < scenes")
    q = cfg["camera"]["aim_quantile"]
    if isinstance(q, bool) or not isinstance(q, int | float) or not 0.0 <= q <= 1.0:
        raise ConfigError(f"synth.camera.aim_quantile={q!r}: need a number in [0, 1] (a quantile of the parts' heights)")
    key = shard_key(cfg, sha256_file(mesh), int(ctx.cfg.seed))
    cache = Path(ctx.cfg.work_dir) / ctx.object_name / ".synth-shards" / key
    (cache / "logs").mkdir(parents=True, exist_ok=True)
    job = {"synth": cfg, "mesh": str(mesh.resolve()), "seed": int(ctx.cfg.seed), "object_id": int(cfg["object_id"]),
           "threads": int(cfg["threads_per_worker"]), "retries": int(cfg["retries"])}
    job_path = cache / "job.json"
    write_json(job_path, job)
    todo = [s for s in range(n) if not is_done(cache, s)]
    ctx.log(f"    {n - len(todo)} of {n} scenes cached in {cache}; rendering {len(todo)} "
            f"({cfg['views_per_scene']} views each) with the {cfg['launcher']['name']} launcher")
    if todo:
        for leftover in cache.glob(".*.tmp-*"):  # shards an interrupted run left unfinished
            shutil.rmtree(leftover, ignore_errors=True)
        proc = launch(job_path, todo, cfg["launcher"])

        def finished():
            done: set[int] = set()
            while True:
                now = {s for s in todo if is_done(cache, s)}
                for _ in now - done:
                    yield
                done = now
                if proc.poll() is not None:
                    return
                time.sleep(1.0)

        try:
            for _ in ctx.track(finished(), total=len(todo), what="scenes"):
                pass
        finally:
            if proc.poll() is None:  # interrupted: stop the launcher and its render jobs
                proc.terminate()
                proc.wait()
    failed = [s for s in range(n) if not is_done(cache, s)]
    if failed:
        raise StageError(
            f"{len(failed)} scene(s) failed to render after {cfg['retries']} retries (scenes {failed[:10]}); "
            f"see {cache / 'logs'}; finished scenes are kept, rerun `make object` to retry"
        )
    return cache


def _link_tree(src: Path, dst: Path) -> None:
    """Hard-link every file of src into dst (same file system: no copy, no extra space)."""
    for f in sorted(src.rglob("*")):
        if f.is_file() and f.name != render_scene.SHARD_FILE:
            target = dst / f.relative_to(src)
            target.parent.mkdir(parents=True, exist_ok=True)
            os.link(f, target)


def merge_coco(bop: Path, scenes: list[int]) -> dict[str, Any]:
    """One COCO file for `scenes`, file names relative to `bop/`, ids renumbered."""
    images, annotations, categories = [], [], []
    for s in scenes:
        coco = read_json(bop / "train_pbr" / f"{s:06d}" / "scene_gt_coco.json")
        categories = coco["categories"]
        ids = {}
        for im in coco["images"]:
            ids[im["id"]] = len(images) + 1
            images.append({**im, "id": ids[im["id"]], "file_name": f"train_pbr/{s:06d}/{im['file_name']}",
                           "scene_id": s, "im_id": im["id"]})
        for a in coco["annotations"]:
            annotations.append({**a, "id": len(annotations) + 1, "image_id": ids[a["image_id"]]})
    return {"images": images, "annotations": annotations, "categories": categories}


def contact_sheet(bop: Path, coco: dict[str, Any], path: Path, count: int, cols: int = 4) -> None:
    """Synthetic images with their visible masks overlaid (one colour per instance)."""
    from pycocotools import mask as mask_utils

    by_image: dict[int, list] = {}
    for a in coco["annotations"]:
        by_image.setdefault(a["image_id"], []).append(a)
    picks = coco["images"][:: max(1, len(coco["images"]) // count)][:count]
    rng = np.random.default_rng(0)
    tiles = []
    for im in picks:
        img = cv2.imread(str(bop / im["file_name"]))
        over = img.copy()
        for a in by_image.get(im["id"], []):
            m = mask_utils.decode(a["segmentation"]).astype(bool)
            colour = rng.integers(60, 255, 3)
            over[m] = (0.45 * over[m] + 0.55 * colour).astype(np.uint8)
            contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            cv2.drawContours(over, contours, -1, (255, 255, 255) if not a["iscrowd"] else (0, 0, 255), 1)
        tiles.append(np.hstack([img, over]))
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i : i + cols]) for i in range(0, len(tiles), cols)]
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.vstack(rows))


def write_models(bop: Path, mesh: trimesh.Trimesh, obj_id: int) -> None:
    """The part in BOP's model convention (millimetres) and its models_info entry."""
    models = bop / "models"
    models.mkdir(parents=True)
    mm = mesh.copy()
    mm.apply_scale(1000.0)
    mm.export(models / f"obj_{obj_id:06d}.ply")
    lo, size = mm.bounds[0], mm.extents
    from pickalo.tooling.ingest import diameter_of

    info = {"diameter": diameter_of(mm.vertices), "min_x": lo[0], "min_y": lo[1], "min_z": lo[2],
            "size_x": size[0], "size_y": size[1], "size_z": size[2]}
    write_json(models / "models_info.json", {str(obj_id): {k: float(v) for k, v in info.items()}})


def run(ctx: StageContext) -> None:
    cfg = to_plain(ctx.cfg.synth)
    mesh_path = ctx.input("ingest", "bundle/mesh.ply")
    cache = render_all(ctx, cfg, mesh_path)
    n, n_val = int(cfg["scenes"]), int(cfg["val_scenes"])
    bop = ctx.out / "bop"
    for s in range(n):
        _link_tree(shard_dir(cache, s), bop / "train_pbr" / f"{s:06d}")
    first = read_json(bop / "train_pbr" / "000000" / "scene_camera.json")["0"]
    shard = read_json(shard_dir(cache, 0) / render_scene.SHARD_FILE)
    w, h = shard["resolution"]
    K = np.array(first["cam_K"]).reshape(3, 3)
    write_json(bop / "camera.json", {"cx": K[0, 2], "cy": K[1, 2], "fx": K[0, 0], "fy": K[1, 1],
                                     "depth_scale": first["depth_scale"], "width": w, "height": h})
    write_models(bop, trimesh.load_mesh(mesh_path, process=False), int(cfg["object_id"]))

    train = merge_coco(bop, list(range(n - n_val)))
    val = merge_coco(bop, list(range(n - n_val, n)))
    write_json(ctx.out / "coco_train.json", train)
    write_json(ctx.out / "coco_val.json", val)
    shards = [read_json(shard_dir(cache, s) / render_scene.SHARD_FILE) for s in range(n)]
    frames = sum(s["views"] for s in shards)
    summary = {"scenes": n, "val_scenes": n_val, "images": frames, "resolution": [w, h],
               "annotations": {"train": len(train["annotations"]), "val": len(val["annotations"])},
               "render_seconds_per_frame": round(sum(s["seconds"] for s in shards) / frames, 3),
               "shard_cache": str(cache)}
    write_json(ctx.out / "synth.json", summary)
    contact_sheet(bop, train, ctx.bundle_dir / "inspection" / "synth_samples.png", count=12)
    ctx.log(f"    {frames} images at {w}x{h}, {summary['annotations']['train']} train / "
            f"{summary['annotations']['val']} val instances, {summary['render_seconds_per_frame']} s/frame")
