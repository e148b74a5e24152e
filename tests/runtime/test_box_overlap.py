"""The compiled box overlap (runtime/box_overlap.py) against an exact separating-axis depth written here in numpy,
against coal, and the collision world's choice between the two."""

from __future__ import annotations

import coal
import numpy as np
import pytest
import trimesh
from omegaconf import OmegaConf

from pickalo.runtime.box_overlap import Boxes, Cells, Mesh, Parts, Pieces
from pickalo.runtime.collision import BATCHED, CollisionWorld, octree
from pickalo.runtime.config import RECIPES
from pickalo.runtime.geometry import axis_angle, transform
from pickalo.runtime.gripper import Gripper, coal_mesh, coal_transform

from planning_cell import make_cell, part_mesh


def depth(ca, Ra, ha, cb, Rb, hb) -> np.ndarray:
    """How far box a overlaps (> 0) or stands apart from (< 0) each box b (centres cb (N, 3), half sizes hb (N, 3),
    all turned by Rb) along their best separating axis: for boxes the 15 axes of the separating-axis theorem hold
    the least penetration, so the sign is exact."""
    axes = [Ra[:, i] for i in range(3)] + [Rb[:, j] for j in range(3)]
    axes += [np.cross(Ra[:, i], Rb[:, j]) for i in range(3) for j in range(3)]
    L = np.array([a / np.linalg.norm(a) for a in axes if np.linalg.norm(a) > 1e-9])  # (A, 3)
    ra, rb = np.abs(L @ Ra) @ ha, np.atleast_2d(hb) @ np.abs(L @ Rb).T  # (A,), (N, A)
    return np.min(ra + rb - np.abs(np.atleast_2d(cb - ca) @ L.T), axis=1)


def random_pose(rng, spread: float) -> np.ndarray:
    return transform(axis_angle(rng.normal(size=3), rng.uniform(0, np.pi)), rng.uniform(-spread, spread, 3))


def test_two_boxes_overlap_as_the_separating_axes_and_coal_say():
    rng = np.random.default_rng(3)
    n, agree_hits = 3000, 0
    for _ in range(n):
        Ta, Tb = random_pose(rng, 0.05), random_pose(rng, 0.05)
        ha, hb = rng.uniform(0.002, 0.04, 3), rng.uniform(0.002, 0.04, 3)
        got = bool(Pieces.of(np.eye(4)[None, None], ha[None]).hit(Ta[None], Boxes.of(Tb[None], hb[None]))[0])
        d = depth(Ta[:3, 3], Ta[:3, :3], ha, Tb[:3, 3], Tb[:3, :3], hb)[0]
        res = coal.CollisionResult()
        by_coal = coal.collide(coal.Box(*(2 * ha)), coal_transform(Ta), coal.Box(*(2 * hb)), coal_transform(Tb),
                               coal.CollisionRequest(), res) > 0
        assert got == (d > 0), d
        if abs(d) > 1e-6:
            assert by_coal == got, d
        agree_hits += got
    assert 0.3 * n < agree_hits < 0.7 * n  # both outcomes, often


def test_cells_are_the_octrees_leaves_and_merged_leaves_fill_their_cells():
    rng = np.random.default_rng(4)
    r = 0.0025
    tree = octree(rng.uniform(-0.05, 0.05, (500, 3)), r)
    leaves = np.array(tree.toBoxes())
    cells = Cells.from_leaves(leaves, r)
    occupied = np.argwhere(cells.grid) * r + cells.origin + r / 2  # cell centres
    np.testing.assert_allclose(np.unique(occupied.round(9), axis=0), np.unique(leaves[:, :3].round(9), axis=0))
    merged = Cells.from_leaves(np.array([[0.005, 0.005, 0.005, 0.01, 1.0, 0.5], [0.0125, 0.0025, 0.0025, r, 1.0, 0.5]]), r)
    assert merged.grid.sum() == 4 ** 3 + 1 and merged.grid.shape == (5, 4, 4)
    assert merged.summed[-1, -1, -1] == merged.grid.sum()
    empty = Cells.from_leaves(np.zeros((0, 6)), r)
    assert not Pieces.of(np.eye(4)[None, None], np.full((1, 3), 1.0)).hit(np.eye(4)[None], empty).any()


def test_boxes_meet_the_occupied_cells_exactly_and_coal_misses_only_grazes():
    """Gripper-sized boxes near a cloud of voxels: the compiled search finds exactly the boxes that overlap a cell by
    the exact depth; coal's octree agrees but for overlaps under 0.3 mm (it read a few such grazes as free)."""
    rng = np.random.default_rng(5)
    r = 0.0025
    tree = octree(rng.uniform((-0.06, -0.06, -0.01), (0.06, 0.06, 0.01), (1500, 3)), r)
    leaves = np.array(tree.toBoxes())
    cells = Cells.from_leaves(leaves, r)
    hits = grazes = 0
    for size in ((0.003, 0.011, 0.015), (0.0675, 0.035, 0.0525)):  # a pad, the body
        h = np.array(size)
        piece = Pieces.of(np.eye(4)[None, None], h[None])
        poses = np.stack([random_pose(rng, 0.07) for _ in range(300)])
        got = piece.hit(poses, cells)
        for T, g in zip(poses, got):
            d = depth(T[:3, 3], T[:3, :3], h, leaves[:, :3], np.eye(3), leaves[:, 3:4] / 2 * np.ones(3)).max()
            assert g == (d > 0), d
            res = coal.CollisionResult()
            by_coal = coal.collide(coal.Box(*(2 * h)), coal_transform(T), tree, coal_transform(np.eye(4)),
                                   coal.CollisionRequest(), res) > 0
            if by_coal != g:
                assert g and d < 3e-4, d
                grazes += 1
            hits += g
    assert 100 < hits < 500 and grazes < 10


def test_boxes_meet_a_parts_surface_as_coal_says_and_fingers_may_touch_the_grasped_one():
    """A concave part (a ring) at five poses, boxes of every size around them: box_overlap's triangle tree agrees with
    coal's mesh on every box, a finger box skipping the part it grasps; both test the surface, so a box wholly
    inside the part's material meets nothing."""
    ring = trimesh.creation.annulus(r_min=0.012, r_max=0.025, height=0.02)
    tree, bvh = Mesh.of(ring.vertices, ring.faces, leaf=4), coal_mesh(ring.vertices, ring.faces)
    rng = np.random.default_rng(7)
    poses = np.stack([random_pose(rng, 0.04) for _ in range(5)])
    parts = Parts(tree, poses)
    n, hits = 1500, 0
    for _ in range(n):
        h, T = rng.uniform(0.001, 0.02, 3), random_pose(rng, 0.07)
        finger, allowed = bool(rng.integers(0, 2)), int(rng.integers(-1, 5))
        got = Pieces.of(np.eye(4)[None, None], h[None], np.array([finger])).hit(T[None], parts, allowed=np.array([allowed]))[0]
        want = any(coal.collide(coal.Box(*(2 * h)), coal_transform(T), bvh, coal_transform(P), coal.CollisionRequest(),
                                coal.CollisionResult()) > 0 for j, P in enumerate(poses) if not (finger and j == allowed))
        assert got == want
        hits += got
    assert 0.1 * n < hits < 0.6 * n
    inside = poses[0] @ transform(t=(0.0185, 0.0, 0.0))  # in the ring's wall, 6 mm from each face
    assert not Pieces.of(np.eye(4)[None, None], np.full((1, 3), 0.002)).hit(inside[None], parts)[0]
    assert Pieces.of(np.eye(4)[None, None], np.full((1, 3), 0.008)).hit(inside[None], parts)[0]


def test_the_batches_give_the_single_queries_verdicts_by_coal_for_a_cad_finger_and_by_box_overlap_for_boxes(tmp_path):
    """Only boxes go through box_overlap: with a finger mesh the batches are coal's. Either way they give the single
    queries' verdicts, the targets' with each pose's grasp target allowed between the fingers."""
    cell = make_cell()
    base = Gripper.load("robotiq_2f85")
    boxes = [b for b in base.finger_boxes(0.0) if b.name.endswith("right")]
    trimesh.util.concatenate([b.mesh() for b in boxes]).export(tmp_path / "finger.stl")
    cfg = OmegaConf.load(RECIPES / "gripper" / "robotiq_2f85.yaml")
    cfg.meshes.finger = "finger.stl"
    cad = Gripper.from_recipe(cfg, root=tmp_path)
    mesh = part_mesh()
    rng = np.random.default_rng(6)
    down = np.diag([1.0, -1.0, -1.0])
    heap = rng.uniform((-0.25, -0.15, 0.0), (0.25, 0.15, 0.04), (2000, 3))
    voxels = octree((cell.T_world_bin[:3, :3] @ heap.T).T + cell.T_world_bin[:3, 3], 0.005)
    parts = np.stack([cell.T_world_bin @ transform(t=(x, y, 0.08)) for x in (-0.2, 0.0, 0.2) for y in (-0.1, 0.1)])
    Ts = np.stack([cell.T_world_bin @ transform(axis_angle(rng.normal(size=3), rng.uniform(0, 0.8)) @ down,
                                                rng.uniform((-0.3, -0.2, 0.02), (0.3, 0.2, 0.14))) for _ in range(200)])
    allowed = rng.integers(-1, len(parts), len(Ts))
    for gripper, coal_only in ((cad, True), (cell.gripper, False)):
        w = CollisionWorld(cell.kin, gripper, (mesh.vertices, mesh.faces), 0.05, cell.home)
        w.set_scene(cell.static, parts, voxels)
        assert all((w._pieces_as_boxes(c, (0.04,)) is None) == coal_only for c in ("static", "voxels", "targets"))
        got = w.gripper_batch(Ts, np.full(len(Ts), 0.04), allowed=allowed)
        w.set_opening(0.04)
        want = []
        for T, a in zip(Ts, allowed):
            w.allow(None if a < 0 else int(a))
            want.append(next((i for i, c in enumerate(BATCHED) if w.gripper_collides(T, [c])), -1))
        w.allow(None)
        assert len(set(want)) == 4, gripper.name  # every outcome
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("clearance", [0.0, 0.002])
def test_the_default_gripper_is_screened_by_box_overlap_unless_a_margin_is_kept(clearance):
    cell = make_cell()
    w = CollisionWorld(cell.kin, cell.gripper, None, 0.05, cell.home, part_clearance=clearance)
    w.set_scene(cell.static, None, octree(np.zeros((1, 3)), 0.005))
    assert w._pieces_as_boxes("static", (0.04,)) is not None  # the static cell keeps no margin from the gripper
    assert (w._pieces_as_boxes("voxels", (0.04,)) is None) == (clearance > 0)


def arm_configurations(cell, rng, n: int = 300) -> np.ndarray:
    """(2n, 6): n reaching TCPs in and around the bin (tilted up to 70 deg, IK), n anywhere within the joint limits."""
    down = np.diag([1.0, -1.0, -1.0])
    Q = []
    while len(Q) < n:
        T = cell.T_world_bin @ transform(axis_angle(rng.normal(size=3), rng.uniform(0, 1.2)) @ down,
                                         rng.uniform((-0.4, -0.3, -0.02), (0.4, 0.3, 0.3)))
        if (q := cell.kin.ik(T, cell.home)) is not None:
            Q.append(q)
    return np.concatenate([Q, rng.uniform(cell.kin.lower, cell.kin.upper, (n, 6))])


@pytest.mark.parametrize("state", ["open", "narrow", "holding"])
def test_the_arm_screen_clears_only_free_configurations_and_most_of_them(state):
    """robot_screen's bounding boxes and capsules hold the arm's cylinders, the gripper's boxes and a held part's hull
    grown by its clearance: what they clear coal finds free, at every opening and with a part held."""
    cell = make_cell()
    w = cell.world
    w.set_scene(cell.static, np.stack([cell.T_world_bin @ transform(t=(0.0, 0.0, 0.03))]))
    w.set_opening({"open": 0.085, "narrow": 0.02, "holding": 0.036}[state])
    if state == "holding":
        w.hold(0, transform(t=(0.0, 0.0, 0.012)))
    Q = arm_configurations(cell, np.random.default_rng(11))
    clear = w.robot_screen(Q, ["static"])
    collides = np.array([w.robot_collides(q, ["static"]) for q in Q])
    assert collides.sum() > 150 and (~collides).sum() > 150  # walls, floor, table and the arm itself; free space
    assert not np.any(clear & collides)
    assert clear.sum() >= 0.85 * (~collides).sum()
    assert np.array_equal(w.robot_screen(Q, ["static", "voxels"]), clear)  # no voxels: the static cell's verdict
    assert w.robot_screen(Q, []).all()  # nothing checked is nothing met
    w.hold(None)


@pytest.mark.parametrize("clearance", [0.0, 0.004])
def test_the_arm_screen_clears_the_heap_only_where_coal_finds_it_free(clearance):
    """A pile of parts (targets) and the surfaces of more (voxels): what the screen clears of them, the box bounding
    them grown by each piece's clearance, coal finds free, with or without the static cell; above the heap it
    clears most configurations."""
    from planning_cell import pile, recipes, surface_points

    planning, _, _ = recipes()
    cell = make_cell(OmegaConf.merge(planning, {"grasp": {"part_clearance": clearance}}))
    w = cell.world
    poses = pile(30, cell.T_world_bin, seed=3)
    w.set_scene(cell.static, poses[:20], octree(surface_points(poses[20:]), 0.005))
    w.allow(0)
    w.set_opening(0.04)
    Q = arm_configurations(cell, np.random.default_rng(12))
    for check in (["targets", "voxels"], ["static", "targets", "voxels"], ["voxels"]):
        clear = w.robot_screen(Q, check)
        collides = np.array([w.robot_collides(q, check) for q in Q])
        assert collides.sum() > 30 and not np.any(clear & collides), check
        assert clear.sum() >= 0.5 * (~collides).sum(), check
    w.allow(None)


def test_arm_pairs_whose_distance_no_joint_changes_are_not_checked():
    """On the UR5e the pan joint turns the shoulder about the base cylinder's axis and the lift joint turns it about its
    own; the wrist's joints turn its cylinders likewise: those pairs keep one distance (coal's, at random
    configurations), were free at home, and are left out of the self checks."""
    import pinocchio as pin

    from pickalo.runtime.collision import _fixed_distance
    from pickalo.runtime.kinematics import Kinematics
    from pickalo.runtime.ur5e import URDF

    kin = Kinematics()
    geom = pin.buildGeomFromUrdf(kin.model, str(URDF), pin.COLLISION)
    objs = geom.geometryObjects
    pairs = [(a, b) for a in range(geom.ngeoms) for b in range(a + 1, geom.ngeoms)
             if abs(objs[a].parentJoint - objs[b].parentJoint) >= 2]
    fixed = [(a, b) for a, b in pairs if _fixed_distance(kin.model, objs[a], objs[b])]
    assert {(objs[a].name, objs[b].name) for a, b in fixed} == {("base_0", "link2_0"), ("link3_1", "link5_0"),
                                                                 ("link4_0", "link6_0")}
    gm = geom.copy()
    for a, b in pairs:
        gm.addCollisionPair(pin.CollisionPair(a, b))
    gd, data = pin.GeometryData(gm), kin.model.createData()
    d = []
    for q in np.random.default_rng(2).uniform(kin.lower, kin.upper, (60, 6)):
        pin.computeDistances(kin.model, data, gm, gd, q)
        d.append([r.min_distance for r in gd.distanceResults])
    spread = np.ptp(np.array(d), axis=0)
    is_fixed = np.array([p in fixed for p in pairs])
    assert spread[is_fixed].max() < 1e-5
    assert np.median(spread[~is_fixed]) > 0.05
    cell = make_cell()
    assert not set(fixed) & set(cell.world.bodies[0].self_pairs)


def test_motions_are_refused_where_coal_alone_refuses_them(monkeypatch):
    """The dense re-check of a motion takes robot_screen's clear configurations as free: every verdict is the one that
    checking each configuration by coal gives."""
    cell = make_cell()
    w, mp = cell.world, cell.planner.motion
    w.set_scene(cell.static)
    rng = np.random.default_rng(5)
    Q = arm_configurations(cell, rng, 80)[:80]  # reaching into the bin: moves of ~0.1 rad a joint from each
    pairs = [(q, q + rng.normal(0.0, 0.1, 6)) for q in Q]
    screened = [mp.checked("m", np.stack(p), ["static"]) is not None for p in pairs]
    monkeypatch.setattr(w, "robot_screen", lambda P, check: np.zeros(len(P), bool))
    by_coal = [mp.checked("m", np.stack(p), ["static"]) is not None for p in pairs]
    assert screened == by_coal
    assert 10 < sum(screened) < len(pairs) - 10


def test_the_arm_screen_refuses_what_is_not_a_batch_of_configurations():
    from pickalo.runtime.errors import InputError

    w = make_cell().world
    for bad in (np.zeros(6), np.zeros((4, 5))):
        with pytest.raises(InputError, match="joint configurations"):
            w.robot_screen(bad, ["static"])
    with pytest.raises(InputError, match="unknown collision categories"):
        w.robot_screen(np.zeros((1, 6)), ["floor"])
