"""The planner built from the recipes and a real bundle (sample part B through ingest, symmetry, grasps)."""

from __future__ import annotations

import numpy as np
import pytest

from pickalo.runtime.geometry import axis_angle, transform
from pickalo.runtime.grasp_planning import GraspPlanner
from pickalo.runtime.gripper import Gripper

from planning_cell import recipes
from planning_cell import scene as make_scene


@pytest.mark.slow
def test_a_bundles_grasps_plan_a_pick_of_part_b(sample_parts, bundle_factory):
    bundle = bundle_factory(sample_parts["part_b"], ["stages=[ingest,symmetry,grasps]"])
    planning, robot, cell = recipes()
    planner = GraspPlanner.from_recipes(bundle, planning, robot, cell, Gripper.load("robotiq_2f85"))
    db = bundle.grasps
    # Part B is symmetric about its axis: every stored grasp comes back at each sampled turn, both flips.
    n_turns = len(bundle.symmetry.expand(np.deg2rad(planning.ranking.symmetry_step_deg)))
    assert len(db) * n_turns < len(planner.candidates) <= 2 * len(db) * n_turns
    assert set(planner.candidates.ids) == set(db.ids)
    # One part standing in the middle of the bin, one lying beside it.
    stand = planner.T_world_bin @ transform(t=(0.0, 0.0, 0.0))
    lie = planner.T_world_bin @ transform(axis_angle((1, 0, 0), np.pi / 2), (0.1, 0.0, 0.018))
    scene = make_scene(np.stack([stand, lie]), [0.9, 0.8], planner.world.static)
    plan, stats = planner.plan(scene, np.array(robot.home))
    assert plan is not None, stats.failures
    m = int(np.flatnonzero(planner.candidates.ids == plan.grasp_id)[0])
    assert plan.width == pytest.approx(planner.candidates.width[m])
    assert plan.width == pytest.approx(db.width[list(db.ids).index(plan.grasp_id)])
    np.testing.assert_allclose(planner.kin.fk(plan.phase("approach").end), plan.T_world_tcp, atol=1e-3)
    assert plan.duration > 0 and stats.cpu_planning > 0


@pytest.mark.parametrize("step", [0.0, -12.0, 400.0])
def test_a_symmetry_step_outside_a_turn_is_a_config_error(sample_parts, bundle_factory, step):
    from omegaconf import OmegaConf

    from pickalo.runtime.errors import ConfigError

    bundle = bundle_factory(sample_parts["part_b"], ["stages=[ingest,symmetry,grasps]"])
    planning, robot, cell = recipes()
    planning = OmegaConf.merge(planning, {"ranking": {"symmetry_step_deg": step}})
    with pytest.raises(ConfigError, match="symmetry_step_deg must be in"):
        GraspPlanner.from_recipes(bundle, planning, robot, cell, Gripper.load("robotiq_2f85"))
