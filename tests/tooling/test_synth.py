"""Synthetic scenes, detector training and templates, through the real pipeline.

One tiny run (2 scenes x 2 views at 160x120, a few samples, a short training on the
scenes, 42 templates at 64 px) is shared by the tests of this module. Ground truth is
the mesh itself: the tests project it with each view's cam_K and gt pose and compare the
result with what the renderer wrote (masks, depth) and what the stages derived from it.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from pickalo.runtime.bundle import load_bundle
from pickalo.runtime.config import compose
from pickalo.runtime.errors import ConfigError
from pickalo.runtime.files import read_json, write_json
from pickalo.runtime.geometry import apply, inverse, transform
from pickalo.runtime.segmenter import MaskRCNNSegmenter
from pickalo.tooling.bundle import write_bundle
from pickalo.tooling.pipeline import run_stages
from pickalo.tooling.render_shard import render_shard

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("synth")]

TINY = [
    "stages=[ingest,synth,train,templates]",
    "profile.synth.scenes=2", "profile.synth.val_scenes=1", "profile.synth.views_per_scene=2",
    "profile.synth.resolution_scale=0.25", "profile.synth.samples=2",
    "synth.fill=[0.04,0.08]", "synth.camera.distance=[0.24,0.28]", "synth.distractors.count=[1,1]",
    "synth.physics.max_time=1.5", "synth.threads_per_worker=1",
    # Overfit the training scene: no augmentation, a small network, a high learning rate.
    "profile.train.iterations=80", "profile.train.batch_size=1", "profile.train.eval_every=1000",
    "train.warmup=10", "train.lr=3e-3", "train.checkpoint_every=40", "train.log_every=5",
    "train.model.fpn_channels=64", "train.model.box_fc=256", "train.model.mask_convs=2",
    "train.augment.flip=0", "train.augment.color_jitter_p=0", "train.augment.blur_p=0",
    "train.augment.noise_p=0", "train.augment.cutout_p=0",
    "profile.templates.size=64", "profile.templates.samples=4",
]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, sample_parts):
    root = tmp_path_factory.mktemp("synth")
    src = sample_parts["part_a"]
    cfg = compose("object", [f"obj={src}", f"work_dir={root / 'work'}", *TINY])
    cfg.name = "part_a"
    results, metas = run_stages(cfg, src, log=lambda *a, **k: None)
    work = root / "work" / "part_a"
    bundle = load_bundle(write_bundle("part_a", src, work, metas, root / "bundles" / "part_a"))
    return {"cfg": cfg, "src": src, "work": work, "bundle": bundle, "results": results, "root": root}


def rasterize(mesh: trimesh.Trimesh, T_cam_obj: np.ndarray, K: np.ndarray, w: int, h: int) -> np.ndarray:
    """The mesh's silhouette: pixel centres inside a projected triangle (the test's own projection)."""
    v = apply(T_cam_obj, mesh.vertices)
    uv = v[:, :2] / v[:, 2:3] * np.diag(K)[:2] + K[:2, 2]
    img = np.zeros((h, w), bool)
    for a, b, c in uv[mesh.faces]:
        lo = np.maximum(np.ceil(np.minimum(np.minimum(a, b), c)), 0).astype(int)
        hi = np.minimum(np.floor(np.maximum(np.maximum(a, b), c)), [w - 1, h - 1]).astype(int)
        if (hi < lo).any():
            continue
        xs, ys = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
        p = np.stack([xs, ys], axis=-1).astype(float)
        e = [np.cross(q1 - q0, p - q0) for q0, q1 in ((a, b), (b, c), (c, a))]
        inside = ((e[0] >= 0) & (e[1] >= 0) & (e[2] >= 0)) | ((e[0] <= 0) & (e[1] <= 0) & (e[2] <= 0))
        img[ys[inside], xs[inside]] = True
    return img


def scenes(work: Path):
    for d in sorted((work / "synth" / "bop" / "train_pbr").iterdir()):
        yield d, read_json(d / "scene_gt.json"), read_json(d / "scene_camera.json"), read_json(d / "scene_gt_info.json")


def test_bop_masks_poses_and_depth_agree(tiny):
    mesh = tiny["bundle"].mesh
    checked = depth_checked = 0
    for d, gt, cam, info in scenes(tiny["work"]):
        assert sorted(gt) == ["0", "1"]
        for im, gts in gt.items():
            K = np.array(cam[im]["cam_K"]).reshape(3, 3)
            depth = cv2.imread(str(d / "depth" / f"{int(im):06d}.png"), cv2.IMREAD_UNCHANGED) * cam[im]["depth_scale"] / 1000.0
            h, w = depth.shape
            assert (w, h) == (160, 120)
            assert len(info[im]) == len(gts) > 0
            for k, g in enumerate(gts):
                T = transform(np.array(g["cam_R_m2c"]).reshape(3, 3), np.array(g["cam_t_m2c"]) / 1000.0)
                full = cv2.imread(str(d / "mask" / f"{int(im):06d}_{k:06d}.png"), cv2.IMREAD_GRAYSCALE) > 0
                visib = cv2.imread(str(d / "mask_visib" / f"{int(im):06d}_{k:06d}.png"), cv2.IMREAD_GRAYSCALE) > 0
                proj = rasterize(mesh, T, K, w, h)
                assert info[im][k]["px_count_visib"] == visib.sum() and info[im][k]["px_count_all"] == full.sum()
                assert not (visib & ~full).any()
                if proj.sum() < 30:
                    continue
                # The full mask is the projected mesh (edges may differ by a pixel).
                iou = (full & proj).sum() / (full | proj).sum()
                assert iou > 0.97, f"scene {d.name} view {im} instance {k}: mask vs projection IoU {iou:.2f}"
                # What the renderer saw as this instance lies inside its projection...
                near = cv2.dilate(proj.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
                assert (visib & ~near).sum() == 0
                checked += 1
                # ... and its depth, back-projected with cam_K and moved by the gt pose, is on the mesh.
                core = cv2.erode(visib.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
                vs, us = np.nonzero(core & (depth > 0))
                if len(us) < 10:
                    continue
                z = depth[vs, us]
                pts = np.column_stack([(us - K[0, 2]) / K[0, 0] * z, (vs - K[1, 2]) / K[1, 1] * z, z])
                dist = np.abs(trimesh.proximity.signed_distance(mesh, apply(inverse(T), pts[:200])))
                assert np.median(dist) < 1e-3 and np.percentile(dist, 90) < 3e-3, f"depth off the mesh by {np.median(dist)} m"
                depth_checked += 1
    assert checked >= 4 and depth_checked >= 4


def test_coco_files_load_in_pycocotools(tiny):
    from pycocotools.coco import COCO

    synth = tiny["work"] / "synth"
    for split, n_images in (("train", 2), ("val", 2)):
        coco = COCO(str(synth / f"coco_{split}.json"))
        assert len(coco.getImgIds()) == n_images
        ann_ids = coco.getAnnIds()
        assert ann_ids
        ann = coco.loadAnns(ann_ids[0])[0]
        img = coco.loadImgs(ann["image_id"])[0]
        scene = synth / "bop" / Path(img["file_name"]).parent.parent
        # The annotation is the visible mask of one gt instance of that image.
        visib = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) > 0
                 for p in sorted((scene / "mask_visib").glob(f"{img['im_id']:06d}_*.png"))]
        decoded = coco.annToMask(ann).astype(bool)
        assert any((decoded == v).all() for v in visib)
        assert (synth / "bop" / img["file_name"]).is_file()


def test_finished_shards_are_reused_and_a_crash_touches_no_other(tiny, tmp_path):
    synth_meta = read_json(tiny["work"] / "synth" / "_stage.json")
    cache = Path(read_json(tiny["work"] / "synth" / "synth.json")["shard_cache"])
    # The stage's files are hard links of the cached shards: nothing re-rendered, nothing copied.
    rgb = tiny["work"] / "synth" / "bop" / "train_pbr" / "000000" / "rgb" / "000000.png"
    assert os.path.samefile(rgb, cache / "000000" / "rgb" / "000000.png")
    before = {p: p.stat().st_mtime_ns for p in cache.rglob("*.png")}
    assert render_shard(cache / "job.json", 0) == "cached"
    # A job whose renderer fails every attempt leaves nothing behind and leaves the rest intact.
    job = read_json(cache / "job.json")
    bad = tmp_path / "cache"
    shutil.copytree(cache / "000000", bad / "000000")
    write_json(bad / "job.json", {**job, "mesh": str(tmp_path / "missing.ply"), "retries": 1})
    assert render_shard(bad / "job.json", 5) == "failed"
    assert sorted(p.name for p in bad.iterdir()) == ["000000", "job.json", "logs"]
    assert (bad / "logs" / "000005.log").read_text().count("== scene 5, attempt") == 2
    assert {p: p.stat().st_mtime_ns for p in cache.rglob("*.png")} == before
    assert synth_meta["files"]


def test_views_are_aimed_at_the_heaps_top(tiny, tmp_path):
    """A camera straight over the bin centre at distance d sits d over the heap's top (the 0.9 quantile of the
    parts' highest points, from the written gt poses), not over the floor, as the runtime's follow_heap views do."""
    job = read_json(Path(read_json(tiny["work"] / "synth" / "synth.json")["shard_cache"]) / "job.json")
    synth = job["synth"]
    synth["camera"].update(distance=[0.3, 0.3], elevation_deg=[90, 90], target_jitter=0.0)
    synth.update(fill=[0.6, 0.6], views_per_scene=1, distractors={**synth["distractors"], "count": [0, 0]})
    write_json(tmp_path / "job.json", job)
    assert render_shard(tmp_path / "job.json", 3) == "rendered"
    d = tmp_path / "000003"
    gt, cam = read_json(d / "scene_gt.json")["0"], read_json(d / "scene_camera.json")["0"]
    T_world_cam = inverse(transform(np.array(cam["cam_R_w2c"]).reshape(3, 3), np.array(cam["cam_t_w2c"]) / 1000.0))
    tops = [apply(T_world_cam @ transform(np.array(g["cam_R_m2c"]).reshape(3, 3), np.array(g["cam_t_m2c"]) / 1000.0),
                  tiny["bundle"].mesh.vertices)[:, 2].max() for g in gt]
    top, floor = np.quantile(tops, 0.9), synth["bin"]["floor"]
    assert len(gt) >= 5 and top > floor + 0.01  # aimed at the floor, the camera would sit > 1 cm lower
    assert T_world_cam[2, 3] == pytest.approx(top + 0.3, abs=1e-3)


@pytest.mark.parametrize("q", [1.5, -0.1, "top"])
def test_an_aim_quantile_outside_0_1_is_refused_before_rendering(tiny, tmp_path, q):
    cfg = compose("object", [f"obj={tiny['src']}", f"work_dir={tmp_path}", *TINY, f"synth.camera.aim_quantile={q}"])
    cfg.name = "part_a"
    with pytest.raises(ConfigError, match="aim_quantile"):
        run_stages(cfg, tiny["src"], log=lambda *a, **k: None)
    assert not list(tmp_path.rglob("job.json"))


def test_training_lowers_the_loss_and_overfits_its_images(tiny):
    history = read_json(tiny["work"] / "train" / "history.json")["train"]
    first, last = history[0]["loss"], np.mean([r["loss"] for r in history[-3:]])
    assert last < 0.5 * first, f"loss {first:.3f} -> {last:.3f}"
    # The runtime Segmenter, loaded from the bundle, finds the training image's instances.
    seg = MaskRCNNSegmenter.from_bundle(tiny["bundle"], score_threshold=0.5)
    synth = tiny["work"] / "synth"
    coco = read_json(synth / "coco_train.json")
    ious = []
    from pycocotools import mask as mask_utils

    for img in coco["images"]:
        rgb = cv2.cvtColor(cv2.imread(str(synth / "bop" / img["file_name"])), cv2.COLOR_BGR2RGB)
        found = seg.segment(rgb)
        for a in coco["annotations"]:
            if a["image_id"] != img["id"] or a["iscrowd"] or a["area"] < 40:
                continue
            gt = mask_utils.decode(a["segmentation"]).astype(bool)
            best = max(((m & gt).sum() / (m | gt).sum() for m in found.masks), default=0.0)
            ious.append(best)
    assert len(ious) >= 3
    assert np.median(ious) > 0.7, f"median best mask IoU on the training images {np.median(ious):.2f}"
    metrics = tiny["bundle"].json("detector/metrics.json")
    assert {"segm_AP", "segm_AP50", "bbox_AP50"} <= set(metrics) and 0.0 <= metrics["segm_AP50"] <= 1.0


def test_training_resumes_from_its_checkpoint(tiny):
    ckpt = next((tiny["work"] / ".train-ckpt").iterdir())
    import torch

    state = torch.load(ckpt / "last.pt", map_location="cpu", weights_only=True)
    assert state["iteration"] == 80
    # A rerun of the finished training resumes at its last iteration: no step is repeated.
    cfg = tiny["cfg"].copy()
    cfg.force = "train"
    cfg.stages = ["ingest", "synth", "train"]
    run_stages(cfg, tiny["src"], log=lambda *a, **k: None)
    h = read_json(tiny["work"] / "train" / "history.json")["train"]
    assert [r["iteration"] for r in h] == list(range(5, 81, 5))


def test_templates_lie_on_the_mesh_and_match_its_projection(tiny):
    b = tiny["bundle"]
    mesh = b.mesh
    cams = b.json("templates/cameras.json")
    assert len(cams["views"]) == 42 and cams["width"] == cams["height"] == 64
    K = np.array(cams["K"])
    for view in cams["views"]:
        i = view["id"]
        xyz = np.load(b.path(f"templates/xyz_{i}.npy"), allow_pickle=False)
        mask = cv2.imread(str(b.path(f"templates/mask_{i}.png")), cv2.IMREAD_GRAYSCALE) == 255
        assert xyz.shape == (64, 64, 3) and xyz.dtype == np.float32 and cv2.imread(str(b.path(f"templates/rgb_{i}.png"))).shape == (64, 64, 3)
        pts = xyz[mask]
        assert len(pts) > 50 and not xyz[~mask].any()
        dist = np.abs(trimesh.proximity.signed_distance(mesh, pts[:: max(1, len(pts) // 150)]))
        assert dist.max() < 1e-3, f"view {i}: template xyz {dist.max() * 1e3:.2f} mm off the mesh"
        proj = rasterize(mesh, np.array(view["T_cam_obj"]), K, 64, 64)
        iou = (mask & proj).sum() / (mask | proj).sum()
        assert iou > 0.9, f"view {i}: template mask vs projection IoU {iou:.2f}"
        assert np.allclose(np.array(view["T_cam_obj"]) @ np.array(view["T_obj_cam"]), np.eye(4), atol=1e-9)
