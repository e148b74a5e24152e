"""The two validation stages and the collision world they use, on the sim cell's bin."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pickalo.runtime.collision import ALL, octree
from pickalo.runtime.errors import InputError
from pickalo.runtime.geometry import transform
from pickalo.runtime.grasp_planning import Targets
from pickalo.runtime.symmetry import SymmetryGroup
from pickalo.runtime.timing import duration, trajectory

from planning_cell import LENGTH, RADIUS, make_cell, pile, surface_points
from planning_cell import scene as make_scene

TOP, TOP_ACROSS, SIDE_FROM_PLUS_X = 0, 6, 13  # cylinder_grasps(12) rows: top grasps closing along x and
# along y; the side grasp approaching along -x


@pytest.fixture(scope="module")
def cell():
    return make_cell()


@pytest.fixture(scope="module")
def plain():
    """The same cell with the grasps as stored (no symmetry): candidate m is row m, unflipped."""
    return make_cell(symmetry=SymmetryGroup())


def bin_point(cell, x, y, z):
    return (cell.T_world_bin @ np.array([x, y, z, 1.0]))[:3]


def upright(cell, x, y):
    return cell.T_world_bin @ transform(t=(x, y, LENGTH / 2))


def blob(centre, half=0.015, step=0.004):
    """Voxel points filling a cube around `centre`."""
    g = np.arange(-half, half + 1e-9, step)
    return np.asarray(centre) + np.stack(np.meshgrid(g, g, g), -1).reshape(-1, 3)


def sampled(motion, n=20):
    W = motion.waypoints
    return [q0 + (q1 - q0) * s for q0, q1 in zip(W[:-1], W[1:]) for s in np.linspace(0, 1, n)]


def test_a_grasp_approaching_through_the_bin_wall_fails_stage1(plain):
    # Upright part 5 cm (centre) from the inner face of the bin's +x end wall.
    inner = 0.30 - 0.012
    pose = upright(plain, inner - 0.05, 0.0)
    P = plain.planner
    targets, _ = P.load(make_scene(pose[None], static=plain.static))
    assert P.stage1(targets, 0, SIDE_FROM_PLUS_X, plain.home) == "stage1: gripper in collision"
    plain.world.allow(0)
    plain.world.set_opening(P.opening(SIDE_FROM_PLUS_X))
    hit = {b for _, b in plain.world.gripper_contacts(P.grasp_pose(targets, 0, SIDE_FROM_PLUS_X))}
    assert "bin_wall_x+" in hit
    ok = P.stage1(targets, 0, TOP_ACROSS, plain.home)  # from above, closing parallel to the wall
    assert not isinstance(ok, str), ok
    q_pre, q_grasp = ok
    np.testing.assert_allclose(plain.kin.fk(q_grasp), P.grasp_pose(targets, 0, TOP_ACROSS), atol=1e-3)
    assert not plain.world.robot_collides(q_grasp) and not plain.world.robot_collides(q_pre)


def test_stage1_is_strict_about_neighbours_and_voxels_but_lets_the_target_sit_between_the_fingers(plain):
    P, w = plain.planner, plain.world
    pose = upright(plain, 0.0, 0.0)
    T = pose @ plain.planner.candidates.T_obj_tcp[TOP]
    finger = (T @ np.array([0.026, 0.0, 0.0, 1.0]))[:3]  # just outside the right pad, at mid-height
    voxels = blob(finger, 0.004, 0.002)
    for poses, points, obstacle in (([pose], voxels, "voxels"), ([pose, transform(t=finger)], None, "target_1")):
        targets, _ = P.load(make_scene(poses, static=plain.static, voxel_points=points, voxel_size=0.004))
        assert P.stage1(targets, 0, TOP, plain.home) == "stage1: gripper in collision"
        assert obstacle in {b for _, b in w.gripper_contacts(T)}
    P.load(make_scene(pose[None], static=plain.static))
    w.set_opening(0.0)  # fingers shut through the part: only the part itself is in the way
    w.allow(None)
    assert w.gripper_collides(T, ["targets"])
    w.allow(0)
    assert not w.gripper_collides(T, ["targets"])
    w.set_opening(P.opening(TOP))


def test_a_held_part_rides_with_the_gripper_and_keeps_carry_clearance_from_the_static_cell(cell):
    w, kin = cell.world, cell.kin
    keep = float(cell.planning.grasp.carry_clearance)
    assert keep > 0
    pose = upright(cell, 0.0, 0.0)
    w.set_scene(cell.static, pose[None])
    T_tcp_obj = transform(t=(0.0, 0.0, 0.06))  # the part 6 cm ahead of the TCP
    # TCP pointing down, the part's bottom `above` over the bin floor, the fingers 3 cm above it.
    at = lambda above: cell.T_world_bin @ transform(np.diag([1.0, -1.0, -1.0]), (0.0, 0.0, 0.06 + LENGTH / 2 + above))
    w.set_opening(2 * RADIUS)
    q_far, q_near = kin.ik(at(1.5 * keep), cell.home), kin.ik(at(0.5 * keep), cell.home)
    assert not w.robot_collides(q_near, ["static"])  # the fingers alone are clear
    w.hold(0, T_tcp_obj)
    assert not w.robot_collides(q_far, ["static"])
    assert w.robot_collides(q_near, ["static"])  # closer than carry_clearance to the floor
    assert ("held", "bin_floor") in w.robot_contacts(q_near, ["static"])
    w.hold(None)
    assert not w.robot_collides(q_near, ["static"])


def test_stage2_passes_through_voxels_but_not_through_the_bin_wall(cell):
    P, mp = cell.planner, cell.planner.motion
    strict = P.strict
    assert strict == frozenset({"static"})  # the recipe relaxes targets and voxels in stage 2
    down = np.diag([1.0, -1.0, -1.0])
    start = cell.T_world_bin @ transform(down, (0.10, 0.0, 0.12))
    q0 = cell.kin.ik(start, cell.home)
    inside = cell.T_world_bin @ transform(down, (-0.10, 0.0, 0.12))
    outside = cell.T_world_bin @ transform(down, (0.45, 0.0, 0.12))  # beyond the +x end wall
    cloud = octree(blob(bin_point(cell, 0.0, 0.0, 0.11)), 0.004)
    cell.world.set_scene(cell.static, None, cloud)
    through_voxels = mp.straight("test", q0, inside, strict, 1.0)
    assert through_voxels is not None
    assert any(cell.world.robot_collides(q, ["voxels"]) for q in sampled(through_voxels))
    assert mp.straight("test", q0, inside, ALL, 1.0) is None  # the same line, voxels strict
    assert mp.straight("test", q0, outside, strict, 1.0) is None
    wall = np.stack([q0, cell.kin.ik(outside, q0)])
    assert mp.checked("test", wall, strict) is None


def out_over_the_wall(cell, z: float) -> tuple[np.ndarray, np.ndarray]:
    """Joints in the bin and beyond its +x end wall, the TCP pointing down `z` above the floor at both: the straight
    joint path between them goes through the wall (the static cell alone in the scene)."""
    cell.world.set_scene(cell.static)
    down = np.diag([1.0, -1.0, -1.0])
    q0 = cell.kin.ik(cell.T_world_bin @ transform(down, (0.15, 0.0, z)), cell.home)
    q1 = cell.kin.ik(cell.T_world_bin @ transform(down, (0.45, 0.0, z)), q0)
    assert cell.planner.motion.checked("test", np.stack([q0, q1]), cell.planner.strict) is None  # through the wall
    return q0, q1


def test_a_path_the_dense_check_refuses_is_planned_again(cell, monkeypatch):
    """Out of the bin over its +x end wall (the direct joint path goes through it): a first RRTConnect path through the
    wall, which the dense re-check refuses, is followed by another query; with one query per motion there is none."""
    P, mp = cell.planner, cell.planner.motion
    q0, q1 = out_over_the_wall(cell, 0.12)
    down = np.diag([1.0, -1.0, -1.0])
    up = [cell.kin.ik(cell.T_world_bin @ transform(down, (x, 0.0, 0.35)), q0) for x in (0.15, 0.45)]
    over = np.stack([q0, *up, q1])  # up, across above the wall, down: free (OMPL's sampling left out of the test)
    assert mp.checked("test", over, P.strict) is not None
    calls = []

    def first_through_the_wall(self, a, b, check):
        calls.append(1)
        return np.stack([a, (a + b) / 2, b]) if len(calls) == 1 else over

    monkeypatch.setattr(type(mp), "_rrt", first_through_the_wall)
    monkeypatch.setattr(mp, "cfg", dataclasses.replace(mp.cfg, via_rise=0.0))  # RRTConnect's paths only
    m = mp.free("test", q0, q1, P.strict)
    assert m is not None and len(calls) == 2
    assert not any(cell.world.robot_collides(q, P.strict) for q in sampled(m))
    calls.clear()
    monkeypatch.setattr(mp, "cfg", dataclasses.replace(mp.cfg, planner_queries=1.0))
    assert mp.free("test", q0, q1, P.strict) is None and len(calls) == 1


def test_a_motion_whose_straight_path_hits_the_wall_goes_over_it_before_any_rrt(cell, monkeypatch):
    """Out of the bin over its +x end wall, the TCP 1 cm below the rim: the via point (halfway, raised by via_rise)
    is tried before RRTConnect; its path is free and blended, and without it the motion is RRTConnect's."""
    P, mp = cell.planner, cell.planner.motion
    q0, q1 = out_over_the_wall(cell, 0.198)
    calls = []
    real = type(mp)._rrt
    monkeypatch.setattr(type(mp), "_rrt", lambda self, a, b, check: calls.append(1) or real(self, a, b, check))
    m = mp.free("test", q0, q1, P.strict)
    assert m is not None and not calls and len(m.waypoints) == 3
    q_via = m.waypoints[1]
    mid = cell.kin.fk((q0 + q1) / 2)
    np.testing.assert_allclose(cell.kin.fk(q_via)[:3, 3], mid[:3, 3] + [0.0, 0.0, mp.cfg.via_rise], atol=1e-3)
    assert not any(cell.world.robot_collides(q, P.strict) for q in sampled(m))
    monkeypatch.setattr(mp, "cfg", dataclasses.replace(mp.cfg, via_rise=0.0))
    assert mp.free("test", q0, q1, P.strict) is not None and calls  # RRTConnect's


def test_via_first_tries_the_path_over_the_via_point_before_the_straight_one(cell):
    """High over the bin both paths are free: the straight joint path is taken, or with via_first the one over the
    via point (the transport's order, planning.motion.carry_via_first); through the wall, via_first still goes over."""
    P, mp = cell.planner, cell.planner.motion
    cell.world.set_scene(cell.static)
    down = np.diag([1.0, -1.0, -1.0])
    q0 = cell.kin.ik(cell.T_world_bin @ transform(down, (0.0, -0.05, 0.45)), cell.home)
    q1 = cell.kin.ik(cell.T_world_bin @ transform(down, (0.1, 0.05, 0.45)), q0)
    assert len(mp.free("test", q0, q1, P.strict).waypoints) == 2
    m = mp.free("test", q0, q1, P.strict, via_first=True)
    assert len(m.waypoints) == 3 and not any(cell.world.robot_collides(q, P.strict) for q in sampled(m))
    np.testing.assert_allclose(cell.kin.fk(m.waypoints[1])[2, 3], cell.kin.fk((q0 + q1) / 2)[2, 3] + mp.cfg.via_rise, atol=1e-3)
    q0, q1 = out_over_the_wall(cell, 0.198)
    assert len(mp.free("test", q0, q1, P.strict, via_first=True).waypoints) == 3


def test_a_pick_plan_in_a_cluttered_bin_is_continuous_straight_and_collision_free(cell):
    poses = pile(30, cell.T_world_bin, seed=4)
    rng = np.random.default_rng(4)
    seen = poses[:22]
    scene = make_scene(seen, rng.uniform(0.5, 1.0, len(seen)), cell.static, surface_points(poses[22:]), ids=range(100, 122))
    P = cell.planner
    plan, stats = P.plan(scene, cell.home)
    assert plan is not None, stats.failures
    assert plan.track_id == 100 + plan.target and stats.t_planning > 0
    phases = [m.phase for m in plan.motions]
    assert phases == ["to_pregrasp", "approach", "lift", "carry"]
    np.testing.assert_allclose(plan.motions[0].start, cell.home)
    for a, b in zip(plan.motions[:2], plan.motions[1:3]):
        np.testing.assert_allclose(a.end, b.start, atol=1e-12)
    np.testing.assert_allclose(plan.phase("carry").start, plan.phase("lift").start, atol=1e-12)  # from the grasp on
    kin = cell.kin
    np.testing.assert_allclose(kin.fk(plan.phase("approach").end), plan.T_world_tcp, atol=1e-3)
    # The lift is vertical and ends with the part's lowest point clear of the rim.
    lift_end = kin.fk(plan.phase("lift").end)
    np.testing.assert_allclose(lift_end[:3, :2], plan.T_world_tcp[:3, :2], atol=1e-3)
    rise = lift_end[2, 3] - plan.T_world_tcp[2, 3]
    part = plan.T_world_tcp @ plan.T_tcp_obj  # where the part was
    lowest = (part[:3, :3] @ cell.world.part_vertices.T)[2].min() + part[2, 3]
    assert rise == pytest.approx(max(cell.planning.grasp.lift, P.rim_z + cell.planning.grasp.rim_clearance - lowest), abs=1e-3)
    assert rise > cell.planning.grasp.lift  # in this bin the rim is the binding one
    # The release: the recipe's place position and tool axis, the yaw the TCP had after the lift.
    place = kin.fk(plan.release)
    np.testing.assert_allclose(place[:3, 3], P.T_world_place[:3, 3], atol=1e-3)
    np.testing.assert_allclose(place[:3, 2], P.T_world_place[:3, 2], atol=1e-3)
    heading = lift_end[:2, 0] / np.linalg.norm(lift_end[:2, 0])
    np.testing.assert_allclose(place[:2, 0] / np.linalg.norm(place[:2, 0]), heading, atol=2e-3)
    # Straight lines stay within tolerance of the line between their ends.
    for name, tol in (("approach", cell.planning.motion.cartesian_tolerance), ("lift", cell.planning.motion.lift_tolerance)):
        m = plan.phase(name)
        a, b = kin.fk(m.start)[:3, 3], kin.fk(m.end)[:3, 3]
        u = (b - a) / np.linalg.norm(b - a)
        for q in sampled(m):
            r = kin.fk(q)[:3, 3] - a
            assert np.linalg.norm(r - (r @ u) * u) < tol * 1.5
    # Every motion is free of the strict categories (held part included after closing).
    w = cell.world
    w.allow(plan.target)
    w.set_opening(plan.opening)
    for q in sampled(plan.phase("to_pregrasp")) + sampled(plan.phase("approach")):
        assert not w.robot_collides(q, P.strict)
    w.set_opening(plan.width)
    for q in sampled(plan.phase("lift")):  # the part rises along its own column from what it rested on
        assert not w.robot_collides(q, P.strict)
    w.hold(plan.target, plan.T_tcp_obj)
    # The carry plays the lift and the transport as one motion, no stop at the lift's top: from the grasp to the
    # release, quicker than the two apart, and free: the part held from where the blend leaves the lift's line on
    # (the part above the rim there), clear of the static cell.
    lift, carry = plan.phase("lift"), plan.phase("carry")
    np.testing.assert_allclose(carry.waypoints[: len(lift.waypoints)], lift.waypoints, atol=1e-12)
    to_place = duration(carry.waypoints[len(lift.waypoints) - 1:], P.motion.v_max, P.motion.a_max, carry.speed)
    assert [n for n, _ in carry.marks] == ["lift", "to_place"] and carry.marks[-1][1] == carry.duration
    assert carry.duration < lift.duration + to_place - 0.05
    tr = trajectory(carry.waypoints, P.motion.v_max, P.motion.a_max, carry.speed)
    t = np.linspace(0.0, carry.duration, 400)
    Q = tr.state(t)[0]
    j = int(np.argmin(np.max(np.abs(tr.W - lift.end), axis=1)))  # the lift's top
    leave = tr.tau[j] - tr.b[j] / 2  # where the blend leaves the lift's line: still on it, straight over the grasp
    assert leave < dict(carry.marks)["lift"] < carry.duration
    at = kin.fk(tr.state([leave])[0][0])[:3, 3]
    assert np.linalg.norm(at[:2] - plan.T_world_tcp[:2, 3]) < 1.5 * cell.planning.motion.lift_tolerance
    for q in Q[t >= leave]:
        assert not w.robot_collides(q, P.strict)
    w.hold(None)
    for q in Q[t < leave]:
        assert not w.robot_collides(q, P.strict)
    assert plan.duration == pytest.approx(sum(plan.phase(n).duration for n in ("to_pregrasp", "approach", "carry")))
    # Stage 1 held at the grasp: nothing at all in the way there (the target between the fingers).
    w.set_opening(plan.opening)
    assert not w.robot_collides(plan.phase("approach").end, ALL)
    for m in plan.motions:
        assert m.duration == pytest.approx(duration(m.waypoints, P.motion.v_max, P.motion.a_max, m.speed))


def test_where_the_carry_is_not_free_the_plan_keeps_the_lift_and_the_transport_apart(cell, monkeypatch):
    poses = pile(30, cell.T_world_bin, seed=4)
    scene = make_scene(poses[:22], np.full(22, 0.8), cell.static, surface_points(poses[22:]), ids=range(100, 122))
    P = cell.planner
    monkeypatch.setattr(P.motion, "joined", lambda *a, **k: None)  # as if every blend through the lift's top collided
    plan, stats = P.plan(scene, cell.home)
    assert plan is not None, stats.failures
    assert [m.phase for m in plan.motions] == ["to_pregrasp", "approach", "lift", "to_place"]
    lift, to_place = plan.phase("lift"), plan.phase("to_place")
    np.testing.assert_allclose(lift.end, to_place.start, atol=1e-12)
    np.testing.assert_allclose(plan.release, to_place.end)
    assert plan.duration == pytest.approx(sum(m.duration for m in plan.motions))
    w = cell.world
    w.allow(plan.target)
    w.set_opening(plan.width)
    w.hold(plan.target, plan.T_tcp_obj)
    try:
        assert not any(w.robot_collides(q, P.strict) for q in sampled(to_place))  # checked with the part held
    finally:
        w.hold(None)
        w.allow(None)


def test_where_the_cell_stopped_an_approach_the_fingers_way_on_is_occupied(cell):
    """A plan's approach stopped at the pre-grasp (a part no view showed): the fingers' way from there to the
    grasp, as voxels, fills both fingers' boxes along that way and nothing between them, and the same grasp
    of that target is not planned again."""
    poses = pile(30, cell.T_world_bin, seed=4)
    seen = poses[:22]
    voxels = surface_points(poses[22:])
    P = cell.planner
    plan, _ = P.plan(make_scene(seen, static=cell.static, voxel_points=voxels), cell.home)
    assert plan is not None
    q_stop = plan.phase("approach").start
    step = 0.0025
    pts = P.swept_fingers(q_stop, plan.T_world_tcp, plan.opening, step)
    local = (pts - plan.T_world_tcp[:3, 3]) @ plan.T_world_tcp[:3, :3]  # TCP frame of the grasp
    g = cell.gripper
    inner = plan.opening / 2
    assert np.all(np.abs(local[:, 0]) >= inner - 1e-4)  # beside the part, never between the fingers
    assert np.all(np.abs(local[:, 0]) <= inner + g.pad_size[0] + g.finger_size[0] + 1e-4)
    reach = np.linalg.norm(cell.kin.fk(q_stop)[:3, 3] - plan.T_world_tcp[:3, 3])
    assert local[:, 2].min() < -reach + g.pad_size[2] / 2 - 0.02 and local[:, 2].max() == pytest.approx(g.pad_size[2] / 2, abs=1e-4)
    again, _ = P.plan(make_scene(seen, static=cell.static, voxel_points=np.vstack([voxels, pts])), cell.home)
    assert again is None or (again.target, again.grasp_id, tuple(np.round(again.T_world_tcp[:3, 3], 4))) != (
        plan.target, plan.grasp_id, tuple(np.round(plan.T_world_tcp[:3, 3], 4)))


def test_a_plan_made_again_in_a_scene_with_more_obstacles_resumes_after_the_refuted_candidate(cell):
    """A recheck's scene holds the plan's targets and voxels and more: planning in it from the top would try every
    candidate the plan had already found blocked. Resumed after the refuted one, it finds what a full plan finds,
    trying fewer; a candidate that is not in the ranking is an error, not a silent empty search."""
    poses = pile(30, cell.T_world_bin, seed=4)
    seen, voxels = poses[:22], surface_points(poses[22:])
    P = cell.planner
    first, s0 = P.plan(make_scene(seen, static=cell.static, voxel_points=voxels), cell.home)
    assert first is not None and s0.skipped == 0
    way = P.swept_fingers(first.phase("approach").start, first.T_world_tcp, first.opening, 0.0025)
    later = make_scene(seen, static=cell.static, voxel_points=np.vstack([voxels, way]))  # the first plan's way now occupied
    assert P.recheck(first, later) is not None
    full, s_full = P.plan(later, cell.home)
    again, s_again = P.plan(later, cell.home, after=first.candidate)
    assert full is not None and again is not None
    t = Targets.of(later)
    order = np.concatenate(list(P.order(P.rank(t), P.fallbacks(t)))).tolist()
    assert order.index(again.candidate) > order.index(first.candidate) == s_again.skipped - 1
    assert again.candidate == full.candidate and s_again.tried < s_full.tried
    with pytest.raises(InputError, match="no such candidate"):
        P.plan(later, cell.home, after=-1)


def test_the_move_to_the_pre_grasp_keeps_clear_of_voxels_and_a_recheck_sees_what_came_into_its_way():
    """A part planned alone; then voxels (a part a pick since moved, say) where its move to the pre-grasp passes, far
    from the grasp and the pre-grasp: the recheck refuses the plan, and a plan made with them goes round them. With the
    move relaxed as the approach is (pregrasp_relaxed: targets, voxels), the recheck holds and the plan goes through."""
    from omegaconf import OmegaConf

    from planning_cell import recipes

    planning, _, _ = recipes()
    cells = {relaxed: make_cell(OmegaConf.merge(planning, {"motion": {"pregrasp_relaxed": list(relaxed)}}))
             for relaxed in ((), ("targets", "voxels"))}
    strict, loose = cells[()], cells[("targets", "voxels")]
    target = upright(strict, 0.08, 0.0)[None]
    plan, _ = strict.planner.plan(make_scene(target, static=strict.static), strict.home)
    assert plan is not None
    to_pre = plan.phase("to_pregrasp")
    P = strict.kin
    path = sampled(to_pre, 40)
    pre = P.fk(to_pre.end)[:3, 3]
    far = [q for q in path if np.linalg.norm(P.fk(q)[:3, 3] - pre) > 0.12]
    q_mid = far[len(far) // 2]
    pads = [b.T[:3, 3] for b in strict.gripper.finger_boxes(plan.opening) if b.name.startswith("pad")]
    T_mid = P.fk(q_mid)
    pts = np.concatenate([blob((T_mid @ np.append(p, 1.0))[:3], half=0.012) for p in pads])
    blocked = make_scene(target, static=strict.static, voxel_points=pts, voxel_size=0.004)
    assert strict.planner.recheck(plan, blocked) == "stage2: no motion to the pre-grasp"
    assert loose.planner.recheck(plan, blocked) is None

    around, _ = strict.planner.plan(blocked, strict.home)
    assert around is not None
    w = strict.world
    w.allow(around.target)
    w.set_opening(around.opening)
    assert not any(w.robot_collides(q, ["voxels"]) for q in sampled(around.phase("to_pregrasp"), 40))
    through, _ = loose.planner.plan(blocked, loose.home)
    assert through is not None
    loose.world.allow(through.target)
    loose.world.set_opening(through.opening)
    assert any(loose.world.robot_collides(q, ["voxels"]) for q in sampled(through.phase("to_pregrasp"), 40))
