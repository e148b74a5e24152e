"""Perception on the simulated cell against its ground truth: `pickalo perceive` end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from pickalo.cli.perceive import main as perceive_main
from pickalo.cli.perceive import run
from pickalo.runtime.config import compose
from pickalo.runtime.errors import ConfigError, InputError
from pickalo.runtime.segmenter import Instances
from pickalo.runtime.geometry import axis_angle, inverse, transform
from pickalo.runtime.scene import StaticBox
from pickalo.runtime.sim.camera import Truth
from pickalo.runtime.sim.oracle import OraclePoseEstimator, OracleSegmenter


@pytest.fixture(scope="module")
def bundle_a(bundle_factory, sample_parts):
    return bundle_factory(sample_parts["part_a"], ["stages=[ingest,symmetry]"])


def perceive_cfg(bundle, out, tmp, *extra):
    return compose("perceive", [f"bundle={bundle.root}", f"out={out}", f"cell.cache_dir={tmp / 'sim'}", "parts=25", *extra])


@pytest.mark.slow
def test_perceive_meets_the_accuracy_targets_on_a_simulated_bin(bundle_a, tmp_path):
    """Oracle masks, the simulated D435i's raw depth on metal parts, three views fused."""
    out = tmp_path / "out"
    s = run(perceive_cfg(bundle_a, out, tmp_path, "views=3"), log=lambda *a: None)
    assert {"poses.png", "scene.glb", "summary.json", "errors.csv"} <= {p.name for p in out.iterdir()}
    saved = json.loads((out / "summary.json").read_text())
    for key in ("n_instances", "median_te_mm", "median_re_deg", "seconds_per_view"):
        assert saved[key] == s[key]
    assert s["n_instances"] >= 10 and s["n_correct"] >= 0.5 * s["n_instances"]
    assert s["median_te_mm"] <= 3.0 and s["median_re_deg"] <= 5.0
    assert s["false_targets"] <= 1
    glb = trimesh.load(out / "scene.glb")
    assert sum(n.startswith("target_") for n in glb.graph.nodes_geometry) == s["n_targets"]
    rows = (out / "errors.csv").read_text().splitlines()
    assert rows[0].startswith("part_id,visible") and len(rows) > s["n_instances"]


@pytest.mark.slow
def test_one_view_with_the_buffer_exposes_nothing_and_without_it_everything(bundle_a, tmp_path):
    on = run(perceive_cfg(bundle_a, tmp_path / "on", tmp_path, "views=1"), log=lambda *a: None)
    assert on["n_targets"] == 0  # a track needs two observations
    off = run(perceive_cfg(bundle_a, tmp_path / "off", tmp_path, "views=1", "buffer=false"), log=lambda *a: None)
    assert off["n_targets"] >= 10 and off["settings"]["buffer"] == "off"


def test_oracle_segmenter_returns_the_visible_parts_largest_first():
    label = np.zeros((40, 60), np.int32)
    label[0:10, 0:10] = 3  # 100 px
    label[20:40, 20:60] = 7  # 800 px
    label[15, 15] = 9  # 1 px: below min_pixels
    seg = OracleSegmenter(lambda: label, min_pixels=5)
    inst = seg.segment(np.zeros((40, 60, 3), np.uint8))
    assert isinstance(inst, Instances) and len(inst) == 2 and seg.ids == [7, 3]
    assert inst.masks[0].sum() == 800 and inst.boxes[1].tolist() == [0, 0, 10, 10]
    with pytest.raises(ValueError, match="frame captured last"):
        seg.segment(np.zeros((10, 10, 3), np.uint8))


def test_oracle_poses_are_the_simulators_pose_of_the_part_under_each_mask():
    label = np.zeros((40, 60), np.int32)
    label[0:10, 0:10] = 3
    label[20:40, 20:60] = 7
    poses = {3: transform(axis_angle((0, 0, 1), 0.3), (0.1, 0.2, 0.0)), 7: transform(t=(-0.3, 0.0, 0.05))}
    T_world_cam = transform(axis_angle((1, 0, 0), np.pi), (0.0, 0.0, 0.5))
    truth = Truth(np.zeros((40, 60), np.float32), label, poses, T_world_cam, np.eye(4))
    part_7 = np.zeros((40, 60), bool)
    part_7[18:40, 18:60] = True  # a detector's mask: a little wider than the part (80 % of it is part 7)
    mixed = np.zeros((40, 60), bool)
    mixed[0:10, 0:30] = True  # a third of it part 3: no part covers half of it
    background = np.zeros((40, 60), bool)
    background[12:16, 40:50] = True
    est = OraclePoseEstimator(lambda: truth, min_overlap=0.5).estimate(None, truth.depth, np.eye(3),
                                                                        [background, part_7, mixed, label == 3])
    assert [(e.instance, e.info["part"]) for e in est] == [(1, 7), (3, 3)]
    for e in est:
        np.testing.assert_allclose(T_world_cam @ e.T_cam_obj, poses[e.info["part"]], atol=1e-12)
        assert e.score == 1.0
    with pytest.raises(ValueError, match="captured last"):
        OraclePoseEstimator(lambda: truth, 0.5).estimate(None, truth.depth, np.eye(3), [np.zeros((4, 4), bool)])


def test_perceive_refuses_bad_arguments(tmp_path):
    with pytest.raises(InputError, match="bundle= and out="):
        perceive_main([])
    with pytest.raises(InputError, match="buffer='maybe'"):
        perceive_main(["buffer=maybe"])
    with pytest.raises(InputError, match="not key=value"):
        perceive_main(["bundle"])


def test_the_pose_estimator_gets_the_most_prominent_instances_first():
    """A camera 1 m up looking straight down: side by side, masks over depth 0.5, 0.7 and 0.6 m are parts 0.5, 0.3 and
    0.4 m high. The first stands 0.2 m over the band beside it, the third 0.1 m, the second lies 0.15 m under its
    neighbours; a mask with no depth goes last; the detector's order does not count."""
    from pickalo.runtime.pick.pipeline import prominent_first

    K = np.array([[100.0, 0, 40], [0, 100.0, 30], [0, 0, 1]])
    T_world_cam = np.diag([1.0, -1.0, -1.0, 1.0])
    T_world_cam[2, 3] = 1.0
    depth = np.zeros((60, 80), np.float32)
    masks = np.zeros((4, 60, 80), bool)
    for i, (cols, d) in enumerate(((slice(0, 20), 0.5), (slice(20, 40), 0.7), (slice(40, 60), 0.6), (slice(60, 80), 0.0))):
        masks[i, :, cols] = True
        depth[:, cols] = d
    ring = (0.004, 0.02)
    assert prominent_first(masks, depth, K, T_world_cam, ring).tolist() == [0, 2, 1, 3]
    assert prominent_first(masks[:0], depth, K, T_world_cam, ring).tolist() == []
    # A wall whose face is 1 cm beyond the first mask's median point (x = -0.16 m): that mask after the other two
    # within a 2 cm margin, first within 5 mm; the mask without depth last either way.
    wall = StaticBox("bin_wall_x-", (0.01, 2.0, 2.0), transform(t=(-0.175, 0.0, 0.5)))
    assert prominent_first(masks, depth, K, T_world_cam, ring, walls=[wall], margin=0.02).tolist() == [2, 1, 0, 3]
    assert prominent_first(masks, depth, K, T_world_cam, ring, walls=[wall], margin=0.005).tolist() == [0, 2, 1, 3]


def test_a_part_free_on_the_floor_comes_before_one_sunk_in_the_heap():
    """The floor 1 m under a camera looking down, a heap 0.25 m high on its left half. On the heap: a part on top
    (3 cm over it) and one sunk 1 cm into it; on the floor a part 2 cm high. By height the sunk one would come second
    and the floor part's estimate would be the one a limit of two leaves out; by prominence it comes second."""
    from pickalo.runtime.pick.pipeline import prominent_first

    K = np.array([[400.0, 0, 80], [0, 400.0, 60], [0, 0, 1]])  # 2.5 mm a pixel at 1 m
    T_world_cam = np.diag([1.0, -1.0, -1.0, 1.0])
    T_world_cam[2, 3] = 1.0
    depth = np.full((120, 160), 1.0, np.float32)
    depth[:, :90] = 0.75  # the heap
    masks = np.zeros((3, 120, 160), bool)
    for i, (cols, d) in enumerate(((slice(10, 30), 0.72), (slice(50, 70), 0.76), (slice(115, 135), 0.98))):
        masks[i, 40:80, cols] = True
        depth[40:80, cols] = d
    top, sunk, floor = 0, 1, 2
    assert prominent_first(masks, depth, K, T_world_cam, (0.004, 0.02)).tolist() == [top, floor, sunk]
    heights = [1.0 - d for d in (0.72, 0.76, 0.98)]
    assert np.argsort(heights)[::-1].tolist() == [top, sunk, floor]  # what height alone would give


def test_a_bad_ring_is_refused():
    from pickalo.runtime.pick.pipeline import recipe_ring

    assert recipe_ring([0.004, 0.02]) == (0.004, 0.02)
    for bad in ([0.02, 0.004], [0.01], "ab", [-0.01, 0.02], None):
        with pytest.raises(ConfigError, match="instances.ring"):
            recipe_ring(bad)


def small_perception(bundle_a, masks, estimator, max_instances=5, wall_margin=0.0, static=()):
    """A Perception on an 80x60 camera 1 m over the floor (looking down), with a segmenter that finds `masks`."""
    from types import SimpleNamespace

    from pickalo.runtime.buffer import PoseBuffer
    from pickalo.runtime.depth import StereoRig, make_depth_estimator
    from pickalo.runtime.partmodel import PartModel
    from pickalo.runtime.pick.pipeline import Perception
    from pickalo.runtime.scene import SceneBuilder

    h, w = masks.shape[1:]
    K = np.array([[100.0, 0, 40], [0, 100.0, 30], [0, 0, 1]])

    class Segmenter:
        def segment(self, rgb):
            return Instances(masks, np.linspace(0.9, 0.2, len(masks)), np.zeros((len(masks), 4)))

    p = compose("run").perception
    model = PartModel.from_bundle(bundle_a)
    perception = Perception(make_depth_estimator(p.depth), Segmenter(), estimator, PoseBuffer(model, p.buffer),
                            SceneBuilder(model, p.scene), list(static), StereoRig(K, 0.05, np.eye(4), K, (w, h)), model.centroid,
                            SimpleNamespace(rejection=p.rejection, max_instances=max_instances, wall_margin=wall_margin,
                                            ring=p.instances.ring, busy_distance=0.02))
    T_world_cam = np.diag([1.0, -1.0, -1.0, 1.0])
    T_world_cam[2, 3] = 1.0
    return perception, T_world_cam, p


class FindsNothing:  # a pose estimator that records what it is handed
    def __init__(self):
        self.seen = []

    def estimate(self, rgb, depth, K, masks, priors=()):
        self.seen.append(np.stack(masks) if len(masks) else np.zeros((0,) + depth.shape, bool))
        return []


def test_the_most_prominent_parts_get_the_pose_estimates(bundle_a):
    """perceive.max_instances masks reach the pose estimator, the most prominent first (camera 1 m over the floor: 8
    strips of depth 0.90 .. 0.55 m with the floor between them, each standing its height over it)."""
    from pickalo.runtime.cell import Frame

    h, w = 60, 80
    depth = np.ones((h, w), np.float32)
    masks = np.zeros((8, h, w), bool)
    for i in range(8):
        masks[i, :, 10 * i:10 * i + 6] = True
        depth[:, 10 * i:10 * i + 6] = 0.9 - 0.05 * i  # strip 7 is the highest
    est = FindsNothing()
    perception, T_world_cam, _ = small_perception(bundle_a, masks, est)
    seen = est.seen
    frame = Frame(np.zeros((h, w, 3), np.uint8), depth, np.zeros((h, w), np.uint8), np.zeros((h, w), np.uint8), 0.0)
    _, info = perception.perceive(frame, T_world_cam)
    np.testing.assert_array_equal(seen[0], masks[[7, 6, 5, 4, 3]])
    assert info["estimated"] == 5


def test_perception_drops_a_pose_inside_the_static_cell(bundle_a):
    """Two estimates, one of them fitted 1 cm into a wall (a phantom): the rejection filter drops that one only."""
    from pickalo.runtime.cell import Frame
    from pickalo.runtime.pose import PoseEstimate

    wall = StaticBox("bin_wall_x+", (0.02, 1.0, 1.0), transform(t=(0.3, 0.0, 0.2)))
    V = np.asarray(bundle_a.mesh.vertices)
    poses = [transform(t=(0.29 - V[:, 0].max() + 0.01, 0.0, 0.1)), transform(t=(0.0, 0.0, 0.1))]

    class Two:
        def estimate(self, rgb, depth, K, masks, priors=()):
            return [PoseEstimate(inverse(T_world_cam) @ T, 0.9, i) for i, T in enumerate(poses)]

    h, w = 60, 80
    masks = np.zeros((2, h, w), bool)
    masks[0, :, :40], masks[1, :, 40:] = True, True
    perception, T_world_cam, _ = small_perception(bundle_a, masks, Two(), static=[wall])
    frame = Frame(np.zeros((h, w, 3), np.uint8), np.zeros((h, w), np.float32), np.zeros((h, w), np.uint8),
                  np.zeros((h, w), np.uint8), 0.0)
    _, info = perception.perceive(frame, T_world_cam)
    assert info["poses"] == 2 and info["rejected"] == 1


def test_a_negative_wall_margin_is_refused(bundle_a):
    from pickalo.runtime.errors import ConfigError

    with pytest.raises(ConfigError, match="wall_margin"):
        small_perception(bundle_a, np.zeros((1, 60, 80), bool), FindsNothing(), wall_margin=-0.01)


def test_where_an_approach_was_stopped_stays_occupied_for_stop_memory_s(bundle_a):
    """Points the cell found occupied at t = 10 s are voxels of every scene until scene.stop_memory_s later, seen
    or not (the camera sees nothing here), then gone."""
    from pickalo.runtime.cell import Frame

    perception, T_world_cam, p = small_perception(bundle_a, np.zeros((0, 60, 80), bool), FindsNothing())
    memory = float(p.scene.stop_memory_s)
    assert memory > 0
    g = np.arange(0.0, 0.02, 0.0025)
    blob = np.stack(np.meshgrid(g, g, g), -1).reshape(-1, 3) + [0.1, 0.0, 0.3]
    perception.remember(blob, 10.0)

    def voxels(t):
        frame = Frame(np.zeros((60, 80, 3), np.uint8), np.zeros((60, 80), np.float32), np.zeros((60, 80), np.uint8),
                      np.zeros((60, 80), np.uint8), t)
        return perception.perceive(frame, T_world_cam)[0].voxels

    v = voxels(10.0 + memory / 2)
    assert len(v) and np.all(np.abs(v - blob.mean(axis=0)).max(axis=1) < 0.01 + p.scene.voxel)
    assert len(voxels(10.0 + memory)) == len(v)
    assert len(voxels(10.0 + memory + 0.1)) == 0
    assert len(voxels(10.0)) == 0  # forgotten for good


def test_a_part_the_sensor_gave_little_depth_keeps_its_silhouette_in_the_scene(bundle_a):
    """Two segmented parts, no targets: the one with depth on a tenth of its pixels (shiny) has its holes filled
    (its voxels cover its silhouette), the one with depth on most of its pixels is left as the sensor saw it."""
    from pickalo.runtime.cell import Frame

    h, w = 60, 80
    masks = np.zeros((2, h, w), bool)
    masks[0, 10:50, 5:35] = True
    masks[1, 10:50, 45:75] = True
    rng = np.random.default_rng(0)
    depth = np.zeros((h, w), np.float32)
    depth[masks[0] & (rng.random((h, w)) < 0.1)] = 0.9
    depth[masks[1] & (rng.random((h, w)) < 0.8)] = 0.8
    perception, T_world_cam, p = small_perception(bundle_a, masks, FindsNothing())
    assert (depth[masks[0]] > 0).mean() < p.scene.fill_below <= (depth[masks[1]] > 0).mean()
    perception.builder.cfg.stride, perception.builder.cfg.min_points_per_voxel = 1, 1  # this camera's pixels are 9 mm
    perception.builder.cfg.carry = False  # the same frame twice: the second scene must not keep the first's voxels
    frame = Frame(np.zeros((h, w, 3), np.uint8), depth, np.zeros((h, w), np.uint8), np.zeros((h, w), np.uint8), 0.0)
    scene, _ = perception.perceive(frame, T_world_cam)
    left = scene.voxels[:, 0] < 0  # the camera looks down from x = 0: image column 40 is world x = 0
    perception.builder.cfg.fill_radius = 0
    bare, _ = perception.perceive(frame, T_world_cam)
    bare_left = bare.voxels[:, 0] < 0
    assert left.sum() > 3 * bare_left.sum()
    assert (~left).sum() == (~bare_left).sum()
