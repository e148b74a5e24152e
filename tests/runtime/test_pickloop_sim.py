"""The pick loop end to end on the simulated cell: sample part B (onboarded by the real
pipeline, no detector: the sim's oracle masks), the geometric estimator, the pose buffer,
the planner and pybullet physics.

The test's own ground truth comes from the simulator, never seen by the loop: a hook on the
physics steps makes a grasp empty (the part is taken away as the fingers start to close) or
makes it slip (once lifted, the pads lose their friction and the part drops out); the encoder checks
must say so. Undisturbed, the loop picks the parts and they leave the bin.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pybullet as pb
import pytest
import torch
from omegaconf import OmegaConf
from safetensors.torch import save_file

from pickalo.runtime.bundle import MANIFEST
from pickalo.runtime.collision import cell_geometry
from pickalo.runtime.config import compose, to_plain
from pickalo.runtime.errors import ConfigError
from pickalo.runtime.files import read_json, sha256_file, write_json
from pickalo.runtime.geometry import transform
from pickalo.runtime.pick.build import build, make_planner
from pickalo.runtime.pick.loop import LoopConfig, PickLoop, Stop
from pickalo.runtime.pick.runlog import RunLog, read_runlog
from pickalo.runtime.pick.worker import Job
from pickalo.runtime.scene import Scene
from pickalo.runtime.segmenter import CONFIG, WEIGHTS, build_maskrcnn
from pickalo.runtime.viewpoints import Viewpoint

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def bundle_b(sample_parts, bundle_factory):
    return bundle_factory(sample_parts["part_b"], ["stages=[ingest,symmetry,grasps]"])


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("sim_cache")


def recipe(bundle, cache, out, *overrides):
    return compose("run", [f"bundle={bundle.root}", "segmenter=oracle", f"cell.cache_dir={cache}", f"out={out}",
                           "stop.early_exits_in_row=8", *overrides])


def first_attempt_only():
    """A status callback that ends the run once the first attempt is logged."""
    done = []

    def status(s):
        if s["attempts"] and not done:
            done.append(1)
            raise Stop("the test has its attempt")

    return status


def run_loop(cfg, hook=None, status=None):
    run = build(cfg)
    try:
        if hook is not None:
            run.sim.world.hooks.append(lambda: hook(run))
        with RunLog(cfg.out) as log:
            s = PickLoop(run.camera, run.robot, run.gripper, run.views, run.worker(), log, LoopConfig.from_recipe(cfg),
                         status, truth=run.truth, landed=run.landed).run()
        return s, read_runlog(cfg.out), len(run.sim.world.removed), len(run.sim.world.parts)
    finally:
        run.close()


def with_detector(bundle, dest: Path) -> Path:
    """A copy of `bundle` holding an untrained Mask R-CNN (its threshold 0.5) biased to detect: for the detector
    bench's plumbing, not its figures."""
    shutil.copytree(bundle.root, dest)
    det = {**to_plain(compose("object", []).train.model), "num_classes": 2, "min_size": 96, "max_size": 128,
           "image_size": [128, 96], "score_floor": 0.0, "score_threshold": 0.5}
    torch.manual_seed(3)
    model = build_maskrcnn(det).eval()
    with torch.no_grad():
        model.roi_heads.box_predictor.cls_score.bias.copy_(torch.tensor([-1.0, 1.0]))
    (dest / WEIGHTS).parent.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(dest / WEIGHTS))
    write_json(dest / CONFIG, det)
    manifest = read_json(dest / MANIFEST)
    manifest["files"].update({rel: sha256_file(dest / rel) for rel in (WEIGHTS, CONFIG)})
    write_json(dest / MANIFEST, manifest)
    return dest


def held_part(run):
    """Ground truth: the id of the part nearest the TCP, and its distance (m)."""
    w = run.sim.world
    tcp = (run.robot.flange_pose() @ run.sim.gripper_model.T_flange_tcp)[:3, 3]
    best = min(((pid, float(((T[:3, 3] - tcp) ** 2).sum() ** 0.5)) for pid, T in w.part_poses().items()),
               key=lambda x: x[1], default=(None, 1e9))
    return best


def test_picks_parts_out_of_the_bin(bundle_b, cache, tmp_path):
    # One aim at the centre: in 8 parts' scenes of 3 targets and a voxel or two, one voxel of depth noise by a wall, which
    # a view aimed at the bin's end sees more of, put the heap's 0.9 quantile 7 cm above the truth's (checked below).
    cfg = recipe(bundle_b, cache, tmp_path / "run", "parts=8", "minutes=1.0", "save_scenes=all", "planning.viewpoints.aims=[[0.0,0.0]]")
    s, rec, removed, left = run_loop(cfg)
    # Every scene planned in was left as it was planned: an early exit's (the first frame's, at least: no track is
    # confirmed in one view) plans nothing again, a pick's plans a pick again (bench/replan.py times them).
    exits = [r for r in rec if r["kind"] == "early_exit"]
    att = [r for r in rec if r["kind"] == "attempt"]
    assert exits and all("scene" in r for r in exits + att)
    static = cell_geometry(cfg.cell)[0]
    planner = make_planner(cfg, bundle_b)
    c, heights = np.append(bundle_b.part["centroid"], 1.0), []
    for r in exits + att:
        scene, extra = Scene.load(tmp_path / "run" / r["scene"], static)
        assert len(scene.targets) == r["targets"] and len(scene.voxels) == r["voxels"] and (scene.octree is None) == (not r["voxels"])
        assert extra["q_start"].shape == (6,) and extra["T_world_cam"].shape == (4, 4)
        # ... with the depth its view saw (planning.ranking.hidden_grasps reads it), every scene.stride-th pixel
        v, stride = scene.view, int(cfg.perception.scene.stride)
        assert v.stride == stride and v.depth.shape == (-(-v.height // stride), -(-v.width // stride)) and (v.depth > 0).mean() > 0.5
        # The simulator's truth of the frame: every part in the cell, each target estimated on one of them.
        assert extra["truth_poses"].shape == (len(extra["truth_ids"]), 4, 4) and len(extra["truth_ids"]) >= 8 - removed
        near = [np.linalg.norm((extra["truth_poses"] @ c)[:, :3] - (t.T_world_obj @ c)[:3], axis=1).min() for t in scene.targets]
        assert all(d < 0.02 for d in near)
        assert (planner.plan(scene, extra["q_start"])[0] is None) == (r["kind"] == "early_exit")
        # The heap's top as the frame saw it (viewpoints.follow_heap aims there): the truth's, within a part's size;
        # unknown in a scene with neither targets nor voxels.
        truth_z = np.quantile((extra["truth_poses"] @ c)[:, 2], cfg.planning.viewpoints.follow_quantile) - planner.T_world_bin[2, 3]
        assert (r["heap_z"] is None) == (not scene.targets and not len(scene.voxels))
        assert r["heap_z"] is None or abs(r["heap_z"] - truth_z) < 0.03, (r["heap_z"], truth_z)
        heights += [r["heap_z"]] if r["heap_z"] is not None else []
    assert heights  # the run saw a heap
    # Parts really leave the bin. Not every reported pick need arrive: a part dropped on the
    # way to the tray passes the paper's encoder checks (they watch the close and the lift).
    assert s["picks"] >= 1 and removed >= 1
    assert rec[0]["kind"] == "start" and rec[-1]["kind"] == "end"
    for key in ("mpph", "sr", "eer", "attempts", "picks", "collisions", "sim_minutes", "wall_minutes",
                "planning_ms_p50", "planning_ms_p95"):
        assert key in s
    picked = [r for r in att if r["outcome"] == "picked"]
    assert all({"to_pregrasp", "approach", "close", "lift", "to_place", "release", "to_view"} <= set(r["phases"]) for r in picked)
    assert all(r["planning_ms"] > 0 and r["grasp_id"] and 0 < r["confidence"] <= 1 for r in picked)
    # Where a job's time went (a pick planned again at a recheck perceived nothing)
    assert any(r.get("pose_s", 0) > 0 and r["segment_s"] > 0 and r["depth_s"] >= 0 and r["buffer_scene_s"] > 0 for r in picked)
    # Why the plan tried what it tried: every candidate before the chosen one failed for one logged reason.
    assert all(sum(r["failures"].values()) == r["tried"] - 1 for r in att)
    # The simulator's word on each attempt's part (logged, never used): the delivered ones are the parts out of the bin.
    assert all("left_bin" in r["truth"] for r in att)
    assert 1 <= sum(r["truth"]["left_bin"] for r in att) <= removed
    assert sum(r["truth"]["left_bin"] for r in picked) >= 1
    assert all((r["truth"]["landed"] is None) != r["truth"]["left_bin"] for r in att)
    # Which parts each phase's links brushed: the phases that touched any, each naming the simulator's parts.
    assert all(set(r.get("touched", {})) == set(r.get("touched_parts", {})) for r in att)
    assert all(p.startswith("part:") and int(p[5:]) >= 0 for r in att for ps in r.get("touched_parts", {}).values() for p in ps)
    # Each part on the tray is logged once, with the attempt that brought it: the target or a neighbour.
    to_tray = [p for r in att for p in r["truth"]["to_tray"]]
    assert len(to_tray) == len(set(to_tray)) and set(to_tray) >= {r["truth"]["part"] for r in att if r["truth"]["landed"] == "tray"}
    assert any(r["truth"]["landed"] == "tray" for r in picked)  # released over it ...
    assert all(r["truth"]["landed"] == "tray" for r in picked if r["truth"]["left_bin"])  # ... as the arm left: none flung
    # bench/early_exits.py plans each early exit again in the truth and sorts it into one of its four counts.
    OmegaConf.save(cfg, tmp_path / "run" / "run.yaml", resolve=True)  # as `pickalo run` leaves it
    out = subprocess.run([sys.executable, "bench/early_exits.py", str(tmp_path / "run")], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).parents[2]).stdout.strip().splitlines()
    assert len(out) == len(exits) + 1 and f"{len(exits)} early exits planned again in the truth" in out[-1]
    assert sum(int(n) for n in re.findall(r" (\d+)(?:,|$)", out[-1].split(": ", 1)[1])) == len(exits)
    # bench/detector_recall.py renders the same views again for a detector: here the same part's bundle with an untrained
    # one biased to detect (its own threshold 0.5), as the run's recipe names it. One line a view (every 60th and every
    # early exit's), then one a threshold: the lower, the more masks, and no fewer parts found.
    OmegaConf.save(OmegaConf.merge(cfg, {"bundle": str(with_detector(bundle_b, tmp_path / "bundle"))}), tmp_path / "run" / "run.yaml")
    out = subprocess.run([sys.executable, "bench/detector_recall.py", str(tmp_path / "run")], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).parents[2]).stdout.strip().splitlines()
    logged = [r for r in rec if r.get("scene")]
    views = [r for k, r in enumerate(logged) if k % 60 == 0 or r["kind"] == "early_exit"]
    assert len(out) == len(views) + 1 + 4 and f"{len(views)} views" in out[len(views)]
    assert out[len(views) + 1].startswith("  score >= 0.5 (the run):")
    found, per_view = zip(*[map(float, re.findall(r": (\d+)%, (\d+) masks", line)[0]) for line in out[-4:]])
    assert list(found) == sorted(found) and list(per_view) == sorted(per_view) and per_view[-1] > 0


def test_save_scenes_is_one_of_three_and_needs_a_run_directory(bundle_b, cache, tmp_path):
    with pytest.raises(ConfigError, match="save_scenes=True: one of none, early_exits, all"):
        build(recipe(bundle_b, cache, tmp_path / "run", "save_scenes=true"))
    with pytest.raises(ConfigError, match="needs out=DIR"):
        build(compose("run", [f"bundle={bundle_b.root}", "segmenter=oracle", "save_scenes=early_exits"]))


def test_a_bad_pose_recipe_is_refused_before_the_cell_is_built(bundle_b, cache, tmp_path, monkeypatch):
    """The pose estimator's recipe checks, and the perception knobs', come before the simulated cell's build (~40-120 s);
    nothing is written."""
    import pickalo.runtime.sim.cell as sim_cell

    def no_cell(*a, **k):
        raise AssertionError("the cell was built before the recipe was checked")

    monkeypatch.setattr(sim_cell, "SimCell", no_cell)
    for bad in ("perception.pose.icp.converged=-1", "perception.pose.icp.converged=soon", "perception.pose.prior_min_score=often"):
        with pytest.raises(ConfigError, match=bad.split("=")[0].removeprefix("perception.pose.")):
            build(recipe(bundle_b, cache, tmp_path / "run", "poses=estimator", bad))
    assert not (tmp_path / "run").exists()
    for bad, says in (("perceive.wall_margin=-0.01", "wall_margin"), ("perceive.wall_margin=near", "wall_margin"),
                      ("perception.rejection.static_depth=deep", "static_depth"), ("perceive.proposals=0", "proposals"),
                      ("perception.instances.ring=[0.02,0.004]", "instances.ring")):
        with pytest.raises(ConfigError, match=says):
            build(recipe(bundle_b, cache, tmp_path / "run", bad))
    assert not (tmp_path / "run").exists()


def test_an_empty_grasp_is_caught_by_the_position_check(bundle_b, cache, tmp_path):
    taken = {}

    def take_the_part_away(run):
        g = run.gripper
        if g.closed and not taken:  # the close command was just given: the part vanishes from the fingers
            pid, d = held_part(run)
            if d < 0.05:
                w = run.sim.world
                pb.resetBasePositionAndOrientation(w.parts[pid], [0.4, 0.6, 0.5], [0, 0, 0, 1], physicsClientId=w.client)
                taken["pid"] = pid

    s, rec, _, _ = run_loop(recipe(bundle_b, cache, tmp_path / "run", "parts=8", "minutes=3"), take_the_part_away,
                            first_attempt_only())
    att = [r for r in rec if r["kind"] == "attempt"]
    assert taken and att[0]["outcome"] == "empty" and att[0]["width_closed"] < 1e-4
    assert "to_place" not in att[0]["phases"] and "lift" in att[0]["phases"]  # retracted straight up, not carried


def test_a_part_that_slips_out_in_the_lift_is_caught_over_the_tray(bundle_b, cache, tmp_path):
    state = {}

    def let_it_slip(run):
        g, w = run.gripper, run.sim.world
        if not g.closed or state.get("done"):
            state.pop("z0", None)
            return
        pid, d = held_part(run)
        if pid is None or d > 0.05:
            return
        z = w.part_pose(pid)[2, 3]
        state.setdefault("z0", z)
        if z > state["z0"] + 0.01:  # lifted 1 cm: the pads lose their grip and the part drops out of them
            for j in g.joints:  # (friction alone is not enough: a hull's facets can wedge between the pads)
                pb.changeDynamics(w.robot, j, lateralFriction=0.0, spinningFriction=0.0, physicsClientId=w.client)
            T = w.part_pose(pid)
            T[2, 3] -= 0.035
            w.place(pid, T)
            state["done"] = pid

    s, rec, _, _ = run_loop(recipe(bundle_b, cache, tmp_path / "run", "parts=8", "minutes=3"), let_it_slip, first_attempt_only())
    att = [r for r in rec if r["kind"] == "attempt"]
    assert state.get("done") and att[0]["outcome"] == "slip"
    # Lift and transport are one blended motion (the carry): the arm went on to the tray with empty fingers, found
    # shut there, and from there to the next viewpoint
    assert "closed to 0.00 mm during the carry" in att[0]["reason"] and att[0]["width_placed"] < 1e-4
    ph = att[0]["phases"]
    assert ph["lift"][1] == ph["to_place"][0] < ph["to_place"][1] <= ph["release"][0]


def test_a_plan_is_rechecked_against_a_later_frame_of_the_bin(bundle_b, cache, tmp_path):
    """Masked time's recheck, against the simulator's truth: a pick planned from one frame still holds in a later
    frame of the unchanged bin; it is refuted (a stage-1 collision) once another part lies where a finger goes (and
    what is planned again instead is clear of it), and (free space) once its own part is gone."""
    run = build(recipe(bundle_b, cache, tmp_path / "run", "parts=8", "save_scenes=early_exits"))
    try:
        pipe, robot, camera, w = run.pipeline, run.robot, run.camera, run.sim.world
        view = run.views.next()
        robot.execute(pipe.move(robot.joints(), view).waypoints)

        def job(**kw) -> Job:
            here = Viewpoint(view.index, robot.flange_pose() @ camera.T_flange_cam, robot.joints())
            return Job(0, camera.capture(), here, robot.joints(), view, **kw)

        pick = None
        for _ in range(3):  # a target is one seen in two views
            res = pipe(job())
            assert ("scene" in res.info) == (res.pick is None)  # save_scenes=early_exits: the scenes that gave no pick
            pick = pick or res.pick
        assert pick is not None
        assert pipe(job(recheck=pick)).stale is None

        part = min(w.part_poses().items(), key=lambda kv: np.linalg.norm(kv[1][:3, 3] - pick.T_world_obj[:3, 3]))[0]
        other = max(w.part_poses().items(), key=lambda kv: np.linalg.norm(kv[1][:3, 3] - pick.T_world_obj[:3, 3]))[0]
        was = w.part_pose(other)
        beside = transform(t=(pick.plan.opening / 2 + 0.01, 0.0, 0.0))  # TCP frame: x closes the fingers
        w.place(other, transform(t=(pick.plan.T_world_tcp @ beside)[:3, 3]))
        j = job(recheck=pick)
        res = pipe(j)
        assert res.stale == "stage1: gripper in collision"
        assert res.pick is not None  # planned again in that frame: a pick clear of it, from where the robot stands
        scene = pipe.perception.around(j.frame, j.view.T_world_cam, pick.targets, pick.plan.target, pick.voxels)
        assert pipe.planner.recheck(res.pick.plan, scene) is None and np.allclose(res.pick.start, robot.joints())
        w.place(other, was)
        assert pipe(job(recheck=pick)).stale is None

        w.place(part, transform(t=(0.4, 0.6, 0.5)))  # out of the bin and out of view
        assert pipe(job(recheck=pick)).stale == "free space where the target should be"
    finally:
        run.close()
