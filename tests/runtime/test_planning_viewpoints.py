"""Viewpoints: reachable, collision-free camera poses on the hemisphere, handed out farthest-first."""

from __future__ import annotations

import math

import numpy as np
import pytest
from omegaconf import OmegaConf

from pickalo.runtime.errors import ConfigError
from pickalo.runtime.geometry import rotation_angle
from pickalo.runtime.viewpoints import Viewpoints, cap_directions

from planning_cell import make_cell

CENTRE = {"aims": [[0.0, 0.0]]}  # one cap over the bin's centre: what the cap's own tests look at (the recipe has two)


@pytest.fixture(scope="module")
def cell():
    c = make_cell()
    c.world.set_scene(c.static)
    return c


def test_cap_directions_cover_the_cap_top_first():
    u = cap_directions(200, math.radians(35))
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0)
    tilt = np.degrees(np.arccos(u[:, 2]))
    assert tilt.max() <= 35 + 1e-9 and tilt[0] < 3 and np.all(np.diff(u[:, 2]) < 0)
    # Equal-area bands: the mean direction is vertical (no side favoured).
    np.testing.assert_allclose(u[:, :2].mean(0), 0.0, atol=0.02)


@pytest.mark.parametrize("distance", [0.45, 0.8])
def test_every_kept_viewpoint_is_reachable_collision_free_and_looks_at_the_bin(cell, distance):
    cfg = OmegaConf.merge(cell.planning.viewpoints, CENTRE, {"working_distance": distance, "max_tilt_deg": 50})
    vps = Viewpoints(cell.kin, cell.world, cell.T_world_bin, cfg, cell.home)
    centre = cell.T_world_bin[:3, 3]
    assert 0 < len(vps) <= cfg.samples
    if distance > 0.7:  # far out, part of the cap is out of the arm's reach: those are dropped
        assert len(vps) < cfg.samples
    for v in vps.all:
        F = cell.kin.fk(v.q, "cam")
        assert np.linalg.norm(F[:3, 3] - v.T_world_cam[:3, 3]) < 1e-3 and rotation_angle(F, v.T_world_cam) < 2e-3
        assert cell.kin.within_limits(v.q) and not cell.world.robot_collides(v.q, ["static"])
        to_bin = centre - v.T_world_cam[:3, 3]
        assert np.linalg.norm(to_bin) == pytest.approx(cfg.working_distance)
        np.testing.assert_allclose(v.T_world_cam[:3, 2], to_bin / np.linalg.norm(to_bin), atol=1e-9)
        assert math.degrees(math.acos(-v.T_world_cam[2, 2])) <= cfg.max_tilt_deg + 1e-6


def test_viewpoints_come_farthest_first_and_reacquisition_takes_the_next(cell):
    vps = Viewpoints(cell.kin, cell.world, cell.T_world_bin, OmegaConf.merge(cell.planning.viewpoints, CENTRE), cell.home)
    pos = {v.index: v.T_world_cam[:3, 3] for v in vps.all}
    order = [vps.next().index for _ in range(len(vps))]
    assert sorted(order) == sorted(pos) and order[0] == vps.all[0].index
    for k in range(1, len(order)):
        used = np.array([pos[i] for i in order[:k]])
        gap = {i: np.linalg.norm(used - pos[i], axis=1).min() for i in pos if i not in order[:k]}
        assert gap[order[k]] == pytest.approx(max(gap.values()))  # the farthest from all used
    # All used: a new round starts, away from the last one.
    again = vps.next()
    assert again.index != order[-1]
    last = pos[order[-1]]
    assert np.linalg.norm(pos[again.index] - last) == pytest.approx(max(np.linalg.norm(p - last) for p in pos.values()))


def test_a_working_distance_out_of_reach_is_refused(cell):
    cfg = OmegaConf.merge(cell.planning.viewpoints, {"working_distance": 2.5, "samples": 6, "rolls_deg": [0]})
    with pytest.raises(ConfigError, match="reachable"):
        Viewpoints(cell.kin, cell.world, cell.T_world_bin, cfg, cell.home)


def test_following_the_heap_centres_the_cap_on_its_top(cell):
    """With follow_heap the cap's centre rises to the heap's top over the bin centre, in follow_step levels: every
    viewpoint then lies the working distance from it and looks at it; the handout goes on farthest-first over the cap's
    directions. Without it, or without a height, the cap stays on the floor."""
    cfg = OmegaConf.merge(cell.planning.viewpoints, CENTRE, {"follow_heap": True, "follow_step": 0.02})
    vps = Viewpoints(cell.kin, cell.world, cell.T_world_bin, cfg, cell.home)
    floor = list(vps.all)
    first = vps.next()
    vps.follow(0.109)
    aim = cell.T_world_bin[:3, 3] + np.array([0.0, 0.0, 0.10])  # level 5 of 2 cm
    assert vps.level == 5 and vps.all is not floor and len(vps) > 0
    for v in vps.all:
        to_aim = aim - v.T_world_cam[:3, 3]
        assert np.linalg.norm(to_aim) == pytest.approx(cfg.working_distance)
        np.testing.assert_allclose(v.T_world_cam[:3, 2], to_aim / np.linalg.norm(to_aim), atol=1e-9)
        assert not cell.world.robot_collides(v.q, ["static"])
    assert vps.next().index != first.index  # the used directions carry over
    raised = vps.all
    vps.follow(0.101)
    assert vps.all is raised  # the same level: solved once
    vps.follow(None)
    assert vps.level == 5
    vps.follow(-0.05)
    assert vps.level == 0 and [v.index for v in vps.all] == [v.index for v in floor]
    fixed = Viewpoints(cell.kin, cell.world, cell.T_world_bin, OmegaConf.merge(cfg, {"follow_heap": False}), cell.home)
    fixed.follow(0.1)
    assert fixed.level == 0
    with pytest.raises(ConfigError, match="follow_step"):
        Viewpoints(cell.kin, cell.world, cell.T_world_bin, OmegaConf.merge(cfg, {"follow_step": 0.0}), cell.home)
    with pytest.raises(ConfigError, match="follow_heap"):
        Viewpoints(cell.kin, cell.world, cell.T_world_bin, OmegaConf.merge(cfg, {"follow_heap": "nope"}), cell.home)


def test_several_aims_give_a_cap_over_each_handed_out_in_turn(cell):
    """Each aim (bin frame xy) has its own cap, the working distance from it, raised with the heap; the handout
    alternates the aims and is farthest-first within each; an aims entry that is no list of points is refused."""
    aims = [[-0.1, 0.0], [0.1, 0.0]]
    cfg = OmegaConf.merge(cell.planning.viewpoints, {"aims": aims, "follow_heap": True})
    vps = Viewpoints(cell.kin, cell.world, cell.T_world_bin, cfg, cell.home)
    vps.follow(0.06)
    n = cfg.samples
    points = [cell.T_world_bin @ np.array([x, y, vps.level * cfg.follow_step, 1.0]) for x, y in aims]
    for v in vps.all:
        aim = points[v.index // n][:3]
        assert np.linalg.norm(aim - v.T_world_cam[:3, 3]) == pytest.approx(cfg.working_distance)
        np.testing.assert_allclose(v.T_world_cam[:3, 2], (aim - v.T_world_cam[:3, 3]) / cfg.working_distance, atol=1e-9)
    assert len({v.index for v in vps.all}) == len(vps) and {v.index // n for v in vps.all} == {0, 1}
    order = [vps.next() for _ in range(8)]
    assert [v.index // n for v in order] == [0, 1] * 4
    single = Viewpoints(cell.kin, cell.world, cell.T_world_bin, OmegaConf.merge(cfg, {"aims": [aims[0]]}), cell.home)
    single.follow(0.06)
    assert [v.index for v in order[::2]] == [single.next().index for _ in range(4)]  # aim 0's own farthest-first
    look = vps.next(vps.aim(order[-1]))  # a second look at aim 1's parts: its next viewpoint, and the turn stays
    assert vps.aim(look) == 1 and look.index not in {v.index for v in order}
    assert vps.aim(vps.next()) == 0 and vps.aim(vps.next()) == 1
    with pytest.raises(ConfigError, match="aims"):
        Viewpoints(cell.kin, cell.world, cell.T_world_bin, OmegaConf.merge(cfg, {"aims": [0.1, 0.0]}), cell.home)
