"""One job of the masked-time worker: a frame in, the next pick (or an early exit) out.

    frame -> depth (raw | sgbm) -> segment -> estimate poses -> rejection filter
          -> pose buffer -> scene (targets + static + voxels)
          -> candidates x grasps -> rank -> top fraction -> stage 1 -> stage 2 -> a Pick

A `Pick` is the planner's PickPlan plus what the robot needs after it: the motion from the
place pose to the next viewpoint (the next acquisition) and a retreat from the top of the
lift to that viewpoint, used when the gripper's checks fail.

While the robot picks one part, the next job already looks at the bin it is picking from
(masked time): that part (`busy`) and its neighbours within the run's `disturb_radius` (the
pick may move them) are not offered as targets, and its points stay in the scene as occupied
voxels until a later view shows it gone. Outcomes of finished attempts
reach the pose buffer with the next job (`picked`, `grasp_failed`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from pickalo.runtime import rejection
from pickalo.runtime.buffer import PoseBuffer, ViewEvidence
from pickalo.runtime.cell import Camera, Frame
from pickalo.runtime.collision import bin_walls
from pickalo.runtime.depth import DepthEstimator, DepthInput, StereoRig
from pickalo.runtime.errors import ConfigError
from pickalo.runtime.geometry import F64, inverse
from pickalo.runtime.grasp_planning import GraspPlanner, PickPlan
from pickalo.runtime.motion import Motion
from pickalo.runtime.pick.worker import Job, StepResult
from pickalo.runtime.pose import PoseEstimator, backproject
from pickalo.runtime.render import footprint, image_pixels
from pickalo.runtime.scene import Scene, SceneBuilder, StaticBox, Target, View, unique_cells
from pickalo.runtime.segmenter import Segmenter
from pickalo.runtime.symmetric import centre
from pickalo.runtime.viewpoints import Viewpoint


@dataclass(frozen=True)
class Pick:
    plan: PickPlan  # to_pregrasp, approach, lift, carry (or to_place)
    to_view: Motion  # place -> the next viewpoint (nothing held)
    retreat: Motion  # top of the lift -> the next viewpoint (after an empty grasp or a slip)
    view: Viewpoint  # the next viewpoint
    targets: tuple[Target, ...]  # the plan's scene's targets (plan.target indexes them): they explain a later view
    centre: F64  # (3,) the target's centroid in the world: what disturb_radius is measured from
    voxels: F64  # (N, 3) the plan's scene's occupied cube centres: a later view adds its own to them
    seen: View | None  # the plan's scene's view (GraspPlanner.unseen, hidden: which grasps it did not see)

    @property
    def start(self) -> F64:
        return self.plan.motions[0].start

    @property
    def T_world_obj(self) -> F64:
        """The target's fused pose."""
        return self.targets[self.plan.target].T_world_obj

    @property
    def confidence(self) -> float:
        return self.targets[self.plan.target].confidence


def stereo_rig(camera: Camera) -> StereoRig:
    """The IR pair of a `Camera`: rectified and registered to the colour frame (cell.Frame)."""
    K, size = camera.intrinsics.K, (camera.intrinsics.width, camera.intrinsics.height)
    return StereoRig(K_ir=K, baseline=float(camera.baseline), T_rgb_ir=np.eye(4), K_rgb=K, rgb_size=size)


def prominent_first(masks: np.ndarray, depth: np.ndarray, K: F64, T_world_cam: F64, ring: tuple[float, float],
                    stride: int = 4, walls: Sequence[StaticBox] = (), margin: float = 0.0) -> np.ndarray:
    """Instance order for the pose estimator: the parts that stand out most from what lies around them first. A mask's
    prominence is the median world height of its depth points (every `stride`-th pixel) less that of the band around
    it from ring[0] to ring[1] (m) beyond its edge; ties, and masks whose band has no depth, by height. A part on top
    of the heap or lying free on the floor stands out; one sunk between its neighbours or against a wall does not.
    Height alone gave the places of the free parts low on the floor, late in a run, to those along the walls. Masks
    whose median point lies within `margin` of one of the `walls` come after the others; masks without depth last."""
    if not len(masks):
        return np.zeros(0, dtype=int)
    h, w = depth.shape
    u, v = image_pixels(w, h, stride).T  # row-major: a (rows, cols) grid of every stride-th pixel
    grid = (-(-h // stride), -(-w // stride))
    P = backproject(depth, K, v, u) @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]  # world point of every sampled pixel
    D = depth[v, u].reshape(grid)  # camera depth on the grid
    valid = D > 0
    Z = np.where(valid, P[:, 2].reshape(grid), np.nan)
    top, prominence = np.full(len(masks), -np.inf), np.full(len(masks), -np.inf)
    near = np.zeros(len(masks), bool)
    for i, m in enumerate(masks):
        on = m[::stride, ::stride]  # the mask on the grid
        sel = on & valid
        if not sel.any():
            continue
        mid = np.median(P[sel.ravel()], axis=0)
        top[i] = float(mid[2])
        near[i] = margin > 0 and any(float(np.linalg.norm(np.maximum(b.excess(mid), 0.0))) < margin for b in walls)
        # the band in grid cells at the mask's distance; dilated on the grid (the image's would cost ~0.5 ms a mask)
        cells = [max(1, int(round(r * K[0, 0] / (stride * float(np.median(D[sel])))))) for r in ring]
        rows, cols = np.nonzero(on.any(axis=1))[0], np.nonzero(on.any(axis=0))[0]
        r0, r1 = max(0, rows[0] - cells[1] - 1), min(grid[0], rows[-1] + cells[1] + 2)
        c0, c1 = max(0, cols[0] - cells[1] - 1), min(grid[1], cols[-1] + cells[1] + 2)
        crop = on[r0:r1, c0:c1].astype(np.uint8)
        inner, outer = (cv2.dilate(crop, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2)) > 0 for r in cells)
        around = Z[r0:r1, c0:c1][outer & ~inner]
        around = around[np.isfinite(around)]
        if len(around):
            prominence[i] = top[i] - float(np.median(around))
    group = np.where(np.isfinite(top), near, 2)  # 0: the others, 1: against a wall, 2: no depth
    return np.lexsort((-top, -prominence, group))


def recipe_ring(value: Any) -> tuple[float, float]:
    """The perception recipe's instances.ring checked: two distances (m), the first below the second."""
    name = "perception recipe instances.ring"
    try:
        inner, outer = (recipe_distance(r, name) for r in value)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{name} is [inner, outer] (m), got {value!r}") from e
    if not inner < outer:
        raise ConfigError(f"{name} needs inner < outer, got {value!r}")
    return inner, outer


def recipe_distance(value: Any, name: str) -> float:
    """A recipe's distance in metres, checked: a number >= 0."""
    try:
        d = float(value)
    except (TypeError, ValueError):
        d = float("nan")
    if not d >= 0:
        raise ConfigError(f"{name} is a distance (m) >= 0, got {value!r}")
    return d


class Perception:
    """Frame -> Scene for the planner, keeping the pose buffer between views."""

    def __init__(self, depth: DepthEstimator, segmenter: Segmenter, poses: PoseEstimator, buffer: PoseBuffer,
                 builder: SceneBuilder, static: list[StaticBox], rig: StereoRig, centroid: F64, cfg: Any) -> None:
        """`cfg`: perception's `rejection` section and `instances.ring`, the run recipe's `perceive.max_instances` and
        `wall_margin`, and `busy_distance` (its disturb_radius: targets this near the part being picked meanwhile are
        not offered)."""
        self.depth, self.segmenter, self.poses, self.buffer, self.builder = depth, segmenter, poses, buffer, builder
        self.static, self.rig, self.centroid = list(static), rig, np.asarray(centroid, dtype=np.float64)
        self.rejection, self.busy_distance = cfg.rejection, float(cfg.busy_distance)
        self.max_instances, self.walls = int(cfg.max_instances), bin_walls(static)
        self.wall_margin = recipe_distance(cfg.wall_margin, "perceive.wall_margin")
        self.ring = recipe_ring(cfg.ring)
        recipe_distance(cfg.rejection.static_depth, "perception recipe rejection.static_depth")
        self.model_points = np.asarray(builder.model.mesh.vertices, dtype=np.float64)  # the rejection's static test
        if self.max_instances < 1:
            raise ConfigError(f"perceive.max_instances must be at least 1, got {self.max_instances}")
        self.association = float(buffer.cfg.distance)  # an estimate within this of a track's centroid fed it
        self.stopped: list[tuple[F64, float]] = []  # (points, cell time): where approaches were stopped
        self.seen = np.zeros((0, 3))  # the last perceived view's own voxel centres (scene.carry: the next scene's too)
        self._depth: tuple[Frame, np.ndarray] | None = None  # the last frame's depth: a recheck and the job after it share it

    def remember(self, points: F64, t: float) -> None:
        """Points the cell found occupied at cell time t (a stopped approach): in the scene for scene.stop_memory_s,
        kept as the centres of the scene's cubes they fill (thousands, not the ~10^5 sampled points, for every later view)."""
        res = float(self.builder.cfg.cube)
        cells = unique_cells(np.floor(np.asarray(points, dtype=np.float64).reshape(-1, 3) / res).astype(np.int64))
        self.stopped.append(((cells + 0.5) * res, float(t)))

    def depth_of(self, frame: Frame) -> np.ndarray:
        """The frame's depth (raw or stereo), computed once per frame."""
        if self._depth is None or self._depth[0] is not frame:
            self._depth = frame, self.depth.estimate(DepthInput(depth=frame.depth, ir_left=frame.ir_left,
                                                                ir_right=frame.ir_right, rig=self.rig, rgb=frame.rgb)).depth
        return self._depth[1]

    def around(self, frame: Frame, T_world_cam: F64, targets: Sequence[Target], k: int, voxels: F64) -> Scene | None:
        """A later view of an earlier scene (its targets and its voxels' centres), without perceiving it again: those
        targets where they were, the static cell, the earlier voxels and those of whatever in this view the targets do
        not explain (a part that moved, or a surface the earlier view did not see: a plan clear of both views' voxels
        holds under two samples of the depth noise, not one); or None where the view sees free space where target k
        should be (it is gone or has moved)."""
        depth, K, target = self.depth_of(frame), self.rig.K_rgb, targets[k]
        if self.buffer.contradicts(target.T_world_obj, ViewEvidence(depth, K, T_world_cam)):
            return None
        # Each target's own pixels, as perceive() takes them from the segmenter's masks: here its silhouette, and only
        # the pixels the scene samples (every stride-th).
        own, stride = np.zeros(depth.shape, bool), int(self.builder.cfg.stride)
        for t in targets:
            T_cam_obj = inverse(T_world_cam) @ t.T_world_obj
            if (box := footprint(self.builder.model.mesh, T_cam_obj, K, depth.shape[1], depth.shape[0])) is None:
                continue
            u0, v0, u1, v1 = box
            vv, uu = np.mgrid[-(-v0 // stride) * stride:v1:stride, -(-u0 // stride) * stride:u1:stride]
            uv = np.stack([uu.ravel(), vv.ravel()], axis=1)
            shows = self.builder.model.raycaster.depths(T_cam_obj, K, uv)[0] > 0  # the part's silhouette
            uv = uv[shows]
            own[uv[:, 1], uv[:, 0]] |= self.builder.explains(uv, depth[uv[:, 1], uv[:, 0]], K, T_world_cam, t.T_world_obj)
        return self.builder.build(depth, K, T_world_cam, targets, self.static, occupied=voxels, own=own)

    def perceive(self, frame: Frame, T_world_cam: F64, busy: F64 | None = None,
                 outcomes: list[tuple[int, str]] = ()) -> tuple[Scene, dict[str, Any]]:
        """The scene of one frame; `busy`: the world centroid of the part being picked meanwhile (Pick.centre)."""
        info: dict[str, Any] = {}
        tick = time.perf_counter
        t = tick()
        depth = self.depth_of(frame)
        info["depth_valid"] = float((depth > 0).mean())
        t, info["depth_s"] = tick(), tick() - t
        inst = self.segmenter.segment(frame.rgb)
        K = self.rig.K_rgb
        order = prominent_first(inst.masks, depth, K, T_world_cam, self.ring, walls=self.walls, margin=self.wall_margin)
        masks = [inst.masks[i] for i in order[:self.max_instances]]
        t, info["segment_s"] = tick(), tick() - t
        moved = [centre(self.buffer.tracks[tr].pose, self.centroid) for tr, _ in outcomes if tr in self.buffer.tracks]
        for track, reason in outcomes:  # first: a picked part's track (and its neighbours') is no prior
            self.buffer.invalidate(track, reason)
        T_cam_world = inverse(T_world_cam)
        est = self.poses.estimate(frame.rgb, depth, K, masks, [T_cam_world @ tr.pose for tr in self.buffer.confirmed()])
        kept = [e for e in est if rejection.check(e.T_cam_obj, self.centroid, masks[e.instance], depth, K, self.rejection).keep
                and not rejection.in_static(T_world_cam @ e.T_cam_obj, self.model_points, self.static, self.rejection)]
        t, info["pose_s"] = tick(), tick() - t
        tracks = self.buffer.update([T_world_cam @ e.T_cam_obj for e in kept], [e.score for e in kept],
                                    ViewEvidence(depth, K, T_world_cam))
        if busy is not None and tracks:  # the part being picked right now will be gone
            c = centre(np.stack([tr.pose for tr in tracks]), self.centroid)
            far = np.linalg.norm(c - np.asarray(busy, dtype=np.float64), axis=1) > self.busy_distance
            tracks = [tr for tr, ok in zip(tracks, far) if ok]
        targets = [Target(tr.id, tr.pose, tr.confidence) for tr in tracks]
        # Occupied voxels are what neither a target nor the static cell explains (paper: Scene
        # Representation). A target's own pixels (the masks of this view's estimates that fed its
        # track) are explained by association, not only by distance to its fused pose: fused from
        # several views, that pose can sit a few mm off this view's depth, and the leftover of
        # its own surface would block every grasp of it. Only the pixels the fused pose explains
        # within own_tolerance, though: a mask can cover a touching neighbour too.
        own = np.zeros(depth.shape, bool)
        if tracks and kept:
            c_est = centre(np.stack([T_world_cam @ e.T_cam_obj for e in kept]), self.centroid)
            for tr in tracks:
                d = np.linalg.norm(c_est - centre(tr.pose, self.centroid), axis=1)
                if d.min() < self.association:
                    own |= self.builder.on_target(depth, K, T_world_cam, tr.pose, masks[kept[int(np.argmin(d))].instance])
        # A segmented part without a target, its depth mostly missing (shiny), keeps its silhouette.
        has = depth > 0
        sparse = [m & ~own for m in inst.masks]
        sparse = [m for m in sparse if (n := m.sum()) and (m & has).sum() < float(self.builder.cfg.fill_below) * n]
        seen = np.any(sparse, axis=0) if sparse else None
        memory = float(self.builder.cfg.stop_memory_s)
        self.stopped = [(p, t0) for p, t0 in self.stopped if frame.stamp - t0 <= memory]
        carried = np.zeros((0, 3))
        if self.builder.cfg.carry and len(self.seen):  # the last view's voxels, where this one does not contradict them
            away = np.array([*moved, *([] if busy is None else [busy])]).reshape(-1, 3)
            carried = self.builder.carried(self.seen, depth, K, T_world_cam, targets, self.static, away,
                                           float(self.buffer.cfg.disturbed_radius))
        known = [p for p, _ in self.stopped] + [carried]
        occupied = np.concatenate(known)
        measured = self.builder.measure(depth, K, T_world_cam, targets, self.static, seen, own)
        scene = self.builder.assemble(measured, self.builder.view(T_world_cam, K, depth, own), targets, self.static, occupied)
        self.seen = measured
        info.update(buffer_scene_s=tick() - t, instances=len(inst), estimated=len(masks), poses=len(est),
                    from_prior=sum(bool(e.info.get("prior")) for e in est),
                    rejected=len(est) - len(kept), targets=len(targets), voxels=len(scene.voxels),
                    tracks=len(self.buffer.tracks), carried=len(carried))
        return scene, info


class PickPipeline:
    """The worker's step: perceive the job's frame, plan the pick from the job's start. With `scenes` (a directory),
    a scene that gives no pick (`every`: each scene planned) is left there (Scene.save, with the start joints and the
    camera pose), to be planned again offline: what blocked an early exit, what the run's planning cost. `extras`
    adds arrays to each (a simulated cell: the truth of the frame)."""

    def __init__(self, perception: Perception, planner: GraspPlanner, scenes: Path | None = None, every: bool = False,
                 extras: Callable[[], dict[str, np.ndarray]] | None = None, *, heap_quantile: float) -> None:
        """`heap_quantile`: of the scene's voxel and target heights, the one reported as the heap's top (heap_z)."""
        self.perception, self.planner, self.scenes, self.every, self.extras = perception, planner, scenes, every, extras
        if not 0 <= heap_quantile <= 1:
            raise ConfigError(f"planning recipe viewpoints.follow_quantile is a fraction in [0, 1], got {heap_quantile}")
        self.heap_quantile = float(heap_quantile)

    def heap_top(self, scene: Scene) -> float | None:
        """m over the bin's floor: the heap_quantile of the scene's voxel and target heights (None: an empty scene)."""
        z = np.concatenate([scene.voxels.reshape(-1, 3)[:, 2],
                            [centre(t.T_world_obj, self.perception.centroid)[2] for t in scene.targets]])
        return float(np.quantile(z, self.heap_quantile) - self.planner.T_world_bin[2, 3]) if len(z) else None

    def move(self, q_from: F64, view: Viewpoint) -> Motion | None:
        return self.planner.move("to_view", q_from, view.q)

    def recheck(self, job: Job) -> StepResult:
        """Whether the job's pick, planned from an earlier frame, still holds in the job's frame (`StepResult.stale`
        None); where it does not, the pick planned again in that frame (the earlier scene's targets, this view's
        voxels: tens of ms, no perception), or none (its target is gone, or nothing is feasible there)."""
        pick, t = job.recheck, time.perf_counter()
        scene = self.perception.around(job.frame, job.view.T_world_cam, pick.targets, pick.plan.target, pick.voxels)
        if scene is not None:  # ranked in the plan's order, whose candidates up to the plan's it resumes after
            scene.view = pick.seen
        why = "free space where the target should be" if scene is None else self.planner.recheck(pick.plan, scene)
        info: dict[str, Any] = {"voxels": None if scene is None else len(scene.voxels),
                                "heap_z": None if scene is None else self.heap_top(scene)}
        # The same targets, this view's voxels added to the plan's: the candidates ranked before the plan's fail again
        # (unless some were set aside untried: then from the top).
        after = pick.plan.candidate if pick.plan.resumable else None
        again = self.plan(scene, job, info, after=after) if why is not None and scene is not None else None
        info["recheck_ms"] = (time.perf_counter() - t) * 1e3
        return StepResult(again, None, info, stale=why)

    def plan(self, scene: Scene, job: Job, info: dict[str, Any], after: int | None = None) -> Pick | None:
        """The pick from job.q_start in `scene` (GraspPlanner.plan's `after`), its figures added to `info`."""
        plan, stats = self.planner.plan(scene, job.q_start, after)
        if after is not None:
            info["after"] = after
        info.update(candidates=stats.candidates, cut=stats.cut, skipped=stats.skipped, tried=stats.tried, stage1_passed=stats.stage1_passed,
                    deferred=stats.deferred, from_deferred=stats.from_deferred,
                    failures=dict(stats.failures), blockers=dict(stats.blockers), planning_ms=stats.t_planning * 1e3, planning_cpu_ms=stats.cpu_planning * 1e3, rank_ms=stats.t_rank * 1e3,
                    stage1_ms=stats.t_stage1 * 1e3, stage2_ms=stats.t_stage2 * 1e3, scene_ms=stats.t_scene * 1e3,
                    planning_timeout=bool(stats.failures.get("budget")) and stats.cpu_planning >= self.planner.timeout)
        moves = None  # to the next viewpoint from the release, and the retreat from the lift's top
        if plan is not None:
            moves = (self.planner.move("to_view", plan.release, job.next_view.q),
                     self.planner.move("retreat", plan.phase("lift").end, job.next_view.q))
            if any(m is None for m in moves):
                info["failures"]["no motion to the next viewpoint"] = 1
                moves = None
        if self.scenes is not None and (self.every or moves is None):
            path = self.scenes / f"job_{job.seq:05d}.npz"
            scene.save(path, q_start=job.q_start, **(self.extras() if self.extras else {}))
            info["scene"] = f"{self.scenes.name}/{path.name}"  # relative to the run directory
        if moves is None:
            return None
        return Pick(plan, *moves, job.next_view, tuple(scene.targets),
                    centre(scene.targets[plan.target].T_world_obj, self.perception.centroid), scene.voxels, scene.view)

    def __call__(self, job: Job) -> StepResult:
        if job.frame is None:  # a motion only (to the first viewpoint, or out of a fault)
            return StepResult(None, self.move(job.q_start, job.next_view))
        if job.recheck is not None:
            return self.recheck(job)
        step = float(self.perception.builder.cfg.cube) / 2
        for b in job.stops:  # what stopped the fingers lies in their way on: occupied, seen or not
            self.perception.remember(self.planner.swept_fingers(b.q, b.T_world_tcp, b.opening, step), b.t)
        scene, info = self.perception.perceive(job.frame, job.view.T_world_cam, job.busy, job.outcomes)
        info["heap_z"] = self.heap_top(scene)
        if job.cancel.is_set():
            return StepResult(None, None, info)
        if (pick := self.plan(scene, job, info)) is not None:
            return StepResult(pick, None, info)
        return StepResult(None, self.move(job.q_start, job.next_view), info)
