"""One coal collision world for planning: the arm, its gripper, a held part and the scene.

The scene has three categories of obstacles, and every query names the ones it checks:

- `static`: bin walls and floor, the table (boxes from the cell's calibration), and the
  arm against itself; always strict;
- `targets`: the estimated parts (one coal BVH of the part's mesh, placed per pose);
- `voxels`: occupied space no target or static object explains (a coal OcTree).

Two bodies move in it, both pinocchio models: the arm with the gripper at its flange
(joint configurations), and a free-flying gripper with its approach corridor (TCP poses),
which screens grasps before any IK is solved (`gripper_batch` does a whole chunk of grasps
against the static cell, the voxels and the targets, one compiled call per category and opening: box_overlap's exact
test where the gripper's pieces are boxes, else coal's). A motion's dense re-check asks `robot_screen` first: the
configurations at which boxes and capsules around the arm's pieces meet neither the static cell nor each other are
free, and only the rest go to coal (~1 % of stage 2's). Each body sees each category through its
own pinocchio GeometryModel and broad-phase manager (coal's collision objects, checked in
C++), so a query is one call per category, cheapest first, stopping at the first contact;
a new scene rebuilds only what changed (target slots are reused and re-placed).
The gripper's fingers slide with the opening; the grasp target may sit between the
fingers (`allow`); a grasped part rides with the gripper (`hold`).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Sequence
from functools import cached_property
from typing import Any

import coal
import numpy as np
import pinocchio as pin

from pickalo.runtime import box_overlap
from pickalo.runtime.box_overlap import Arm, Boxes, Cells, Heights, Mesh, Parts, Pieces
from pickalo.runtime.config import to_plain
from pickalo.runtime.errors import ConfigError, InputError
from pickalo.runtime.geometry import F64, apply, axis_angle, box_corners, inverse, transform
from pickalo.runtime.gripper import Gripper, coal_mesh
from pickalo.runtime.kinematics import Kinematics
from pickalo.runtime.scene import StaticBox
from pickalo.runtime.ur5e import URDF

CATEGORIES = ("static", "targets", "voxels")
ALL = frozenset(CATEGORIES)
BATCHED = ("static", "targets", "voxels")  # what CollisionWorld.gripper_batch checks, in this order: the static cell is the
#   cheapest, and the targets block most grasps the voxels would (on s27_new30's scenes the voxel batch 12 -> 2 ms a plan)

# Kinds of moving pieces.
LINK, FINGER, BODY, CORRIDOR, HELD = range(5)
_FAR = pin.SE3(np.eye(3), np.array([0.0, 0.0, -1.0e3]))  # where unused target slots wait
_NONE = np.zeros(0, dtype=int)
HEIGHTS_RESOLUTION = 0.01  # m, the cells of the height field that screens the arm against the heap (robot_screen): an
#   implementation detail (the screen clears only what is free at any cell size)


def _exact(requests: Iterable[coal.CollisionRequest]) -> None:
    """Turn off the GJK warm start pinocchio enables on every pair's request. With it, coal 3.0.3 read a gripper body
    35 mm deep in a bin wall as free once an unrelated box-box query had run earlier in the process
    (test_planning_collision.py); without it the planning bench's plans and times are the same.
    And ask for the contact, which pinocchio does not: without it coal 3.0.3's boolean GJK read the wrist camera's box
    4 mm deep in a bin wall as free (plain GJK; Nesterov acceleration caught that one), and the forearm's cylinder
    0.7 mm deep (either GJK: s31_final30's one stop against the static cell, 1721 N). With the contact asked: no miss
    in ~20,000 cylinder / box and box / box pairs 0.2-5 mm deep (~0.1 % missed without); planning p95 on s31_final30's
    scenes 51.9 -> 56.1 ms; 1 of its 533 plans changed, that stop's."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the flag is deprecated, and still read by coal 3.0
        for r in requests:
            r.enable_cached_gjk_guess = False
            r.gjk_initial_guess = coal.GJKInitialGuess.DefaultGuess
            r.gjk_variant = coal.GJKVariant.NesterovAcceleration
            r.enable_contact = True


def cell_geometry(cell: Any) -> tuple[list[StaticBox], F64, float]:
    """The static boxes (runtime/scene.py) of a cell recipe (table, bin floor and walls, place
    tray), T_world_bin and the world height of the bin's rim.

    The bin frame is the recipe's: origin at the inner floor centre, x along the long side
    (the bin's principal axis), z up. The tray is one solid box up to its rim.
    """
    c = to_plain(cell)
    try:
        t, b, p = c["table"], c["bin"], c["place"]
        top = float(t["top_z"])
        L, W, H = (float(v) for v in b["outer"])
        wall, floor = float(b["wall"]), float(b["floor"])
        R = axis_angle((0, 0, 1), float(b["yaw"]))
        cx, cy = (float(v) for v in b["center"])
        boxes = [StaticBox("table", (float(t["size"][0]), float(t["size"][1]), float(t["thickness"])),
                           transform(t=(float(t["center"][0]), float(t["center"][1]), top - float(t["thickness"]) / 2)))]
        T_world_bin = transform(R, (cx, cy, top + floor))
        for name, size, centre in (
            ("bin_floor", (L, W, floor), (0.0, 0.0, -floor / 2)),
            ("bin_wall_x-", (wall, W, H), (-L / 2 + wall / 2, 0.0, H / 2 - floor)),
            ("bin_wall_x+", (wall, W, H), (L / 2 - wall / 2, 0.0, H / 2 - floor)),
            ("bin_wall_y-", (L - 2 * wall, wall, H), (0.0, -W / 2 + wall / 2, H / 2 - floor)),
            ("bin_wall_y+", (L - 2 * wall, wall, H), (0.0, W / 2 - wall / 2, H / 2 - floor)),
        ):
            boxes.append(StaticBox(name, size, T_world_bin @ transform(t=centre)))
        ph = float(p["height"])
        boxes.append(StaticBox("tray", (float(p["size"][0]), float(p["size"][1]), ph),
                               transform(t=(float(p["center"][0]), float(p["center"][1]), top + ph / 2))))
    except (KeyError, TypeError, ValueError) as e:
        raise ConfigError(f"cell recipe {c.get('name', '?')!r}: table, bin or place lacks or mistypes {e}; see recipes/cell/sim.yaml") from e
    return boxes, T_world_bin, top + H


def bin_walls(static: Sequence[StaticBox]) -> list[StaticBox]:
    """The bin's four walls among cell_geometry's boxes."""
    return [b for b in static if b.name.startswith("bin_wall")]


def octree(points: np.ndarray, resolution: float) -> coal.OcTree:
    """A coal OcTree of occupied voxels from (N, 3) world points."""
    pts = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    if resolution <= 0:
        raise InputError(f"voxel resolution must be positive, got {resolution}")
    return coal.makeOctree(pts, float(resolution))


def convex_hull(vertices: np.ndarray):  # -> coal.ConvexBase
    """coal's convex hull (qhull) of (N, 3) points."""
    pts = coal.StdVec_Vec3s()
    for v in np.asarray(vertices, dtype=np.float64).reshape(-1, 3):
        pts.append(v)
    return coal.Convex.convexHull(pts, False, None)


def xyzquat(T: np.ndarray) -> F64:
    """(7, K) pinocchio free-flyer configurations [x, y, z, qx, qy, qz, qw] of (K, 4, 4) poses."""
    T = np.asarray(T, dtype=np.float64).reshape(-1, 4, 4)
    R = T[:, :3, :3]
    # Shepperd: each of the four formulas for every pose (a few whole-array operations: the chunks are small and
    # numpy's per-call cost dominates), then each pose's from the largest of w, x, y, z, the most accurate.
    r00, r11, r22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    tr = r00 + r11 + r22
    d21, d02, d10 = R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]
    s01, s02, s12 = R[:, 0, 1] + R[:, 1, 0], R[:, 0, 2] + R[:, 2, 0], R[:, 1, 2] + R[:, 2, 1]
    s = 2 * np.sqrt(np.maximum(1.0 + np.stack([tr, 2 * r00 - tr, 2 * r11 - tr, 2 * r22 - tr]), 1e-12))  # (4, K)
    q = np.stack([  # (formula, [w, x, y, z], K)
        [s[0] / 4, d21 / s[0], d02 / s[0], d10 / s[0]],
        [d21 / s[1], s[1] / 4, s01 / s[1], s02 / s[1]],
        [d02 / s[2], s01 / s[2], s[2] / 4, s12 / s[2]],
        [d10 / s[3], s02 / s[3], s12 / s[3], s[3] / 4],
    ])
    k = np.argmax(np.stack([tr, r00, r11, r22]), axis=0)
    best = q[k, :, np.arange(len(T))]  # (K, 4): w, x, y, z
    return np.concatenate([T[:, :3, 3], best[:, 1:], best[:, :1]], axis=1).T.copy()


def _se3(T: np.ndarray) -> pin.SE3:
    T = np.asarray(T, dtype=np.float64)
    return pin.SE3(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))


class _View:
    """A body against the scene objects of one category: a GeometryModel (the body's pieces,
    then the objects), its data and broad-phase manager, and the active-pair mask."""

    def __init__(self, body: _Body, category: str, objects: Sequence[tuple[str, object, pin.SE3]], targets: np.ndarray):
        gm = body.robot_geom.copy()
        # The approach corridor matters against the static cell only; there, the pieces inside it add nothing.
        drop = body.redundant if category == "static" else body.kinds == CORRIDOR
        for i in reversed(np.flatnonzero(drop).tolist()):
            gm.removeGeometryObject(gm.geometryObjects[i].name)
        keep = np.flatnonzero(~drop)
        self.index = {int(g): k for k, g in enumerate(keep)}  # the body's piece -> this view's
        self.piece_kinds = kinds = body.kinds[keep]
        movers = np.array([self.index[m] for m in body.movers.tolist() if m in self.index], dtype=int)
        first = gm.ngeoms
        for name, geometry, placement in objects:
            gm.addGeometryObject(pin.GeometryObject(name, 0, 0, placement, geometry))
        n = gm.ngeoms
        pairs = np.zeros((n, n), bool)
        pairs[np.ix_(movers, np.arange(first, n))] = True
        if category == "static" and body.self_pairs:
            a, b = np.array([(self.index[a], self.index[b]) for a, b in body.self_pairs]).T
            pairs[a, b] = True
        gm.setCollisionPairs(pairs, True)
        i, j = np.nonzero(pairs)  # row-major: the order setCollisionPairs adds them in
        scene = j >= first
        self.kind = np.where(scene, kinds[i], LINK)
        self.target = np.where(scene, np.append(np.full(first, -1), targets)[j], -1)
        self.category, self.first = category, first
        self.geom, self.model = gm, body.model
        self.data = pin.GeometryData(gm)
        _exact(self.data.collisionRequests)
        keep = body.carry_clearance - (body.static_clearance if category == "static" else 0.0)  # boxes grown by it
        for k in np.flatnonzero(self.kind == HELD):  # a carried part keeps its clearance from what it passes
            self.data.collisionRequests[int(k)].security_margin = keep
        if category != "static":  # the gripper keeps its clearance from the parts around the one it grasps
            for k in np.flatnonzero((self.kind == FINGER) | (self.kind == BODY)):
                self.data.collisionRequests[int(k)].security_margin = body.part_clearance
        self.margin = np.array([r.security_margin for r in self.data.collisionRequests])
        self.margins = bool(np.any(self.margin != 0))  # coal's distances, not overlap
        self.pairs = np.stack([i, j], axis=1) if len(i) else np.zeros((0, 2), int)
        self.state: tuple[int, int, int] | None = None
        self.placed: dict[int, pin.SE3] = {}  # the moving-piece placements this model has
        self.synced = -1  # the body's `moved` count when they were last brought up to date
        self.active = np.ones(len(self.kind), bool)
        self._by_target = {int(t): np.flatnonzero(self.target == t) for t in np.unique(self.target) if t >= 0}
        self._held_pairs = np.flatnonzero(self.kind == HELD)
        self._fingers_of = {t: [int(k) for k in ks if self.kind[k] == FINGER] for t, ks in self._by_target.items()}
        # Against the static cell's dozen boxes one flat pass is faster (arm 7.4 -> 6.2 us, free gripper 11.5 -> 5.6 us
        # per query); against ~30 parts the per-joint tree is (free gripper 24 us against 37).
        flat = category == "static"
        manager = pin.BroadPhaseManager_NaiveCollisionManager if flat else pin.TreeBroadPhaseManager_NaiveCollisionManager
        self.manager = manager(self.model, self.geom, self.data)

    @cached_property
    def bounds(self) -> tuple[F64, ...] | None:
        """The pieces' bounds as box_overlap.Arm has them, at the placements the view was made with: their joints, box
        centres in their own frames, then in their joints' (and rotations), half sizes, capsule radii and half
        segments; None if a piece has none (made on first use: only the arm's static view is screened)."""
        objs = self.geom.geometryObjects[:self.first]
        bounds = [_local_box(o.geometry) for o in objs]
        if any(b is None for b in bounds):
            return None
        placed = [o.placement for o in objs]
        return (np.array([o.parentJoint for o in objs], dtype=np.int64), np.array([b[0] for b in bounds]),
                np.array([m.act(b[0]) for m, b in zip(placed, bounds)]), np.array([m.rotation for m in placed]),
                *(np.array([b[i] for b in bounds]) for i in (1, 2, 3)))

    def sync(self, placements: dict[int, pin.SE3], moved: int, allowed: int, held: int, n_targets: int) -> None:
        """Place the moving pieces as the body has them (`moved`: its count of placements made, so an unchanged body
        costs nothing here); activate exactly the pairs that count."""
        if moved != self.synced:
            for gid, pl in placements.items():
                k = self.index.get(gid)
                if k is not None and self.placed.get(k) is not pl:
                    self.geom.geometryObjects[k].placement = pl
                    self.placed[k] = pl
            self.synced = moved
        state = (allowed, held, n_targets)
        if self.state == state:
            return
        if self.state is not None and self.state[1:] == (held, n_targets):  # only the grasp target changed
            for t, on in ((self.state[0], True), (allowed, False)):
                if 0 <= t < n_targets and t != held:
                    for k in self._fingers_of.get(t, ()):
                        (self.data.activateCollisionPair if on else self.data.deactivateCollisionPair)(k)
                        self.active[k] = on
            self.state = state
            return
        if self.state is None or self.state[2] != n_targets:
            idx = np.arange(len(self.kind))  # a new scene: every pair
        else:  # the grasp target or the held part changed: only their pairs
            touched = {allowed, held, *self.state[:2]} - {-1}
            idx = np.concatenate([self._by_target.get(t, _NONE) for t in touched] + [self._held_pairs])
        kind, target = self.kind[idx], self.target[idx]
        want = ~((kind == FINGER) & (target == allowed) & (allowed >= 0))
        want &= ~((target == held) & (held >= 0))
        want &= ~(target >= n_targets)
        want &= ~((kind == HELD) & (held < 0))
        if self.category != "static":
            want &= kind != CORRIDOR
        for k in idx[want != self.active[idx]]:
            (self.data.activateCollisionPair if not self.active[k] else self.data.deactivateCollisionPair)(int(k))
        self.active[idx] = want
        self.state = state


class _Body:
    """A pinocchio model whose moving pieces are checked against the scene, one view per category."""

    def __init__(self, model: pin.Model, geom: pin.GeometryModel, kinds: list[int]):
        self.model, self.data = model, model.createData()
        self.robot_geom, self.kinds = geom, np.array(kinds)
        self.movers = np.array([i for i, o in enumerate(geom.geometryObjects) if o.parentJoint != 0], dtype=int)
        self.redundant = np.zeros(geom.ngeoms, bool)  # pieces inside another that moves with them (the static view drops them)
        self.self_pairs: list[tuple[int, int]] = []
        self.carry_clearance = 0.0
        self.static_clearance = 0.0  # how much the static boxes were grown by (the held part does not keep it)
        self.part_clearance = 0.0  # how far the gripper keeps from targets and voxels (coal's security margin)
        self.views: dict[str, _View | None] = {c: None for c in CATEGORIES}
        self.placements: dict[int, pin.SE3] = {}  # moving-piece placements that differ from robot_geom
        self.moved = 0  # placements made so far (views sync only after a change)

    def place(self, gid: int, placement: pin.SE3) -> None:
        """Move a piece on its joint (a finger sliding, the held part); views follow when queried."""
        self.placements[gid] = placement
        self.moved += 1

    def collides(self, q: np.ndarray, check: frozenset, allowed: int, held: int, n_targets: int) -> bool:
        for c in CATEGORIES:
            v = self.views[c]
            if c in check and v is not None:
                v.sync(self.placements, self.moved, allowed, held, n_targets)
                if pin.computeCollisions(self.model, self.data, v.manager, q, True):
                    return True
        return False

    def contacts(self, q: np.ndarray, check: frozenset, allowed: int, held: int, n_targets: int) -> list[tuple[str, str]]:
        out = []
        for c in CATEGORIES:
            v = self.views[c]
            if c not in check or v is None:
                continue
            v.sync(self.placements, self.moved, allowed, held, n_targets)
            pin.computeCollisions(self.model, self.data, v.geom, v.data, q, False)
            names = [o.name for o in v.geom.geometryObjects]
            for k, res in enumerate(v.data.collisionResults):
                if v.active[k] and res.isCollision():
                    cp = v.geom.collisionPairs[k]
                    out.append((names[cp.first], names[cp.second]))
        return out


class CollisionWorld:
    """Collision queries of the arm (joints) and of the free gripper (TCP poses) vs the scene."""

    def __init__(self, kin: Kinematics, gripper: Gripper, part_mesh: tuple[np.ndarray, np.ndarray] | None = None,
                 corridor: float = 0.0, home: np.ndarray | None = None, carry_clearance: float = 0.0,
                 static_clearance: float = 0.0, part_clearance: float = 0.0):
        """`part_mesh`: (vertices, faces) of the part, object frame; `corridor`: length of the free
        gripper's approach sweep; `home`: a configuration known to be free, whose arm
        self-contacts are artefacts of the simplified shapes and are not checked;
        `carry_clearance`: how far (m) a held part (its convex hull) keeps from everything;
        `static_clearance`: how far (m) the arm and gripper keep from the static boxes (each is
        grown by it; a held part keeps `carry_clearance` from the boxes themselves); `part_clearance`: how far (m) the
        gripper keeps from targets and voxels (the grasp target between its fingers aside)."""
        if min(static_clearance, carry_clearance, part_clearance) < 0:
            raise ConfigError(f"static_clearance, carry_clearance and part_clearance are distances >= 0, got "
                              f"{static_clearance}, {carry_clearance}, {part_clearance}")
        self.kin, self.gripper = kin, gripper
        self.part = None if part_mesh is None else coal_mesh(*part_mesh)
        self._part_tree = None if part_mesh is None else Mesh.of(*part_mesh)  # the same surface for box_overlap
        self.part_vertices = np.zeros((0, 3)) if part_mesh is None else np.asarray(part_mesh[0], dtype=np.float64)
        held = coal.Sphere(1e-3) if part_mesh is None else convex_hull(part_mesh[0])
        self.opening = gripper.stroke_max
        self._finger_placements: dict[float, list] = {}
        self._allowed, self._held = -1, -1
        self._arm_pieces: list[tuple[int, object]] = []  # (geometry id, Piece) sliding with the opening
        self._free_pieces: list[tuple[int, object]] = []
        self._T_j_tcp = T_j_tcp = kin.frame_in_joint("tcp")
        j6, flange = kin.joint, kin.model.getFrameId("flange")

        # The arm: URDF links, then the gripper pieces on wrist_3, then a slot for a held part.
        geom = pin.buildGeomFromUrdf(kin.model, str(URDF), pin.COLLISION)
        kinds = [LINK] * geom.ngeoms
        for p in gripper.collision_pieces(0.0):
            gid = geom.addGeometryObject(pin.GeometryObject(p.name, j6, flange, _se3(T_j_tcp @ p.pose(self.opening)), p.geometry))
            kinds.append(FINGER if p.side else BODY)
            self._arm_pieces.append((gid, p))
        self._held_id = geom.addGeometryObject(pin.GeometryObject("held", j6, flange, pin.SE3.Identity(), held))
        kinds.append(HELD)
        self._arm = _Body(kin.model, geom, kinds)
        self._arm.self_pairs = self._self_pairs(geom, home)
        self._chain = _chain(kin.model)  # the joints for box_overlap.Arm (None: not all revolute)
        self._arm_boxes: tuple[_View | None, tuple, Arm | None] = (None, (), None)  # the static view, its state, its
        #   pieces as boxes
        self.static_clearance = float(static_clearance)
        self._arm.carry_clearance, self._arm.static_clearance = float(carry_clearance), self.static_clearance
        self._arm.part_clearance = float(part_clearance)

        # The free gripper: a free-flyer joint at the TCP carrying the pieces and the corridor.
        free = pin.Model()
        jf = free.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "tcp")
        free.addFrame(pin.Frame("tcp", jf, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
        fgeom = pin.GeometryModel()
        fkinds = []
        # The corridor last: only the static view keeps it (the others drop the tail).
        for p in sorted(gripper.collision_pieces(corridor), key=lambda p: p.name.startswith("corridor")):
            gid = fgeom.addGeometryObject(pin.GeometryObject(p.name, jf, 1, _se3(p.pose(self.opening)), p.geometry))
            fkinds.append(CORRIDOR if p.name.startswith("corridor") else FINGER if p.side else BODY)
            self._free_pieces.append((gid, p))
        self._free = _Body(free, fgeom, fkinds)
        # A finger box lies inside its own approach corridor (the box swept back): against the static cell only the
        # corridor need be checked (part B's static batch: 11 pieces -> 7, ~30 % less time a grasp).
        self._free.redundant = np.array([any(_inside(p, c) for _, c in self._free_pieces if c is not p and c.side == p.side)
                                         for _, p in self._free_pieces])
        self._free.part_clearance = float(part_clearance)
        self._static_key: tuple | None = None
        self._pools: dict[str, tuple[object, float]] = {}  # category -> (batch manager of the free gripper's view, its opening)
        self._box_pieces: dict[tuple[str, tuple[float, ...]], Pieces | None] = {}  # (category, openings) -> the view's
        #   pieces as boxes at those openings
        self._obstacles: dict[str, Boxes | Cells | Parts] = {}  # category -> the scene's objects for box_overlap
        box_overlap.warm()
        self._capacity = 0  # target slots in the views
        self._voxels = None
        self._extents: dict[str, tuple[F64, F64] | None] = {"targets": None, "voxels": None}  # each object's world box
        self._heights: dict[frozenset, Heights | None] = {}  # categories -> the height field of their objects
        self.set_scene([])
        kinds = self._arm.views["static"].piece_kinds  # the boxed arm's pieces keep from the heap what the scene's views do
        self._heap_margins = np.where((kinds == FINGER) | (kinds == BODY), float(part_clearance),
                                      np.where(kinds == HELD, float(carry_clearance), 0.0))

    @classmethod
    def from_recipe(cls, kin: Kinematics, gripper: Gripper, part_mesh: tuple[np.ndarray, np.ndarray], grasp: Any,
                    home: np.ndarray) -> CollisionWorld:
        """The planner's world from the planning recipe's `grasp` section (pre_grasp is the corridor's length)."""
        g = to_plain(grasp)
        return cls(kin, gripper, part_mesh, float(g["pre_grasp"]), np.asarray(home, dtype=np.float64), float(g["carry_clearance"]),
                   float(g["static_clearance"]), float(g["part_clearance"]))

    def _self_pairs(self, geom: pin.GeometryModel, home: np.ndarray | None) -> list[tuple[int, int]]:
        """Arm self-collision pairs: pieces two or more joints apart whose distance the joints can change (_fixed_distance),
        not in contact at home."""
        objs = geom.geometryObjects
        pairs = [(a, b) for a in range(geom.ngeoms) for b in range(a + 1, geom.ngeoms)
                 if self._held_id not in (a, b) and abs(objs[a].parentJoint - objs[b].parentJoint) >= 2
                 and not _fixed_distance(self.kin.model, objs[a], objs[b])]
        gm = geom.copy()
        for a, b in pairs:
            gm.addCollisionPair(pin.CollisionPair(a, b))
        gd = pin.GeometryData(gm)
        _exact(gd.collisionRequests)
        q = np.zeros(6) if home is None else np.asarray(home, dtype=np.float64)
        pin.computeCollisions(self.kin.model, self._arm.data, gm, gd, q, False)
        return [p for p, res in zip(pairs, gd.collisionResults) if not res.isCollision()]

    @property
    def bodies(self) -> tuple[_Body, _Body]:
        return self._arm, self._free

    def set_scene(self, static: Sequence[StaticBox], target_poses: np.ndarray | None = None, voxels: coal.OcTree | None = None) -> None:
        """Replace the scene: static boxes, the part at each of `target_poses` (T_world_obj), voxels."""
        poses = np.zeros((0, 4, 4)) if target_poses is None else np.asarray(target_poses, dtype=np.float64).reshape(-1, 4, 4)
        if len(poses) and self.part is None:
            raise InputError("target poses were given to a collision world built without the part's mesh")
        key = tuple((b.name, tuple(b.extents), np.asarray(b.T_world_box, dtype=np.float64).tobytes()) for b in static)
        if key != self._static_key:
            grow = 2 * self.static_clearance
            objs = [(b.name, coal.Box(*(float(e) + grow for e in b.extents)), _se3(b.T_world_box)) for b in static]
            for body in self.bodies:
                body.views["static"] = _View(body, "static", objs, np.full(len(objs), -1))
            self._static_key = key
            self._pools.pop("static", None)
            self._obstacles["static"] = Boxes.of(np.array([b.T_world_box for b in static]).reshape(-1, 4, 4),
                                                 (np.array([b.extents for b in static]).reshape(-1, 3) + grow) / 2)
        if len(poses) > self._capacity:
            self._capacity = max(len(poses), 2 * self._capacity, 8)
            objs = [(f"target_{i}", self.part, _FAR) for i in range(self._capacity)]
            for body in self.bodies:
                body.views["targets"] = _View(body, "targets", objs, np.arange(self._capacity))
        for body in self.bodies:
            v = body.views["targets"]
            if v is not None:
                for i in range(self._capacity):
                    v.geom.geometryObjects[v.first + i].placement = _se3(poses[i]) if i < len(poses) else _FAR
        if voxels is not self._voxels:
            self._pools.pop("voxels", None)
            self._obstacles.pop("voxels", None)
            if voxels is not None:  # the octree's leaves on a grid, with the octree itself: scene loading, not planning
                leaves = np.array(voxels.toBoxes()).reshape(-1, 6)
                self._obstacles["voxels"] = Cells.from_leaves(leaves, voxels.getResolution())
                half = leaves[:, 3:4] / 2
                self._extents["voxels"] = (leaves[:, :3] - half, leaves[:, :3] + half)
            else:
                self._extents["voxels"] = None
            for body in self.bodies:
                body.views["voxels"] = None if voxels is None else _View(body, "voxels", [("voxels", voxels, pin.SE3.Identity())], np.full(1, -1))
            self._voxels = voxels
        self.static, self.target_poses, self.voxels = list(static), poses, voxels
        if self._part_tree is not None:
            self._obstacles["targets"] = Parts(self._part_tree, poses)
        self._extents["targets"] = None
        if len(poses):  # each target's world box (its mesh's box, turned)
            corners = box_corners(self.part_vertices.min(axis=0), self.part_vertices.max(axis=0))
            world = np.einsum("pij,kj->pki", poses[:, :3, :3], corners) + poses[:, None, :3, 3]
            self._extents["targets"] = (world.min(axis=1), world.max(axis=1))
        self._heights = {}
        self._held = -1

    def set_opening(self, width: float) -> None:
        """Open (or close) the fingers so their inner faces sit at x = +-width/2."""
        if float(width) == self.opening:
            return
        self.opening = float(width)
        if self.opening not in self._finger_placements:  # a part's grasps come in a few widths
            self._finger_placements[self.opening] = [
                (body, gid, _se3(T @ p.pose(self.opening)))
                for body, pieces, T in ((self._arm, self._arm_pieces, self._T_j_tcp), (self._free, self._free_pieces, np.eye(4)))
                for gid, p in pieces if p.side]
        for body, gid, pl in self._finger_placements[self.opening]:
            body.place(gid, pl)

    def allow(self, target: int | None) -> None:
        """Let target `target` sit between the fingers (None: no exception)."""
        self._allowed = -1 if target is None else int(target)

    def hold(self, target: int | None, T_tcp_obj: F64 | None = None) -> None:
        """Carry target `target` with the gripper at T_tcp_obj (None: hold nothing)."""
        if target is None:
            self._held = -1
            return
        if not 0 <= target < len(self.target_poses):
            raise InputError(f"cannot hold target {target}: the scene has {len(self.target_poses)} targets")
        self._held = int(target)
        self._arm.place(self._held_id, _se3(self._T_j_tcp @ np.asarray(T_tcp_obj, dtype=np.float64)))

    def robot_collides(self, q: np.ndarray, check: Iterable[str] = ALL) -> bool:
        """Whether the arm with its gripper (and held part) at joints q touches the checked categories."""
        return self._arm.collides(np.asarray(q, dtype=np.float64), _check(check), self._allowed, self._held, len(self.target_poses))

    def robot_screen(self, Q: F64, check: Iterable[str] = ALL) -> np.ndarray:
        """(K,) bool for configurations Q (K, 6): True where the boxes bounding the arm's pieces, its gripper's and a held
        part's (grown by the pair's clearance) overlap neither the static boxes nor each other, and stay above the height
        field of the other checked categories' objects (targets, voxels: the heap), so robot_collides(q, check) is
        False; False where only robot_collides can tell. Compiled (~2 us a configuration against coal's ~11 for the
        static cell, ~45 for the heap); an arm with a piece it cannot bound gets all False."""
        Q = np.asarray(Q, dtype=np.float64)
        if Q.ndim != 2 or Q.shape[1] != self.kin.model.nq:
            raise InputError(f"robot_screen takes (K, {self.kin.model.nq}) joint configurations, got shape {Q.shape}")
        check = _check(check)
        ok = np.ones(len(Q), bool)
        if not check:
            return ok
        arm = self._boxed_arm()
        if arm is None:
            return ~ok
        if "static" in check:
            ok = arm.clear(Q, self._obstacles["static"])
        scene = check - _STATIC
        if scene and ok.any() and (heights := self._heights_of(scene)) is not None:
            use = (self._arm.views["static"].piece_kinds != HELD) | (self._held >= 0)
            ok[ok] = arm.above(Q[ok], heights, use, self._heap_margins)
        return ok

    def _heights_of(self, categories: frozenset) -> Heights | None:
        """The height field of those categories' objects (None: they have none), made once a scene."""
        if categories not in self._heights:
            boxes = [b for c in sorted(categories) if (b := self._extents[c]) is not None]
            self._heights[categories] = Heights.of(np.concatenate([b[0] for b in boxes]), np.concatenate([b[1] for b in boxes]),
                                                   HEIGHTS_RESOLUTION) if boxes else None
        return self._heights[categories]

    def _boxed_arm(self) -> Arm | None:
        """The static view's pieces as boxes on their joints, with the pairs it checks now (rebuilt when a piece moved or
        the held part changed)."""
        v, body = self._arm.views["static"], self._arm
        if v is None or self._chain is None:
            return None
        v.sync(body.placements, body.moved, self._allowed, self._held, len(self.target_poses))
        key = (body.moved, v.state)
        if self._arm_boxes[0] is not v or self._arm_boxes[1] != key:
            arm = None
            if v.bounds is not None:
                joint, own, centres, rotations, *rest = v.bounds
                centres, rotations = centres.copy(), rotations.copy()
                for gid, pl in body.placements.items():  # the pieces moved since the view was made: fingers, held part
                    if (k := v.index.get(gid)) is not None:
                        centres[k], rotations[k] = pl.act(own[k]), pl.rotation
                active = np.flatnonzero(v.active)
                arm = Arm(*self._chain, joint, centres, rotations, *rest, np.ascontiguousarray(v.pairs[active], dtype=np.int64),
                          np.maximum(0.0, v.margin[active]))
            self._arm_boxes = (v, key, arm)
        return self._arm_boxes[2]

    def gripper_collides(self, T_world_tcp: F64, check: Iterable[str] = ALL) -> bool:
        """Whether the gripper alone at T_world_tcp touches them (its corridor: static only)."""
        q = pin.SE3ToXYZQUAT(_se3(T_world_tcp))
        return self._free.collides(q, _check(check), self._allowed, -1, len(self.target_poses))

    def gripper_batch(self, T_world_tcp: np.ndarray, widths: np.ndarray, categories: Sequence[str] = BATCHED,
                      allowed: np.ndarray | None = None) -> np.ndarray:
        """(K,) int: for (K, 4, 4) TCP poses and (K,) openings, the index in `categories` (of BATCHED: "static", the
        corridor included, "voxels" and "targets", `allowed` (K,) the target each pose grasps, -1 none) of the first one
        the free gripper touches, as gripper_collides(T, [category]) says with allow(allowed[k]) (box_overlap's exact
        test finds also the overlaps under 0.2 mm that coal's octree reads as free), or -1 for none. A pose that
        touches one is not checked against the next. Each category is one compiled call: box_overlap's, every opening
        at once, where the view's pieces are all boxes and keep no margin; else coal's, pinocchio's broad-phase manager
        pool per distinct opening (one per category and scene, its fingers moved to each opening) for the static cell
        and the voxels, and a query per pose for the targets (whose pairs depend on the grasp target)."""
        if not set(categories) <= set(BATCHED):
            raise InputError(f"only {BATCHED} are checked in batches, not {sorted(set(categories) - set(BATCHED))}")
        T = np.asarray(T_world_tcp, dtype=np.float64).reshape(-1, 4, 4)
        widths = np.asarray(widths, dtype=np.float64).reshape(-1)
        if len(widths) != len(T):
            raise InputError(f"gripper_batch needs one opening per pose: {len(T)} poses, {len(widths)} openings")
        grasped = np.full(len(T), -1, np.int64) if allowed is None else np.asarray(allowed, dtype=np.int64).reshape(-1)
        if len(grasped) != len(T):
            raise InputError(f"gripper_batch needs one allowed target per pose: {len(T)} poses, {len(grasped)} given")
        out = np.full(len(T), -1)
        q = None  # the poses as pinocchio configurations, made if coal is asked
        openings, which = np.unique(widths, return_inverse=True)
        for i, category in enumerate(categories):
            v = self._free.views[category]
            todo = np.flatnonzero(out < 0)
            if v is None or not len(todo) or (category == "targets" and not len(self.target_poses)):
                continue
            if (pieces := self._pieces_as_boxes(category, tuple(openings.tolist()))) is not None:
                out[todo[pieces.hit(T[todo], self._obstacles[category], which[todo], grasped[todo])]] = i
                continue
            pool, opening = self._pools.get(category, (None, None))
            for w in np.unique(widths[todo]):
                idx = np.flatnonzero((out < 0) & (widths == w))
                if category == "targets":  # coal, one pose at a time: which pairs count depends on the grasp target
                    self.set_opening(float(w))
                    for k in idx.tolist():
                        self.allow(None if grasped[k] < 0 else int(grasped[k]))
                        if self.gripper_collides(T[k], ("targets",)):
                            out[k] = i
                    self.allow(None)
                    continue
                if w != opening:
                    self.set_opening(float(w))
                    v.sync(self._free.placements, self._free.moved, -1, -1, len(self.target_poses))
                    if pool is None:
                        pool = pin.TreeBroadPhaseManagerPool_DynamicAABBTreeCollisionManager(self._free.model, v.geom, 1)
                        requests = pool.getGeometryData(0).collisionRequests
                        _exact(requests)
                        for k, r in enumerate(v.data.collisionRequests):  # the pairs' security margins (part_clearance)
                            requests[k].security_margin = r.security_margin
                    else:
                        pool.sync(v.geom, list(range(v.first)))  # the gripper's pieces (this view's)
                    opening = float(w)
                q = xyzquat(T) if q is None else q
                hit = np.asarray(pin.computeCollisionsInParallel(1, pool, q[:, idx], True, False), dtype=bool)
                out[idx[hit]] = i
            self._pools[category] = (pool, opening)
        return out

    def _pieces_as_boxes(self, category: str, openings: tuple[float, ...]) -> Pieces | None:
        """The free gripper's pieces in the category's view at each of `openings`, as boxes in the TCP frame: where all
        are boxes and no pair keeps a margin (and, against the targets, the world has the part's mesh), box_overlap decides
        the batch exactly (~15x faster than coal for part B's static cell, ~4x for its voxels); else None, and coal
        does."""
        key = (category, openings)
        if key not in self._box_pieces:
            v = self._free.views[category]
            pieces = [p for gid, p in self._free_pieces if gid in v.index]
            boxes = not v.margins and all(isinstance(p.geometry, coal.Box) for p in pieces)
            if category == "targets":  # and the part's surface as box_overlap's tree
                boxes &= self._part_tree is not None
            self._box_pieces[key] = Pieces.of(np.array([[p.pose(w) for p in pieces] for w in openings]),
                                              np.array([p.geometry.halfSide for p in pieces]),
                                              np.array([p.side != 0 for p in pieces])) if boxes else None
        return self._box_pieces[key]

    def robot_contacts(self, q: np.ndarray, check: Iterable[str] = ALL) -> list[tuple[str, str]]:
        """(piece, obstacle) names in contact: for messages and tests, not for the hot path."""
        return self._arm.contacts(np.asarray(q, dtype=np.float64), _check(check), self._allowed, self._held, len(self.target_poses))

    def gripper_contacts(self, T_world_tcp: F64, check: Iterable[str] = ALL) -> list[tuple[str, str]]:
        q = pin.SE3ToXYZQUAT(_se3(T_world_tcp))
        return self._free.contacts(q, _check(check), self._allowed, -1, len(self.target_poses))


_CHECKS: dict[frozenset, frozenset] = {}
_STATIC = frozenset({"static"})
_ROUND = (coal.Cylinder, coal.Capsule, coal.Cone)  # shapes a turn about their own z axis leaves as they were


def _local_box(g: Any) -> tuple[F64, F64, float, float] | None:
    """The box (centre, half sizes) bounding a coal shape in its own frame, and for a round one the capsule about the
    box's z axis that holds it too: its radius (-1: not round) and half segment; None for a kind not bounded here."""
    z = np.zeros(3)
    if isinstance(g, coal.Box):
        return z, np.asarray(g.halfSide, dtype=np.float64), -1.0, 0.0
    if isinstance(g, (coal.Cylinder, coal.Cone)):
        return z, np.array([g.radius, g.radius, g.halfLength]), float(g.radius), float(g.halfLength)
    if isinstance(g, coal.Capsule):
        return z, np.array([g.radius, g.radius, g.halfLength + g.radius]), float(g.radius), float(g.halfLength)
    if isinstance(g, coal.Sphere):
        return z, np.full(3, g.radius), float(g.radius), 0.0
    pts = g.points() if isinstance(g, coal.ConvexBase) else g.vertices() if isinstance(g, coal.BVHModelBase) else None
    if pts is None or not len(pts):
        return None
    P = np.asarray(pts, dtype=np.float64)
    return (P.min(0) + P.max(0)) / 2, (P.max(0) - P.min(0)) / 2, -1.0, 0.0


def _axis(joint: Any) -> F64 | None:
    """The unit axis a one-angle revolute joint turns about in its own frame (None: another kind)."""
    name = joint.shortname()
    if name in ("JointModelRX", "JointModelRY", "JointModelRZ"):
        return np.eye(3)["XYZ".index(name[-1])]
    if name == "JointModelRevoluteUnaligned":
        return np.asarray(joint.axis, dtype=np.float64) / np.linalg.norm(joint.axis)
    return None


def _chain(model: pin.Model) -> tuple[np.ndarray, F64, F64] | None:
    """(parents, placements, axes) of the model's joints for box_overlap.Arm, joint 0 the world; None unless each joint
    is one revolute angle, q[j - 1] for joint j."""
    axes = [np.zeros(3)] + [_axis(j) for j in model.joints[1:]]
    if any(a is None for a in axes) or list(model.idx_qs[1:]) != list(range(model.njoints - 1)):
        return None
    return (np.array(model.parents, dtype=np.int64), np.array([m.homogeneous for m in model.jointPlacements]),
            np.array(axes))


def _fixed_distance(model: pin.Model, a: Any, b: Any) -> bool:
    """Whether every joint between pieces a and b (GeometryObjects) turns one of them about its own axis of symmetry
    (a cylinder's, say): their distance is then the same at every configuration, and a pair free at home is free
    everywhere (UR5e: the base and the shoulder, the wrist's cylinders)."""
    if a.parentJoint > b.parentJoint:
        a, b = b, a
    chain, j = [], b.parentJoint  # the joints from a's (not included) to b's
    while j != a.parentJoint:
        if j == 0:
            return False  # not on one chain
        chain.append(j)
        j = model.parents[j]
    chain.reverse()
    if isinstance(a.geometry, _ROUND):  # a's axis line in its joint's frame, then in each joint's it turns about
        p, d = a.placement.translation, a.placement.rotation[:, 2]
        while chain and (u := _axis(model.joints[chain[0]])) is not None:
            P = model.jointPlacements[chain[0]]
            if not _same_line(p, d, P.translation, P.rotation @ u):
                break
            p, d = P.actInv(p), P.rotation.T @ d
            chain.pop(0)
    if chain and isinstance(b.geometry, _ROUND):  # b's line in its joint's frame, then in each parent's
        p, d = b.placement.translation, b.placement.rotation[:, 2]
        while chain and (u := _axis(model.joints[chain[-1]])) is not None:
            if not _same_line(p, d, np.zeros(3), u):
                break
            P = model.jointPlacements[chain[-1]]
            p, d = P.act(p), P.rotation @ d
            chain.pop()
    return not chain


def _same_line(p: F64, d: F64, q: F64, e: F64, tol: float = 1e-9) -> bool:
    """Whether the line through p along d is the one through q along e."""
    return bool(np.linalg.norm(np.cross(d, e)) < tol and np.linalg.norm(np.cross(q - p, d)) < tol)


def _inside(a: Any, b: Any) -> bool:
    """Whether gripper piece `a` lies inside piece `b` (both coal boxes; the same side, so at every opening)."""
    if not (isinstance(a.geometry, coal.Box) and isinstance(b.geometry, coal.Box)):
        return False
    corners = np.stack(np.meshgrid(*[(-h, h) for h in a.geometry.halfSide], indexing="ij"), -1).reshape(-1, 3)
    local = apply(inverse(b.pose(0.0)) @ a.pose(0.0), corners)
    return bool((np.abs(local) <= np.asarray(b.geometry.halfSide) + 1e-9).all())


def _check(check: Iterable[str]) -> frozenset:
    """The categories of a query as a validated frozenset (cached: queries are hot)."""
    c = check if isinstance(check, frozenset) else frozenset(check)
    if c not in _CHECKS:
        if not c <= ALL:
            raise InputError(f"unknown collision categories {sorted(c - ALL)}; known: {', '.join(CATEGORIES)}")
        _CHECKS[c] = c
    return c
