"""Pose Rejection Filter: drop poses whose centre lies in front of the surface the camera saw, or that put the part
inside the static cell.

With z_mean the mean valid depth inside the instance mask and (u_c, v_c) the centre of the
mask's bounding box, t_BB = z_mean K^-1 [u_c, v_c, 1]^T is the observed surface's mean
position. The part's centroid lies behind its visible surface, so a pose whose centroid
t_obj is nearer to the camera than t_BB has been fitted to the rear surface (seen in clutter,
when the lateral faces of neighbours pass for the target's own).

The paper prints the test as "reject if ||t_BB|| < ||t_obj||", which would reject every
correct pose (centroid behind the surface) and keep exactly the failures its text describes
("the estimated pose ... closer to the camera than the observed depth map"). We implement the
explained intent: reject if ||t_obj|| < ||t_BB|| - margin, the margin (recipe) absorbing depth
noise and parts whose visible surface runs deeper than their centroid.

Our addition: a pose that puts the part's points more than `static_depth` inside a bin wall, the floor, the table or
the tray is no part. A mask on a patch of the bin's wall gives a pose fitted to it, seen alike from every view, so the
pose buffer validates it; with 1000 region proposals a view, such phantoms were 6 of part B's first 7 empty grasps.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pickalo.runtime.geometry import F64, apply
from pickalo.runtime.render import pixel_rays
from pickalo.runtime.scene import StaticBox
from pickalo.runtime.symmetric import centre


def observed_centre(mask: NDArray[np.bool_], depth: NDArray[np.float32], K: F64) -> F64 | None:
    """t_BB of the paper (camera frame), or None if the mask holds no valid depth."""
    z = depth[mask]
    z = z[z > 0]
    if len(z) == 0:
        return None
    v, u = np.nonzero(mask)
    uc, vc = 0.5 * (u.min() + u.max()), 0.5 * (v.min() + v.max())
    return float(z.mean()) * pixel_rays(K, [[uc, vc]])[0]


@dataclass(frozen=True)
class Verdict:
    keep: bool
    t_obj: float  # ||t_obj||, m
    t_bb: float  # ||t_BB||, m (nan without depth)


def check(T_cam_obj: F64, centroid: F64, mask: NDArray[np.bool_], depth: NDArray[np.float32], K: F64, cfg: Any) -> Verdict:
    """The filter's decision for one pose; a mask without depth cannot refute the pose."""
    t_obj = float(np.linalg.norm(centre(T_cam_obj, centroid)))
    t_bb = observed_centre(mask, depth, K)
    if t_bb is None or not cfg.enabled:
        return Verdict(True, t_obj, float("nan") if t_bb is None else float(np.linalg.norm(t_bb)))
    n_bb = float(np.linalg.norm(t_bb))
    return Verdict(t_obj >= n_bb - cfg.margin, t_obj, n_bb)


def penetration(T_world_obj: F64, points: F64, static: Sequence[StaticBox]) -> float:
    """m: how deep the deepest of the part's `points` (object frame) lies inside a static box, the part at T_world_obj
    (0: in none)."""
    world = apply(T_world_obj, points)
    return max((float(-box.excess(world).max(axis=1).min(initial=0.0)) for box in static), default=0.0)


def in_static(T_world_obj: F64, points: F64, static: Sequence[StaticBox], cfg: Any) -> bool:
    """Whether the filter drops a pose for putting the part more than cfg.static_depth inside the static cell."""
    return bool(cfg.enabled) and penetration(T_world_obj, points, static) > float(cfg.static_depth)
