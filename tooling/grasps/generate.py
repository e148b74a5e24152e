"""Antipodal grasp generation for a parallel-jaw gripper: candidates, collision, quality, NMS.

`generate_grasps(mesh, group, gripper, cfg, seed)` is the whole computation as a function
(the stage in `__init__` adds curation and files). See the package docstring for the steps.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np
import trimesh

from pickalo.runtime.config import to_plain
from pickalo.runtime.errors import ConfigError, StageError
from pickalo.runtime.geometry import F64
from pickalo.runtime.grasps import GraspDB
from pickalo.runtime.gripper import FLIP, Gripper, coal_mesh, coal_transform
from pickalo.runtime.symmetry import SymmetryGroup


class FirstHit:
    """Embree first-hit ray casting against one mesh: distance along unit rays and face index."""

    def __init__(self, mesh: trimesh.Trimesh):
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(scene=self._scene, vertices=np.asarray(mesh.vertices, np.float32), indices=np.asarray(mesh.faces, np.int32))

    def __call__(self, origins: F64, dirs: F64) -> tuple[F64, np.ndarray]:
        """(distance, face) per ray; distance inf and face -1 where the ray misses."""
        o = np.ascontiguousarray(origins, dtype=np.float32)
        d = np.ascontiguousarray(np.broadcast_to(dirs, o.shape), dtype=np.float32)
        r = self._scene.run(o, d, output=1)
        face = r["primID"].astype(np.int64)
        miss = r["geomID"] < 0
        face[miss] = -1
        return np.where(miss, np.inf, r["tfar"].astype(np.float64)), face


def perpendicular_basis(a: F64) -> tuple[F64, F64]:
    """Two unit vectors (N, 3) completing unit vectors a (N, 3) to right-handed frames."""
    e = np.eye(3)[np.argmin(np.abs(a), axis=1)]
    u = np.cross(a, e)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(a, u)


def exits(cast: FirstHit, face_normals: F64, origins: F64, dirs: F64, max_dist: float, max_exits: int,
          eps: float) -> tuple[np.ndarray, F64, np.ndarray]:
    """Where rays leave the solid, up to `max_exits` per ray within `max_dist`.

    A ray from a surface point into the part may cross a bore or a slot and leave the part
    several times; each exit is a possible opposite contact (a bushing is grasped across its
    wall and across its outer diameter). Returns (ray index, distance, face) per exit.
    """
    rays, dist, faces = [], [], []
    active = np.arange(len(origins))
    t = np.zeros(len(origins))
    for _ in range(2 * max_exits):
        d, f = cast(origins[active] + dirs[active] * (t[active] + eps)[:, None], dirs[active])
        hit = (f >= 0) & (t[active] + eps + d <= max_dist)
        active, th, f = active[hit], (t[active] + eps + d)[hit], f[hit]
        leaving = np.einsum("ij,ij->i", face_normals[f], dirs[active]) > 0
        rays.append(active[leaving]), dist.append(th[leaving]), faces.append(f[leaving])
        t[active] = th
        if not len(active):
            break
    rays_, dist_, faces_ = np.concatenate(rays), np.concatenate(dist), np.concatenate(faces)
    order = np.lexsort((dist_, rays_))  # by ray, then along it
    exit_no = np.zeros(len(order), dtype=int)
    for k in range(1, len(order)):
        exit_no[k] = exit_no[k - 1] + 1 if rays_[order[k]] == rays_[order[k - 1]] else 0
    keep = order[exit_no < max_exits]
    return rays_[keep], dist_[keep], faces_[keep]


def antipodal_pairs(mesh: trimesh.Trimesh, n: int, mu: float, ok_width: Callable, max_width: float,
                    max_exits: int, ray_offset: float, seed: int) -> tuple[dict[str, F64], dict[str, int]]:
    """Contact pairs (p0, p1, n0, n1) from n surface samples, each casting one ray inward
    along its inverted normal; every exit of the ray within `max_width` is a candidate."""
    pts, fi = trimesh.sample.sample_surface(mesh, n, seed=seed)
    normals = mesh.face_normals[fi]
    ray, width, face = exits(FirstHit(mesh), mesh.face_normals, pts, -normals, max_width + ray_offset, max_exits, ray_offset)
    p0, n0 = pts[ray], normals[ray]
    n1 = mesh.face_normals[face]
    a = -n0  # the ray's direction: the closing line from p0 to p1
    loc = p0 + a * width[:, None]
    cos_cone = np.cos(np.arctan(mu))
    # Finger forces push along +a at p0 and -a at p1: inside the cones about the inward normals.
    c1 = np.einsum("ij,ij->i", n1, a)
    anti = c1 >= cos_cone
    fits = anti & ok_width(width)
    stats = {"samples": int(n), "exits": int(len(ray)), "antipodal": int(anti.sum()), "fit_stroke": int(fits.sum())}
    pairs = {"p0": p0[fits], "p1": loc[fits], "n0": n0[fits], "n1": n1[fits], "width": width[fits], "axis": a[fits],
             "cone": np.arccos(np.clip(c1[fits], -1, 1)), "width_all": width[anti]}
    return pairs, stats


def candidate_frames(pairs: dict[str, F64], n_angles: int, depths: Sequence[float], centre: F64,
                     rng: np.random.Generator) -> tuple[F64, np.ndarray]:
    """TCP poses (M, 4, 4) about each pair's closing axis and the pair index of each: one set of approach
    directions, repeated at each depth offset in turn (the TCP at the contacts' midpoint + depth * approach)."""
    x = pairs["axis"]
    k = len(x)
    u, v = perpendicular_basis(x)
    theta = rng.uniform(0, 2 * np.pi / n_angles, size=(k, 1)) + 2 * np.pi * np.arange(n_angles) / n_angles
    z = np.cos(theta)[..., None] * u[:, None] + np.sin(theta)[..., None] * v[:, None]  # (k, n, 3)
    mid = (pairs["p0"] + pairs["p1"]) / 2
    # The gripper comes from outside: z points from the TCP toward the part's centre side.
    outward_ok = np.einsum("knj,kj->kn", z, centre - mid) >= -1e-9
    pair, ang = np.nonzero(outward_ok)
    z = z[pair, ang]
    xs = x[pair]
    T = np.tile(np.eye(4), (len(depths), len(pair), 1, 1))
    T[..., :3, 0], T[..., :3, 1], T[..., :3, 2] = xs, np.cross(z, xs), z
    T[..., :3, 3] = mid[pair] + np.asarray(depths, dtype=np.float64)[:, None, None] * z
    return T.reshape(-1, 4, 4), np.tile(pair, len(depths))


def depth_offsets(cfg: dict[str, Any]) -> list[float]:
    """The recipe's `depth_offset`: one offset or a list of them, in the order they are tried."""
    d = cfg["depth_offset"]
    try:
        out = [float(x) for x in (d if isinstance(d, (list, tuple)) else [d])]
    except (TypeError, ValueError):
        out = []
    if not out:
        raise ConfigError(f"grasps.depth_offset={d!r}: a distance in metres or a non-empty list of them, e.g. [-0.008, -0.012]")
    return out


def collision_free(T: F64, opening: F64, gripper: Gripper, corridor: float, mesh: trimesh.Trimesh,
                   progress: Callable[[Iterable], Iterable] = iter) -> np.ndarray:
    """Mask of poses at which no gripper piece (nor the corridor) touches the part.

    A piece whose bounding box (oriented) is separated from the part's axis-aligned box
    cannot touch the part and is skipped (vectorised test on the six face axes); the
    others go to coal, piece by piece, until one collides.
    """
    import coal

    pieces = gripper.collision_pieces(corridor)
    bvh = coal_mesh(mesh.vertices, mesh.faces)
    lo, hi = mesh.bounds
    near = np.stack([_may_touch(T, p, opening, (lo + hi) / 2, (hi - lo) / 2) for p in pieces], axis=1)
    identity = coal_transform(np.eye(4))
    req = coal.CollisionRequest()
    res = coal.CollisionResult()
    free = np.ones(len(T), dtype=bool)
    for i in progress(range(len(T))):
        for j in np.flatnonzero(near[i]):
            pc = pieces[j]
            res.clear()
            if coal.collide(pc.geometry, coal_transform(T[i] @ pc.pose(opening[i])), bvh, identity, req, res):
                free[i] = False
                break
    return free


def _may_touch(T: F64, piece: Any, opening: F64, centre: F64, half: F64) -> np.ndarray:
    """(N,) False where the piece's oriented bounding box is separated from the box (centre, half)."""
    g = piece.geometry
    if hasattr(g, "halfSide"):
        c0, h = np.zeros(3), np.asarray(g.halfSide)
    else:  # a BVH: its local axis-aligned box
        c0, h = (np.asarray(g.aabb_local.max_) + np.asarray(g.aabb_local.min_)) / 2, (np.asarray(g.aabb_local.max_) - np.asarray(g.aabb_local.min_)) / 2
    Tp = np.einsum("nij,jk->nik", T, piece.T0)
    Tp[:, :3, 3] += np.einsum("ni,n->ni", T[:, :3, 0], piece.side * opening / 2)  # slide along the TCP's x
    R = Tp[:, :3, :3]
    d = np.einsum("nij,j->ni", R, c0) + Tp[:, :3, 3] - centre
    A = np.abs(R)
    sep_world = (np.abs(d) > half + np.einsum("nij,j->ni", A, h)).any(axis=1)
    sep_piece = (np.abs(np.einsum("nji,nj->ni", R, d)) > h + np.einsum("nji,j->ni", A, half)).any(axis=1)
    return ~(sep_world | sep_piece)


def pad_coverage(cast: FirstHit, T: F64, width: F64, gripper: Gripper, grid: int, standoff: float,
                 tol: float) -> F64:
    """Mean fraction of both pads' faces that lie on the part's surface (within `tol`).

    A grid of rays starts `standoff` outside each pad's contact plane and runs toward the
    other pad; a ray touches if it meets the surface within standoff + tol.
    """
    _, pw, ph = gripper.pad_size
    s = (np.arange(grid) + 0.5) / grid - 0.5
    yy, zz = np.meshgrid(s * pw, s * ph, indexing="ij")  # the pad face, centred on the TCP plane
    n, g2 = len(T), grid * grid
    hits = np.zeros((n, 2))
    for side, sign in ((0, -1.0), (1, 1.0)):
        local = np.zeros((n, g2, 3))
        local[:, :, 0] = sign * (width[:, None] / 2 + standoff)
        local[:, :, 1] = yy.ravel()
        local[:, :, 2] = zz.ravel()
        origins = np.einsum("nij,nkj->nki", T[:, :3, :3], local) + T[:, None, :3, 3]
        dirs = np.repeat(-sign * T[:, :3, 0], g2, axis=0)
        dist, _ = cast(origins.reshape(-1, 3), dirs)
        hits[:, side] = (dist.reshape(n, g2) <= standoff + tol).mean(axis=1)
    return hits.mean(axis=1)


def canonicalize(T: F64, group: SymmetryGroup, on_axis: float) -> F64:
    """Rotations S (N, 4, 4) about the first continuous axis that bring each grasp to azimuth 0.

    The azimuth is read from the approach's radial part, else (approach along the axis)
    from the TCP's radial offset when above `on_axis`, else from the closing axis. Every
    branch test is invariant to rotations about the axis, so equivalent grasps agree.
    """
    n = len(T)
    if not group.continuous:
        return np.tile(np.eye(4), (n, 1, 1))
    c = group.continuous[0]
    a, o = np.asarray(c.axis), np.asarray(c.offset)
    e1, e2 = (b[0] for b in perpendicular_basis(a[None]))

    def radial(v: F64) -> F64:
        return v - np.outer(v @ a, a)

    ref = radial(T[:, :3, 2])
    pos = radial(T[:, :3, 3] - o)
    use_pos = np.linalg.norm(ref, axis=1) < np.sin(np.deg2rad(10))
    ref[use_pos] = pos[use_pos]
    use_x = use_pos & (np.linalg.norm(pos, axis=1) < on_axis)
    ref[use_x] = radial(T[use_x, :3, 0])
    phi = -np.arctan2(ref @ e2, ref @ e1)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    R = np.eye(3) + np.sin(phi)[:, None, None] * K + (1 - np.cos(phi))[:, None, None] * (K @ K)
    S = np.tile(np.eye(4), (n, 1, 1))
    S[:, :3, :3] = R
    S[:, :3, 3] = o - R @ o
    return S


def equivalents(T: F64, group: SymmetryGroup, on_axis: float) -> F64:
    """(N, M, 4, 4): every grasp under the finite part of the group and the gripper half-turn,
    canonicalised about the continuous axis if there is one."""
    if group.continuous:
        G = np.stack([np.eye(4), *group.discrete])
        if len(group.continuous) > 1:  # a sphere-like part: sample the other axes
            G = SymmetryGroup(group.discrete, group.continuous[1:]).expand(np.deg2rad(10))
    else:
        G = group.expand()
    inst = np.einsum("mij,njk->nmik", G, T)
    inst = np.concatenate([inst, inst @ FLIP], axis=1)
    if group.continuous:
        flat = inst.reshape(-1, 4, 4)
        inst = (canonicalize(flat, group, on_axis) @ flat).reshape(inst.shape)
    return inst


def _close(inst: F64, kt: F64, kR: F64, max_dist: float, cos_max: float) -> np.ndarray:
    """(P,) whether any instance in inst (P, M, 4, 4) is within the thresholds of a kept pose."""
    P, M = inst.shape[:2]
    if len(kt) == 0:
        return np.zeros(P, dtype=bool)
    t = inst[:, :, :3, 3].reshape(-1, 3)
    d2 = (t * t).sum(1)[:, None] + (kt * kt).sum(1)[None] - 2 * t @ kt.T
    m, q = np.nonzero(d2 < max_dist**2)
    out = np.zeros(P, dtype=bool)
    if len(m):
        R = inst[:, :, :3, :3].reshape(-1, 3, 3)
        tr = np.einsum("mij,mij->m", R[m], kR[q])
        hit = ((tr - 1) / 2 > cos_max) & (np.linalg.norm(t[m] - kt[q], axis=1) < max_dist)
        out[m[hit] // M] = True
    return out


def nms(T: F64, score: F64, group: SymmetryGroup, max_dist: float, max_angle: float, limit: int,
        block: int = 128) -> np.ndarray:
    """Greedy NMS: indices (best first) of grasps that no better kept grasp is equivalent to.

    Equivalent: some instance (symmetry x gripper half-turn, canonicalised) lies within
    `max_dist` and `max_angle` of the kept grasp. Candidates go in blocks: one vectorised
    test against everything kept so far, then the few survivors one by one.
    """
    order = np.argsort(-score, kind="stable")
    cos_max = np.cos(max_angle)
    keep: list[int] = []
    kt = np.zeros((0, 3))
    kR = np.zeros((0, 3, 3))
    for s in range(0, len(order), block):
        inst = equivalents(T[order[s : s + block]], group, max_dist)
        for j in np.flatnonzero(~_close(inst, kt, kR, max_dist, cos_max)):
            if len(keep) and _close(inst[j : j + 1], kt[-block:], kR[-block:], max_dist, cos_max)[0]:
                continue  # equivalent to one kept earlier in this block
            keep.append(int(order[s + j]))
            kt = np.concatenate([kt, inst[j, :1, :3, 3]])
            kR = np.concatenate([kR, inst[j, :1, :3, :3]])
            if len(keep) == limit:
                return np.array(keep, dtype=np.int64)
    return np.array(keep, dtype=np.int64)


def grasp_ids(T: F64) -> np.ndarray:
    """Content ids: a hash of the pose at 0.1 mm / 1e-3 resolution, so they do not depend
    on list positions and survive edits of the curation rules."""
    q = np.concatenate([np.round(T[:, :3, 3] * 1e4), np.round(T[:, :3, :3].reshape(-1, 9) * 1e3)], axis=1)
    q = (q + 0.0).astype(np.int64)  # + 0.0 turns -0 into 0
    ids = np.array([hashlib.sha1(row.tobytes()).hexdigest()[:10] for row in q])
    if len(set(ids)) != len(ids):
        raise StageError("two grasps got the same id (poses equal at 0.1 mm); raise grasps.nms thresholds")
    return ids


def generate_grasps(mesh: trimesh.Trimesh, group: SymmetryGroup, gripper: Gripper, cfg: Any, seed: int,
                    progress: Callable[[Iterable, int, str], Iterable] | None = None) -> tuple[GraspDB, dict]:
    """The whole generation as a function: mesh (metres) -> canonical, scored, NMS'd grasps.

    Raises StageError naming the stroke when no antipodal pair fits the gripper, or when
    every candidate collides. Same inputs and seed, same output.
    """
    c = to_plain(cfg)
    q = c["quality"]
    rng = np.random.default_rng(seed)
    track = progress or (lambda it, total, what: it)
    centre = np.asarray(mesh.center_mass)
    diameter = float(np.linalg.norm(mesh.extents))
    margin = float(c["width_margin"])
    pairs, stats = antipodal_pairs(mesh, int(c["samples"]), float(c["friction"]), lambda w: gripper.fits(w, margin),
                                   gripper.stroke_max, int(c["max_exits"]), float(c["ray_offset"]), seed)
    stroke = f"stroke {gripper.stroke_min * 1e3:g}-{gripper.stroke_max * 1e3:g} mm (margin {margin * 1e3:g} mm) of gripper {gripper.name}"
    if stats["fit_stroke"] == 0:
        wa = pairs["width_all"]
        seen = (f"antipodal widths found {wa.min() * 1e3:.1f}-{wa.max() * 1e3:.1f} mm" if len(wa)
                else f"every antipodal pair is wider than {gripper.stroke_max * 1e3:g} mm")
        raise StageError(f"no antipodal contact pair fits the {stroke}: {seen}; the part cannot be grasped by this gripper")
    depths = depth_offsets(c)
    T, pair = candidate_frames(pairs, int(c["approach_angles"]), depths, centre, rng)
    width = pairs["width"][pair]
    opening = np.minimum(width + 2 * float(c["clearance"]), gripper.stroke_max)
    free = collision_free(T, opening, gripper, float(c["corridor"]), mesh,
                          lambda it: track(it, len(T), "collision check"))
    # A later offset's copy of a candidate is kept only where every earlier one collides with the part (a flange
    # rim too low for deeper fingers).
    tried = free.reshape(len(depths), -1)
    free = (tried & (np.cumsum(tried, axis=0) == 1)).ravel()
    stats.update(candidates=int(len(T)), collision_free=int(free.sum()))
    if not free.any():
        raise StageError(f"all {len(T)} grasp candidates collide with gripper {gripper.name} ({stroke}); "
                         "check the gripper recipe (finger length, palm depth) or grasps.clearance/corridor")
    T, pair, width = T[free], pair[free], width[free]
    p0, p1 = pairs["p0"][pair], pairs["p1"][pair]
    # Contact 0 sits on the TCP's -x side, contact 1 on its +x side (x runs from p0 to p1).
    contacts = np.stack([p0, p1], axis=1)
    normals = np.stack([pairs["n0"][pair], pairs["n1"][pair]], axis=1)
    friction = np.clip(1 - pairs["cone"][pair] / np.arctan(float(c["friction"])), 0, 1)
    coverage = pad_coverage(FirstHit(mesh), T, width, gripper, int(q["coverage_grid"]),
                            float(c["clearance"]) + float(q["coverage_tolerance"]), float(q["coverage_tolerance"]))
    axis = T[:, :3, 0]
    arm = np.linalg.norm(np.cross(centre - p0, axis), axis=1)
    torque = np.clip(1 - arm / (float(q["torque_scale"]) * diameter), 0, 1)
    w = q["weights"]
    wsum = float(w["friction"] + w["coverage"] + w["torque"])
    score = (w["friction"] * friction + w["coverage"] * coverage + w["torque"] * torque) / wsum
    keep = nms(T, score, group, float(c["nms"]["translation"]), np.deg2rad(float(c["nms"]["angle_deg"])), int(c["max_grasps"]))
    stats.update(after_nms=int(len(keep)))
    # NMS keeps the best of each neighbourhood, so cutting after it equals cutting before it.
    keep = keep[score[keep] >= float(c["min_score"])]
    if not len(keep):
        raise StageError(f"no grasp scores grasps.min_score={c['min_score']} or more (best {score.max():.2f}); lower it")
    S = canonicalize(T[keep], group, float(c["nms"]["translation"]))
    Tk = S @ T[keep]
    R, t = S[:, None, :3, :3], S[:, None, :3, 3]
    db = GraspDB(
        T_obj_tcp=Tk,
        width=width[keep],
        score=score[keep],
        contacts=np.einsum("nkij,nkj->nki", np.broadcast_to(R, (len(keep), 2, 3, 3)), contacts[keep]) + t,
        normals=np.einsum("nkij,nkj->nki", np.broadcast_to(R, (len(keep), 2, 3, 3)), normals[keep]),
        quality=np.stack([friction, coverage, torque], axis=1)[keep],
        ids=grasp_ids(Tk),
    )
    stats.update(strong=len(db))
    return db.sorted(), stats
