"""Oracles: the simulator's ground truth in place of a perception step. Simulation only.

For ablations that take one step out, and for testing the others apart from it:

- the `oracle` Segmenter reads the instance label image of the frame being segmented (e.g.
  `lambda: cell.truth().mask`), which a real cell does not have;
- the `oracle` PoseEstimator gives, for each mask (the oracle's or the detector's), the
  simulator's pose of the part that covers most of it: what success grasping, planning and
  the physics allow with exact poses.

Both read the truth of the last capture: the pick loop never captures while a job on another
frame is in flight.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from pickalo.runtime.geometry import F64, inverse
from pickalo.runtime.pose import Mask, PoseEstimate
from pickalo.runtime.segmenter import Instances
from pickalo.runtime.sim.camera import Truth


class OracleSegmenter:
    """Visible parts with at least `min_pixels` pixels, largest first (score 1)."""

    name = "oracle"

    def __init__(self, labels: Callable[[], NDArray[np.int32]], min_pixels: int) -> None:
        """`labels()`: the (H, W) part id image (0: no part) of the frame about to be segmented."""
        self.labels, self.min_pixels = labels, int(min_pixels)
        self.ids: list[int] = []  # part id of each mask of the last segment() call

    def segment(self, rgb: np.ndarray) -> Instances:
        label = self.labels()
        if label.shape != rgb.shape[:2]:
            raise ValueError(f"the oracle's mask {label.shape} is not of the image {rgb.shape[:2]}: segment the frame captured last")
        ids, counts = np.unique(label[label > 0], return_counts=True)
        order = np.argsort(-counts)
        self.ids = [int(i) for i, c in zip(ids[order], counts[order]) if c >= self.min_pixels]
        masks = np.stack([label == i for i in self.ids]) if self.ids else np.zeros((0, *label.shape), bool)
        boxes = np.array([[u.min(), v.min(), u.max() + 1, v.max() + 1] for v, u in (np.nonzero(m) for m in masks)], float).reshape(-1, 4)
        return Instances(masks=masks, scores=np.ones(len(masks)), boxes=boxes)


class OraclePoseEstimator:
    """The simulator's pose of the part under each mask; a mask that no part covers `min_overlap` of (a false
    detection, or two parts) gets none, as a pose estimator's low score would drop it."""

    name = "oracle"

    def __init__(self, truth: Callable[[], Truth], min_overlap: float) -> None:
        self.truth, self.min_overlap = truth, float(min_overlap)

    def estimate(self, rgb: NDArray[np.uint8] | None, depth: NDArray[np.float32], K: F64, masks: Sequence[Mask],
                 priors: Sequence[F64] = ()) -> list[PoseEstimate]:
        """The truth under each mask (`priors` change nothing: it is exact already)."""
        t = self.truth()
        T_cam_world = inverse(t.T_world_cam)
        out = []
        for i, m in enumerate(masks):
            if m.shape != t.mask.shape:
                raise ValueError(f"mask {i} is {m.shape}, the oracle's labels {t.mask.shape}: estimate the frame captured last")
            ids, counts = np.unique(t.mask[m & (t.mask > 0)], return_counts=True)
            if len(ids) and counts.max() >= self.min_overlap * m.sum():
                part = int(ids[np.argmax(counts)])
                out.append(PoseEstimate(T_cam_world @ t.part_poses[part], 1.0, i, {"part": part}))
        return out
