"""The Pose Rejection Filter keeps true poses and drops poses in front of the seen surface."""

from __future__ import annotations

import numpy as np
import pytest
import synthetic_bin as sb

from pickalo.runtime.geometry import inverse, transform
from pickalo.runtime.rejection import check, in_static, observed_centre, penetration
from pickalo.runtime.scene import StaticBox
from pickalo.runtime.symmetric import centre


@pytest.fixture(scope="module")
def bin_view():
    model = sb.sample_model("part_c")
    rng = np.random.default_rng(21)
    scene = sb.Scene(model.mesh, sb.drop_pile(model.mesh, 18, rng))
    return model, scene, sb.render_view(scene, sb.view_poses(1, rng)[0], rng)


def test_true_poses_pass_and_poses_moved_in_front_of_the_surface_fail(bin_view):
    model, scene, v = bin_view
    cfg = sb.perception_cfg().rejection
    ids = [i for i in range(len(scene.poses)) if v.visib[i] >= 0.3]
    assert len(ids) >= 8
    for i in ids:
        T = inverse(v.T_world_cam) @ scene.poses[i]
        mask = v.mask(i)
        keep = check(T, model.centroid, mask, v.depth, v.K, cfg)
        assert keep.keep, f"true pose of part {i} rejected: ||t_obj|| {keep.t_obj:.4f} < ||t_BB|| {keep.t_bb:.4f}"
        # the same part moved along its viewing ray until its centroid is 1 cm nearer
        # than the observed surface: what a fit to the rear surface looks like
        c = centre(T, model.centroid)
        shift = (np.linalg.norm(c) - (keep.t_bb - 0.01)) * c / np.linalg.norm(c)
        moved = transform(t=-shift) @ T
        bad = check(moved, model.centroid, mask, v.depth, v.K, cfg)
        assert not bad.keep and bad.t_obj < bad.t_bb - cfg.margin


def test_t_bb_is_the_mean_depth_through_the_box_centre():
    K = sb.K_RGB
    depth = np.zeros((480, 640), np.float32)
    mask = np.zeros((480, 640), bool)
    mask[100:201, 300:341] = True  # box centre (320, 150)
    depth[100:201, 300:341] = 0.5
    depth[100:150, 300:341] = 0.0  # missing depth is not averaged in
    depth[150:201, 300:320] = 0.4
    t = observed_centre(mask, depth, K)
    z = depth[mask & (depth > 0)].mean()
    assert t == pytest.approx(z * np.array([0.0, (150 - 240) / 615.0, 1.0]))
    assert observed_centre(mask, np.zeros_like(depth), K) is None


def test_the_paper_printed_inequality_would_invert_the_decision(bin_view):
    """||t_BB|| < ||t_obj|| holds for the true poses: the printed rule would reject them all."""
    model, scene, v = bin_view
    cfg = sb.perception_cfg().rejection
    i = int(np.argmax(v.visib))
    T = inverse(v.T_world_cam) @ scene.poses[i]
    r = check(T, model.centroid, v.mask(i), v.depth, v.K, cfg)
    assert r.keep and r.t_bb < r.t_obj


def test_disabled_filter_keeps_everything(bin_view):
    model, scene, v = bin_view
    cfg = sb.perception_cfg("perception.rejection.enabled=false").rejection
    i = int(np.argmax(v.visib))
    T = transform(t=[0, 0, -0.1]) @ inverse(v.T_world_cam) @ scene.poses[i]
    assert check(T, model.centroid, v.mask(i), v.depth, v.K, cfg).keep


def test_a_pose_that_puts_the_part_inside_the_static_cell_is_rejected():
    """A part against a wall's inner face (x = 0.294 m), then 2 and 6 mm into it: its penetration is that depth, and
    the filter drops it past rejection.static_depth (4 mm), only while the filter is enabled."""
    from types import SimpleNamespace

    model = sb.sample_model("part_c")
    cfg = sb.perception_cfg().rejection
    assert cfg.static_depth == 0.004
    wall = StaticBox("bin_wall_x+", (0.012, 0.4, 0.2), transform(t=(0.3, 0.0, 0.1)))
    V = np.asarray(model.mesh.vertices)
    for inside, dropped in ((0.0, False), (0.002, False), (0.006, True)):
        T = transform(t=(0.294 - V[:, 0].max() + inside, 0.0, 0.1))
        assert penetration(T, V, [wall]) == pytest.approx(inside, abs=1e-9)
        assert in_static(T, V, [wall], cfg) is dropped
    assert not in_static(T, V, [wall], SimpleNamespace(enabled=False, static_depth=0.004))
    assert penetration(transform(t=(0.0, 0.0, 0.1)), V, [wall]) == 0.0
