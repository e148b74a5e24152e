"""Instance segmentation: the `Segmenter` seam and its `maskrcnn` implementation.

The paper replaces SAM-6D's (slow) SAM segmentation by a Mask R-CNN trained on synthetic
images of the part. The network is torchvision's Mask R-CNN on a ResNet-FPN backbone with
GroupNorm throughout (it trains from scratch: no pretrained weights are reachable), built
from the JSON config stored next to its weights in the bundle's `detector/`. The runtime
needs only the bundle: no training code, no Blender.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from pickalo.runtime.errors import BundleError, InputError

DETECTOR_DIR = "detector"
WEIGHTS = f"{DETECTOR_DIR}/model.safetensors"
CONFIG = f"{DETECTOR_DIR}/config.json"
METRICS = f"{DETECTOR_DIR}/metrics.json"


@dataclass
class Instances:
    """Instances found in one image: masks (N, H, W) bool, scores (N,), boxes (N, 4) xyxy pixels."""

    masks: np.ndarray
    scores: np.ndarray
    boxes: np.ndarray

    def __len__(self) -> int:
        return len(self.scores)


class Segmenter(Protocol):
    def segment(self, rgb: np.ndarray) -> Instances:
        """Instances of the part in an (H, W, 3) uint8 RGB image, best score first."""
        ...


def build_maskrcnn(cfg: dict[str, Any]):
    """The Mask R-CNN described by a detector config (architecture and input size only)."""
    from torch import nn
    from torchvision.models import resnet
    from torchvision.models.detection.anchor_utils import AnchorGenerator
    from torchvision.models.detection.backbone_utils import BackboneWithFPN
    from torchvision.models.detection.faster_rcnn import FastRCNNConvFCHead, FastRCNNPredictor
    from torchvision.models.detection.mask_rcnn import MaskRCNN, MaskRCNNHeads, MaskRCNNPredictor
    from torchvision.models.detection.rpn import RPNHead
    from torchvision.ops.feature_pyramid_network import LastLevelMaxPool

    groups = int(cfg["gn_groups"])

    def norm(channels: int) -> nn.Module:
        return nn.GroupNorm(min(groups, channels), channels)

    depth = str(cfg["backbone"])
    if depth not in {"resnet18", "resnet34", "resnet50", "resnet101"}:
        raise BundleError(f"detector config names backbone {depth!r}; expected resnet18/34/50/101")
    body = getattr(resnet, depth)(weights=None, norm_layer=norm)
    c = int(cfg["fpn_channels"])
    widths = [64, 128, 256, 512] if depth in {"resnet18", "resnet34"} else [256, 512, 1024, 2048]
    backbone = BackboneWithFPN(
        body, {f"layer{i}": str(i - 1) for i in range(1, 5)}, widths, c, extra_blocks=LastLevelMaxPool(), norm_layer=norm
    )
    anchors = AnchorGenerator(tuple((int(s),) for s in cfg["anchor_sizes"]), (tuple(cfg["aspect_ratios"]),) * len(cfg["anchor_sizes"]))
    rep = int(cfg["box_fc"])
    model = MaskRCNN(
        backbone,
        min_size=int(cfg["min_size"]),
        max_size=int(cfg["max_size"]),
        image_mean=[0.485, 0.456, 0.406],
        image_std=[0.229, 0.224, 0.225],
        rpn_anchor_generator=anchors,
        rpn_head=RPNHead(c, anchors.num_anchors_per_location()[0], conv_depth=int(cfg["rpn_convs"])),
        rpn_pre_nms_top_n_train=int(cfg["rpn_pre_nms_top_n_train"]),
        rpn_post_nms_top_n_train=int(cfg["rpn_post_nms_top_n_train"]),
        rpn_pre_nms_top_n_test=int(cfg["rpn_pre_nms_top_n_test"]),
        rpn_post_nms_top_n_test=int(cfg["rpn_post_nms_top_n_test"]),
        box_head=FastRCNNConvFCHead((c, 7, 7), [c] * int(cfg["box_convs"]), [rep], norm_layer=norm),
        box_predictor=FastRCNNPredictor(rep, int(cfg["num_classes"])),
        box_batch_size_per_image=int(cfg["box_batch_size_per_image"]),
        box_detections_per_img=int(cfg["detections_per_img"]),
        box_score_thresh=float(cfg["score_floor"]),
        mask_head=MaskRCNNHeads(c, [c] * int(cfg["mask_convs"]), 1, norm_layer=norm),
        mask_predictor=MaskRCNNPredictor(c, c, int(cfg["num_classes"])),
    )
    return model


class MaskRCNNSegmenter:
    """The `maskrcnn` Segmenter: a bundle's trained detector, on the CPU or a GPU."""

    name = "maskrcnn"

    def __init__(self, model, cfg: dict[str, Any], score_threshold: float, device: str) -> None:
        self.model, self.cfg, self.score_threshold, self.device = model, cfg, score_threshold, device
        # Detections below the threshold are dropped before the mask head, not after it: the training's
        # score_floor (0.05, for the AP) sends ~150 boxes a view through the mask head and the pasting, ~60 pass.
        # The same detections come out: only a higher-scoring box suppresses one in the NMS.
        model.roi_heads.score_thresh = max(float(model.roi_heads.score_thresh), float(score_threshold))

    @classmethod
    def from_files(cls, weights: Path, config: dict[str, Any], score_threshold: float | None = None,
                   device: str | None = None, proposals: int | None = None) -> MaskRCNNSegmenter:
        """`proposals`: the region proposals kept per view (before the RPN's NMS on each level and after it; None: the
        config's rpn_*_top_n_test). They change no weight: a full heap's ~150 parts need more than training's views."""
        import torch
        from safetensors.torch import load_file

        device = device or ("cuda" if torch.cuda.is_available() else "cpu")
        if proposals is not None:
            config = {**config, "rpn_pre_nms_top_n_test": int(proposals), "rpn_post_nms_top_n_test": int(proposals)}
        model = build_maskrcnn(config)
        state = load_file(str(weights))
        try:
            model.load_state_dict(state, strict=True)
        except RuntimeError as e:  # missing, unexpected or mis-shaped tensors
            first = str(e).strip().splitlines()[1:2] or [str(e)[:200]]
            raise BundleError(
                f"detector weights {weights} do not fit its config.json ({first[0].strip()}); rebuild the bundle"
            ) from e
        model.eval().to(device)
        thr = float(config["score_threshold"] if score_threshold is None else score_threshold)
        return cls(model, config, thr, device)

    @classmethod
    def from_bundle(cls, bundle, score_threshold: float | None = None, device: str | None = None,
                    proposals: int | None = None) -> MaskRCNNSegmenter:
        return cls.from_files(bundle.path(WEIGHTS), bundle.json(CONFIG), score_threshold, device, proposals)

    def segment(self, rgb: np.ndarray) -> Instances:
        import torch

        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise InputError(f"segment() needs an (H, W, 3) uint8 RGB image, got {rgb.dtype} {rgb.shape}")
        x = torch.from_numpy(rgb).permute(2, 0, 1).float().div(255.0).to(self.device)
        with torch.inference_mode():
            out = self.model([x])[0]
        keep = out["scores"] >= self.score_threshold
        masks = (out["masks"][keep, 0] > float(self.cfg["mask_threshold"])).cpu().numpy()
        return Instances(masks=masks, scores=out["scores"][keep].cpu().numpy(), boxes=out["boxes"][keep].cpu().numpy())
