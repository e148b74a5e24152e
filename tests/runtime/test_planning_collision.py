"""The collision world: the cell recipe's boxes, categories, the arm against itself, bad input."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import pinocchio as pin

from pickalo.runtime.collision import cell_geometry, octree, xyzquat
from pickalo.runtime.errors import ConfigError, InputError
from pickalo.runtime.geometry import axis_angle, transform
from pickalo.runtime.scene import StaticBox

from planning_cell import make_cell, recipes

HERE = Path(__file__).parent


@pytest.fixture(scope="module")
def cell():
    return make_cell()


def test_cell_geometry_follows_the_recipe():
    _, _, cfg = recipes()
    boxes, T_bin, rim = cell_geometry(cfg)
    named = {b.name: b for b in boxes}
    top, (L, W, H), wall, floor = cfg.table.top_z, cfg.bin.outer, cfg.bin.wall, cfg.bin.floor
    # The bin frame: inner floor centre, x along the long side (the recipe's yaw turns it onto world y).
    np.testing.assert_allclose(T_bin[:3, 3], [*cfg.bin.center, top + floor])
    np.testing.assert_allclose(T_bin[:3, 0], [0, 1, 0], atol=1e-6)
    np.testing.assert_allclose(named["table"].T_world_box[2, 3] + cfg.table.thickness / 2, top)
    np.testing.assert_allclose(named["bin_floor"].T_world_box[2, 3] - floor / 2, top)
    for name in ("bin_wall_x-", "bin_wall_x+", "bin_wall_y-", "bin_wall_y+"):
        np.testing.assert_allclose(named[name].T_world_box[2, 3] + H / 2, top + H)  # rims at the outer height
    assert rim == pytest.approx(top + H)
    inner = abs((np.linalg.inv(T_bin) @ named["bin_wall_x+"].T_world_box)[0, 3]) - wall / 2
    assert inner == pytest.approx(L / 2 - wall)
    with pytest.raises(ConfigError, match="bin"):
        cell_geometry({"name": "broken", "table": cfg.table, "place": cfg.place})


def test_each_category_is_seen_only_when_checked(cell):
    w, kin = cell.world, cell.kin
    q = cell.home
    tcp = (kin.fk(q) @ np.array([0.0, 0.0, -0.08, 1.0]))[:3]  # inside the gripper body, behind the palm
    for kind in ("static", "targets", "voxels"):
        static = list(cell.static)
        poses, vox = None, None
        if kind == "static":
            static.append(StaticBox("post", (0.03, 0.03, 0.03), transform(t=tcp)))
        elif kind == "targets":
            poses = transform(t=tcp)[None]
        else:
            vox = octree(tcp[None] + np.zeros((1, 3)), 0.01)
        w.set_scene(static, poses, vox)
        assert w.robot_collides(q, [kind])
        assert not w.robot_collides(q, {"static", "targets", "voxels"} - {kind})
    w.set_scene(cell.static)
    assert not w.robot_collides(q)
    with pytest.raises(InputError, match="unknown collision categories"):
        w.robot_collides(q, ["bin"])
    with pytest.raises(InputError, match="cannot hold"):
        w.hold(3, np.eye(4))


def test_the_arm_against_itself_is_static(cell):
    w = cell.world
    w.set_scene([])
    q = cell.home.copy()
    assert not w.robot_collides(q, ["static"])
    q[2] = 3.0  # the elbow folded back: forearm and gripper into the upper arm and the base
    contacts = w.robot_contacts(q, ["static"])
    assert w.robot_collides(q, ["static"]) and contacts
    assert all(a != "held" and b not in ("table", "bin_floor") for a, b in contacts)
    assert not w.robot_collides(q, ["targets", "voxels"])


def tcps_around_the_bin(cell, rng, n: int = 300) -> tuple[list, list]:
    """TCPs in and around the bin, tilted up to 60 deg, at three openings."""
    down = np.diag([1.0, -1.0, -1.0])
    Ts, widths = [], []
    for _ in range(n):
        R = axis_angle(rng.normal(size=3), rng.uniform(0, 1.0)) @ down
        Ts.append(cell.T_world_bin @ transform(R, rng.uniform((-0.35, -0.25, 0.0), (0.35, 0.25, 0.25))))
        widths.append(rng.choice([0.02, 0.04, 0.085]))
    return Ts, widths


def test_the_batched_static_screen_agrees_with_single_queries(cell):
    w, rng = cell.world, np.random.default_rng(5)
    w.set_scene(cell.static)
    Ts, widths = tcps_around_the_bin(cell, rng)
    got = w.gripper_batch(np.stack(Ts), np.array(widths), ("static",)) == 0
    want = []
    for T, width in zip(Ts, widths):
        w.set_opening(width)
        want.append(w.gripper_collides(T, ["static"]))
    assert 50 < got.sum() < 250  # both outcomes are exercised
    np.testing.assert_array_equal(got, want)
    poses = np.stack(Ts)
    q = xyzquat(poses)
    for k in range(0, 300, 17):
        ref = pin.SE3ToXYZQUAT(pin.SE3(poses[k][:3, :3].copy(), poses[k][:3, 3].copy()))
        sign = 1.0 if q[3:, k] @ ref[3:] > 0 else -1.0  # q and -q are the same rotation
        np.testing.assert_allclose(q[:3, k], ref[:3], atol=1e-12)
        np.testing.assert_allclose(sign * q[3:, k], ref[3:], atol=1e-12)


def test_the_static_screen_checks_only_the_corridors_around_the_finger_boxes_and_misses_no_contact(cell):
    """Each finger box lies inside its approach corridor, so the static view leaves it out; its verdicts are still
    those of every piece (boxes, corridors, body, camera) against every grown static box, by coal pair by pair."""
    import coal

    w, rng = cell.world, np.random.default_rng(11)
    w.set_scene(cell.static)
    view = w.bodies[1].views["static"]
    names = {o.name for o in view.geom.geometryObjects}
    pieces = cell.planner.gripper.collision_pieces(cell.planning.grasp.pre_grasp)
    assert {p.name for p in pieces} - names == {"pad_left", "pad_right", "finger_left", "finger_right"}  # the body stays:
    #   its corridor is the sweep behind it
    grow = 2 * w.static_clearance
    boxes = [(coal.Box(*(float(e) + grow for e in b.extents)), b.T_world_box) for b in cell.static]
    tf = lambda T: coal.Transform3s(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))  # noqa: E731

    def touches(T, width):
        for p in pieces:
            for box, T_box in boxes:
                res = coal.CollisionResult()
                if coal.collide(p.geometry, tf(T @ p.pose(width)), box, tf(T_box), coal.CollisionRequest(), res):
                    return True
        return False

    Ts, widths = tcps_around_the_bin(cell, rng)
    got = w.gripper_batch(np.stack(Ts), np.array(widths), ("static",)) == 0
    want = np.array([touches(T, width) for T, width in zip(Ts, widths)])
    assert 50 < want.sum() < 250
    np.testing.assert_array_equal(got, want)
    single = []
    for T, width in zip(Ts, widths):
        w.set_opening(width)
        single.append(w.gripper_collides(T, ["static"]))
    np.testing.assert_array_equal(single, want)


def test_the_batched_voxel_screen_agrees_with_single_queries(cell):
    """Static and voxels in one call: each pose gets the first category it touches (0 static, 1 voxels, -1 none), as
    single queries say, through scene changes (a new octree) and openings in any order."""
    w, rng = cell.world, np.random.default_rng(8)
    down = np.diag([1.0, -1.0, -1.0])
    for scene in range(2):
        floor = rng.uniform((-0.25, -0.15, 0.0), (0.25, 0.15, 0.04), (3000, 3))  # a heap's surface points, bin frame
        w.set_scene(cell.static, None, octree((cell.T_world_bin[:3, :3] @ floor.T).T + cell.T_world_bin[:3, 3], 0.005))
        Ts, widths = [], []
        for _ in range(300):
            R = axis_angle(rng.normal(size=3), rng.uniform(0, 0.8)) @ down
            Ts.append(cell.T_world_bin @ transform(R, rng.uniform((-0.3, -0.2, 0.02), (0.3, 0.2, 0.12))))
            widths.append(rng.choice([0.02, 0.04, 0.085]))
        got = w.gripper_batch(np.stack(Ts), np.array(widths), ("static", "voxels"))
        want = []
        for T, width in zip(Ts, widths):
            w.set_opening(width)
            want.append(0 if w.gripper_collides(T, ["static"]) else 1 if w.gripper_collides(T, ["voxels"]) else -1)
        assert min(np.bincount(np.array(want) + 1)) > 30, scene  # every outcome is exercised
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(w.gripper_batch(np.stack(Ts), np.array(widths), ("voxels",)) == 0,
                                      [w.set_opening(x) or w.gripper_collides(T, ["voxels"]) for T, x in zip(Ts, widths)])
    with pytest.raises(InputError, match="only .* in batches"):
        w.gripper_batch(np.stack(Ts), np.array(widths), ("bin",))
    with pytest.raises(InputError, match="one opening per pose"):
        w.gripper_batch(np.stack(Ts), np.array(widths[:-1]))


def test_pair_masks_follow_the_allowed_and_held_targets(cell):
    """The incremental mask update equals the rule applied from scratch, state after state."""
    w, rng = cell.world, np.random.default_rng(6)
    poses = np.stack([cell.T_world_bin @ transform(t=(0.05 * i - 0.2, 0.0, 0.02)) for i in range(9)])
    w.set_scene(cell.static, poses, octree(np.zeros((1, 3)), 0.01))
    held = -1
    for _ in range(60):
        allowed = int(rng.integers(-1, 9))
        if rng.random() < 0.3:  # mostly only the grasp target changes, as in stage 1
            held = int(rng.integers(-1, 9))
        w.allow(None if allowed < 0 else allowed)
        w.hold(None if held < 0 else held, np.eye(4))
        w.robot_collides(cell.home)  # syncs every view of the arm
        for cat, v in w._arm.views.items():
            expect = np.ones(len(v.kind), bool)
            expect &= ~((v.kind == 1) & (v.target == allowed) & (allowed >= 0))  # fingers vs the grasped part
            expect &= ~((v.target == held) & (held >= 0))  # the held part is not in the scene any more
            expect &= ~((v.kind == 4) & (held < 0))  # no held part
            expect &= ~(v.target >= len(poses))  # spare target slots
            if cat != "static":
                expect &= v.kind != 3  # the corridor only against the static cell
            np.testing.assert_array_equal(v.active, expect)
            np.testing.assert_array_equal(np.asarray(v.data.activeCollisionPairs, bool), expect)
    w.hold(None)
    w.allow(None)


def test_the_arm_and_gripper_keep_the_static_clearance(cell):
    """Boxes grown by the recipe's clearance: a fingertip half the clearance above the floor touches it, 1.5 times
    above does not, for every query (a held part keeps only its own tolerance: test_planning_stages rests one on the floor)."""
    w, kin = cell.world, cell.kin
    clearance = w.static_clearance
    assert clearance == pytest.approx(0.001)
    w.set_scene(cell.static)
    w.set_opening(0.04)
    tip = cell.gripper.tip  # the fingertips, along the approach axis from the TCP
    down = np.diag([1.0, -1.0, -1.0])
    for gap, hits in ((clearance / 2, True), (1.5 * clearance, False)):
        T = cell.T_world_bin @ transform(down, (0.0, 0.0, tip + gap))
        assert w.gripper_collides(T, ["static"]) == hits
        assert (w.gripper_batch(T[None], np.array([0.04]), ("static",))[0] == 0) == hits
        assert w.robot_collides(kin.ik(T, cell.home), ["static"]) == hits
        assert {b for _, b in w.gripper_contacts(T, ["static"])} == ({"bin_floor"} if hits else set())
    with pytest.raises(ConfigError, match="static_clearance"):
        type(w)(kin, cell.gripper, static_clearance=-0.001)


def test_the_gripper_keeps_the_part_clearance_from_targets_and_voxels(cell):
    """A target (the test cylinder, upright) or a voxel beside the right finger's outer face: half the recipe's
    part_clearance away it collides, 1.5 times away it does not, for the free gripper and for the arm. Stage 1's
    checks only: the clearance is a margin of the gripper's pieces against those two categories, so the static
    cell keeps its own."""
    from planning_cell import LENGTH, RADIUS, part_mesh

    from pickalo.runtime.collision import CollisionWorld

    clearance = 0.003
    mesh = part_mesh()
    w = CollisionWorld(cell.kin, cell.gripper, (mesh.vertices, mesh.faces), 0.05, cell.home, 0.003, 0.001, clearance)
    down = np.diag([1.0, -1.0, -1.0])
    T = cell.T_world_bin @ transform(down, (0.0, 0.0, 0.25))  # in free air over the bin, closing along the bin's x
    opening = 0.04
    w.set_opening(opening)
    outer = opening / 2 + cell.gripper.pad_size[0] + cell.gripper.finger_size[0]  # the right finger's outer face (TCP x)
    q = cell.kin.ik(T, cell.home)
    for gap, hits in ((clearance / 2, True), (1.5 * clearance, False)):
        beside = T @ transform(t=(outer + gap + RADIUS, 0.0, 0.0))  # the cylinder's axis along the approach
        w.set_scene(cell.static, (beside @ transform(t=(0.0, 0.0, -LENGTH / 2 + 0.01)))[None])
        assert (w.gripper_collides(T, ["targets"]), w.robot_collides(q, ["targets"])) == (hits, hits), gap
        assert not w.gripper_collides(T, ["static", "voxels"])
        size = 0.001  # a fine grid: the voxel sits within 0.5 mm of where it is asked for
        centre = (T @ np.array([outer + gap + size / 2, 0.0, 0.0, 1.0]))[:3]
        w.set_scene(cell.static, None, octree(centre[None], size))
        assert (w.gripper_collides(T, ["voxels"]), w.robot_collides(q, ["voxels"])) == (hits, hits), gap
        assert w.gripper_batch(T[None], np.array([opening]), ("voxels",))[0] == (0 if hits else -1), gap  # the batch keeps it
    with pytest.raises(ConfigError, match="part_clearance"):
        CollisionWorld(cell.kin, cell.gripper, part_clearance=-0.001)


def test_the_static_check_does_not_depend_on_what_coal_was_asked_before():
    """pinocchio warm-starts GJK from each pair's previous answer. With coal 3.0.3 that read a gripper body 35 mm deep
    in a bin wall as free, once coal had collided two boxes earlier in the process (the grasps stage does): the
    wall-buried scene of test_planning_ranking then lost a blocker. A fresh interpreter makes that query first, then
    plans the scene at 12 deg: every sampled candidate is blocked by the static cell (31 of 32 with the warm start)."""
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(HERE)!r})
        import coal, numpy as np
        box, I = coal.Box(0.1, 0.1, 0.1), coal.Transform3s(np.eye(3), np.zeros(3))
        coal.collide(box, I, box, I, coal.CollisionRequest(), coal.CollisionResult())
        from omegaconf import OmegaConf
        from pickalo.runtime.geometry import transform
        from planning_cell import make_cell, recipes, scene
        planning, _, _ = recipes()
        planning = OmegaConf.merge(planning, {{"ranking": {{"symmetry_step_deg": 12, "top_fraction": 0.18,
                                    "weights": {{"align": 0.1, "yaw": 0.0, "conf": 0.5, "height": 0.4}}}}}})
        cell = make_cell(planning)
        walls = [b for b in cell.static if b.name.startswith("bin_wall_x")]
        buried = [transform(t=(walls[i % 2].T_world_box @ transform(t=(0, 0.06 * (i - 2), 0.02)))[:3, 3]) for i in range(5)]
        free = cell.T_world_bin @ transform(t=(0, 0, 0.0225))
        plan, stats = cell.planner.plan(scene(np.stack([*buried, free]), [1.0] * 5 + [0.0], cell.static), cell.home)
        print(plan is None, stats.blockers["sampled"], stats.blockers["static"])
    """)
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    none, sampled, static = p.stdout.split()[-3:]
    assert none == "True" and int(sampled) > 0 and static == sampled, p.stdout


def test_a_box_4_mm_deep_in_a_wall_collides():
    """The wrist camera of a grasp in part B's run scenes, 4 mm deep in a bin wall (two of its corners inside the wall
    itself, before the static clearance grows it): coal 3.0.3's plain GJK, asked for no contact as pinocchio asks,
    reads it as free. Here the camera box rides 1 m behind the TCP, so nothing else of the gripper nears the wall."""
    from dataclasses import replace

    from pickalo.runtime.collision import CollisionWorld
    from pickalo.runtime.geometry import apply, inverse
    from pickalo.runtime.gripper import Box, Gripper
    from pickalo.runtime.kinematics import Kinematics

    T_world_camera = np.array([
        [-0.021008250149615663, 0.7611855695065549, -0.6481937844507873, -0.25161695739469064],
        [0.8856278098836223, -0.2866745405684104, -0.3653506400030389, -0.0932438746738255],
        [-0.4639202903370258, -0.581733819340833, -0.6681045783773205, -0.03735996801069323],
        [0.0, 0.0, 0.0, 1.0]])
    wall = StaticBox("bin_wall", (0.576, 0.012, 0.22), np.array([
        [2.67948966348186e-08, -0.9999999999999997, 0.0, -0.25600000000000006],
        [0.9999999999999997, 2.67948966348186e-08, 0.0, -5.1982099471548084e-09],
        [0.0, 0.0, 1.0, -0.09],
        [0.0, 0.0, 0.0, 1.0]]))
    camera = Box("camera", (0.09, 0.025, 0.025), transform(t=(0.0, 0.0, -1.0)))
    T_world_tcp = T_world_camera @ inverse(camera.T)
    depth = -wall.excess(apply(T_world_tcp, camera.corners())).max(axis=1)
    assert np.sort(depth)[-2:] == pytest.approx([0.0021, 0.0040], abs=1e-4)  # the ground truth: two corners inside

    planning, robot, _ = recipes()
    gripper = replace(Gripper.load("robotiq_2f85"), extra=(camera,))
    kin = Kinematics.from_recipes(robot, gripper, planning)
    world = CollisionWorld(kin, gripper, None, 0.05, np.array(robot.home, dtype=float), static_clearance=0.001)
    world.set_scene([wall])
    assert world.gripper_collides(T_world_tcp, ["static"])
    assert world.gripper_batch(T_world_tcp[None], np.array([gripper.stroke_max]), ("static",)).tolist() == [0]
    assert world.gripper_contacts(T_world_tcp, ["static"]) == [("camera", "bin_wall")]


def test_the_forearm_0_7_mm_deep_in_a_grown_wall_collides():
    """An approach of part B's run (s31_final30, minute 10.4) ended with the forearm's cylinder 0.28 mm from the bin
    wall nearest the robot, 0.72 mm inside the wall grown by the 1 mm static clearance. coal 3.0.3's GJK, asked for no
    contact as pinocchio asks (with Nesterov acceleration or without), read the pair as free; the simulated arm met the
    wall at 1721 N. Asked for the contact it runs to the answer (no miss in ~20,000 cylinder and box pairs 0.2-5 mm deep)."""
    from pickalo.runtime.collision import CollisionWorld
    from pickalo.runtime.gripper import Gripper
    from pickalo.runtime.kinematics import Kinematics

    q = np.array([-0.47291075580651043, -0.767348291758891, 2.291614741126813, -3.607431443906961, -2.111388397003295,
                  -0.43562171235439967])
    wall = StaticBox("bin_wall", (0.576, 0.012, 0.22), np.array([
        [2.67948966348186e-08, -0.9999999999999997, 0.0, -0.25600000000000006],
        [0.9999999999999997, 2.67948966348186e-08, 0.0, -5.1982099471548084e-09],
        [0.0, 0.0, 1.0, -0.09],
        [0.0, 0.0, 0.0, 1.0]]))
    planning, robot, _ = recipes()
    gripper = Gripper.load("robotiq_2f85")
    kin = Kinematics.from_recipes(robot, gripper, planning)
    world = CollisionWorld(kin, gripper, None, 0.05, np.array(robot.home, dtype=float), static_clearance=0.001)
    world.set_scene([wall])

    # The ground truth: points on the forearm cylinder's surface, placed by the joints, against the wall's box.
    arm = world.bodies[0]
    go = next(o for o in arm.robot_geom.geometryObjects if o.name == "link3_1")
    data = kin.model.createData()
    pin.forwardKinematics(kin.model, data, q)
    T = (data.oMi[go.parentJoint] * go.placement).homogeneous
    r, h = go.geometry.radius, go.geometry.halfLength
    a, z = np.meshgrid(np.linspace(0, 2 * np.pi, 721), np.linspace(-h, h, 201))
    surface = np.column_stack([r * np.cos(a).ravel(), r * np.sin(a).ravel(), z.ravel()]) @ T[:3, :3].T + T[:3, 3]
    gap = wall.excess(surface).max(axis=1).min()
    assert gap == pytest.approx(0.00028, abs=5e-5)  # outside the wall itself, inside it grown by 1 mm

    assert world.robot_collides(q, ["static"])
    assert world.robot_contacts(q, ["static"]) == [("link3_1", "bin_wall")]
    assert not world.robot_screen(q[None], ["static"])[0]  # the boxes bounding the pieces cannot tell; coal must
