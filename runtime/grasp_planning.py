"""Grasp planning: rank every grasp of every validated pose, then find a collision-free pick.

Candidates are the validated poses (pose buffer) times the bundle's grasp database under
the part's symmetry group, each also with the gripper turned half about its approach axis
(the same physical grasp; a different wrist configuration). The utility follows the
paper (Grasp Ranking Strategy):

    S(g) = w1 S_align + w2 S_yaw + w3 S_conf + w4 S_height
    S_align  = (1 + z_ee . z_g) / 2       z_ee: the approach axis (TCP z), z_g: gravity (-z world)
    S_yaw    = (1 + x_ee . x_bin) / 2     x_ee: the closing axis (TCP x), x_bin: the bin's principal axis
    S_conf   = the pose buffer's confidence in [0, 1]
    S_height = (h - h_min) / (h_max - h_min)  h: the part centroid's height, over the validated poses

Only the best `top_fraction` of the ranked list is tried, best first (with `shallow_last`,
the cut's shallow grasps, made with a more negative grasps.depth_offset, after all its deeper ones; the grasps of
targets less confident than `doubtful_below` after every other one too; last of all, as the gripper screen lets them
through, those whose pads leave the image of the scene's view, `unseen_last`, and with `hidden_grasps: defer` those
whose fingers' way lies behind what it saw, which `refuse` never tries). Stage 1 (static pose
validation, every category strict): the gripper alone at the grasp (with its approach
corridor against the static cell; a chunk of candidates at a time, CollisionWorld.gripper_batch), IK of the grasp, the arm at the
grasp, IK of the pre-grasp, the arm at the pre-grasp. Stage 2 (trajectory,
`motion.relaxed` categories not checked): the straight approach, closing, the straight lift
until the part clears the rim, a free motion to the place pose carrying the part (played blended with the lift,
the carry, where that is free too), and the free motion from the start to the pre-grasp (every category checked
but `motion.pregrasp_relaxed`'s); every
motion re-validated densely and timed within the arm's limits as the cell plays it
(runtime/timing.py). The first candidate that passes both wins; too many stage-2 attempts
or too long a search ends the plan (the pick loop then re-acquires).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pickalo.runtime.cell import pose_from_recipe
from pickalo.runtime.collision import ALL, BATCHED, CATEGORIES, CollisionWorld, cell_geometry
from pickalo.runtime.config import to_plain
from pickalo.runtime.errors import ConfigError, InputError
from pickalo.runtime.geometry import F64, apply, axis_angle, inverse, transform
from pickalo.runtime.grasps import instantiate
from pickalo.runtime.gripper import FLIP, Gripper
from pickalo.runtime.kinematics import Kinematics
from pickalo.runtime.motion import Motion, MotionConfig, MotionPlanner
from pickalo.runtime.render import Raycaster
from pickalo.runtime.scene import Scene, View
from pickalo.runtime.symmetry import SymmetryGroup

GRAVITY = np.array([0.0, 0.0, -1.0])  # world z is up (the robot base frame)
STATIC_BLOCKED = "stage1: gripper against the static cell"  # plan()'s static batch ...
GRIPPER_BLOCKED = "stage1: gripper in collision"  # ... its targets' and voxels' batches, and stage1's own check
_BATCH_REASONS = tuple(STATIC_BLOCKED if c == "static" else GRIPPER_BLOCKED for c in BATCHED)  # plan()'s failures
TERMS = ("align", "yaw", "conf", "height")
HIDDEN_GRASPS = ("defer", "refuse", "ignore")  # ranking.hidden_grasps: what becomes of a grasp whose fingers' way the view did not see
HIDDEN = "stage1: the fingers' way hidden from the view"


@dataclass(frozen=True)
class Candidates:
    """Grasps in the object frame: database rows under the symmetry group and the gripper flip."""

    T_obj_tcp: F64  # (M, 4, 4)
    width: F64  # (M,) m
    row: np.ndarray  # (M,) database row
    ids: np.ndarray  # (M,) database grasp id
    depth: F64  # (M,) m, the grasp's depth offset (GraspDB.depth)

    @classmethod
    def build(cls, T_obj_tcp: F64, width: F64, ids: np.ndarray, depth: F64, group: SymmetryGroup,
              step_rad: float) -> Candidates:
        """Every grasp equivalent to the database's under `group` (continuous axes every step_rad), both flips;
        `width`, `ids` and `depth` per database row."""
        T, row = instantiate(np.asarray(T_obj_tcp, dtype=np.float64).reshape(-1, 4, 4), group, step_rad)
        T, row = np.concatenate([T, T @ FLIP]), np.concatenate([row, row])
        # A flip can equal a symmetry (a top grasp on an axis): keep each pose once, first seen.
        _, first = np.unique(np.round(T[:, :3, :].reshape(len(T), -1), 6), axis=0, return_index=True)
        keep = np.sort(first)
        r = row[keep]
        return cls(T[keep], np.asarray(width, dtype=np.float64)[r], r, np.asarray(ids)[r], np.asarray(depth, dtype=np.float64)[r])

    @classmethod
    def from_bundle(cls, bundle: Any, step_rad: float) -> Candidates:
        db = bundle.grasps
        return cls.build(db.T_obj_tcp, db.width, db.ids, db.depth, bundle.symmetry, step_rad)

    def shallow(self, tolerance: float = 1e-4) -> np.ndarray:
        """(M,) bool: grasps shallower than the deepest (a more negative grasps.depth_offset: less pad on the part)."""
        return self.depth < self.depth.max(initial=-np.inf) - tolerance

    def __len__(self) -> int:
        return len(self.row)


@dataclass(frozen=True)
class Targets:
    """The scene's validated targets as arrays (ranking is vectorised over them)."""

    poses: F64  # (P, 4, 4) T_world_obj
    confidence: F64  # (P,) pose-buffer confidence in [0, 1]
    ids: np.ndarray  # (P,) pose-buffer track ids

    @classmethod
    def of(cls, scene: Scene) -> Targets:
        t = scene.targets
        poses = np.stack([x.T_world_obj for x in t]).astype(np.float64) if t else np.zeros((0, 4, 4))
        return cls(poses, np.array([x.confidence for x in t], dtype=np.float64), np.array([x.id for x in t]))


@dataclass(frozen=True)
class Weights:
    align: float
    yaw: float
    conf: float
    height: float


@dataclass(frozen=True)
class PickPlan:
    """A feasible pick: the chosen grasp and the four motions that make it."""

    target: int  # index into Scene.targets
    track_id: int  # the pose buffer's track
    grasp_id: str
    score: float
    T_world_tcp: F64
    width: float  # the part's width between the pads (closing stops here)
    opening: float  # the gripper's opening during the approach
    T_tcp_obj: F64  # where the part sits in the closed gripper
    motions: tuple[Motion, ...]  # to_pregrasp, approach, (close), lift, then to the release: where it is free the carry (the
    #   lift blended into the transport, MotionPlanner.joined: what the robot plays when the grasp holds), else to_place.
    #   The lift alone is the way out of the bin after an empty grasp
    candidate: int  # its flat index (target x grasp) in the ranking of its scene: where plan(after=) resumes
    resumable: bool = True  # plan(after=candidate) may resume after it: no candidate ranked before it was set aside
    #   (deferred: a resumed search would pass over them untried)

    @property
    def duration(self) -> float:
        """s of arm motion as played with the grasp holding (the gripper's closing and opening not included)."""
        skip = ("lift",) if self.get("carry") is not None else ()
        return float(sum(m.duration for m in self.motions if m.phase not in skip))

    @property
    def release(self) -> F64:
        """The joints at the release (the end of the carry or of to_place)."""
        return self.motions[-1].end

    def get(self, name: str) -> Motion | None:
        """The motion of that phase, or None where the plan has none (carry)."""
        return next((m for m in self.motions if m.phase == name), None)

    def phase(self, name: str) -> Motion:
        if (m := self.get(name)) is None:
            raise KeyError(f"the plan has no {name} motion")
        return m


@dataclass
class PlanStats:
    """What one planning call did, for the run log and the benchmark."""

    candidates: int = 0  # ranked
    cut: int = 0  # in the top fraction
    tried: int = 0  # accounted for: blocked by the gripper screen, refused (hidden), or taken through stage 1
    skipped: int = 0  # of the cut, passed over up to plan(after=)'s candidate
    stage1_passed: int = 0
    deferred: int = 0  # the gripper screen let through but set aside, tried (if the search gets there) after every other
    #   one: the view did not see their fingers' way (unseen_last, and hidden_grasps: defer)
    from_deferred: bool = False  # the plan is one of those
    failures: Counter = field(default_factory=Counter)  # reason -> count
    blockers: Counter = field(default_factory=Counter)  # when every candidate tried collided: collision category ->
    #   how many of a sample of them it blocks (with "sampled"), to tell a crowded heap from walls or phantom targets
    t_scene: float = 0.0  # s, loading the scene into the collision world
    t_rank: float = 0.0
    t_stage1: float = 0.0
    t_stage2: float = 0.0
    cpu_planning: float = 0.0  # s of this thread's CPU over rank + stage 1 + stage 2 (wall time less any wait for a core)

    @property
    def t_planning(self) -> float:
        """Rank + stage 1 + stage 2, seconds."""
        return self.t_rank + self.t_stage1 + self.t_stage2


def utility_terms(candidates: Candidates, targets: Targets, bin_axis: F64, centroid: F64) -> dict[str, F64]:
    """The four terms of S(g), each (P, M): pose p, candidate m."""
    R = np.asarray(targets.poses, dtype=np.float64)[:, :3, :3]
    z_obj, x_obj = candidates.T_obj_tcp[:, :3, 2], candidates.T_obj_tcp[:, :3, 0]
    a = np.asarray(bin_axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    # z_ee . z_g = (R z_obj) . g = (R^T g) . z_obj: one 3-vector per pose, no per-candidate matrices.
    align = (1.0 + np.einsum("pi,mi->pm", np.einsum("pji,j->pi", R, GRAVITY), z_obj)) / 2.0
    yaw = (1.0 + np.einsum("pi,mi->pm", np.einsum("pji,j->pi", R, a), x_obj)) / 2.0
    P, M = len(R), len(candidates)
    conf = np.broadcast_to(np.clip(np.asarray(targets.confidence, dtype=np.float64), 0.0, 1.0)[:, None], (P, M))
    h = (targets.poses[:, :3, :3] @ np.asarray(centroid, dtype=np.float64) + targets.poses[:, :3, 3])[:, 2]
    span = float(h.max() - h.min()) if P else 0.0
    hn = (h - h.min()) / span if span > 1e-9 else np.ones(P)
    return {"align": align, "yaw": yaw, "conf": conf, "height": np.broadcast_to(hn[:, None], (P, M))}


def utility(terms: dict[str, F64], w: Weights) -> F64:
    """S(g) = w1 S_align + w2 S_yaw + w3 S_conf + w4 S_height, (P, M)."""
    per_pose = w.conf * terms["conf"][:, :1] + w.height * terms["height"][:, :1]  # constant over a pose's grasps
    return w.align * terms["align"] + w.yaw * terms["yaw"] + per_pose


def ranked_chunks(scores: F64, fraction: float, chunk: int = 64, last: np.ndarray | None = None,
                  chunk_max: int | None = None, block: int = 4096) -> Iterator[np.ndarray]:
    """Flat indices of the best ceil(fraction * N) scores, best first (ties: lower index
    first), `chunk` at a time, each chunk twice the last up to `chunk_max` (default: `chunk`):
    the list is only sorted as far as it is read (`block` of it at a time, each twice the last), and a long search is
    screened in few batches. `last` (flat bool, like scores): those of the cut come after all the others, best first
    among them."""
    s = np.asarray(scores, dtype=np.float64).ravel()
    k = min(len(s), int(math.ceil(fraction * len(s) - 1e-9)))
    if k <= 0:
        return
    cut = np.argpartition(-s, k - 1)[:k] if k < len(s) else np.arange(len(s))
    if last is not None:
        late = np.asarray(last, dtype=bool).ravel()[cut]
        groups = (cut[~late], cut[late])
    else:
        groups = (cut,)
    size, biggest = chunk, max(chunk, chunk_max or chunk)
    for rest in groups:
        b = block
        while len(rest):
            c = min(b, len(rest))
            pick = np.argpartition(-s[rest], c - 1)[:c] if c < len(rest) else np.arange(len(rest))
            idx = rest[pick]
            idx = idx[np.lexsort((idx, -s[idx]))]
            rest = np.delete(rest, pick)
            b *= 2
            while len(idx):
                yield idx[:size]
                idx = idx[size:]
                size = min(2 * size, biggest)


def ranked(scores: F64, fraction: float, chunk: int = 64, last: np.ndarray | None = None,
           chunk_max: int | None = None) -> Iterator[int]:
    """The same indices one by one."""
    for c in ranked_chunks(scores, fraction, chunk, last, chunk_max):
        yield from c.tolist()


class GraspPlanner:
    """Ranks grasp candidates and plans the first feasible pick (rank, stage 1, stage 2)."""

    def __init__(self, kin: Kinematics, world: CollisionWorld, gripper: Gripper, candidates: Candidates,
                 centroid: F64, T_world_bin: F64, rim_z: float, T_world_place: F64, cfg: Any, v_max: F64, a_max: F64,
                 part_mesh: Any = None):
        """`centroid`: the part's, object frame; `T_world_bin`: the bin frame (x its principal
        axis); `rim_z`: world height of the bin's rim; `T_world_place`: the TCP at the release; `part_mesh` (a
        trimesh, object frame): the part, to tell what a target hides of the fingers' way (None: no part hides it)."""
        c = to_plain(cfg)
        try:
            self.weights = Weights(**{k: float(c["ranking"]["weights"][k]) for k in TERMS})
            self.top_fraction = float(c["ranking"]["top_fraction"])
            self.chunk = int(c["ranking"]["chunk"])
            self.chunk_max = int(c["ranking"]["chunk_max"])
            shallow_last = c["ranking"]["shallow_last"]
            self.doubtful = float(c["ranking"]["doubtful_below"])
            self.unseen_last = c["ranking"]["unseen_last"]
            self.seen_margin = float(c["ranking"]["seen_margin"])
            self.hidden_grasps = c["ranking"]["hidden_grasps"]
            self.hidden_margin = float(c["ranking"]["hidden_margin"])
            self.hidden_max = float(c["ranking"]["hidden_max"])
            hidden_step = float(c["ranking"]["hidden_step"])
            self.pre_grasp = float(c["grasp"]["pre_grasp"])
            self.clearance = float(c["grasp"]["clearance"])
            self.lift = float(c["grasp"]["lift"])
            self.rim_clearance = float(c["grasp"]["rim_clearance"])
            self.max_stage2 = int(c["grasp"]["max_stage2"])
            self.timeout = float(c["grasp"]["timeout"])
            self.diagnose = int(c["grasp"]["diagnose"])
            self.relaxed = frozenset(c["motion"]["relaxed"])
            pregrasp_relaxed = frozenset(c["motion"]["pregrasp_relaxed"])
            motion = MotionConfig.from_recipe(c["motion"])
        except (KeyError, TypeError) as e:
            raise ConfigError(f"planning recipe lacks {e}; see recipes/planning/default.yaml") from e
        if self.diagnose < 0:
            raise ConfigError(f"grasp.diagnose must be >= 0 (0: no diagnosis), got {self.diagnose}")
        if not 0 < self.chunk <= self.chunk_max:
            raise ConfigError(f"ranking needs 0 < chunk <= chunk_max, got {self.chunk}, {self.chunk_max}")
        if not 0 < self.top_fraction <= 1:
            raise ConfigError(f"ranking.top_fraction must be in (0, 1], got {self.top_fraction}")
        if not 0 <= self.doubtful <= 1:
            raise ConfigError(f"ranking.doubtful_below is a pose-buffer confidence in [0, 1] (0: none), got {self.doubtful}")
        if not isinstance(shallow_last, bool):
            raise ConfigError(f"ranking.shallow_last must be true or false, got {shallow_last!r}")
        if not isinstance(self.unseen_last, bool):
            raise ConfigError(f"ranking.unseen_last must be true or false, got {self.unseen_last!r}")
        if not self.seen_margin >= 0:
            raise ConfigError(f"ranking.seen_margin is a distance (m) >= 0, got {self.seen_margin}")
        if self.hidden_grasps not in HIDDEN_GRASPS:
            raise ConfigError(f"ranking.hidden_grasps is one of {', '.join(HIDDEN_GRASPS)}, got {self.hidden_grasps!r}")
        if not self.hidden_margin >= 0:
            raise ConfigError(f"ranking.hidden_margin is a distance (m) >= 0, got {self.hidden_margin}")
        if not 0 <= self.hidden_max < 1:
            raise ConfigError(f"ranking.hidden_max is a fraction of the fingers' points in [0, 1), got {self.hidden_max}")
        if not hidden_step > 0:
            raise ConfigError(f"ranking.hidden_step is a distance (m) > 0, got {hidden_step}")
        for key, cats in (("relaxed", self.relaxed), ("pregrasp_relaxed", pregrasp_relaxed)):
            if not cats <= ALL:
                raise ConfigError(f"motion.{key} lists unknown categories {sorted(cats - ALL)}; known: {CATEGORIES}")
        self.kin, self.world, self.gripper, self.candidates = kin, world, gripper, candidates
        # during the approach; to the micrometre: a part's grasps come in a few widths, give or take float noise, and
        # each distinct opening is a batch (CollisionWorld.gripper_batch)
        self.openings = np.round(np.minimum(candidates.width + 2 * self.clearance, gripper.stroke_max), 6)
        self.shallow = candidates.shallow()  # (M,) carried at motion.shallow_carry_speed
        self.late = self.shallow if shallow_last else None  # (M,) tried after the rest of the cut
        # The pads' centres at each opening (TCP frame): what must lie in the view's image (unseen_last)
        self.pad_centres = {w: np.array([b.center for b in gripper.finger_boxes(w) if b.name.startswith("pad")])
                            for w in set(self.openings.tolist())}
        # The fingers' way at each opening (TCP frame): pads and finger links over the approach, hidden_step apart
        self.sweep = {w: np.concatenate([b.grid(hidden_step) for b in gripper.approach_boxes(w, self.pre_grasp) if b.side])
                      for w in set(self.openings.tolist())}
        self.raycaster = None if part_mesh is None else Raycaster([part_mesh])
        self.centroid = np.asarray(centroid, dtype=np.float64)
        self.T_world_bin = np.asarray(T_world_bin, dtype=np.float64)
        self.rim_z = float(rim_z)
        self.T_world_place = np.asarray(T_world_place, dtype=np.float64)
        self.motion = MotionPlanner(kin, world, motion, v_max, a_max, int(c.get("seed", 0)))
        self.strict = ALL - self.relaxed
        self.strict_pregrasp = ALL - pregrasp_relaxed  # the move to the pre-grasp

    @classmethod
    def from_recipes(cls, bundle: Any, planning: Any, robot: Any, cell: Any, gripper: Gripper) -> GraspPlanner:
        """The planner for `bundle`'s part in the cell of recipes/cell/<name>.yaml: kinematics,
        collision world (holding the cell's static boxes) and the grasp candidates."""
        g = to_plain(planning)["grasp"]
        kin = Kinematics.from_recipes(robot, gripper, planning)
        mesh = bundle.mesh
        world = CollisionWorld.from_recipe(kin, gripper, (mesh.vertices, mesh.faces), g, robot["home"])
        static, T_world_bin, rim_z = cell_geometry(cell)
        world.set_scene(static)
        step = float(to_plain(planning)["ranking"]["symmetry_step_deg"])
        if not 0 < step <= 360:
            raise ConfigError(f"ranking.symmetry_step_deg must be in (0, 360] degrees, got {step}")
        cand = Candidates.from_bundle(bundle, math.radians(step))
        return cls(kin, world, gripper, cand, np.asarray(bundle.part["centroid"], dtype=np.float64), T_world_bin, rim_z,
                   cls.place_pose(planning), planning, np.asarray(robot["speed"], dtype=np.float64),
                   np.asarray(robot["acceleration"], dtype=np.float64), part_mesh=mesh)

    @staticmethod
    def place_pose(cfg: Any) -> F64:
        return pose_from_recipe(to_plain(cfg)["grasp"]["place"])

    def load(self, scene: Scene) -> tuple[Targets, float]:
        """Put the scene into the collision world: its targets as arrays, and the seconds it took."""
        t = time.perf_counter()
        targets = Targets.of(scene)
        self.world.set_scene(scene.static, targets.poses, scene.octree)
        return targets, time.perf_counter() - t

    def rank(self, targets: Targets) -> F64:
        """S(g), (P, M)."""
        return utility(utility_terms(self.candidates, targets, self.T_world_bin[:3, 0], self.centroid), self.weights)

    def plan(self, scene: Scene, q_start: F64, after: int | None = None) -> tuple[PickPlan | None, PlanStats]:
        """The first candidate of the top fraction that passes both stages, from q_start; with `after` (a
        PickPlan.candidate of the same targets, of a plan that is `resumable`), the first one ranked after it: in a
        scene that holds all of that plan's obstacles and more (a recheck's), the candidates ranked before it fail
        again."""
        stats = PlanStats()
        targets, stats.t_scene = self.load(scene)
        t0, c0 = time.perf_counter(), time.thread_time()
        scores = self.rank(targets)
        late = self.fallbacks(targets)
        chunks = self.order(scores, late)
        stats.candidates = scores.size
        stats.cut = min(scores.size, int(math.ceil(self.top_fraction * scores.size - 1e-9)))
        stats.t_rank = time.perf_counter() - t0
        M = len(self.candidates)
        q_start = np.asarray(q_start, dtype=np.float64)
        view = scene.view
        depth = view is not None and view.depth is not None and self.hidden_grasps != "ignore"  # hidden() can tell
        edge = view is not None and self.unseen_last  # unseen() is asked
        deferred: list[tuple[int, int, int]] = []  # (p, m, flat index): tried after every other one

        def attempt(p: int, m: int, candidate: int) -> PickPlan | str:
            """Stage 1, then stage 2: the pick, or why the candidate fails."""
            t1 = time.perf_counter()
            s1 = self.stage1(targets, p, m, q_start, screened=True)
            stats.t_stage1 += time.perf_counter() - t1
            if isinstance(s1, str):
                return s1
            stats.stage1_passed += 1
            t2 = time.perf_counter()
            s2 = self.stage2(targets, p, m, q_start, *s1, score=float(scores[p, m]), candidate=candidate)
            stats.t_stage2 += time.perf_counter() - t2
            return s2

        def spent() -> bool:
            """Stage-2 attempts or time used up: give up, re-acquire."""
            if stats.stage1_passed >= self.max_stage2 or time.thread_time() - c0 > self.timeout:
                stats.failures["budget"] += 1
                return True
            return False

        try:
            for chunk in chunks:
                if after is not None:  # resuming: up to `after`, every candidate is passed over
                    at = np.flatnonzero(chunk == after)
                    if not len(at):
                        stats.skipped += len(chunk)
                        continue
                    stats.skipped += int(at[0]) + 1
                    chunk, after = chunk[int(at[0]) + 1:], None
                t1 = time.perf_counter()
                # The free gripper against the static cell, the targets and the voxels for the whole chunk at once.
                P_, M_ = np.divmod(chunk, M)
                T = targets.poses[P_] @ self.candidates.T_obj_tcp[M_]
                blocked = self.world.gripper_batch(T, self.openings[M_], BATCHED, P_)  # index in BATCHED, -1: none
                stats.t_stage1 += time.perf_counter() - t1
                done = 0  # the chunk's candidates accounted for
                for j in [*np.flatnonzero(blocked < 0).tolist(), len(chunk)]:  # each one the batches let through, then the end
                    if j > done:  # the batch-blocked run before it
                        for reason, n in zip(_BATCH_REASONS, np.bincount(blocked[done:j], minlength=len(BATCHED)).tolist()):
                            if n:
                                stats.failures[reason] += n
                        stats.tried += j - done
                    done = j + 1
                    if j == len(chunk):
                        break
                    if spent():
                        return None, stats
                    p, m = int(P_[j]), int(M_[j])
                    hidden = depth and self.hidden(view, targets, p, m, T[j])
                    if hidden and self.hidden_grasps == "refuse":
                        stats.tried += 1
                        stats.failures[HIDDEN] += 1
                        continue
                    if hidden or (edge and self.unseen(view, m, T[j])):
                        deferred.append((p, m, int(chunk[j])))
                        stats.deferred += 1
                        continue
                    stats.tried += 1
                    if isinstance(got := attempt(p, m, int(chunk[j])), PickPlan):
                        return (dataclasses.replace(got, resumable=False) if deferred else got), stats
                    stats.failures[got] += 1
            for p, m, k in deferred:
                if spent():
                    return None, stats
                stats.tried += 1
                if isinstance(got := attempt(p, m, k), PickPlan):
                    stats.from_deferred = True
                    return dataclasses.replace(got, resumable=False), stats
                stats.failures[got] += 1
        finally:
            stats.cpu_planning = time.thread_time() - c0
            self.world.allow(None)
            self.world.hold(None)
        if after is not None:
            raise InputError(f"plan(after={after}): no such candidate in the top fraction of this scene's ranking")
        if stats.tried and stats.failures[STATIC_BLOCKED] + stats.failures[GRIPPER_BLOCKED] == stats.tried:
            self._diagnose(targets, scores, late, stats)
        return None, stats

    def _diagnose(self, targets: Targets, scores: F64, late: np.ndarray | None, stats: PlanStats) -> None:
        """Which collision categories block an even sample of the `tried` best candidates (after the planning time
        is taken: it is not in planning_ms, only in the job's compute)."""
        best = np.concatenate(list(self.order(scores, late)))[stats.skipped: stats.skipped + stats.tried]
        for k in best[np.unique(np.linspace(0, len(best) - 1, min(self.diagnose, len(best))).astype(int))].tolist():
            p, m = divmod(k, len(self.candidates))
            self.world.allow(p)
            self.world.set_opening(self.opening(m))
            T = self.grasp_pose(targets, p, m)
            stats.blockers.update(c for c in CATEGORIES if self.world.gripper_collides(T, (c,)))
            # which piece of the gripper (its corridor included) meets which part of the cell
            stats.blockers.update({f"static: {a} vs {b}" for a, b in self.world.gripper_contacts(T, ("static",))})
            stats.blockers["sampled"] += 1
        self.world.allow(None)

    def fallbacks(self, targets: Targets) -> np.ndarray | None:
        """(P, M) bool, the candidates tried only after every other one of the cut, or None (none are): with
        shallow_last the shallow grasps; the grasps of the targets whose confidence is below doubtful_below. (What
        the view did not see, plan() tells candidate by candidate: unseen, hidden.)"""
        late = np.repeat((targets.confidence < self.doubtful)[:, None], len(self.candidates), axis=1)
        if self.late is not None:
            late |= self.late[None, :]
        return late if late.any() else None

    def order(self, scores: F64, late: np.ndarray | None) -> Iterator[np.ndarray]:
        """The flat indices of the top fraction in the order plan() takes them up (the ones it defers aside), a chunk
        at a time, the `late` ones (fallbacks) after every other one of it."""
        return ranked_chunks(scores, self.top_fraction, self.chunk, late, self.chunk_max)

    def grasp_pose(self, targets: Targets, p: int, m: int) -> F64:
        return targets.poses[p] @ self.candidates.T_obj_tcp[m]

    def opening(self, m: int) -> float:
        return float(self.openings[m])

    def unseen(self, view: View, m: int, T_world_tcp: F64) -> bool:
        """Whether a pad of candidate m's grasp at T_world_tcp, or seen_margin around it, leaves the image of `view`:
        the fingers would enter space it did not see (parts beyond the image's edge stopped 5 of 8 approaches on parts
        in three 30-minute runs)."""
        return not view.sees(T_world_tcp[None], self.pad_centres[float(self.openings[m])], self.seen_margin).all()

    def hidden(self, view: View, targets: Targets, p: int, m: int, T_world_tcp: F64) -> bool:
        """Whether more than hidden_max of the fingers' way to candidate (p, m)'s grasp at T_world_tcp (their points
        over the approach) lies more than hidden_margin behind the surfaces `view` saw, the target's own surface aside:
        space it did not see, where a part hidden behind a wall or a neighbour may lie (2 of the 4 stops of two 30-minute
        runs: the fingers went down behind the bin's wall as the camera saw it, 37 % of their way). What the target
        hides is no surprise: counted, it flagged twice as many grasps, and no more of those that failed."""
        gap, uv = view.behind(T_world_tcp, self.sweep[float(self.openings[m])])
        hid = gap > self.hidden_margin
        limit, n = self.hidden_max * len(gap), np.count_nonzero(hid)
        if n <= limit or self.raycaster is None:
            return bool(n > limit)
        at = uv[hid]
        own = self.raycaster.depths(inverse(view.T_world_cam) @ targets.poses[p], view.K, at)[0]
        by_target = (own > 0) & (np.abs(own - view.depth_at(at)) <= self.hidden_margin)
        return bool(np.count_nonzero(~by_target) > limit)

    def stage1(self, targets: Targets, p: int, m: int, q_seed: F64, screened: bool = False) -> tuple[F64, F64] | str:
        """(q_pregrasp, q_grasp), or why the candidate fails static validation (`screened`: the
        gripper alone is known clear, by gripper_batch)."""
        T = self.grasp_pose(targets, p, m)
        w = self.world
        w.allow(p)
        w.hold(None)
        w.set_opening(self.opening(m))
        if not screened and w.gripper_collides(T, ALL):
            return GRIPPER_BLOCKED
        q_grasp = self.kin.ik(T, q_seed)
        if q_grasp is None:
            return "stage1: grasp unreachable"
        if w.robot_collides(q_grasp, ALL):
            return "stage1: arm in collision at the grasp"
        T_pre = T @ transform(t=(0.0, 0.0, -self.pre_grasp))
        q_pre = self.kin.ik(T_pre, q_grasp, restarts=False)  # the same branch, for a straight approach
        if q_pre is None:
            return "stage1: pre-grasp unreachable"
        if w.robot_collides(q_pre, ALL):
            return "stage1: arm in collision at the pre-grasp"
        return q_pre, q_grasp

    def recheck(self, plan: PickPlan, scene: Scene) -> str | None:
        """Why stage 1 would now refuse the plan's grasp in `scene`, a later view of the plan's own targets (what
        moved since the plan's view is in its voxels), or why stage 2 its move to the pre-grasp, or None: the gripper
        at the grasp, and the arm at the grasp and at the pre-grasp, against everything; the move to the pre-grasp as
        the plan checked it (what a pick since may have moved lies in its way)."""
        self.load(scene)
        w, approach = self.world, plan.phase("approach")
        try:
            w.allow(plan.target)
            w.hold(None)
            w.set_opening(plan.opening)
            if w.gripper_collides(plan.T_world_tcp, ALL):
                return GRIPPER_BLOCKED
            if w.robot_collides(approach.end, ALL):
                return "stage1: arm in collision at the grasp"
            if w.robot_collides(approach.start, ALL):
                return "stage1: arm in collision at the pre-grasp"
            moved = self.strict_pregrasp - {"static"}  # the static cell does not move
            to_pre = plan.phase("to_pregrasp")
            if moved and self.motion.checked("to_pregrasp", to_pre.waypoints, moved, to_pre.speed) is None:
                return "stage2: no motion to the pre-grasp"
            return None
        finally:
            w.allow(None)

    def stage2(self, targets: Targets, p: int, m: int, q_start: F64, q_pre: F64, q_grasp: F64, score: float,
               candidate: int) -> PickPlan | str:
        """The pick's trajectories, or why none was found."""
        mp, w, check = self.motion, self.world, self.strict
        T = self.grasp_pose(targets, p, m)
        opening = self.opening(m)
        w.allow(p)
        w.hold(None)
        w.set_opening(opening)
        approach = mp.straight("approach", q_pre, T, check, mp.cfg.approach_speed, q_to=q_grasp)  # stage 1's branch
        if approach is None:
            return "stage2: approach blocked"
        T_tcp_obj = inverse(T) @ targets.poses[p]
        w.set_opening(self.candidates.width[m])
        # Straight up until the part clears the bin's rim. The part rises along its own column,
        # touching what it rested on at first: only the arm and the gripper are checked here.
        lowest = float((targets.poses[p][:3, :3] @ w.part_vertices.T)[2].min() + targets.poses[p][2, 3])
        T_lift = T.copy()
        T_lift[:3, 3] -= GRAVITY * max(self.lift, self.rim_z + self.rim_clearance - lowest)
        carry = mp.cfg.shallow_carry_speed if self.shallow[m] else 1.0  # less pad on the part: gentler accelerations
        lift = mp.straight("lift", approach.end, T_lift, check, min(mp.cfg.lift_speed, carry), tolerance=mp.cfg.lift_tolerance)
        if lift is None:
            return "stage2: lift blocked"
        w.hold(p, T_tcp_obj)
        q_place = self.kin.ik(self.place_for(self.kin.fk(lift.end)), lift.end)
        if q_place is None:
            return "stage2: place pose unreachable"

        def transport(W: F64) -> Motion | None:
            """The lift blended into the transport along W, no stop at its top (~0.2 s a pick), where that is free: the
            lift's stretch checked as the lift was (the part not yet held), the rest with the part; else W alone."""
            w.hold(None)
            if (joined := mp.joined("carry", lift, W, "to_place", check, lambda: w.hold(p, T_tcp_obj))) is not None:
                return joined
            w.hold(p, T_tcp_obj)
            return mp.checked("to_place", W, check, carry)

        moved = mp.free("to_place", lift.end, q_place, check, carry, accept=transport, via_first=mp.cfg.carry_via_first)
        if moved is None:
            return "stage2: no motion to the place pose"
        w.hold(None)
        w.set_opening(opening)
        to_pre = mp.free("to_pregrasp", q_start, q_pre, self.strict_pregrasp)
        if to_pre is None:
            return "stage2: no motion to the pre-grasp"
        return PickPlan(p, targets.ids[p].item(), str(self.candidates.ids[m]), score, T, float(self.candidates.width[m]),
                        opening, T_tcp_obj, (to_pre, approach, lift, moved), candidate)

    def place_for(self, T_world_tcp: F64) -> F64:
        """The release pose turned about the vertical to the TCP's current heading (the part
        drops the same whatever the yaw; the wrist need not turn)."""
        x = T_world_tcp[:3, 0] - T_world_tcp[2, 0] * np.array([0.0, 0.0, 1.0])
        x0 = self.T_world_place[:3, 0]
        if np.linalg.norm(x[:2]) < 1e-6:
            return self.T_world_place
        yaw = math.atan2(x[1], x[0]) - math.atan2(x0[1], x0[0])
        return transform(axis_angle((0.0, 0.0, 1.0), yaw), self.T_world_place[:3, 3]) @ transform(self.T_world_place[:3, :3])

    def swept_fingers(self, q_stop: F64, T_world_tcp: F64, opening: float, step: float) -> F64:
        """(N, 3) world points, at most `step` apart, filling the fingers over the rest of an approach the cell
        stopped: from where the arm stood (q_stop) to the grasp it was heading for (T_world_tcp)."""
        T = np.asarray(T_world_tcp, dtype=np.float64)
        p0, p1 = self.kin.fk(np.asarray(q_stop, dtype=np.float64))[:3, 3], T[:3, 3]
        n = max(1, int(math.ceil(float(np.linalg.norm(p1 - p0)) / step)))
        local = np.concatenate([b.grid(step) for b in self.gripper.finger_boxes(opening)])
        at = T.copy()
        out = []
        for k in range(n + 1):
            at[:3, 3] = p0 + (p1 - p0) * k / n
            out.append(apply(at, local))
        return np.concatenate(out)

    def move(self, phase: str, q_from: F64, q_to: F64) -> Motion | None:
        """A free motion with nothing held (e.g. to the next viewpoint), strict categories checked."""
        self.world.allow(None)
        self.world.hold(None)
        self.world.set_opening(self.gripper.stroke_max)
        return self.motion.free(phase, q_from, q_to, self.strict)
