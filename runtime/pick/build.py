"""Assemble a pick run from recipes/run.yaml: the cell, perception, planning, viewpoints.

The only place that knows which cell it builds: `cell: sim` is the simulated cell of
runtime/sim; a real cell's drivers come with a later issue and will plug in here behind
the same Camera / Robot / Gripper protocols. Everything after this is cell-agnostic.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from pickalo.runtime.buffer import PoseBuffer
from pickalo.runtime.bundle import Bundle, load_bundle
from pickalo.runtime.cell import Camera, Gripper, Robot, pose_from_recipe
from pickalo.runtime.collision import cell_geometry
from pickalo.runtime.depth import make_depth_estimator
from pickalo.runtime.errors import BundleError, ConfigError
from pickalo.runtime.grasp_planning import GraspPlanner
from pickalo.runtime.geometry import F64, inverse, transform
from pickalo.runtime.gripper import Box
from pickalo.runtime.gripper import Gripper as GripperModel
from pickalo.runtime.partmodel import PartModel
from pickalo.runtime.pick.pipeline import Perception, PickPipeline, recipe_distance, recipe_ring, stereo_rig
from pickalo.runtime.pick.worker import Worker
from pickalo.runtime.pose import make_pose_estimator
from pickalo.runtime.scene import SceneBuilder
from pickalo.runtime.segmenter import WEIGHTS, MaskRCNNSegmenter
from pickalo.runtime.symmetric import centre, pose_error
from pickalo.runtime.viewpoints import Viewpoints

SEGMENTERS = ("maskrcnn", "oracle")
POSES = ("estimator", "oracle")


@dataclass
class Run:
    """What the pick loop needs, built and wired."""

    camera: Camera
    robot: Robot
    gripper: Gripper
    views: Viewpoints
    pipeline: PickPipeline
    bundle: Bundle
    sim: Any | None  # the SimCell (ground truth for the summary's cross-check; never for the loop)
    timer: Callable[[], float]  # what a job's compute is measured with
    model: PartModel

    def truth(self, T_world_obj: F64) -> dict[str, float] | None:
        """Simulation only, for the reader of the log: how far the pose a pick used lay from the part
        nearest to it when the pick started (symmetry-aware), telling perception misses from grasp physics."""
        if self.sim is None:
            return None
        poses = self.sim.world.part_poses()
        if not poses:
            return None
        ids = list(poses)
        c = centre(np.stack([poses[i] for i in ids]), self.model.centroid)
        k = int(np.argmin(np.linalg.norm(c - centre(T_world_obj, self.model.centroid), axis=1)))
        re, te = pose_error(T_world_obj, poses[ids[k]], self.model.symmetry, self.model.centroid)
        return {"part": int(ids[k]), "te_mm": te * 1e3, "re_deg": float(np.degrees(re)),
                "awake": self.sim.world.awake_count()}  # parts the physics moves (its cost per step)

    def landed(self) -> dict[int, str]:
        """Simulation only, for the reader of the log: every part out of the bin so far and where it went ("tray",
        "table"). A pick the encoders called a slip may have delivered its part, a "picked" one dropped it or
        delivered a neighbour instead."""
        return {} if self.sim is None else dict(self.sim.world.landed)

    def worker(self) -> Worker:
        return Worker(self.pipeline, self.timer)

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()


def bundle_for(path: Any, segmenter: str) -> Bundle:
    """The run's bundle; with the maskrcnn segmenter it must hold a trained detector."""
    if path is None:
        raise ConfigError("bundle=... is required: an object bundle directory (make object OBJ=part.stl builds bundles/<name>)")
    p = Path(str(path))
    if not (p / "bundle.json").is_file():
        raise BundleError(f"no bundle at {p}: build it with `make object OBJ=work/parts/{p.name}.stl` "
                          f"(`make parts` writes the sample parts) or pass bundle=<dir>")
    bundle = load_bundle(p)
    if segmenter == "maskrcnn" and not bundle.has(WEIGHTS):
        raise BundleError(f"bundle {p} has no detector ({WEIGHTS}): run the synth and train stages "
                          f"(`make object OBJ=work/parts/{bundle.name}.stl`, the quick profile by default), "
                          "or, for a simulated ablation only, pass segmenter=oracle (the simulator's masks)")
    return bundle


def with_camera(grip: GripperModel, T_flange_cam: F64, body: Any) -> GripperModel:
    """The gripper model carrying the wrist camera's housing (a box in the cam frame), so that
    planning keeps the camera, which rides on the flange beside the gripper, clear of the bin."""
    T_tcp_cam = inverse(grip.T_flange_tcp) @ T_flange_cam
    box = Box("camera", tuple(float(v) for v in body.size), T_tcp_cam @ transform(t=[float(v) for v in body.center]))
    return replace(grip, extra=(*grip.extra, box))


def compute_timer(clock: str) -> Callable[[], float]:
    """`wall`: the worker's wall time (what the robot waits for on a dedicated machine); `thread`:
    the worker thread's CPU time, unaffected by other load on a shared machine (torch and OpenCV
    are kept to the calling thread so their work counts; embree's own threads do not)."""
    if clock == "wall":
        return time.perf_counter
    if clock == "thread":
        import cv2
        import torch

        torch.set_num_threads(1)
        cv2.setNumThreads(1)
        return time.thread_time
    raise ConfigError(f"compute_clock={clock!r}: wall or thread")


def detection_threshold(value: Any) -> float | None:
    """The run recipe's perceive.score_threshold, checked: a score in (0, 1], or None for the bundle detector's own."""
    if value is None:
        return None
    try:
        t = float(value)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"perceive.score_threshold={value!r}: a detection score in (0, 1], or null (the bundle's)") from e
    if not 0 < t <= 1:
        raise ConfigError(f"perceive.score_threshold={t}: a detection score in (0, 1], or null (the bundle's)")
    return t


def proposal_count(value: Any) -> int | None:
    """The run recipe's perceive.proposals, checked: a whole number >= 1, or None for the bundle detector's own."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"perceive.proposals={value!r}: a whole number of region proposals >= 1, or null (the bundle's)")
    return value


SAVE_SCENES = ("none", "early_exits", "all")


def save_scenes(cfg: Any) -> str:
    """The run recipe's save_scenes (which scenes go to DIR/scenes/), checked."""
    if cfg.save_scenes not in SAVE_SCENES:
        raise ConfigError(f"run recipe: save_scenes={cfg.save_scenes!r}: one of {', '.join(SAVE_SCENES)}")
    if cfg.save_scenes != "none" and cfg.out is None:
        raise ConfigError(f"save_scenes={cfg.save_scenes} needs out=DIR: the scenes go to DIR/scenes/")
    return cfg.save_scenes


def truth_arrays(truth: Any) -> dict[str, np.ndarray]:
    """A simulated frame's truth for a saved scene, read offline only: every part's id and T_world_obj. The worker
    saves during its job, and the loop never captures while a job is in flight: the last capture is the job's."""
    ids = sorted(truth.part_poses)
    return {"truth_ids": np.array(ids, dtype=np.int64),
            "truth_poses": np.array([truth.part_poses[i] for i in ids], dtype=np.float64).reshape(-1, 4, 4)}


def make_planner(cfg: Any, bundle: Bundle) -> GraspPlanner:
    """The run's grasp planner: its gripper carries the wrist camera's housing."""
    grip = with_camera(GripperModel.from_recipe(cfg.gripper), pose_from_recipe(cfg.robot.T_flange_cam), cfg.camera.body)
    return GraspPlanner.from_recipes(bundle, cfg.planning, cfg.robot, cfg.cell, grip)


def build(cfg: Any) -> Run:
    if cfg.segmenter not in SEGMENTERS:
        raise ConfigError(f"segmenter={cfg.segmenter!r}: one of {', '.join(SEGMENTERS)}")
    if cfg.poses not in POSES:
        raise ConfigError(f"poses={cfg.poses!r}: one of {', '.join(POSES)}")
    if not 0 < float(cfg.oracle_min_overlap) <= 1:
        raise ConfigError(f"oracle_min_overlap={cfg.oracle_min_overlap}: a fraction of a mask, in (0, 1]")
    timer = compute_timer(cfg.compute_clock)
    which = save_scenes(cfg)
    scenes = None if which == "none" else Path(cfg.out) / "scenes"
    bundle = bundle_for(cfg.bundle, cfg.segmenter)
    if cfg.cell.name != "sim":
        raise ConfigError(f"cell={cfg.cell.name!r}: only the simulated cell (cell=sim) exists so far; "
                          "the real cell's drivers come with a later issue")
    from pickalo.runtime.sim.cell import SimCell
    from pickalo.runtime.sim.oracle import OraclePoseEstimator, OracleSegmenter

    model = PartModel.from_bundle(bundle)
    scene = SceneBuilder(model, cfg.perception.scene)  # its recipe checks: before the cell's ~40 s build
    threshold = detection_threshold(cfg.perceive.score_threshold)  # and these
    proposals = proposal_count(cfg.perceive.proposals)
    recipe_distance(cfg.perceive.wall_margin, "perceive.wall_margin")
    recipe_ring(cfg.perception.instances.ring)
    recipe_distance(cfg.perception.rejection.static_depth, "perception recipe rejection.static_depth")
    p = cfg.perception
    estimator = None if cfg.poses == "oracle" else make_pose_estimator(model, p.pose, int(cfg.planning.seed))  # and its
    sim = SimCell(cfg, bundle, seed=cfg.seed, parts=cfg.parts)
    try:
        camera, robot, gripper = sim.camera, sim.robot, sim.gripper
        if cfg.segmenter == "oracle":
            # The truth of the last capture: the loop never captures while a job on another frame is in flight.
            segmenter = OracleSegmenter(lambda: sim.truth().mask, int(cfg.oracle_min_pixels))
        else:
            segmenter = MaskRCNNSegmenter.from_bundle(bundle, threshold, cfg.device, proposals)
        static, T_world_bin, _ = cell_geometry(cfg.cell)
        perception = Perception(
            make_depth_estimator(p.depth), segmenter,
            OraclePoseEstimator(sim.truth, float(cfg.oracle_min_overlap)) if estimator is None else estimator, PoseBuffer(model, p.buffer),
            scene, static, stereo_rig(camera), model.centroid,
            SimpleNamespace(rejection=p.rejection, max_instances=cfg.perceive.max_instances,
                           wall_margin=cfg.perceive.wall_margin, ring=p.instances.ring, busy_distance=cfg.disturb_radius))
        planner = make_planner(cfg, bundle)
        views = Viewpoints(planner.kin, planner.world, T_world_bin, cfg.planning.viewpoints, np.asarray(cfg.robot.home, dtype=np.float64))
    except BaseException:
        sim.close()
        raise
    return Run(camera, robot, gripper, views, PickPipeline(perception, planner, scenes, every=which == "all", extras=lambda: truth_arrays(sim.truth()),
                                                               heap_quantile=float(cfg.planning.viewpoints.follow_quantile)), bundle, sim, timer, model)
