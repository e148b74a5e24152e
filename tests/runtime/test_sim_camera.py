"""The simulated D435i: rendered depth against an independent ray cast, the raw-depth model,
and a stereo matcher recovering depth from the speckled IR pair."""

from __future__ import annotations

import cv2
import numpy as np
import pybullet as pb
import pytest
import trimesh
from omegaconf import OmegaConf

from pickalo.runtime.cell import Camera, Frame, pose_from_recipe
from pickalo.runtime.collision import cell_geometry
from pickalo.runtime.geometry import axis_angle, inverse, transform
from pickalo.runtime.sim.camera import SimCamera
from pickalo.runtime.sim.cell import SimCell
from pickalo.runtime.sim.depth import raw_depth, specular_angle
from pickalo.runtime.sim.world import pose_of
from sim_helpers import kinematics

H, W = 240, 320
K = np.array([[300.0, 0, (W - 1) / 2], [0, 300.0, (H - 1) / 2], [0, 0, 1]])


@pytest.fixture(scope="module")
def cell(recipe, part_a):
    c = SimCell(recipe, part_a, seed=2, parts=40)
    c.robot.reset_joints(np.array(recipe.robot.scan))
    yield c
    c.close()


def test_frame_streams_and_separate_ground_truth(cell, recipe):
    cam = cell.camera
    assert isinstance(cam, Camera)
    frame = cam.capture()
    h, w = recipe.camera.height, recipe.camera.width
    assert frame.rgb.shape == (h, w, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth.shape == (h, w) and frame.depth.dtype == np.float32
    assert frame.ir_left.shape == frame.ir_right.shape == (h, w) and frame.ir_left.dtype == np.uint8
    assert set(vars(frame)) == {"rgb", "depth", "ir_left", "ir_right", "stamp"}  # nothing the real sensor lacks
    truth = cell.truth()
    # The camera is where the robot carries it: flange pose (physics) through the hand-eye,
    # and the same as the kinematics' FK of the arm's joints (pinocchio, the same URDF).
    np.testing.assert_allclose(truth.T_world_cam, cell.robot.flange_pose() @ cam.T_flange_cam, atol=1e-9)
    np.testing.assert_allclose(truth.T_world_cam, kinematics(cell).fk(cell.robot.joints(), "cam"), atol=1e-5)
    ids = set(np.unique(truth.mask)) - {0}
    assert ids and ids <= set(truth.part_poses) and len(ids) >= 30  # seen from above, most parts show


def test_clean_depth_matches_an_independent_ray_cast(cell, recipe, part_a):
    """Rendered clean depth and mask vs trimesh's ray cast of the cell boxes (from the cell
    recipe, as the planner builds them) and of the parts at the poses pybullet reports."""
    cell.camera.capture()
    truth = cell.truth()
    boxes = cell_geometry(recipe.cell)[0]
    meshes, labels = [], []
    for b in boxes:
        meshes.append(trimesh.creation.box(extents=b.extents, transform=b.T_world_box))
        labels.append(0)
    T_obj_com = transform(t=part_a.mesh.center_mass)
    for pid, body in cell.world.parts.items():
        T = pose_of(*pb.getBasePositionAndOrientation(body, physicsClientId=cell.world.client)) @ inverse(T_obj_com)
        meshes.append(part_a.mesh.copy().apply_transform(T))
        labels.append(pid)
    scene = trimesh.util.concatenate(meshes)
    owner = np.concatenate([np.full(len(m.faces), lab) for m, lab in zip(meshes, labels)])
    i = cell.camera.intrinsics
    v, u = np.mgrid[2 : i.height : 7, 3 : i.width : 7]
    d_cam = np.stack([(u.ravel() - i.cx) / i.fx, (v.ravel() - i.cy) / i.fy, np.ones(u.size)], axis=1)
    Tc = truth.T_world_cam
    dirs = d_cam @ Tc[:3, :3].T
    locs, ray, tri = trimesh.ray.ray_pyembree.RayMeshIntersector(scene).intersects_location(
        np.broadcast_to(Tc[:3, 3], dirs.shape), dirs, multiple_hits=False)
    z_gt = np.zeros(u.size)
    id_gt = np.zeros(u.size, int)
    z_gt[ray] = (locs - Tc[:3, 3]) @ Tc[:3, 2]
    id_gt[ray] = owner[tri]
    z = truth.depth[v.ravel(), u.ravel()]
    ids = truth.mask[v.ravel(), u.ravel()]
    assert (z_gt > 0).all()  # the whole view is cell or parts
    err = np.abs(z - z_gt)
    assert np.mean(err < 5e-4) > 0.995, f"only {np.mean(err < 5e-4):.3f} of pixels within 0.5 mm"
    assert np.mean(ids == id_gt) > 0.995
    assert np.mean(ids > 0) > 0.1  # and the check covered parts, not only the bin floor


def test_a_frame_after_parts_moved_equals_a_fresh_render(recipe, part_a):
    """The ray-casting scene kept across frames: moved, removed and lifted parts render as if new."""
    c = SimCell(recipe, part_a, seed=4, parts=40)
    try:
        c.robot.reset_joints(np.array(recipe.robot.scan))
        c.camera.capture()  # builds the scene
        w = c.world
        top = max(w.parts, key=lambda p: w.part_pose(p)[2, 3])
        w.place(top, w.bin.T_world_bin @ transform(axis_angle([1, 0, 0], 0.7), (0.02, 0.03, 0.25)))  # up, toward the camera
        others = [p for p in sorted(w.parts) if p != top]
        w.remove(others[0])
        w.place(others[1], w.bin.T_world_bin @ transform(t=(-0.1, 0.05, 0.2)))
        kept = c.camera.render(c.truth().T_world_cam)[1]
        fresh = SimCamera(w, c.robot, recipe.camera, pose_from_recipe(recipe.robot.T_flange_cam), recipe.cell)
        new = fresh.render(c.truth().T_world_cam)[1]
        assert np.array_equal(kept.mask, new.mask)
        np.testing.assert_allclose(kept.depth, new.depth, atol=1e-5)
        assert (kept.mask == top).sum() > 500  # the lifted part is in view, in front of the others
    finally:
        c.close()


# -- the raw depth model, on scenes whose answer is known ------------------------------------
def _plane(z: float, tilt: float = 0.0):
    """Clean depth z everywhere, and normals turned `tilt` from each pixel's view direction."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    back = -rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    n = back @ axis_angle([0, 1, 0], tilt).T
    return np.full((H, W), z, np.float32), n.astype(np.float32)


def _raw(depth, normals, metal=None, unmatched=None, seed=0, **over):
    cfg = OmegaConf.merge(OmegaConf.load("recipes/camera/d435i.yaml").depth, over)
    metal = np.zeros(depth.shape, bool) if metal is None else metal
    unmatched = np.zeros(depth.shape, bool) if unmatched is None else unmatched
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    points = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1) * depth[..., None]
    spec = specular_angle(normals, points, np.array([0.025, 0, 0]))  # the emitter 25 mm beside the imager
    return raw_depth(depth, normals, metal, unmatched, spec, K, 0.05, cfg, np.random.default_rng(seed))


def test_raw_depth_noise_grows_with_z_squared():
    cfg = OmegaConf.load("recipes/camera/d435i.yaml").depth
    sd = {}
    for z in (0.5, 1.0):
        d, n = _plane(z)
        raw = _raw(d, n, unit=1e-6)
        assert np.mean(raw == 0) < 0.01  # a matte plane facing the camera has (almost) no holes
        sd[z] = float(np.std(raw[raw > 0] - d[raw > 0]))
        expected = z * z * cfg.subpixel / (K[0, 0] * 0.05)
        assert 0.75 * expected < sd[z] < 1.25 * expected
    assert 3.2 < sd[1.0] / sd[0.5] < 4.8


def test_raw_depth_holes_at_grazing_angles():
    flat, steep = _plane(0.6, np.radians(30)), _plane(0.6, np.radians(82))
    assert np.mean(_raw(*flat) == 0) < 0.01
    assert np.mean(_raw(*steep) == 0) > 0.95


def test_raw_depth_holes_on_specular_metal_and_noisier_metal():
    d, n = _plane(0.5)
    metal = np.ones_like(d, bool)
    facing = _raw(d, n, metal)  # metal facing the camera (and the emitter beside it) glints: saturated
    assert np.mean(facing == 0) > 0.85
    assert np.mean(_raw(d, n) == 0) < 0.01  # matte, the same surface is fine
    d, n = _plane(0.5, np.radians(40))  # away from the mirror direction: sparse dropouts, more noise
    raw_metal, raw_matte = _raw(d, n, metal, unit=1e-6), _raw(d, n, unit=1e-6)
    assert 0.01 < np.mean(raw_metal == 0) < 0.12
    noise = lambda r: np.std((r - d)[r > 0])  # noqa: E731
    assert noise(raw_metal) > 2 * noise(raw_matte)


def test_raw_depth_at_occlusion_edges_and_stereo_shadows():
    d, n = _plane(0.8)
    d[:, : W // 2] = 0.5  # a step: near on the left, far on the right
    unmatched = np.zeros_like(d, bool)
    unmatched[:, W // 2 : W // 2 + 20] = True  # the far side the near edge hides from the right imager
    raw = _raw(d, n, unmatched=unmatched, flying_probability=0.5)
    band = raw[:, W // 2 - 1 : W // 2 + 1]
    assert np.all((band == 0) | ((band > 0.49) & (band < 0.81)))
    flying = (band > 0.52) & (band < 0.78)
    assert 0.2 < np.mean(flying) and np.mean(band == 0) > 0.2  # some fly between, some are holes
    assert np.all(raw[:, W // 2 + 2 : W // 2 + 20] == 0)  # the stereo shadow
    away = np.r_[0 : W // 2 - 3, W // 2 + 22 : W]
    assert np.mean(raw[:, away] == 0) < 0.01


def test_raw_depth_in_the_bin_misses_metal_more_than_the_floor(cell):
    frame = cell.camera.capture()
    truth = cell.truth()
    i = cell.camera.intrinsics
    v, u = np.mgrid[0 : i.height, 0 : i.width]
    rays = np.stack([(u - i.cx) / i.fx, (v - i.cy) / i.fy, np.ones(u.shape)], -1)
    P = (rays * truth.depth[..., None]) @ truth.T_world_cam[:3, :3].T + truth.T_world_cam[:3, 3]
    near_part = cv2.dilate((truth.mask > 0).astype(np.uint8), np.ones((15, 15), np.uint8)) > 0
    band = u < i.fx * cell.camera.baseline / 0.5  # the left band the right imager cannot see
    floor = (np.abs(P[..., 2] - truth.T_world_bin[2, 3]) < 0.002) & ~near_part & ~band
    part = truth.mask > 0
    holes = frame.depth == 0
    assert floor.sum() > 5000 and holes[floor].mean() < 0.03  # open matte floor: dense depth
    assert holes[part].mean() > 5 * holes[floor].mean()  # metal parts: glints, dropouts, edges
    ok = (frame.depth > 0) & (truth.depth > 0) & ~band
    assert np.median(np.abs(frame.depth[ok] - truth.depth[ok])) < 0.003


# -- stereo from the IR pair -----------------------------------------------------------------
def _sgbm_depth(frame: Frame, fx: float, baseline: float) -> np.ndarray:
    m = cv2.StereoSGBM_create(minDisparity=0, numDisparities=128, blockSize=5, P1=8 * 25, P2=32 * 25,
                              uniquenessRatio=5, speckleWindowSize=50, speckleRange=2)
    disp = m.compute(frame.ir_left, frame.ir_right).astype(np.float32) / 16.0
    return np.where(disp > 0, fx * baseline / np.maximum(disp, 1e-6), 0.0)


@pytest.mark.parametrize("power", [80.0, 0.0])
def test_sgbm_recovers_depth_from_the_speckle_on_a_textureless_floor(recipe, part_a, power):
    over = OmegaConf.merge(recipe, {"camera": {"ir": {"power": power}}})
    empty = SimCell(over, part_a, seed=0, parts=0)
    try:
        T = empty.world.bin.T_world_bin @ transform(axis_angle([1, 0, 0], np.pi), (0.03, -0.02, 0.5))
        frame, truth = empty.camera.render(T)
        i = empty.camera.intrinsics
        z = _sgbm_depth(frame, i.fx, empty.camera.baseline)
        c = (slice(140, 340), slice(220, 420))
        gt, est = truth.depth[c], z[c]
        assert np.allclose(gt, 0.5, atol=0.01)
        valid = est > 0
        err = np.abs(est - gt)[valid]
        if power > 0:  # with the emitter on: dense and within a few millimetres
            assert valid.mean() > 0.95 and np.median(err) < 0.002 and np.percentile(err, 90) < 0.005
        else:  # the emitter off: nothing to match on a texture-less floor
            assert valid.mean() < 0.5 or np.median(err) > 0.005
    finally:
        empty.close()
