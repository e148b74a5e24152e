"""The simulated UR5e and gripper: timed motions, collisions, and grasps decided by physics."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from omegaconf import OmegaConf

from pickalo.runtime.cell import Gripper, Robot
from pickalo.runtime.errors import InputError
from pickalo.runtime.geometry import apply, axis_angle, transform
from pickalo.runtime.sim.cell import SimCell
from sim_helpers import joints_for, kinematics, lifted, top_down

THICK = 0.015  # part A: a 50 x 30 x 15 mm plate, lying flat it is grasped across its 30 mm


def flat_part_cell(recipe, part_a, yaw: float = 0.4, at=(0.05, 0.02)):
    """A cell whose only part lies flat on the bin floor at a known pose."""
    cell = SimCell(recipe, part_a, seed=0, parts=1)
    w = cell.world
    w.place(1, w.bin.T_world_bin @ transform(axis_angle([0, 0, 1], yaw), (*at, THICK / 2 + 0.001)))
    w.settle(2.0)
    return cell


def reach(cell, lift: float = 0.25):
    """Scripted top-down approach to part 1 across its 30 mm side, from its ground-truth pose, the fingers open
    around it: its pose, the joints `lift` above the grasp, and the two motions."""
    T = cell.world.part_pose(1)
    assert T[2, 2] > 0.999  # still flat
    # Fingertips 2 mm above the floor: the TCP (pad centres) sits tip + 2 mm above the bottom.
    tcp = top_down(T[:3, 1], T[:3, 3] + [0, 0, -THICK / 2 + cell.gripper_model.tip + 0.002])
    q_pre, q_grasp, q_up = joints_for(kinematics(cell), [lifted(tcp, 0.12), tcp, lifted(tcp, lift)], cell.robot.joints())
    moves = [cell.robot.execute(q_pre[None])]
    cell.gripper.open()
    moves.append(cell.robot.execute(q_grasp[None]))
    return T, q_up, moves


def grasp(cell, force: float = 100.0, lift: float = 0.25):
    """Scripted top-down grasp of part 1 across its 30 mm side, from its ground-truth pose."""
    T, q_up, moves = reach(cell, lift)
    cell.gripper.close(force)
    width = cell.gripper.width()
    t_lift = cell.robot.now()
    moves.append(cell.robot.execute(q_up[None]))
    return T, width, t_lift, moves


def test_the_sim_devices_implement_the_cell_protocols(recipe, part_a):
    cell = SimCell(recipe, part_a, seed=0, parts=0)
    try:
        assert isinstance(cell.robot, Robot) and isinstance(cell.gripper, Gripper)
        with pytest.raises(InputError):
            cell.robot.execute(np.zeros((2, 5)))
        with pytest.raises(InputError):
            cell.robot.execute(np.array([[0, 0, 4.0, 0, 0, 0]]))  # elbow beyond +-pi
    finally:
        cell.close()


def test_a_motion_takes_the_time_the_ur5e_limits_allow(recipe, part_a):
    cell = SimCell(recipe, part_a, seed=0, parts=0)
    try:
        q0 = cell.robot.joints()
        q1 = q0 + np.array([1.2, 0, 0, 0, 0, 0])  # shoulder pan, away from everything
        t0 = cell.robot.now()
        r = cell.robot.execute(q1[None])
        v, a = recipe.robot.speed[0], recipe.robot.acceleration[0]
        expected = 1.2 / v + v / a if 1.2 > v * v / a else 2 * np.sqrt(1.2 / a)
        assert r.completed and not r.collisions
        assert abs(r.duration - expected) < 0.01 and abs(cell.robot.now() - t0 - r.duration) < 1e-9
        np.testing.assert_allclose(cell.robot.joints(), q1, atol=2e-3)
        half = cell.robot.execute(q0[None], speed=0.5)  # half speed: twice the time
        assert abs(half.duration - 2 * expected) < 0.02
    finally:
        cell.close()


def test_a_trajectory_through_the_bin_wall_is_a_collision(recipe, part_a):
    cell = SimCell(recipe, part_a, seed=0, parts=0)
    try:
        kin, w = kinematics(cell), cell.world
        lx, ly, h = w.bin.inner
        inside = w.bin.T_world_bin @ transform(t=(0.0, 0.0, 0.06))
        outside = w.bin.T_world_bin @ transform(t=(0.0, ly / 2 + 0.12, 0.06))  # beyond the +y wall, below the rim
        q_in, q_out = joints_for(kin, [top_down(w.bin.T_world_bin[:3, 0], inside[:3, 3]),
                                       top_down(w.bin.T_world_bin[:3, 0], outside[:3, 3])], cell.robot.joints())
        cell.robot.reset_joints(q_in)
        r = cell.robot.execute(q_out[None])
        assert not r.completed  # a protective stop
        hits = {(c.link, c.other) for c in r.collisions}
        assert any(other == "bin" for _, other in hits), hits
        assert max(c.force for c in r.collisions) > recipe.cell.robot.stop_force  # what it stopped on pushed hardest
        assert r.duration < 0.9 * cell.robot.execute(q_in[None]).duration + 1.0  # stopped early
    finally:
        cell.close()


def test_a_free_motion_reports_no_collision(recipe, part_a):
    cell = SimCell(recipe, part_a, seed=0, parts=30)
    try:
        r = cell.robot.execute(np.array([recipe.robot.scan, recipe.robot.home]))
        assert r.completed and r.collisions == [] and r.duration > 0.3
    finally:
        cell.close()


def test_a_scripted_grasp_lifts_the_part_and_the_encoder_reads_its_width(recipe, part_a):
    cell = flat_part_cell(recipe, part_a)
    try:
        T0, width, t_lift, moves = grasp(cell)
        assert all(m.completed and not m.collisions for m in moves), [m.collisions for m in moves]
        assert abs(width - 0.032) < 0.0015  # the part's 30 mm side on Bullet's 1 mm margin of each hull (see below)
        T1 = cell.world.part_pose(1)
        assert T1[2, 3] - T0[2, 3] > 0.2  # lifted with the gripper
        # Held with the full grip force, the pads rest on Bullet's 1 mm collision margin of each hull:
        # the encoder reads ~2 mm more than the part, once closed as all the way up (the grip force squeezes from the
        # first contact: a velocity motor left pushing pressed the pads ~1.5 mm into the part, then let go).
        assert abs(cell.gripper.width() - 0.032) < 0.0015 and abs(cell.gripper.velocity()) < 0.005
        trace = cell.gripper.trace(t_lift)
        assert len(trace) > 50 and np.all(trace[:, 1] > 0.025)  # held all the way up
    finally:
        cell.close()


def test_a_close_ends_once_the_width_holds_however_the_speed_samples_jitter(recipe, part_a):
    """Squeezing a part in a heap, the encoder's speed samples jitter by tens of mm/s each step while the width holds
    within ~0.1 mm: close() returns once the width has held for settle_time (the stroke here takes ~0.35 s), not at its
    time limit (~1.2 s in all), and the part is held as before."""
    cell = flat_part_cell(recipe, part_a)
    try:
        reach(cell)
        g, flips = cell.gripper, itertools.count()
        encoder = g._state
        g._state = lambda: (lambda w, v: (w, v + 0.03 * (-1) ** next(flips)))(*encoder())  # +-30 mm/s, every sample
        t = cell.robot.now()
        g.close(100.0)
        took = cell.robot.now() - t
        g._state = encoder
        assert took < 0.6, took
        assert abs(g.width() - 0.032) < 0.0015  # the part's 30 mm side, as in the scripted grasp above
    finally:
        cell.close()


def test_closing_on_empty_space_reads_zero_width(recipe, part_a):
    cell = flat_part_cell(recipe, part_a, at=(-0.15, 0.08))
    try:
        kin, w = kinematics(cell), cell.world
        empty = w.bin.T_world_bin @ transform(t=(0.15, -0.08, 0.05))  # far from the part
        q = joints_for(kin, [top_down([1.0, 0, 0], empty[:3, 3])], cell.robot.joints())
        cell.robot.execute(q)
        cell.gripper.open()
        assert cell.gripper.width() > 0.08
        cell.gripper.close(50.0)
        assert cell.gripper.width() < 1e-4  # the paper's empty-grasp check: d < 0.1 mm
    finally:
        cell.close()


def test_a_weak_slippery_grasp_slips_and_the_velocity_check_sees_it(recipe, part_a):
    slippery = OmegaConf.merge(recipe, {"cell": {"gripper": {"pad_friction": 0.02}}})
    cell = flat_part_cell(slippery, part_a)
    try:
        T0, width, t_lift, moves = grasp(cell, force=20.0)  # 2 * 0.02 * 20 N < the part's 1.6 N weight
        assert 0.028 < width < 0.036  # it closed on the part (free to turn a little on slippery pads) ...
        assert cell.world.part_pose(1)[2, 3] - T0[2, 3] < 0.05  # ... which stayed behind
        trace = cell.gripper.trace(t_lift)
        assert np.abs(trace[:, 2]).max() > 0.01  # the fingers closed on while lifting
        assert cell.gripper.width() < 1e-3
    finally:
        cell.close()


def test_a_part_released_over_the_tray_leaves_the_bin(recipe, part_a):
    cell = flat_part_cell(recipe, part_a)
    try:
        grasp(cell, lift=0.35)  # clear of the rim
        p = recipe.cell.place
        over = np.array([*p.center, recipe.cell.table.top_z + p.height + 0.08])
        q = joints_for(kinematics(cell), [top_down([1.0, 0, 0], over + [0, 0, 0.2]), top_down([1.0, 0, 0], over)],
                       cell.robot.joints())
        r = cell.robot.execute(q)
        assert r.completed and 1 in cell.world.parts  # carried, still held
        cell.gripper.open()
        cell.world.step(60)
        assert 1 not in cell.world.parts and cell.world.removed == [1]
    finally:
        cell.close()


@pytest.fixture(scope="module")
def part_b(bundle_factory, sample_parts):
    return bundle_factory(sample_parts["part_b"], ["stages=[ingest]"])


def test_a_part_held_by_a_thin_rim_neither_drifts_nor_swings(recipe, part_b):
    """Part B held across its 5 mm flange, its axis horizontal: the body hangs 14 mm off the grasp
    axis. The coupled fingers keep it centred (uncoupled, the pair drifted ~5 mm/s along the
    closing axis: 4 mm here) and the pads' torsional friction keeps it from swinging about that
    axis (with point contacts only it swings through ~30 degrees and back)."""
    import pybullet as pb

    cell = SimCell(recipe, part_b, seed=0, parts=1)
    try:
        w, kin = cell.world, kinematics(cell)
        tcp_pose = lambda: cell.robot.flange_pose() @ cell.gripper_model.T_flange_tcp  # noqa: E731
        # TCP x across the flange (radius 18 mm) at its mid-plane, approaching along the part's y.
        T_obj_tcp = transform(np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]), (0.0, 0.0, 0.0025))
        T = top_down([1.0, 0, 0], w.bin.T_world_bin[:3, 3] + [0.0, 0.0, 0.12])  # in free air over the bin
        q_pre, q_grasp, q_up = joints_for(kin, [lifted(T, 0.08), T, lifted(T, 0.1)], cell.robot.joints())
        cell.robot.reset_joints(q_pre)
        pb.setGravity(0, 0, 0, physicsClientId=w.client)  # the part floats where it is put while the fingers close
        w.place(1, T @ np.linalg.inv(T_obj_tcp))
        cell.gripper.open(0.04)
        cell.robot.execute(q_grasp[None], speed=0.5)
        cell.gripper.close(100.0)
        cell.robot.wait(0.1)  # the squeeze settles (the fingers centre on the part)
        assert abs(cell.gripper.width() - 0.038) < 0.003  # the 36 mm flange + Bullet's hull margin
        held = np.linalg.inv(tcp_pose()) @ w.part_pose(1)
        pb.setGravity(0, 0, -recipe.cell.physics.gravity, physicsClientId=w.client)
        cell.robot.wait(0.5)
        assert cell.robot.execute(q_up[None]).completed
        cell.robot.wait(0.3)
        now = np.linalg.inv(tcp_pose()) @ w.part_pose(1)
        turn = np.degrees(np.arccos(np.clip((np.trace(held[:3, :3].T @ now[:3, :3]) - 1) / 2, -1, 1)))
        assert np.linalg.norm(now[:3, 3] - held[:3, 3]) < 1e-3 and turn < 3.0, (now[:3, 3] - held[:3, 3], turn)
    finally:
        cell.close()


@pytest.mark.parametrize("bad", ["cell.gripper.pad_patch_radius=-0.001", "cell.gripper.coupling_force=0",
                                 "cell.gripper.contact_fraction=1.0", "cell.gripper.stall_speed=0", "cell.gripper.settle_time=-0.05",
                                 "cell.robot.stop_window=0", "cell.physics.wake_force=-1"])
def test_out_of_range_gripper_and_stop_settings_are_refused(tmp_path, part_a, bad):
    from pickalo.runtime.errors import ConfigError
    from sim_helpers import sim_recipe

    with pytest.raises(ConfigError, match=bad.split(".")[-1].split("=")[0]):
        SimCell(sim_recipe(tmp_path, bad), part_a, seed=0, parts=0)


@pytest.mark.parametrize("wake_force, gives_way", [(5.0, True), (1e9, False)])
def test_a_part_pushed_slowly_into_a_frozen_neighbour_moves_it(recipe, part_a, wake_force, gives_way):
    """The fingers push part 1 along the floor at a few cm/s into part 2, all parts frozen at rest, part 1 between
    two rails (parts 3 and 4) so it cannot turn aside. Too slow to wake part 2 by speed; pressed harder than the
    recipe's wake_force it wakes and gives way: the fingers push with a few newtons. With the rule off (a huge
    wake_force) part 2 holds like a wall until part 1, squeezed, jumps out: ~90 N on the fingers (in a heap, a
    protective stop)."""
    cfg = OmegaConf.merge(recipe, {"cell": {"physics": {"wake_force": wake_force}}})
    cell = SimCell(cfg, part_a, seed=0, parts=4)
    try:
        w, kin = cell.world, kinematics(cell)
        B = w.bin.T_world_bin
        for pid, (x, y) in {1: (0.0, 0.0), 2: (0.052, 0.0), 3: (0.0, 0.031), 4: (0.0, -0.031)}.items():
            w.place(pid, B @ transform(t=(x, y, THICK / 2 + 0.001)))
        w.settle(2.0)
        w.step(60)  # at rest long enough to freeze
        assert not w._awake
        before = w.part_pose(2)[:3, 3]
        z = cell.gripper_model.tip + 0.003  # fingertips 3 mm above the floor
        line = [top_down(B[:3, 0], apply(B, [x, 0.0, z])) for x in np.linspace(-0.045, -0.010, 8)]
        q = joints_for(kin, [lifted(line[0], 0.1), *line], cell.robot.joints())
        cell.robot.reset_joints(q[0])
        cell.gripper.open(0.0)  # pads together: one paddle (not closed on a part: what it touches is hit, not held)
        assert cell.robot.execute(q[1:2]).completed  # down behind part 1, touching nothing
        r = cell.robot.execute(q[2:], speed=0.05)
        push = max(c.force for c in r.collisions if c.other == "part:1")
        assert r.completed and (push < 30.0) == gives_way, push
        if gives_way:
            assert np.linalg.norm(w.part_pose(2)[:3, 3] - before) > 0.01
    finally:
        cell.close()


def test_a_part_touching_nothing_but_the_fingers_is_carried_not_hit(recipe, part_a):
    """Part A (30 mm across) caught between fingers held open at 24 mm, touching nothing else (no gravity: it
    floats where it is put): it rides on the arm, and what it presses on the fingers is not counted towards a
    protective stop (counted, a part caught on a finger stopped runs at the tray, every try to back out stopped
    again); the arm carries it off. Put down on the bin floor beside the fingers, it is not carried."""
    import pybullet as pb

    cell = SimCell(recipe, part_a, seed=0, parts=1)
    try:
        w, kin = cell.world, kinematics(cell)
        B = w.bin.T_world_bin
        T = top_down(B[:3, 1], apply(B, [0.0, 0.0, 0.15]))  # closing across the part's 30 mm (its y)
        q_air = joints_for(kin, [T], cell.robot.joints())[0]
        cell.robot.reset_joints(q_air)
        pb.setGravity(0, 0, 0, physicsClientId=w.client)
        cell.gripper.open(0.024)
        w.place(1, T @ transform(axis_angle([0, 0, 1], np.pi / 2)))  # its 30 mm side along the closing axis
        w.step(2)
        body = w.parts[1]
        touching = {cp[2] for cp in pb.getContactPoints(bodyA=body, physicsClientId=w.client) if cp[8] <= 0}
        assert touching == {w.robot} and cell.robot._carried(body)
        r = cell.robot.execute((q_air + np.array([0.3, 0, 0, 0, 0, 0]))[None])
        assert r.completed and any(c.other == "part:1" for c in r.collisions)
        tcp = cell.robot.flange_pose() @ cell.gripper_model.T_flange_tcp
        assert np.linalg.norm(w.part_pose(1)[:3, 3] - tcp[:3, 3]) < 0.02  # carried along
        w.place(1, B @ transform(t=(0.1, 0.0, THICK / 2 - 0.0005)))  # on the floor (0.5 mm into it)
        w.step(2)
        assert not cell.robot._carried(w.parts[1])
    finally:
        cell.close()
