"""Grasp ranking: S(g) reproduces hand-computed values; only the top fraction is tried."""

from __future__ import annotations

import math

import numpy as np
import pytest
from omegaconf import OmegaConf

from pickalo.runtime.geometry import axis_angle, transform
from pickalo.runtime.grasp_planning import Candidates, Targets, Weights, ranked, ranked_chunks, utility, utility_terms
from pickalo.runtime.gripper import FLIP
from pickalo.runtime.symmetry import SymmetryGroup

from planning_cell import CYLINDER, cylinder_grasps, make_cell, recipes
from planning_cell import scene as make_scene


def frame(z, x) -> np.ndarray:
    """A TCP rotation from its approach (z) and closing (x) axes."""
    z, x = np.asarray(z, float), np.asarray(x, float)
    return transform(np.column_stack([x, np.cross(z, x), z]))


# Four grasps in the object frame and the terms a person computes for an upright part:
# S_align = (1 + z_ee . (0, 0, -1)) / 2, S_yaw = (1 + x_ee . x_bin) / 2 with x_bin = world x.
GRASPS = [frame((0, 0, -1), (1, 0, 0)),   # straight down, closing along the bin axis: align 1, yaw 1
          frame((0, 0, -1), (0, 1, 0)),   # straight down, closing across it: align 1, yaw 1/2
          frame((1, 0, 0), (0, 1, 0)),    # horizontal: align 1/2, yaw 1/2
          frame((0, 0, 1), (-1, 0, 0))]   # from below, closing against the axis: align 0, yaw 0
ALIGN_UPRIGHT = [1.0, 1.0, 0.5, 0.0]
YAW_UPRIGHT = [1.0, 0.5, 0.5, 0.0]


def test_utility_reproduces_hand_computed_scores():
    cand = Candidates(np.stack(GRASPS), np.full(4, 0.03), np.arange(4), np.array(["a", "b", "c", "d"]), np.zeros(4))
    tilted = axis_angle((1, 0, 0), math.pi / 2)  # turns the object's -z onto world +y
    poses = np.stack([transform(t=(0, 0, 0.0)), transform(t=(0, 0, 0.1)), transform(t=(0, 0, 0.2)), transform(tilted, (0, 0, 0.1))])
    scene = Targets(poses, np.array([0.2, 0.6, 1.0, 0.9]), np.arange(4))
    w = Weights(align=0.4, yaw=0.15, conf=0.25, height=0.2)
    S = utility(utility_terms(cand, scene, bin_axis=(1, 0, 0), centroid=np.zeros(3)), w)
    heights = [0.0, 0.5, 1.0, 0.5]  # (z - 0) / (0.2 - 0)
    for p in range(3):
        for m in range(4):
            expect = 0.4 * ALIGN_UPRIGHT[m] + 0.15 * YAW_UPRIGHT[m] + 0.25 * [0.2, 0.6, 1.0][p] + 0.2 * heights[p]
            assert S[p, m] == pytest.approx(expect, abs=1e-12), (p, m)
    # Tilted 90 deg about x: grasp 0's approach is world +y (align 1/2), its closing axis still x (yaw 1);
    # grasp 3 approaches along world -y (align 1/2), closing against x (yaw 0).
    assert S[3, 0] == pytest.approx(0.4 * 0.5 + 0.15 * 1.0 + 0.25 * 0.9 + 0.2 * 0.5)
    assert S[3, 3] == pytest.approx(0.4 * 0.5 + 0.15 * 0.0 + 0.25 * 0.9 + 0.2 * 0.5)
    # The part centroid sets the height: lifting it 5 cm in the object frame changes nothing
    # for upright parts (all move alike), and the bin axis along y swaps the yaw terms.
    S2 = utility(utility_terms(cand, scene, bin_axis=(0, 2, 0), centroid=np.array([0, 0, 0.05])), w)
    assert S2[1, 0] == pytest.approx(0.4 * 1.0 + 0.15 * 0.5 + 0.25 * 0.6 + 0.2 * 0.5)
    assert S2[1, 1] == pytest.approx(0.4 * 1.0 + 0.15 * 1.0 + 0.25 * 0.6 + 0.2 * 0.5)


def test_candidates_are_the_database_under_symmetry_and_the_gripper_flip():
    T = np.stack(GRASPS[:2])
    trivial = Candidates.build(T, np.array([0.02, 0.03]), np.array(["a", "b"]), np.array([-0.008, -0.012]), SymmetryGroup(),
                               math.radians(15))
    assert len(trivial) == 4
    np.testing.assert_allclose(trivial.T_obj_tcp[2:], T @ FLIP)
    assert list(trivial.ids) == ["a", "b", "a", "b"] and list(trivial.width) == [0.02, 0.03, 0.02, 0.03]
    assert list(trivial.depth) == [-0.008, -0.012] * 2 and list(trivial.shallow()) == [False, True] * 2
    # A cylinder's top grasp turned half about the axis is its own flip: kept once. A side
    # grasp's flip is a new pose. 24 rotations x (1 top + 2 side poses).
    Tc, wc, ic = cylinder_grasps(1)
    cyl = Candidates.build(Tc, wc, ic, np.zeros(len(ic)), CYLINDER, math.radians(15))
    assert len(cyl) == 24 * 3


def test_ranked_yields_exactly_the_top_fraction_best_first():
    s = np.random.default_rng(3).random(1000)
    got = list(ranked(s, 0.18, chunk=16))
    assert len(got) == 180 and len(set(got)) == 180
    assert set(got) == set(np.argsort(-s)[:180].tolist())
    assert all(s[a] >= s[b] for a, b in zip(got, got[1:]))
    assert len(list(ranked(s[:7], 0.18))) == 2  # ceil(0.18 * 7)
    assert list(ranked(np.array([0.1, 0.5, 0.5]), 1.0)) == [1, 2, 0]  # ties: lower index first
    # Chunks that double up to chunk_max: the same order, in fewer pieces.
    assert [len(c) for c in ranked_chunks(s, 0.18, 16, None, 64)] == [16, 32, 64, 64, 4]
    assert list(ranked(s, 0.18, chunk=16, chunk_max=64)) == got
    # `last`: the same cut, its marked members after the others, each group best first.
    late = np.random.default_rng(4).random(1000) < 0.4
    got = list(ranked(s, 0.18, chunk=16, last=late))
    assert set(got) == set(np.argsort(-s)[:180].tolist())
    n = int((~late[got]).sum())
    assert not late[got[:n]].any() and late[got[n:]].all()
    assert all(s[a] >= s[b] for part in (got[:n], got[n:]) for a, b in zip(part, part[1:]))


def test_the_grasp_database_knows_each_grasps_depth_offset():
    """GraspDB.depth is the TCP's offset from the contacts' midpoint along the approach: what the
    recipe's grasps.depth_offset put there."""
    from pickalo.runtime.grasps import GraspDB

    R = axis_angle((1, 1, 0), 0.7)
    mid = np.array([0.01, -0.02, 0.03])
    contacts = np.stack([mid - 0.012 * R[:, 0], mid + 0.012 * R[:, 0]])
    T = np.stack([transform(R, mid + d * R[:, 2]) for d in (-0.008, -0.012, 0.0)])
    db = GraspDB(T, np.full(3, 0.024), np.ones(3), np.stack([contacts] * 3), np.zeros((3, 2, 3)), np.zeros((3, 3)),
                 np.array(["a", "b", "c"]))
    np.testing.assert_allclose(db.depth, [-0.008, -0.012, 0.0], atol=1e-12)


@pytest.mark.parametrize("shallow_last", [True, False])
def test_shallow_grasps_are_a_fallback_when_the_recipe_says_so(shallow_last):
    """Two top grasps of an upright part closing along the bin axis (equal utility; the shallow one
    is row 0, first on ties): with shallow_last the deeper one is planned, the shallow one only once
    voxels beside the deep grasp's lower pad block it; without, the shallow one wins outright."""
    from planning_cell import LENGTH

    down = frame((0, 0, -1), (1, 0, 0))
    top = LENGTH / 2  # the top face, object frame (the part is centred on its origin)
    T = np.stack([down @ transform(t=(0, 0, -(top - 0.003))), down @ transform(t=(0, 0, -(top - 0.012)))])
    planning, _, _ = recipes()
    planning = OmegaConf.merge(planning, {"ranking": {"top_fraction": 1.0, "shallow_last": shallow_last}})
    cell = make_cell(planning, (T, np.full(2, 0.036), np.array(["shallow", "deep"])), SymmetryGroup(),
                     depth=np.array([-0.012, -0.008]))
    pose = cell.T_world_bin @ transform(t=(0, 0, top))
    plan, _ = cell.planner.plan(make_scene(pose[None], static=cell.static), cell.home)
    assert plan is not None and plan.grasp_id == ("deep" if shallow_last else "shallow")
    # Voxels in the +x pad's path (the part's radius + the clearance + half a pad), 3 mm above the deep grasp's pad
    # edge (TCP 12 mm under the top, pads 30 mm tall: 27 mm under it), 6 mm below the shallow one's (18 mm under it).
    side = (pose @ T[1] @ np.array([0.018 + 0.004 + 0.003, 0.0, 0.015 - 0.003, 1.0]))[:3]
    pts = side + np.stack(np.meshgrid(*[np.arange(-0.002, 0.0021, 0.001)] * 3), -1).reshape(-1, 3)
    plan, stats = cell.planner.plan(make_scene(pose[None], static=cell.static, voxel_points=pts, voxel_size=0.002), cell.home)
    assert plan is not None and plan.grasp_id == "shallow"


def test_a_shallow_grasp_is_lifted_and_carried_at_the_recipes_gentler_speed():
    """The same two grasps without the cut's order: the shallow one wins, and its lift and transport are timed at
    motion.shallow_carry_speed (accelerations x its square); the deep one's at the arm's full speed."""
    from planning_cell import LENGTH

    down = frame((0, 0, -1), (1, 0, 0))
    top = LENGTH / 2
    T = np.stack([down @ transform(t=(0, 0, -(top - 0.003))), down @ transform(t=(0, 0, -(top - 0.012)))])
    planning, _, _ = recipes()
    plans = {}
    for first, depth in (("shallow", [-0.012, -0.008]), ("deep", [-0.008, -0.012])):
        edited = OmegaConf.merge(planning, {"ranking": {"top_fraction": 1.0, "shallow_last": False},
                                            "motion": {"shallow_carry_speed": 0.5}})
        cell = make_cell(edited, (T, np.full(2, 0.036), np.array([first, "other"])), SymmetryGroup(), depth=np.array(depth))
        plan, st = cell.planner.plan(make_scene((cell.T_world_bin @ transform(t=(0, 0, top)))[None], static=cell.static), cell.home)
        assert plan is not None and plan.grasp_id == first, st.failures
        plans[first] = plan
    for phase in ("lift", "carry"):
        assert plans["shallow"].phase(phase).speed == 0.5 and plans["deep"].phase(phase).speed == 1.0
    assert plans["shallow"].phase("approach").speed == plans["deep"].phase("approach").speed == planning.motion.approach_speed
    assert plans["shallow"].phase("carry").duration > 1.5 * plans["deep"].phase("carry").duration


@pytest.mark.parametrize("bad", [0.0, 1.5])
def test_a_carry_speed_outside_the_arms_limits_is_refused(bad):
    from pickalo.runtime.errors import ConfigError
    from pickalo.runtime.motion import MotionConfig

    planning, _, _ = recipes()
    assert MotionConfig.from_recipe(planning.motion).shallow_carry_speed == 1.0
    with pytest.raises(ConfigError, match=r"in \(0, 1\]; got \{'shallow_carry_speed'"):
        MotionConfig.from_recipe(OmegaConf.merge(planning.motion, {"shallow_carry_speed": bad}))


def test_no_grasp_in_the_top_fraction_is_an_early_exit():
    """Only parts low in the ranking are graspable: the cut stops the search; with the whole
    list allowed, the planner reaches them."""
    planning, _, _ = recipes()
    planning = OmegaConf.merge(planning, {"ranking": {"weights": {"align": 0.1, "yaw": 0.0, "conf": 0.5, "height": 0.4}}})
    cell = make_cell(planning)
    walls = [b for b in cell.static if b.name.startswith("bin_wall_x")]
    # Five confident parts sunk in the bin's end walls (every grasp of them hits the wall) rank
    # first; one free part in the middle of the floor, with no confidence, comes last.
    buried = [transform(t=(walls[i % 2].T_world_box @ transform(t=(0, 0.06 * (i - 2), 0.02)))[:3, 3]) for i in range(5)]
    free = cell.T_world_bin @ transform(t=(0, 0, 0.0225))
    scene = make_scene(np.stack([*buried, free]), [1.0] * 5 + [0.0], cell.static)
    plan, stats = cell.planner.plan(scene, cell.home)
    assert plan is None
    assert stats.cut == math.ceil(planning.ranking.top_fraction * 6 * len(cell.planner.candidates)) and stats.tried == stats.cut
    assert set(stats.failures) == {"stage1: gripper against the static cell"}
    # Why: the diagnosis samples the tried candidates; the walls (static) block each, no voxel exists here.
    n = planning.grasp.diagnose
    assert stats.blockers["sampled"] == n and stats.blockers["static"] == n and stats.blockers["voxels"] == 0
    pairs = {k.removeprefix("static: "): v for k, v in stats.blockers.items() if k.startswith("static: ")}
    assert sum(v for k, v in pairs.items() if k.split(" vs ")[1].startswith("bin_wall_x")) >= n, pairs  # where: the end walls
    everything = make_cell(OmegaConf.merge(planning, {"ranking": {"top_fraction": 1.0}}))
    plan, stats = everything.planner.plan(scene, everything.home)
    assert plan is not None and plan.target == 5 and not stats.blockers  # a plan: nothing to diagnose
    assert stats.tried > 5 * len(everything.planner.candidates)


def test_the_chunks_and_batches_do_not_change_what_is_planned():
    """The same scene planned with one candidate per batch and with growing chunks: the same grasp, the same count
    of candidates tried and the same reasons, voxels included (a wall of them beside the free part along the bin's axis: its first grasps close into it)."""
    planning, _, _ = recipes()
    planning = OmegaConf.merge(planning, {"ranking": {"weights": {"align": 0.1, "yaw": 0.0, "conf": 0.5, "height": 0.4},
                                                      "top_fraction": 1.0}})
    cells = [make_cell(OmegaConf.merge(planning, {"ranking": {"chunk": c, "chunk_max": cm}})) for c, cm in ((1, 1), (16, 512))]
    cell = cells[0]
    walls = [b for b in cell.static if b.name.startswith("bin_wall_x")]
    buried = [transform(t=(walls[i % 2].T_world_box @ transform(t=(0, 0.06 * (i - 2), 0.02)))[:3, 3]) for i in range(5)]
    free = cell.T_world_bin @ transform(t=(0, 0, 0.0225))
    side = (free @ np.array([0.03, 0.0, -0.02, 1.0]))[:3]  # beside the part along the bin's axis, its lower half
    pts = side + np.stack(np.meshgrid([0.0], np.arange(-0.04, 0.041, 0.004), np.arange(0.0, 0.02, 0.004)), -1).reshape(-1, 3) @ cell.T_world_bin[:3, :3].T
    scene = make_scene(np.stack([*buried, free]), [1.0] * 5 + [0.0], cell.static, voxel_points=pts, voxel_size=0.004)
    got = [c.planner.plan(scene, c.home) for c in cells]
    (a, sa), (b, sb) = got
    assert a is not None and b is not None and (a.target, a.grasp_id) == (b.target, b.grasp_id)
    np.testing.assert_allclose(a.T_world_tcp, b.T_world_tcp)
    assert sa.tried == sb.tried and sa.failures == sb.failures
    assert sa.failures["stage1: gripper in collision"] > 0 and sa.failures["stage1: gripper against the static cell"] > 0


@pytest.mark.parametrize("bad", [0, 1.5])
def test_planner_queries_that_are_no_count_are_refused(bad):
    from pickalo.runtime.errors import ConfigError
    from pickalo.runtime.motion import MotionConfig

    planning, _, _ = recipes()
    with pytest.raises(ConfigError, match="planner_queries is a count"):
        MotionConfig.from_recipe(OmegaConf.merge(planning.motion, {"planner_queries": bad}))


def test_a_negative_via_rise_is_refused():
    from pickalo.runtime.errors import ConfigError
    from pickalo.runtime.motion import MotionConfig

    planning, _, _ = recipes()
    with pytest.raises(ConfigError, match="via_rise is a height"):
        MotionConfig.from_recipe(OmegaConf.merge(planning.motion, {"via_rise": -0.1}))


def two_parts(ranking: dict) -> tuple[object, np.ndarray, np.ndarray]:
    """A cell planning with these ranking values; two upright parts in its bin, the first 30 mm higher (ranked first
    on height), the second at bin x +0.08 m; and a ring of voxel points around the second, from the floor to above its
    top, that no finger reaches past."""
    from planning_cell import LENGTH

    planning, _, _ = recipes()
    cell = make_cell(OmegaConf.merge(planning, {"ranking": ranking}))
    top = LENGTH / 2
    poses = np.stack([cell.T_world_bin @ transform(t=(-0.08, 0.0, top + 0.03)), cell.T_world_bin @ transform(t=(0.08, 0.0, top))])
    a = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    ring = np.stack([0.08 + 0.03 * np.cos(a), 0.03 * np.sin(a)], axis=1)
    pts = np.concatenate([np.c_[ring, np.full(len(a), z)] for z in np.arange(0.005, 2 * top + 0.01, 0.004)])
    return cell, poses, pts @ cell.T_world_bin[:3, :3].T + cell.T_world_bin[:3, 3]


@pytest.mark.parametrize("doubtful_below", [0.0, 0.2])
def test_doubtful_targets_are_a_fallback_when_the_recipe_says_so(doubtful_below):
    """Two upright parts, the higher one (ranked first on height) known with confidence 0.1: with doubtful_below 0.2
    the confident one is planned, the doubtful one only once voxels around the confident one block it; with 0, the
    doubtful one wins outright."""
    cell, poses, pts = two_parts({"top_fraction": 1.0, "doubtful_below": doubtful_below})
    plan, _ = cell.planner.plan(make_scene(poses, confidence=[0.1, 0.5], static=cell.static), cell.home)
    assert plan is not None and plan.target == (1 if doubtful_below else 0)
    plan, stats = cell.planner.plan(make_scene(poses, confidence=[0.1, 0.5], static=cell.static, voxel_points=pts,
                                               voxel_size=0.004), cell.home)
    assert plan is not None and plan.target == 0, stats.failures


def test_a_view_sees_a_ball_only_where_it_projects_within_the_image():
    """A camera at the origin looking along +z, 100 x 80 px, f 100 px: at 1 m a 0.1 m ball spans 10 px each side."""
    from pickalo.runtime.scene import View

    view = View(np.eye(4), np.array([[100.0, 0.0, 49.5], [0.0, 100.0, 39.5], [0.0, 0.0, 1.0]]), 100, 80)
    pts = np.array([[0.0, 0.0, 1.0], [0.38, 0.0, 1.0], [0.41, 0.0, 1.0], [-0.38, 0.0, 1.0], [-0.41, 0.0, 1.0],
                    [0.0, 0.29, 1.0], [0.0, 0.31, 1.0], [0.0, 0.0, -1.0], [0.0, 0.0, 0.05]])
    world = np.eye(4)[None]
    assert view.sees(world, pts, 0.1).tolist() == [[True, True, False, True, False, True, False, False, False]]
    assert view.sees(world, pts[1:3], 0.0).tolist() == [[True, True]]  # within 50 px of the centre without a margin
    moved = View(transform(t=(0.45, 0.0, 0.0)), view.K, 100, 80)  # the camera's pose carries the points into its frame
    assert moved.sees(world, pts[:3], 0.1).tolist() == [[False, True, True]]
    frames = np.stack([transform(t=(0.45, 0.0, 0.0)), np.eye(4)])  # and each frame's pose carries them into the world
    assert moved.sees(frames, pts[:3], 0.1).tolist() == [[True, True, False], [False, True, True]]


@pytest.mark.parametrize("unseen_last", [True, False])
def test_grasps_the_view_did_not_see_are_a_fallback_when_the_recipe_says_so(unseen_last):
    """Two upright parts, the higher one ranked first; the scene's camera looks straight down on the lower one, its
    200 px image 0.15 m across there: the higher one's fingers would reach beyond it. With unseen_last the seen part is
    planned (and the unseen one once voxels block the seen one), without it the higher one wins, as it does in a scene
    that knows no view."""
    from planning_cell import LENGTH

    from pickalo.runtime.scene import View

    cell, poses, pts = two_parts({"top_fraction": 1.0, "unseen_last": unseen_last})
    eye = (cell.T_world_bin @ transform(t=(0.08, 0.0, LENGTH + 0.45)))[:3, 3]
    view = View(transform(np.diag([1.0, -1.0, -1.0]), eye), np.array([[615.0, 0.0, 99.5], [0.0, 615.0, 99.5], [0.0, 0.0, 1.0]]),
                200, 200)
    assert view.sees(poses, np.zeros((1, 3)), 0.0).tolist() == [[False], [True]]
    scene = make_scene(poses, static=cell.static)
    plan, _ = cell.planner.plan(scene, cell.home)
    assert plan is not None and plan.target == 0
    scene.view = view
    plan, stats = cell.planner.plan(scene, cell.home)
    assert plan is not None and plan.target == (1 if unseen_last else 0) and (stats.deferred > 0) == unseen_last
    blocked = make_scene(poses, static=cell.static, voxel_points=pts, voxel_size=0.004)
    blocked.view = view
    plan, stats = cell.planner.plan(blocked, cell.home)
    assert plan is not None and plan.target == 0, stats.failures
    assert stats.from_deferred == unseen_last  # the unseen one, set aside, tried last


def looking_down(cell, depth_of) -> object:
    """A 640 x 480 view 0.45 m over the parts' tops, straight down on the bin's centre, whose depth at each kept pixel
    (every 2nd) is depth_of(bin-frame (x, y) of the floor point it looks at, the camera's height over the floor)."""
    from planning_cell import LENGTH

    from pickalo.runtime.scene import View

    K = np.array([[615.0, 0.0, 319.5], [0.0, 615.0, 239.5], [0.0, 0.0, 1.0]])
    height = LENGTH + 0.45
    T = cell.T_world_bin @ transform(np.diag([1.0, -1.0, -1.0]), (0.0, 0.0, height))
    v, u = np.mgrid[0:480, 0:640]
    x, y = (u - 319.5) / 615.0 * height, -(v - 239.5) / 615.0 * height  # the floor point, bin frame
    return View.of(T, K, depth_of(x, y, height).astype(np.float32), 2)


@pytest.mark.parametrize("hidden_grasps", ["defer", "refuse", "ignore"])
def test_grasps_whose_fingers_go_behind_what_the_view_saw_are_deferred_or_refused_as_the_recipe_says(hidden_grasps):
    """Two upright parts, the higher one ranked first; the view saw, over the bin's half that holds it, a surface 1 cm
    above its top (what hides what lies under it), and the floor over the other half. Deferring or refusing hidden
    grasps, the other part is planned, and once voxels block it the hidden one (tried last), or none; ignoring them,
    the higher one wins."""
    from planning_cell import LENGTH

    cell, poses, pts = two_parts({"top_fraction": 1.0, "hidden_grasps": hidden_grasps, "unseen_last": False})
    view = looking_down(cell, lambda x, y, h: np.where(x < 0.0, h - (LENGTH + 0.05), h))  # 2 cm over the part's top
    scene = make_scene(poses, static=cell.static)
    scene.view = view
    plan, stats = cell.planner.plan(scene, cell.home)
    assert plan is not None and plan.target == (0 if hidden_grasps == "ignore" else 1)
    assert (stats.deferred > 0) == (hidden_grasps == "defer") and not stats.from_deferred
    assert plan.resumable == (hidden_grasps != "defer")  # grasps set aside ahead of it: a recheck plans from the top
    blocked = make_scene(poses, static=cell.static, voxel_points=pts, voxel_size=0.004)
    blocked.view = view
    plan, stats = cell.planner.plan(blocked, cell.home)
    if hidden_grasps == "refuse":
        assert plan is None and stats.failures["stage1: the fingers' way hidden from the view"] > 0
    else:
        assert plan is not None and plan.target == 0, stats.failures
        assert stats.from_deferred == (hidden_grasps == "defer") and plan.resumable == (hidden_grasps == "ignore")


def test_what_a_target_hides_of_the_fingers_way_is_no_reason_to_defer_its_grasp():
    """A view straight down on the bin, an upright part 10 cm off its centre: it saw the part's top and the floor, and
    once instead a flat surface 2 cm over the part's top around it. The far finger of a grasp from the top, under the
    part's rim, lies behind the part's own surface at the first (the planner's part mesh tells: not hidden; counted, it
    would be), behind the surface at the second (hidden)."""
    from planning_cell import LENGTH, RADIUS

    cell = make_cell(OmegaConf.merge(recipes()[0], {"ranking": {"hidden_max": 0.0}}))
    P = cell.planner
    pose = cell.T_world_bin @ transform(t=(0.1, 0.0, LENGTH / 2))
    s = lambda h: (h - LENGTH) / h  # a ray's (x, y) at the part's top height, of its floor point's
    inner = RADIUS * np.cos(np.pi / 24)  # the 24-gon's inscribed circle (planning_cell.part_mesh)
    seen = looking_down(cell, lambda x, y, h: np.where(np.hypot(x * s(h) - 0.1, y * s(h)) < inner, h - LENGTH, h))
    t = Targets.of(make_scene(pose[None]))
    top = [m for m in range(len(P.candidates)) if P.candidates.T_obj_tcp[m, 2, 2] < -0.99]  # from the top, straight down
    behind = [np.count_nonzero(seen.behind(t.poses[0] @ P.candidates.T_obj_tcp[m], P.sweep[P.opening(m)])[0] > P.hidden_margin)
              for m in top]
    m = top[int(np.argmax(behind))]
    T = t.poses[0] @ P.candidates.T_obj_tcp[m]
    assert max(behind) > 0  # behind the part's top, from the camera
    assert not P.hidden(seen, t, 0, m, T)
    P.raycaster, mesh = None, P.raycaster
    assert P.hidden(seen, t, 0, m, T)
    P.raycaster = mesh
    sheet = looking_down(cell, lambda x, y, h: np.where(np.hypot(x - 0.1, y) < 0.06, h - LENGTH - 0.02, h))
    assert P.hidden(sheet, t, 0, m, T)


def test_hidden_grasps_and_its_numbers_are_checked():
    from pickalo.runtime.errors import ConfigError

    planning, _, _ = recipes()
    for key, bad in (("hidden_grasps", "last"), ("hidden_margin", -0.01), ("hidden_max", 1.0), ("hidden_step", 0.0)):
        with pytest.raises(ConfigError, match=key):
            make_cell(OmegaConf.merge(planning, {"ranking": {key: bad}}))


def test_the_unseen_grasps_are_those_whose_pads_leave_the_image():
    """A pile under a camera whose image edge cuts through it: a grasp is unseen exactly where one of its pads' centres
    (in the object frame, at its opening), or the margin ball around it, projects out of the image; some targets have
    such grasps, some none, some only such."""
    from planning_cell import pile

    from pickalo.runtime.scene import View

    cell = make_cell()
    P = cell.planner
    poses = pile(30, cell.T_world_bin, seed=2)
    eye = (cell.T_world_bin @ transform(t=(0.1, 0.0, 0.45)))[:3, 3]
    view = View(transform(np.diag([1.0, -1.0, -1.0]), eye), np.array([[615.0, 0.0, 319.5], [0.0, 615.0, 239.5], [0.0, 0.0, 1.0]]),
                640, 480)
    g = P.gripper
    got, want = np.zeros((len(poses), len(P.candidates)), bool), np.zeros((len(poses), len(P.candidates)), bool)
    for m in range(len(P.candidates)):
        pads = np.array([b.T[:3, 3] for b in g.finger_boxes(P.opening(m)) if b.name.startswith("pad")])
        pads = pads @ P.candidates.T_obj_tcp[m, :3, :3].T + P.candidates.T_obj_tcp[m, :3, 3]
        want[:, m] = ~view.sees(poses, pads, P.seen_margin).all(axis=1)
        got[:, m] = [P.unseen(view, m, T @ P.candidates.T_obj_tcp[m]) for T in poses]
    assert np.array_equal(got, want)
    per_target = want.mean(axis=1)
    assert (per_target == 0).any() and ((per_target > 0) & (per_target < 1)).any() and (per_target == 1).any()


def test_unseen_last_and_seen_margin_are_checked():
    from pickalo.runtime.errors import ConfigError

    planning, _, _ = recipes()
    with pytest.raises(ConfigError, match="unseen_last"):
        make_cell(OmegaConf.merge(planning, {"ranking": {"unseen_last": "yes"}}))
    with pytest.raises(ConfigError, match="seen_margin"):
        make_cell(OmegaConf.merge(planning, {"ranking": {"seen_margin": -0.01}}))


def test_a_doubtful_threshold_outside_the_confidence_range_is_refused():
    from pickalo.runtime.errors import ConfigError

    planning, _, _ = recipes()
    for bad in (-0.1, 1.5):
        with pytest.raises(ConfigError, match="doubtful_below"):
            make_cell(OmegaConf.merge(planning, {"ranking": {"doubtful_below": bad}}))


def test_an_unknown_category_in_pregrasp_relaxed_is_refused():
    from pickalo.runtime.errors import ConfigError

    planning, _, _ = recipes()
    with pytest.raises(ConfigError, match="motion.pregrasp_relaxed lists unknown categories"):
        make_cell(OmegaConf.merge(planning, {"motion": {"pregrasp_relaxed": ["heap"]}}))
