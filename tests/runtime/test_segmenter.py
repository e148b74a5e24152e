"""The `maskrcnn` Segmenter round-trips a bundle's detector (weights, config) exactly."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from pickalo.runtime.bundle import load_bundle
from pickalo.runtime.config import compose, to_plain
from pickalo.runtime.errors import BundleError, ConfigError, InputError
from pickalo.runtime.pick.build import detection_threshold, proposal_count
from pickalo.runtime.files import write_json
from pickalo.runtime.segmenter import MaskRCNNSegmenter, Segmenter, build_maskrcnn
from pickalo.tooling.bundle import write_bundle


def detector_config(**extra) -> dict:
    cfg = to_plain(compose("object", []).train.model)
    return {**cfg, "num_classes": 2, "min_size": 96, "max_size": 128, "image_size": [128, 96], **extra}


def make_bundle(tmp_path, model, cfg, source):
    det = tmp_path / "work" / "train" / "bundle" / "detector"
    det.mkdir(parents=True)
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(det / "model.safetensors"))
    write_json(det / "config.json", cfg)
    write_json(det / "metrics.json", {"segm_AP": 0.0, "segm_AP50": 0.0, "bbox_AP50": 0.0})
    stages = {"train": {"key": "k", "config_hash": "c", "code_version": "v"}}
    return load_bundle(write_bundle("part", source, tmp_path / "work", stages, tmp_path / "bundle"))


def test_segmenter_round_trips_a_bundle(tmp_path, sample_parts):
    cfg = detector_config(score_floor=0.0, score_threshold=0.0)
    torch.manual_seed(3)
    model = build_maskrcnn(cfg).eval()
    with torch.no_grad():  # a bias that makes the untrained net detect something
        model.roi_heads.box_predictor.cls_score.bias.copy_(torch.tensor([-4.0, 4.0]))
    bundle = make_bundle(tmp_path, model, cfg, sample_parts["part_a"])
    seg: Segmenter = MaskRCNNSegmenter.from_bundle(bundle, device="cpu")
    rgb = np.random.default_rng(0).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    got = seg.segment(rgb)
    with torch.inference_mode():
        want = model([torch.from_numpy(rgb).permute(2, 0, 1).float() / 255.0])[0]
    assert len(got) == len(want["scores"]) > 0
    np.testing.assert_allclose(got.scores, want["scores"].numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(got.boxes, want["boxes"].numpy(), rtol=1e-5, atol=1e-4)
    assert got.masks.shape == (len(got), 96, 128) and got.masks.dtype == bool
    assert (got.masks == (want["masks"][:, 0] > 0.5).numpy()).all()
    # A larger image is resized to the trained size and the instances mapped back to it.
    big = seg.segment(np.zeros((192, 256, 3), np.uint8))
    assert big.masks.shape[1:] == (192, 256)


def test_segmenter_refuses_weights_that_do_not_fit_the_config(tmp_path, sample_parts):
    cfg = detector_config()
    model = build_maskrcnn(cfg)
    bundle = make_bundle(tmp_path, model, {**cfg, "fpn_channels": 64}, sample_parts["part_a"])
    with pytest.raises(BundleError, match="do not fit"):
        MaskRCNNSegmenter.from_bundle(bundle, device="cpu")


def test_segmenter_refuses_a_bad_image(tmp_path, sample_parts):
    cfg = detector_config()
    seg = MaskRCNNSegmenter.from_bundle(make_bundle(tmp_path, build_maskrcnn(cfg), cfg, sample_parts["part_a"]), device="cpu")
    with pytest.raises(InputError, match="uint8 RGB"):
        seg.segment(np.zeros((96, 128), np.float32))


def test_the_run_recipe_sets_the_detection_threshold(tmp_path, sample_parts):
    """perceive.score_threshold keeps exactly the bundle detector's detections that score at least that (null: the
    bundle's own threshold); a value outside (0, 1] or no number is refused."""
    cfg = detector_config(score_floor=0.0, score_threshold=0.0)
    torch.manual_seed(3)
    model = build_maskrcnn(cfg).eval()
    with torch.no_grad():
        model.roi_heads.box_predictor.cls_score.bias.copy_(torch.tensor([-4.0, 4.0]))
    bundle = make_bundle(tmp_path, model, cfg, sample_parts["part_a"])
    rgb = np.random.default_rng(0).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    every = MaskRCNNSegmenter.from_bundle(bundle, detection_threshold(None), "cpu").segment(rgb).scores
    t = float(np.median(every))
    kept = MaskRCNNSegmenter.from_bundle(bundle, detection_threshold(t), "cpu").segment(rgb).scores
    assert 0 < len(kept) < len(every)
    np.testing.assert_allclose(np.sort(kept), np.sort(every[every >= t]), rtol=1e-5)
    for bad in (0.0, 1.5, "high"):
        with pytest.raises(ConfigError, match="score_threshold"):
            detection_threshold(bad)


def test_the_run_recipe_sets_the_region_proposals(tmp_path, sample_parts):
    """perceive.proposals caps the region proposals a view gets (so its detections: one class, at most one a
    proposal); null keeps the bundle config's. A count that is not a whole number >= 1 is refused."""
    cfg = detector_config(score_floor=0.0, score_threshold=0.0)
    torch.manual_seed(3)
    model = build_maskrcnn(cfg).eval()
    with torch.no_grad():  # every proposal becomes a detection
        model.roi_heads.box_predictor.cls_score.bias.copy_(torch.tensor([-8.0, 8.0]))
    bundle = make_bundle(tmp_path, model, cfg, sample_parts["part_a"])
    rgb = np.random.default_rng(0).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    default = MaskRCNNSegmenter.from_bundle(bundle, None, "cpu", proposal_count(None)).segment(rgb)
    few = MaskRCNNSegmenter.from_bundle(bundle, None, "cpu", proposal_count(4)).segment(rgb)
    assert 0 < len(few) <= 4 < len(default)
    for bad in (0, -3, 2.5, "many", True):
        with pytest.raises(ConfigError, match="proposals"):
            proposal_count(bad)
