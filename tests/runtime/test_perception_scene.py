"""The scene model: voxels hold what neither the targets nor the bin explain; GLB snapshot."""

from __future__ import annotations

import coal
import numpy as np
import pytest
import synthetic_bin as sb
import trimesh
from scipy.spatial import cKDTree

from pickalo.runtime.geometry import apply, transform
from pickalo.runtime.render import SceneCaster, image_pixels, pixel_rays
from pickalo.runtime.scene import Scene, SceneBuilder, StaticBox, Target, View, unique_cells


@pytest.fixture(scope="module")
def world():
    model = sb.sample_model("part_b")
    rng = np.random.default_rng(8)
    poses = sb.drop_pile(model.mesh, 12, rng)
    # an unknown object (no model): a 30 mm ball resting on the floor, away from the parts
    xy = max(((x, y) for x in np.linspace(-0.11, 0.11, 12) for y in np.linspace(-0.07, 0.07, 8)), key=lambda p: min(np.hypot(p[0] - T[0, 3], p[1] - T[1, 3]) for T in poses))
    ball = (trimesh.creation.icosphere(3, 0.015), transform(t=[xy[0], xy[1], 0.015]))
    scene = sb.Scene(model.mesh, poses, distractors=[ball])
    return model, scene, sb.render_view(scene, sb.view_poses(1, rng)[0], rng)


def depth_points(v, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """World points of every stride-th pixel with depth, and those pixels."""
    uv = image_pixels(sb.W, sb.H, stride)
    z = v.depth[uv[:, 1], uv[:, 0]].astype(float)
    ok = z > 0
    pts = apply(v.T_world_cam, pixel_rays(v.K, uv[ok]) * z[ok, None])
    return pts, uv[ok]


def occupied(scene, points: np.ndarray) -> np.ndarray:
    """Which points fall in an occupied voxel of the scene's grid."""
    keys = {tuple(k) for k in np.floor(scene.voxels / scene.voxel_size).astype(int)}
    return np.array([tuple(k) in keys for k in np.floor(points / scene.voxel_size).astype(int)])


def test_voxels_hold_only_the_unknown_object(world, tmp_path):
    model, scene, v = world
    cfg = sb.perception_cfg().scene
    targets = [Target(i, T) for i, T in enumerate(scene.poses)]
    built = SceneBuilder(model, cfg).build(v.depth, v.K, v.T_world_cam, targets, sb.static_boxes())
    assert isinstance(built.octree, coal.OcTree) and built.octree.getResolution() == pytest.approx(cfg.cube)
    assert (built.view.width, built.view.height) == v.depth.shape[::-1] and np.array_equal(built.view.T_world_cam, v.T_world_cam)
    boxes = np.asarray(built.octree.toBoxes())
    assert len(boxes) == len(built.voxels)
    pts, uv = depth_points(v, int(cfg.stride))
    meshes, poses = scene.meshes_and_poses()
    # what each depth pixel sees: parts (0..n-1), the bin and table boxes, then the ball
    _, hit, _ = SceneCaster(meshes, poses).cast(v.T_world_cam, v.K, uv)
    ball = hit == len(meshes) - 1
    inside = occupied(built, pts)
    assert not inside[~ball].any(), f"{inside[~ball].sum()} points of the parts or the bin are in occupied voxels"
    # the unknown object is covered: each of its points has a cube within its voxel
    near = cKDTree(built.voxels).query(pts[ball])[0]
    assert (near < cfg.voxel).mean() > 0.9, "the unknown object must be in the voxels"
    # the cubes sit on the ball's surface, much nearer to it than the voxel grid's cells the points fall in
    _, T_ball = scene.distractors[0]
    d = np.abs(np.linalg.norm(built.voxels - T_ball[:3, 3], axis=1) - 0.015)
    cells = (np.unique(np.floor(pts[ball] / cfg.voxel), axis=0) + 0.5) * cfg.voxel
    d_cells = np.abs(np.linalg.norm(cells - T_ball[:3, 3], axis=1) - 0.015)
    assert d.max() < cfg.cube * 1.5 and np.median(d) < 0.6 * np.median(d_cells), (np.median(d), np.median(d_cells))


def test_voxels_reach_behind_a_seen_surface_along_the_rays(world):
    """With `behind`, the ball's voxels go on into it along the camera rays (its seen cap is solid that deep),
    and no farther: none lies deeper under the surface than `behind` and a voxel."""
    from omegaconf import OmegaConf

    model, scene, v = world
    targets = [Target(i, T) for i, T in enumerate(scene.poses)]
    flat = sb.perception_cfg().scene
    deep = OmegaConf.merge(flat, {"behind": 0.01})
    built = {c.behind: SceneBuilder(model, c).build(v.depth, v.K, v.T_world_cam, targets, sb.static_boxes()) for c in (flat, deep)}
    _, T_ball = scene.distractors[0]
    under = {b: 0.015 - np.linalg.norm(s.voxels - T_ball[:3, 3], axis=1) for b, s in built.items()}  # depth under the surface
    assert len(built[0.01].voxels) > 1.5 * len(built[0.0].voxels)
    assert under[0.0].max() < 1.5 * flat.cube and under[0.01].max() > 0.008
    assert under[0.01].max() < 0.01 + 1.5 * flat.cube
    assert occupied(built[0.01], built[0.0].voxels).all()  # the surface voxels stay


def test_without_unknown_objects_there_are_no_voxels(world):
    model, scene, v = world
    cfg = sb.perception_cfg().scene
    empty = sb.Scene(model.mesh, scene.poses)
    v2 = sb.render_view(empty, v.T_world_cam, np.random.default_rng(1))
    built = SceneBuilder(model, cfg).build(v2.depth, v2.K, v2.T_world_cam, [Target(i, T) for i, T in enumerate(scene.poses)], sb.static_boxes())
    assert len(built.voxels) == 0 and built.octree is None


def test_a_missing_target_becomes_voxels(world):
    model, scene, v = world
    cfg = sb.perception_cfg().scene
    visible = int(np.argmax(v.visib))
    targets = [Target(i, T) for i, T in enumerate(scene.poses) if i != visible]
    built = SceneBuilder(model, cfg).build(v.depth, v.K, v.T_world_cam, targets, sb.static_boxes())
    c = scene.poses[visible][:3, 3] + scene.poses[visible][:3, :3] @ model.centroid
    assert (np.linalg.norm(built.voxels - c, axis=1) < model.diameter / 2 + cfg.voxel).sum() > 20


def test_the_last_views_voxels_are_carried_where_this_view_cannot_see_them(world):
    """The ball's voxels from one view, offered to a second view from elsewhere: kept where a plate hides the ball from
    it, or where it has no depth; dropped where it sees the ball (its own voxels hold it) or sees through the ball's
    place (the ball taken away), near a part picked since (`away`), and where a target now explains them."""
    model, scene, v = world
    cfg = sb.perception_cfg().scene
    builder = SceneBuilder(model, cfg)
    targets, static = [Target(i, T) for i, T in enumerate(scene.poses)], sb.static_boxes()
    ball = builder.measure(v.depth, v.K, v.T_world_cam, targets, static)
    assert len(ball) > 20
    other = sb.view_poses(3, np.random.default_rng(4))[1]
    assert np.linalg.norm(other[:3, 3] - v.T_world_cam[:3, 3]) > 0.05
    _, T_ball = scene.distractors[0]
    plate = (trimesh.creation.box((0.12, 0.12, 0.004)), transform(t=T_ball[:3, 3] + [0.0, 0.0, 0.045]))
    hidden = sb.render_view(sb.Scene(model.mesh, scene.poses, distractors=[scene.distractors[0], plate]), other, np.random.default_rng(2))
    none = np.zeros(0)
    kept = builder.carried(ball, hidden.depth, hidden.K, other, targets, static, none, 0.06)
    assert len(kept) > 0.9 * len(ball)
    blind = builder.carried(ball, np.zeros_like(hidden.depth), hidden.K, other, targets, static, none, 0.06)
    assert len(blind) == len(ball)  # no depth there: nothing shows them gone
    seen = sb.render_view(scene, other, np.random.default_rng(2))
    assert len(builder.carried(ball, seen.depth, seen.K, other, targets, static, none, 0.06)) < 0.1 * len(ball)
    gone = sb.render_view(sb.Scene(model.mesh, scene.poses), other, np.random.default_rng(2))
    assert len(builder.carried(ball, gone.depth, gone.K, other, targets, static, none, 0.06)) < 0.1 * len(ball)
    assert len(builder.carried(ball, hidden.depth, hidden.K, other, targets, static, T_ball[:3, 3], 0.06)) == 0
    there = Target(len(targets), T_ball @ transform(t=-model.centroid))  # a part where the ball sits now explains some
    assert len(builder.carried(ball, hidden.depth, hidden.K, other, [*targets, there], static, none, 0.06)) < len(kept)


def test_a_seen_part_without_depth_is_filled_from_its_own_few_depth_pixels(world):
    """A part left out of the targets whose depth came back on a tenth of its pixels (shiny metal): its
    silhouette's holes are filled from its own depth, so its voxels come back to what the whole depth gave; the
    holes outside it stay holes, and fill_radius 0 turns it off."""
    from omegaconf import OmegaConf

    from pickalo.runtime.scene import fill_within

    model, scene, v = world
    cfg = sb.perception_cfg().scene
    assert int(cfg.fill_radius) > 0
    part = int(np.argmax(v.visib))
    targets = [Target(i, T) for i, T in enumerate(scene.poses) if i != part]
    seen = v.index == part
    rng = np.random.default_rng(3)
    shiny = v.depth.copy()
    shiny[seen & (rng.random(seen.shape) < 0.9)] = 0.0
    c = scene.poses[part][:3, 3] + scene.poses[part][:3, :3] @ model.centroid

    def near(depth, fill, c_=cfg):
        s = SceneBuilder(model, c_).build(depth, v.K, v.T_world_cam, targets, sb.static_boxes(), fill)
        return int((np.linalg.norm(s.voxels - c, axis=1) < model.diameter / 2 + cfg.voxel).sum())

    whole, holed, filled = near(v.depth, None), near(shiny, None), near(shiny, seen)
    assert holed < 0.6 * whole and filled > 0.75 * whole, (whole, holed, filled)
    assert near(shiny, seen, OmegaConf.merge(cfg, {"fill_radius": 0})) == holed
    out = fill_within(shiny, seen, int(cfg.fill_radius))
    np.testing.assert_array_equal(out[~seen], shiny[~seen])  # nothing outside the silhouette changes
    assert (out[seen] > 0).mean() > 0.99
    lo, hi = v.depth[seen & (v.depth > 0)].min(), v.depth[seen].max()
    assert lo - 1e-6 <= out[seen].min() and out[seen].max() <= hi + 1e-6  # filled from the part's own depths


def test_a_mask_over_two_parts_counts_as_the_target_only_where_its_pose_explains_it(world):
    """A segmenter's mask that merged the target with another part: on_target keeps the target's pixels, even
    with its fused pose 3 mm off, and leaves the other part's to the scene (its voxels)."""
    model, scene, v = world
    cfg = sb.perception_cfg().scene
    a, b = np.argsort(-v.visib)[:2]
    both = (v.index == a) | (v.index == b)
    off = scene.poses[a] @ transform(t=(0.003, 0.0, 0.0))
    own = SceneBuilder(model, cfg).on_target(v.depth, v.K, v.T_world_cam, off, both)
    has = v.depth > 0
    assert own[(v.index == a) & has].mean() > 0.95
    assert own[(v.index == b) & has].mean() < 0.15
    assert own[both & ~has].all() and not own[~both].any()  # no depth: nothing to tell, the mask's


def test_glb_snapshot_holds_the_three_layers(world, tmp_path):
    model, scene, v = world
    cfg = sb.perception_cfg().scene
    targets = [Target(i, T) for i, T in enumerate(scene.poses)]
    built = SceneBuilder(model, cfg).build(v.depth, v.K, v.T_world_cam, targets, sb.static_boxes())
    path = tmp_path / "scene.glb"
    built.export_glb(path, model)
    loaded = trimesh.load(path)
    names = set(loaded.graph.nodes_geometry)
    assert {f"target_{i}" for i in range(len(targets))} <= names
    assert "static_floor" in names and "voxels" in names
    assert not list(tmp_path.glob("*.tmp"))


@pytest.mark.parametrize("key, value", [("behind", -0.01), ("carry", "nope"), ("carry_free_space", 0.0), ("fill_radius", -1), ("own_tolerance", 0.001), ("stop_memory_s", -1.0),
                                        ("fill_below", 1.5), ("cube", 0.0), ("cube", 0.01),
                                        ("hole_radius", -1), ("hole_quantile", 1.5)])
def test_an_out_of_range_scene_setting_is_refused(world, key, value):
    from omegaconf import OmegaConf

    from pickalo.runtime.errors import ConfigError

    with pytest.raises(ConfigError, match=f"scene.{key}"):
        SceneBuilder(world[0], OmegaConf.merge(sb.perception_cfg().scene, {key: value}))


def test_a_saved_scene_loads_as_it_was(tmp_path):
    static = [StaticBox("floor", (1.0, 1.0, 0.01), transform(t=(0, 0, -0.005)))]
    targets = [Target(7, transform(t=(0.1, 0.0, 0.02)), 0.8), Target(9, transform(t=(-0.1, 0.05, 0.03)), 1.0)]
    voxels = np.array([[0.0, 0.0, 0.01], [0.005, 0.0, 0.01]])
    Scene(targets, static, voxels, 0.005).save(tmp_path / "s.npz", q_start=np.arange(6.0))
    scene, extra = Scene.load(tmp_path / "s.npz", static)
    assert [t.id for t in scene.targets] == [7, 9] and [t.confidence for t in scene.targets] == [0.8, 1.0]
    assert all(np.array_equal(a.T_world_obj, b.T_world_obj) for a, b in zip(scene.targets, targets))
    assert np.array_equal(scene.voxels, voxels) and scene.voxel_size == 0.005 and scene.octree is not None
    assert np.array_equal(extra["q_start"], np.arange(6.0)) and scene.static == static
    assert scene.view is None
    view = View(transform(t=(0.0, 0.0, 0.5)), np.array([[615.0, 0, 319.5], [0, 615.0, 239.5], [0, 0, 1]]), 640, 480)
    Scene(targets, static, voxels, 0.005, None, view).save(tmp_path / "v.npz", q_start=np.arange(6.0))
    again, _ = Scene.load(tmp_path / "v.npz", static)
    assert np.array_equal(again.view.T_world_cam, view.T_world_cam) and np.array_equal(again.view.K, view.K)
    assert (again.view.width, again.view.height) == (640, 480) and again.view.depth is None
    depth = np.random.default_rng(1).uniform(0.3, 0.6, (480, 640)).astype(np.float32)
    depth[:10] = 0.0
    seen = View.of(view.T_world_cam, view.K, depth, 3)
    assert seen.depth.shape == (160, 214) and (seen.width, seen.height, seen.stride) == (640, 480, 3)
    Scene(targets, static, voxels, 0.005, None, seen).save(tmp_path / "d.npz")
    again, _ = Scene.load(tmp_path / "d.npz", static)
    assert again.view.stride == 3 and again.view.depth.dtype == np.float32
    assert np.abs(again.view.depth - depth[::3, ::3]).max() <= 3e-4 and (again.view.depth[:4] == 0).all()  # half floats


def test_a_view_tells_how_far_behind_what_it_saw_a_point_lies():
    """A camera at the origin looking along +z, 100 x 80 px, f 100 px, kept every 2nd pixel; it saw a wall at 2 m and a
    hole (no depth) in its image's top left quarter."""
    K = np.array([[100.0, 0.0, 49.5], [0.0, 100.0, 39.5], [0.0, 0.0, 1.0]])
    depth = np.full((80, 100), 2.0, np.float32)
    depth[:40, :50] = 0.0
    view = View.of(np.eye(4), K, depth, 2)
    pts = np.array([[0.1, 0.1, 1.5], [0.1, 0.1, 2.5], [-0.1, -0.1, 2.5], [0.6, 0.1, 1.0], [0.1, 0.1, -1.0]])
    gap, uv = view.behind(np.eye(4), pts)
    assert np.allclose(gap[:2], [-0.5, 0.5]) and np.isnan(gap[2:]).all()  # in front, behind; a hole, out of the image, behind the camera
    # (0.1, 0.1) at z 1.5 is pixel (56.2, 46.2): the nearest kept pixel (56, 46); out of the image (-1, -1)
    assert uv[0].tolist() == [56, 46] and uv[3].tolist() == [-1, -1] and uv[4].tolist() == [-1, -1]
    assert view.depth_at(uv).tolist() == [2.0, 2.0, 0.0, 0.0, 0.0]
    moved = View.of(transform(t=(0.0, 0.0, -0.5)), K, depth, 2)  # 0.5 m further back: the same points 0.5 m deeper
    assert np.allclose(moved.behind(np.eye(4), pts[:2])[0], [0.0, 1.0])
    frame = transform(t=(0.0, 0.0, 0.5))  # points given in a frame 0.5 m out: 0.5 m deeper too
    assert np.allclose(view.behind(frame, pts[:2])[0], [0.0, 1.0])
    assert np.isnan(View(np.eye(4), K, 100, 80).behind(np.eye(4), pts)[0]).all()  # no depth kept: nothing known
    odd = View.of(np.eye(4), K, depth[:79, :99], 2)  # 99 x 79 px kept every 2nd: the last row and column are pixels 98, 78
    corner = np.array([[(98.4 - 49.5) / 100, (78.4 - 39.5) / 100, 1.0]])  # pixel (98.4, 78.4): kept pixel (98, 78)
    gap, uv = odd.behind(np.eye(4), corner)
    assert np.allclose(gap, [-1.0]) and uv.tolist() == [[98, 78]]


def test_a_wide_hole_on_no_target_is_filled_in_the_view_at_its_rings_near_depth(world):
    """A 120 x 90 px floor at 0.5 m with a block (0.45 m) on it whose face returned no depth but a rim (a shiny part
    face-on to the emitter that no mask holds): the view gets the hole at the ring's quantile depth, and a point 2 cm
    under the block's face lies behind it. A 1 px seam stays a hole; so do holes on a target's own pixels, and every
    hole with hole_radius 0."""
    from omegaconf import OmegaConf

    from pickalo.runtime.scene import fill_holes

    depth = np.full((90, 120), 0.5, np.float32)
    depth[30:60, 40:80] = 0.45
    depth[33:57, 43:77] = 0.0  # the face: 24 x 34 px without depth, its 3 px rim kept
    depth[:, 100] = 0.0  # a seam
    keep = np.zeros(depth.shape, bool)
    out = fill_holes(depth, keep, 2, 0.25)
    ring = depth[31:59, 41:79]
    assert np.allclose(out[34:56, 44:76], np.quantile(ring[ring > 0], 0.25))  # its corners aside (what the disk leaves)
    assert np.isclose(out[45, 60], 0.45) and (out[33:57, 43:77] == 0).sum() <= 4 * 3  # the ring is mostly the rim
    assert (out[:, 100] == 0).all() and np.array_equal(out[depth > 0], depth[depth > 0])
    assert np.array_equal(fill_holes(depth, keep, 0, 0.25), depth)
    keep[33:57, 43:77] = True  # a target's own pixels: its surface explains them
    assert np.array_equal(fill_holes(depth, keep, 2, 0.25), depth)
    K = np.array([[100.0, 0.0, 59.5], [0.0, 100.0, 44.5], [0.0, 0.0, 1.0]])
    cfg = OmegaConf.merge(sb.perception_cfg().scene, {"stride": 1})
    builder = SceneBuilder(world[0], cfg)
    under = np.array([[0.0, 0.0, 0.47]])  # 2 cm under the face, pixel (59.5, 44.5)
    assert np.isnan(View.of(np.eye(4), K, depth, 1).behind(np.eye(4), under)[0]).all()  # unfilled: not known
    assert np.isclose(builder.view(np.eye(4), K, depth).behind(np.eye(4), under)[0][0], 0.02, atol=1e-3)
    assert np.isnan(builder.view(np.eye(4), K, depth, keep).behind(np.eye(4), under)[0]).all()
    off = SceneBuilder(world[0], OmegaConf.merge(cfg, {"hole_radius": 0})).view(np.eye(4), K, depth)
    assert np.isnan(off.behind(np.eye(4), under)[0]).all()


def test_unique_cells_equals_numpys_row_unique():
    """The voxel grid's unique cells (one int key a cell) are np.unique(axis=0)'s rows, in its order: negative
    cells, repeats, one cell and none included."""
    rng = np.random.default_rng(4)
    for n in (0, 1, 7, 5000):
        cells = rng.integers(-400, 400, (n, 3))
        cells = np.concatenate([cells, cells[: n // 2]])
        got = unique_cells(cells)
        want = np.unique(cells, axis=0) if len(cells) else cells
        assert got.dtype == np.int64 and got.shape == want.shape
        np.testing.assert_array_equal(got, want)
