"""Exact overlap of oriented boxes, compiled: the free gripper's batches against the static cell, the voxels and the
targets.

A plan screens thousands of grasps (make bench ONLY=replan: ~6800 against the static cell and ~1700 against the
voxels per plan of part B's full bin), and coal spends 5 and 21 us on each through pinocchio, and ~40 us on each
survivor against the targets. When every piece of the gripper is a box, overlap is decided exactly by
separating-axis tests (Gottschalk et al.'s 15 axes between boxes, Akenine-Moller's 13 between a box and a
triangle) at well under a microsecond a grasp against the static cell's boxes. The voxels are coal's octree leaves on
a dense grid with a summed occupancy table, so a box is halved only where it meets occupied cells; a part is its
mesh's triangles under a tree of bounding boxes, its surface tested as coal tests it (a box wholly inside the
material meets nothing). CollisionWorld.gripper_batch takes this path where it applies (box pieces, no security
margin) and coal otherwise.

The arm (`Arm`) is screened, not decided: its pieces are cylinders, so a configuration counts as free where the boxes
that bound them (and round pieces' capsules) keep apart from the static cell and from each other, and coal decides
the rest. Stage 2 re-checks ~400 configurations a plan, ~11 us each by coal; ~1.5 us each here, in one call a motion,
and 99 % of the free ones are cleared."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from pickalo.runtime.geometry import F64

_EPS = 1e-12  # added to |R|: two nearly parallel edges' cross product is no axis


@njit(cache=True)
def _overlap(ca: F64, Ra: F64, ha: F64, cb: F64, Rb: F64, hb: F64, R: F64, A: F64, t: F64) -> bool:
    """Whether box a (centre, rotation whose columns are its axes, half sizes) and box b overlap (R, A, t: scratch,
    3 x 3, 3 x 3 and 3: b's axes in a's frame, their magnitudes, b's centre in a's frame)."""
    for i in range(3):
        t[i] = Ra[0, i] * (cb[0] - ca[0]) + Ra[1, i] * (cb[1] - ca[1]) + Ra[2, i] * (cb[2] - ca[2])
        for j in range(3):
            R[i, j] = Ra[0, i] * Rb[0, j] + Ra[1, i] * Rb[1, j] + Ra[2, i] * Rb[2, j]
            A[i, j] = abs(R[i, j]) + _EPS
    for i in range(3):
        if abs(t[i]) > ha[i] + hb[0] * A[i, 0] + hb[1] * A[i, 1] + hb[2] * A[i, 2]:
            return False
    for j in range(3):
        if abs(t[0] * R[0, j] + t[1] * R[1, j] + t[2] * R[2, j]) > ha[0] * A[0, j] + ha[1] * A[1, j] + ha[2] * A[2, j] + hb[j]:
            return False
    for i in range(3):
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            ra = ha[i1] * A[i2, j] + ha[i2] * A[i1, j]
            rb = hb[j1] * A[i, j2] + hb[j2] * A[i, j1]
            if abs(t[i2] * R[i1, j] - t[i1] * R[i2, j]) > ra + rb:
                return False
    return True


@njit(cache=True)
def _place(T: F64, k: int, c: F64, Rl: F64, out_c: F64, out_R: F64) -> None:
    """A piece's centre and axes in the world, its TCP-frame ones (c, Rl) under pose T[k]."""
    for a in range(3):
        out_c[a] = T[k, a, 0] * c[0] + T[k, a, 1] * c[1] + T[k, a, 2] * c[2] + T[k, a, 3]
        for b in range(3):
            out_R[a, b] = T[k, a, 0] * Rl[0, b] + T[k, a, 1] * Rl[1, b] + T[k, a, 2] * Rl[2, b]


@njit(cache=True)
def _boxes_hit(T: F64, wi: np.ndarray, pc: F64, pR: F64, ph: F64, oc: F64, oR: F64, oh: F64) -> np.ndarray:
    """(K,) bool: the pieces (centres (O, N, 3) and rotations (O, N, 3, 3) at each opening, half sizes (N, 3), TCP
    frame) at each TCP pose T (K, 4, 4), opened as wi (K,) says, against the obstacles (world frame)."""
    K, n, m = T.shape[0], ph.shape[0], oc.shape[0]
    oe = np.empty((m, 3))  # the obstacles' bounding half sizes, world axes
    for j in range(m):
        for a in range(3):
            oe[j, a] = abs(oR[j, a, 0]) * oh[j, 0] + abs(oR[j, a, 1]) * oh[j, 1] + abs(oR[j, a, 2]) * oh[j, 2]
    out = np.zeros(K, np.bool_)
    c, R, e = np.empty(3), np.empty((3, 3)), np.empty(3)
    Rs, As, ts = np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    for k in range(K):
        for i in range(n):
            _place(T, k, pc[wi[k], i], pR[wi[k], i], c, R)
            for a in range(3):
                e[a] = abs(R[a, 0]) * ph[i, 0] + abs(R[a, 1]) * ph[i, 1] + abs(R[a, 2]) * ph[i, 2]
            for j in range(m):
                if (abs(c[0] - oc[j, 0]) > e[0] + oe[j, 0] or abs(c[1] - oc[j, 1]) > e[1] + oe[j, 1]
                        or abs(c[2] - oc[j, 2]) > e[2] + oe[j, 2]):  # bounding boxes apart
                    continue
                if _overlap(c, R, ph[i], oc[j], oR[j], oh[j], Rs, As, ts):
                    out[k] = True
                    break
            if out[k]:
                break
    return out


@njit(cache=True)
def _summed(G: np.ndarray) -> np.ndarray:
    """The summed-area table of G: S[x, y, z] = occupied cells of G[:x, :y, :z]."""
    X, Y, Z = G.shape
    S = np.zeros((X + 1, Y + 1, Z + 1), np.int32)
    for x in range(X):
        for y in range(Y):
            row = 0
            for z in range(Z):
                row += G[x, y, z]
                S[x + 1, y + 1, z + 1] = row + S[x, y + 1, z + 1] + S[x + 1, y, z + 1] - S[x, y, z + 1]
    return S


@njit(cache=True)
def _occupied(S: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> int:
    """Occupied cells in the index range lo..hi (inclusive) from the summed table S (one larger each way)."""
    x0, y0, z0 = lo[0], lo[1], lo[2]
    x1, y1, z1 = hi[0] + 1, hi[1] + 1, hi[2] + 1
    return (S[x1, y1, z1] - S[x0, y1, z1] - S[x1, y0, z1] - S[x1, y1, z0]
            + S[x0, y0, z1] + S[x0, y1, z0] + S[x1, y0, z0] - S[x0, y0, z0])


@njit(cache=True)
def _cells_range(c: F64, R: F64, h: F64, shape: tuple, origin: F64, inv: float, lo: np.ndarray, hi: np.ndarray) -> bool:
    """The grid cells the box's bounding box spans, lo..hi (inclusive, clipped to the grid); False if none."""
    for a in range(3):
        e = abs(R[a, 0]) * h[0] + abs(R[a, 1]) * h[1] + abs(R[a, 2]) * h[2]  # bounding half size, world axis a
        lo[a] = max(0, int(np.floor((c[a] - e - origin[a]) * inv)))
        hi[a] = min(shape[a] - 1, int(np.floor((c[a] + e - origin[a]) * inv)))
        if lo[a] > hi[a]:
            return False
    return True


@njit(cache=True)
def _box_meets_cells(c: F64, R: F64, h: F64, G: np.ndarray, S: np.ndarray, origin: F64, res: float) -> bool:
    """Whether the box overlaps an occupied cell of G (cells `res` wide from `origin`; S: its summed table): a box
    whose bounding cells hold none is clear; one over few cells is tested against each occupied one; a larger one
    is halved, its halves searched the more occupied first (a hit is found sooner)."""
    I = np.eye(3)
    Rs, As, ts = np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    cell_h = np.full(3, res / 2)
    cell_c = np.empty(3)
    inv = 1.0 / res
    stack_c = np.empty((64, 3))
    stack_h = np.empty((64, 3))
    stack_lo = np.empty((64, 3), np.int64)  # each box's bounding cells, known to hold an occupied one
    stack_hi = np.empty((64, 3), np.int64)
    lo, hi = stack_lo[0], stack_hi[0]
    if not _cells_range(c, R, h, G.shape, origin, inv, lo, hi) or _occupied(S, lo, hi) == 0:
        return False
    stack_c[0] = c
    stack_h[0] = h
    n = 1
    kc, kh = np.empty((2, 3)), np.empty(3)
    klo, khi = np.empty((2, 3), np.int64), np.empty((2, 3), np.int64)
    count = np.zeros(2, np.int64)
    while n:
        n -= 1
        bc, bh, lo, hi = stack_c[n], stack_h[n], stack_lo[n], stack_hi[n]
        if (hi[0] - lo[0] + 1) * (hi[1] - lo[1] + 1) * (hi[2] - lo[2] + 1) <= 27 or n >= 60:
            for x in range(lo[0], hi[0] + 1):
                for y in range(lo[1], hi[1] + 1):
                    for z in range(lo[2], hi[2] + 1):
                        if G[x, y, z]:
                            cell_c[0] = origin[0] + (x + 0.5) * res
                            cell_c[1] = origin[1] + (y + 0.5) * res
                            cell_c[2] = origin[2] + (z + 0.5) * res
                            if _overlap(bc, R, bh, cell_c, I, cell_h, Rs, As, ts):
                                return True
            continue
        a = int(np.argmax(bh))  # halve along its longest side
        kh[:] = bh
        kh[a] /= 2
        for k in range(2):
            s = 2.0 * k - 1.0
            for b in range(3):
                kc[k, b] = bc[b] + s * kh[a] * R[b, a]
            count[k] = _occupied(S, klo[k], khi[k]) if _cells_range(kc[k], R, kh, G.shape, origin, inv, klo[k], khi[k]) else 0
        for k in (0, 1) if count[0] <= count[1] else (1, 0):  # the more occupied half pushed last, searched first
            if count[k]:
                stack_c[n], stack_h[n], stack_lo[n], stack_hi[n] = kc[k], kh, klo[k], khi[k]
                n += 1
    return False


@njit(cache=True)
def _cells_hit(T: F64, wi: np.ndarray, pc: F64, pR: F64, ph: F64, G: np.ndarray, S: np.ndarray, origin: F64,
               res: float) -> np.ndarray:
    """(K,) bool: the pieces at each TCP pose against the occupied cells."""
    out = np.zeros(T.shape[0], np.bool_)
    c, R = np.empty(3), np.empty((3, 3))
    for k in range(T.shape[0]):
        for i in range(ph.shape[0]):
            _place(T, k, pc[wi[k], i], pR[wi[k], i], c, R)
            if _box_meets_cells(c, R, ph[i], G, S, origin, res):
                out[k] = True
                break
    return out


@njit(cache=True)
def _triangle_meets_box(V: F64, c: F64, R: F64, h: F64, u: F64) -> bool:
    """Whether triangle V (3 x 3, a vertex a row) meets the solid box (centre c, axes R's columns, half sizes h):
    the 13 separating axes of Akenine-Moller's test in the box's frame (u: 3 x 3 scratch, the vertices there)."""
    for r in range(3):
        for a in range(3):
            u[r, a] = R[0, a] * (V[r, 0] - c[0]) + R[1, a] * (V[r, 1] - c[1]) + R[2, a] * (V[r, 2] - c[2])
    for a in range(3):  # the box's faces
        if min(u[0, a], u[1, a], u[2, a]) > h[a] or max(u[0, a], u[1, a], u[2, a]) < -h[a]:
            return False
    for e in range(3):  # each edge crossed with each box axis
        f0, f1, f2 = u[(e + 1) % 3, 0] - u[e, 0], u[(e + 1) % 3, 1] - u[e, 1], u[(e + 1) % 3, 2] - u[e, 2]
        for a in range(3):
            if a == 0:
                L0, L1, L2 = 0.0, -f2, f1
            elif a == 1:
                L0, L1, L2 = f2, 0.0, -f0
            else:
                L0, L1, L2 = -f1, f0, 0.0
            p0 = L0 * u[0, 0] + L1 * u[0, 1] + L2 * u[0, 2]
            p1 = L0 * u[1, 0] + L1 * u[1, 1] + L2 * u[1, 2]
            p2 = L0 * u[2, 0] + L1 * u[2, 1] + L2 * u[2, 2]
            r = h[0] * abs(L0) + h[1] * abs(L1) + h[2] * abs(L2)
            if min(p0, p1, p2) > r or max(p0, p1, p2) < -r:
                return False
    n0 = (u[1, 1] - u[0, 1]) * (u[2, 2] - u[0, 2]) - (u[1, 2] - u[0, 2]) * (u[2, 1] - u[0, 1])  # its plane
    n1 = (u[1, 2] - u[0, 2]) * (u[2, 0] - u[0, 0]) - (u[1, 0] - u[0, 0]) * (u[2, 2] - u[0, 2])
    n2 = (u[1, 0] - u[0, 0]) * (u[2, 1] - u[0, 1]) - (u[1, 1] - u[0, 1]) * (u[2, 0] - u[0, 0])
    return abs(n0 * u[0, 0] + n1 * u[0, 1] + n2 * u[0, 2]) <= h[0] * abs(n0) + h[1] * abs(n1) + h[2] * abs(n2)


@njit(cache=True)
def _box_meets_mesh(c: F64, R: F64, h: F64, lo: F64, hi: F64, child: np.ndarray, start: np.ndarray, stop: np.ndarray,
                    tris: F64, stack: np.ndarray, cb: F64, hb: F64, I: F64, Rs: F64, As: F64, ts: F64, u: F64) -> bool:
    """Whether the box (in the mesh's frame) meets a triangle of the mesh's tree (Mesh)."""
    e0 = abs(R[0, 0]) * h[0] + abs(R[0, 1]) * h[1] + abs(R[0, 2]) * h[2]  # the box's bounding box, the mesh's axes
    e1 = abs(R[1, 0]) * h[0] + abs(R[1, 1]) * h[1] + abs(R[1, 2]) * h[2]
    e2 = abs(R[2, 0]) * h[0] + abs(R[2, 1]) * h[1] + abs(R[2, 2]) * h[2]
    stack[0] = 0
    n = 1
    while n:
        n -= 1
        k = stack[n]
        if (lo[k, 0] > c[0] + e0 or hi[k, 0] < c[0] - e0 or lo[k, 1] > c[1] + e1 or hi[k, 1] < c[1] - e1
                or lo[k, 2] > c[2] + e2 or hi[k, 2] < c[2] - e2):
            continue
        for a in range(3):
            cb[a], hb[a] = (lo[k, a] + hi[k, a]) / 2, (hi[k, a] - lo[k, a]) / 2
        if not _overlap(c, R, h, cb, I, hb, Rs, As, ts):
            continue
        if child[k] < 0:
            for t in range(start[k], stop[k]):
                if _triangle_meets_box(tris[t], c, R, h, u):
                    return True
        else:
            stack[n], stack[n + 1] = child[k], child[k] + 1
            n += 2
    return False


@njit(cache=True)
def _parts_hit(T: F64, wi: np.ndarray, pc: F64, pR: F64, ph: F64, finger: np.ndarray, poses: F64, allowed: np.ndarray, centre: F64,
               radius: float, lo: F64, hi: F64, child: np.ndarray, start: np.ndarray, stop: np.ndarray, tris: F64
               ) -> np.ndarray:
    """(K,) bool: the pieces at each TCP pose against the part's surface at every pose, the fingers not against the
    pose allowed[k] (the part they grasp). The parts near the whole gripper are found first (bounding spheres)."""
    K, P, n, O = T.shape[0], poses.shape[0], ph.shape[0], pc.shape[0]
    out = np.zeros(K, np.bool_)
    c, R, cl, Rl = np.empty(3), np.empty((3, 3)), np.empty(3), np.empty((3, 3))
    stack = np.empty(2 * lo.shape[0] + 2, np.int64)
    cb, hb, I = np.empty(3), np.empty(3), np.eye(3)
    Rs, As, ts, u = np.empty((3, 3)), np.empty((3, 3)), np.empty(3), np.empty((3, 3))
    world_c = np.empty((P, 3))  # each part's bounding sphere centre
    for j in range(P):
        for a in range(3):
            world_c[j, a] = poses[j, a, 0] * centre[0] + poses[j, a, 1] * centre[1] + poses[j, a, 2] * centre[2] + poses[j, a, 3]
    pr = np.sqrt((ph * ph).sum(1))  # each piece's bounding sphere about its centre ...
    g, gr = np.zeros((O, 3)), np.zeros(O)  # ... and the gripper's at each opening, about the mean of their centres
    for o in range(O):
        for i in range(n):
            g[o] += pc[o, i] / n
        for i in range(n):
            gr[o] = max(gr[o], np.sqrt(((pc[o, i] - g[o]) ** 2).sum()) + pr[i])
    near = np.empty(P, np.int64)
    for k in range(K):
        m, o = 0, wi[k]
        for a in range(3):
            c[a] = T[k, a, 0] * g[o, 0] + T[k, a, 1] * g[o, 1] + T[k, a, 2] * g[o, 2] + T[k, a, 3]
        for j in range(P):
            d0, d1, d2 = c[0] - world_c[j, 0], c[1] - world_c[j, 1], c[2] - world_c[j, 2]
            if d0 * d0 + d1 * d1 + d2 * d2 <= (gr[o] + radius) ** 2:
                near[m] = j
                m += 1
        for i in range(n):
            _place(T, k, pc[o, i], pR[o, i], c, R)
            for jj in range(m):
                j = near[jj]
                if finger[i] and j == allowed[k]:
                    continue
                d0, d1, d2 = c[0] - world_c[j, 0], c[1] - world_c[j, 1], c[2] - world_c[j, 2]
                if d0 * d0 + d1 * d1 + d2 * d2 > (pr[i] + radius) ** 2:
                    continue
                for a in range(3):  # the piece in the part's frame
                    cl[a] = (poses[j, 0, a] * (c[0] - poses[j, 0, 3]) + poses[j, 1, a] * (c[1] - poses[j, 1, 3])
                             + poses[j, 2, a] * (c[2] - poses[j, 2, 3]))
                    for b in range(3):
                        Rl[a, b] = poses[j, 0, a] * R[0, b] + poses[j, 1, a] * R[1, b] + poses[j, 2, a] * R[2, b]
                if _box_meets_mesh(cl, Rl, ph[i], lo, hi, child, start, stop, tris, stack, cb, hb, I, Rs, As, ts, u):
                    out[k] = True
                    break
            if out[k]:
                break
    return out


@dataclass(frozen=True)
class Boxes:
    """Oriented boxes (obstacles, world frame): centres (M, 3), rotations (M, 3, 3) whose columns are the box axes,
    half sizes (M, 3)."""

    centers: F64
    rotations: F64
    halves: F64

    @classmethod
    def of(cls, poses: F64, halves: F64) -> Boxes:
        P = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
        return cls(np.ascontiguousarray(P[:, :3, 3]), np.ascontiguousarray(P[:, :3, :3]),
                   np.ascontiguousarray(np.asarray(halves, dtype=np.float64).reshape(-1, 3)))


@dataclass(frozen=True)
class Pieces:
    """A gripper's boxes at each of its openings: centres (O, N, 3) and rotations (O, N, 3, 3) in the TCP frame (the
    fingers slide), half sizes (N, 3); which are fingers (N,) bool: they may touch the part they grasp."""

    centers: F64
    rotations: F64
    halves: F64
    fingers: np.ndarray

    @classmethod
    def of(cls, poses: F64, halves: F64, fingers: np.ndarray | None = None) -> Pieces:
        """`poses` (O, N, 4, 4): piece n's pose at opening o."""
        h = np.ascontiguousarray(np.asarray(halves, dtype=np.float64).reshape(-1, 3))
        P = np.asarray(poses, dtype=np.float64).reshape(-1, len(h), 4, 4)
        return cls(np.ascontiguousarray(P[:, :, :3, 3]), np.ascontiguousarray(P[:, :, :3, :3]), h,
                   np.zeros(len(h), bool) if fingers is None else np.asarray(fingers, dtype=bool).reshape(-1))

    def hit(self, T_world_tcp: F64, obstacles: Boxes | Cells | Parts, opening: np.ndarray | None = None,
            allowed: np.ndarray | None = None) -> np.ndarray:
        """(K,) bool: these boxes at each TCP pose, opened as `opening` (K,) says (an index into the openings; default
        the first), overlap an obstacle, an occupied cell, or a part's surface (`allowed` (K,): the part each pose
        grasps, which its fingers may touch; -1: none)."""
        T = np.ascontiguousarray(np.asarray(T_world_tcp, dtype=np.float64).reshape(-1, 4, 4))
        wi = np.zeros(len(T), np.int64) if opening is None else np.asarray(opening, dtype=np.int64).reshape(-1)
        c, R, h = self.centers, self.rotations, self.halves
        if not len(h) or not len(T):
            return np.zeros(len(T), bool)
        if isinstance(obstacles, Parts):
            if not len(obstacles.poses):
                return np.zeros(len(T), bool)
            a = np.full(len(T), -1, np.int64) if allowed is None else np.asarray(allowed, dtype=np.int64).reshape(-1)
            m = obstacles.mesh
            return _parts_hit(T, wi, c, R, h, self.fingers, obstacles.poses, a, m.centre, m.radius, m.lo, m.hi, m.child,
                              m.start, m.stop, m.tris)
        if isinstance(obstacles, Cells):
            if obstacles.grid.size == 0:
                return np.zeros(len(T), bool)
            return _cells_hit(T, wi, c, R, h, obstacles.grid, obstacles.summed, obstacles.origin, obstacles.resolution)
        if not len(obstacles.centers):
            return np.zeros(len(T), bool)
        return _boxes_hit(T, wi, c, R, h, obstacles.centers, obstacles.rotations, obstacles.halves)


@dataclass(frozen=True)
class Cells:
    """Occupied cubes on a grid: coal's octree leaves (each `resolution` wide, or merged ones that span several)."""

    grid: np.ndarray  # (X, Y, Z) uint8, 1 occupied
    summed: np.ndarray  # (X+1, Y+1, Z+1) int32: occupied cells below each index (summed-area table)
    origin: F64  # (3,) world corner of cell (0, 0, 0)
    resolution: float

    @classmethod
    def from_leaves(cls, leaves: F64, resolution: float) -> Cells:
        """From coal.OcTree.toBoxes() rows [x, y, z, size, ...] (the occupied leaves' centres and sizes)."""
        b = np.asarray(leaves, dtype=np.float64).reshape(-1, 6) if len(leaves) else np.zeros((0, 6))
        r = float(resolution)
        if not len(b):
            return cls(np.zeros((0, 0, 0), np.uint8), np.zeros((1, 1, 1), np.int32), np.zeros(3), r)
        lo = np.rint((b[:, :3] - b[:, 3:4] / 2) / r).astype(np.int64)  # leaves lie on the octree's grid
        n = np.maximum(1, np.rint(b[:, 3] / r).astype(np.int64))  # cells a side (more than 1: a merged leaf)
        base = lo.min(0)
        grid, summed = _fill(lo - base, n, (lo + n[:, None]).max(0) - base)
        return cls(grid, summed, base * r, r)


@njit(cache=True)
def _fill(lo: np.ndarray, n: np.ndarray, shape: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The grid with each leaf's cube of cells (corner lo, n a side) occupied, and its summed table."""
    G = np.zeros((shape[0], shape[1], shape[2]), np.uint8)
    for i in range(lo.shape[0]):
        k = n[i]
        G[lo[i, 0]:lo[i, 0] + k, lo[i, 1]:lo[i, 1] + k, lo[i, 2]:lo[i, 2] + k] = 1
    return G, _summed(G)


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh as a tree of axis-aligned boxes (its own frame): node k spans lo[k]..hi[k] and has children
    child[k] and child[k] + 1, or is a leaf (child -1) of the triangles tris[start[k]:stop[k]]."""

    lo: F64
    hi: F64
    child: np.ndarray
    start: np.ndarray
    stop: np.ndarray
    tris: F64  # (F, 3, 3) the triangles' vertices, each leaf's together
    centre: F64  # (3,) and radius: a sphere around every vertex
    radius: float

    @classmethod
    def of(cls, vertices: F64, faces: np.ndarray, leaf: int = 8) -> Mesh:
        """Halve each node's triangles at the median along its longest side until `leaf` or fewer remain."""
        V = np.asarray(vertices, dtype=np.float64)
        tri = V[np.asarray(faces, dtype=np.int64).reshape(-1, 3)]
        n = 4 * int(np.ceil(len(tri) / max(1, leaf)))  # nodes: each leaf holds at least leaf / 2, a tree < 2 x leaves
        lo, hi = np.zeros((n, 3)), np.zeros((n, 3))
        child, start, stop = np.full(n, -1, np.int64), np.zeros(n, np.int64), np.zeros(n, np.int64)
        order: list[int] = []
        used, todo = 1, [(0, np.arange(len(tri)))]
        while todo:
            k, idx = todo.pop()
            pts = tri[idx].reshape(-1, 3)
            lo[k], hi[k] = pts.min(0), pts.max(0)
            if len(idx) <= leaf:
                start[k] = len(order)
                order.extend(idx.tolist())
                stop[k] = len(order)
                continue
            by = idx[np.argsort(tri[idx].mean(1)[:, int(np.argmax(hi[k] - lo[k]))], kind="stable")]
            child[k], used = used, used + 2
            todo += [(child[k], by[: len(by) // 2]), (child[k] + 1, by[len(by) // 2:])]
        centre = (V.min(0) + V.max(0)) / 2
        return cls(lo[:used], hi[:used], child[:used], start[:used], stop[:used], tri[order], centre,
                   float(np.linalg.norm(V - centre, axis=1).max()))


@dataclass(frozen=True)
class Parts:
    """The part's mesh at each of its poses (P, 4, 4) in the world."""

    mesh: Mesh
    poses: F64


def warm() -> None:
    """Load (or compile, the first time) the kernels now rather than in a plan: ~0.4 s from numba's cache."""
    one, box = Pieces.of(np.eye(4)[None, None], np.full((1, 3), 0.01)), Boxes.of(np.eye(4)[None], np.full((1, 3), 0.01))
    one.hit(np.eye(4)[None], box)
    one.hit(np.eye(4)[None], Cells.from_leaves(np.array([[0.0, 0.0, 0.0, 0.01, 1.0, 0.5]]), 0.01))
    one.hit(np.eye(4)[None], Parts(Mesh.of(np.eye(3), np.array([[0, 1, 2]])), np.eye(4)[None]), allowed=np.array([-1]))
    two = np.zeros(2)
    Arm(np.zeros(2, np.int64), np.stack([np.eye(4)] * 2), np.eye(3)[:2], np.ones(2, np.int64), np.zeros((2, 3)),
        np.stack([np.eye(3)] * 2), np.full((2, 3), 0.01), two, two, np.array([[0, 1]]), np.zeros(1)).clear(np.zeros((1, 1)), box)


@njit(cache=True)
def rotate(axis: F64, angle: float, out: F64) -> None:
    """`out` (3, 3): the rotation by `angle` about the unit `axis` (Rodrigues), compiled (the ICP's steps use it too)."""
    c, s = np.cos(angle), np.sin(angle)
    x, y, z = axis[0], axis[1], axis[2]
    t = 1.0 - c
    out[0, 0], out[0, 1], out[0, 2] = c + x * x * t, x * y * t - z * s, x * z * t + y * s
    out[1, 0], out[1, 1], out[1, 2] = y * x * t + z * s, c + y * y * t, y * z * t - x * s
    out[2, 0], out[2, 1], out[2, 2] = z * x * t - y * s, z * y * t + x * s, c + z * z * t


@njit(cache=True)
def _segments_apart(p1: F64, d1: F64, p2: F64, d2: F64, gap: float) -> bool:
    """Whether segments p1 + s d1 and p2 + t d2 (s, t in [-1, 1]) are more than `gap` apart (Ericson's closest
    points, 5.1.9)."""
    r0, r1, r2 = p1[0] - p2[0], p1[1] - p2[1], p1[2] - p2[2]
    a = 4.0 * (d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2])  # the segments as p - d + u (2 d), u in [0, 1]
    e = 4.0 * (d2[0] * d2[0] + d2[1] * d2[1] + d2[2] * d2[2])
    w0, w1, w2 = r0 - d1[0] + d2[0], r1 - d1[1] + d2[1], r2 - d1[2] + d2[2]
    f = 2.0 * (d2[0] * w0 + d2[1] * w1 + d2[2] * w2)
    c = 2.0 * (d1[0] * w0 + d1[1] * w1 + d1[2] * w2)
    b = 4.0 * (d1[0] * d2[0] + d1[1] * d2[1] + d1[2] * d2[2])
    if a <= 1e-24 and e <= 1e-24:
        s = t = 0.0
    elif a <= 1e-24:
        s, t = 0.0, min(1.0, max(0.0, f / e))
    elif e <= 1e-24:
        s, t = min(1.0, max(0.0, -c / a)), 0.0
    else:
        den = a * e - b * b
        s = min(1.0, max(0.0, (b * f - c * e) / den)) if den > 1e-24 else 0.0
        t = (b * s + f) / e
        if t < 0.0:
            t, s = 0.0, min(1.0, max(0.0, -c / a))
        elif t > 1.0:
            t, s = 1.0, min(1.0, max(0.0, (b - c) / a))
    x0 = w0 + 2.0 * (d1[0] * s - d2[0] * t)
    x1 = w1 + 2.0 * (d1[1] * s - d2[1] * t)
    x2 = w2 + 2.0 * (d1[2] * s - d2[2] * t)
    return x0 * x0 + x1 * x1 + x2 * x2 > gap * gap


@njit(cache=True)
def _pieces_at(q: F64, parents: np.ndarray, placements: F64, axes: F64, joint: np.ndarray, lc: F64, lR: F64, ph: F64,
               M: F64, rot: F64, A: F64, c: F64, R: F64, e: F64) -> None:
    """The first len(ph) pieces' world centres c, axes R and world-axis bounding half sizes e at joints q (_arm_clear's
    arm; M (J, 4, 4) the joints' frames, M[0] the world; rot, A scratch)."""
    for j in range(1, parents.shape[0]):  # M[j] = M[parent] @ placements[j] @ rot
        rotate(axes[j], q[j - 1], rot)
        P, B = placements[j], M[parents[j]]
        for a in range(3):
            for b in range(3):
                A[a, b] = P[a, 0] * rot[0, b] + P[a, 1] * rot[1, b] + P[a, 2] * rot[2, b]
            A[a, 3] = P[a, 3]
        for a in range(3):
            for b in range(4):
                M[j, a, b] = B[a, 0] * A[0, b] + B[a, 1] * A[1, b] + B[a, 2] * A[2, b] + (B[a, 3] if b == 3 else 0.0)
        M[j, 3, :3] = 0.0
        M[j, 3, 3] = 1.0
    for i in range(ph.shape[0]):
        T = M[joint[i]]
        for a in range(3):
            c[i, a] = T[a, 0] * lc[i, 0] + T[a, 1] * lc[i, 1] + T[a, 2] * lc[i, 2] + T[a, 3]
            for b in range(3):
                R[i, a, b] = T[a, 0] * lR[i, 0, b] + T[a, 1] * lR[i, 1, b] + T[a, 2] * lR[i, 2, b]
        for a in range(3):
            e[i, a] = abs(R[i, a, 0]) * ph[i, 0] + abs(R[i, a, 1]) * ph[i, 1] + abs(R[i, a, 2]) * ph[i, 2]


@njit(cache=True)
def _arm_above(Q: F64, parents: np.ndarray, placements: F64, axes: F64, joint: np.ndarray, lc: F64, lR: F64, ph: F64,
               use: np.ndarray, margin: F64, H: F64, origin: F64, res: float) -> np.ndarray:
    """(K,) bool: at each configuration every piece in `use`, its bounding box grown by margin[i], lies above the
    height field H (the highest point of what stands on each res-wide xy cell from origin; -inf: nothing) or off it."""
    J, n = parents.shape[0], ph.shape[0]
    M = np.empty((J, 4, 4))
    M[0] = np.eye(4)
    rot, A = np.empty((3, 3)), np.empty((3, 4))
    c, R, e = np.empty((n, 3)), np.empty((n, 3, 3)), np.empty((n, 3))
    out = np.ones(Q.shape[0], np.bool_)
    X, Y = H.shape
    peak = H.max()
    for k in range(Q.shape[0]):
        _pieces_at(Q[k], parents, placements, axes, joint, lc, lR, ph, M, rot, A, c, R, e)
        for i in range(n):
            g = margin[i]
            bottom = c[i, 2] - e[i, 2] - g
            if not use[i] or bottom > peak:
                continue
            x0 = max(0, int(np.floor((c[i, 0] - e[i, 0] - g - origin[0]) / res)))
            x1 = min(X - 1, int(np.floor((c[i, 0] + e[i, 0] + g - origin[0]) / res)))
            y0 = max(0, int(np.floor((c[i, 1] - e[i, 1] - g - origin[1]) / res)))
            y1 = min(Y - 1, int(np.floor((c[i, 1] + e[i, 1] + g - origin[1]) / res)))
            if _reaches(H, x0, x1, y0, y1, bottom):
                out[k] = False
                break
    return out


@njit(cache=True)
def _reaches(H: F64, x0: int, x1: int, y0: int, y1: int, z: float) -> bool:
    """Whether any cell x0..x1, y0..y1 (inclusive) of the height field stands at z or higher."""
    for x in range(x0, x1 + 1):
        for y in range(y0, y1 + 1):
            if H[x, y] >= z:
                return True
    return False


@njit(cache=True)
def _arm_clear(Q: F64, parents: np.ndarray, placements: F64, axes: F64, joint: np.ndarray, lc: F64, lR: F64, ph: F64,
               radius: F64, segment: F64, oc: F64, oR: F64, oh: F64, pa: np.ndarray, pb: np.ndarray, margin: F64
               ) -> np.ndarray:
    """(K,) bool: at each configuration Q[k] (joint j turning about axes[j] by Q[k, j - 1] after placements[j] in its
    parent's frame, joint 0 the world), no pair (pa, pb) overlaps, b grown by the pair's margin: their boxes are apart,
    or both are round and their capsules are. Boxes 0 .. n-1 are the pieces (centre lc and axes lR in their joint's
    frame, half sizes ph; a round one, radius[i] >= 0, lies also in the capsule of that radius about the segment along
    its box's z axis, segment[i] either side of the centre), n .. n+m-1 the obstacles (world frame)."""
    J, n, m = parents.shape[0], ph.shape[0], oh.shape[0]
    M = np.empty((J, 4, 4))
    M[0] = np.eye(4)
    rot, A = np.empty((3, 3)), np.empty((3, 4))
    c, R, h = np.empty((n + m, 3)), np.empty((n + m, 3, 3)), np.empty((n + m, 3))
    e = np.empty((n + m, 3))  # bounding boxes' half sizes, world axes
    reach = np.empty(n + m)  # bounding sphere radii
    for i in range(n + m):
        h[i] = ph[i] if i < n else oh[i - n]
        reach[i] = np.sqrt(h[i, 0] ** 2 + h[i, 1] ** 2 + h[i, 2] ** 2)
    for j in range(m):
        c[n + j], R[n + j] = oc[j], oR[j]
        for a in range(3):
            e[n + j, a] = abs(oR[j, a, 0]) * oh[j, 0] + abs(oR[j, a, 1]) * oh[j, 1] + abs(oR[j, a, 2]) * oh[j, 2]
    hb, Rs, As, ts = np.empty(3), np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    da, db = np.empty(3), np.empty(3)
    out = np.ones(Q.shape[0], np.bool_)
    for k in range(Q.shape[0]):
        _pieces_at(Q[k], parents, placements, axes, joint, lc, lR, ph, M, rot, A, c, R, e)
        for p in range(pa.shape[0]):
            a, b, g = pa[p], pb[p], margin[p]
            d0, d1, d2 = c[a, 0] - c[b, 0], c[a, 1] - c[b, 1], c[a, 2] - c[b, 2]
            if abs(d0) > e[a, 0] + e[b, 0] + g or abs(d1) > e[a, 1] + e[b, 1] + g or abs(d2) > e[a, 2] + e[b, 2] + g:
                continue  # bounding boxes apart
            r = reach[a] + reach[b] + 1.7320508075688772 * g  # the grown box's sphere
            if d0 * d0 + d1 * d1 + d2 * d2 > r * r:
                continue
            hb[0], hb[1], hb[2] = h[b, 0] + g, h[b, 1] + g, h[b, 2] + g
            if not _overlap(c[a], R[a], h[a], c[b], R[b], hb, Rs, As, ts):
                continue
            if b < n and radius[a] >= 0 and radius[b] >= 0:
                for x in range(3):
                    da[x] = R[a, x, 2] * segment[a]
                    db[x] = R[b, x, 2] * segment[b]
                if _segments_apart(c[a], da, c[b], db, radius[a] + radius[b] + g):
                    continue
            out[k] = False
            break
    return out


@njit(cache=True)
def _raise(top: F64, i0: np.ndarray, i1: np.ndarray, z: F64) -> None:
    """Each box k raises the cells i0[k]..i1[k] (inclusive) of the height field to at least z[k]."""
    for k in range(z.shape[0]):
        for x in range(i0[k, 0], i1[k, 0] + 1):
            for y in range(i0[k, 1], i1[k, 1] + 1):
                if z[k] > top[x, y]:
                    top[x, y] = z[k]


@dataclass(frozen=True)
class Heights:
    """A height field over the world's xy: the highest point of anything standing on each `resolution`-wide cell of a
    grid from `origin` (-inf: nothing). What passes above it meets nothing it was made of."""

    top: F64  # (X, Y)
    origin: F64  # (2,)
    resolution: float

    @classmethod
    def of(cls, lo: F64, hi: F64, resolution: float) -> Heights | None:
        """From world boxes (N, 3) lo..hi: each raises the cells its xy footprint touches to its top (None: no box)."""
        lo, hi = np.asarray(lo, dtype=np.float64).reshape(-1, 3), np.asarray(hi, dtype=np.float64).reshape(-1, 3)
        if not len(lo):
            return None
        r = float(resolution)
        origin = lo[:, :2].min(axis=0)
        i0, i1 = (np.floor((lo[:, :2] - origin) / r).astype(np.int64), np.floor((hi[:, :2] - origin) / r).astype(np.int64))
        top = np.full(tuple(i1.max(axis=0) + 1), -np.inf)
        _raise(top, i0, i1, np.ascontiguousarray(hi[:, 2]))
        return cls(top, np.ascontiguousarray(origin), r)


@dataclass(frozen=True)
class Arm:
    """A serial arm of revolute joints with its pieces bounded by boxes (round ones by capsules too), and the pairs to
    keep apart: a configuration at which every pair's boxes or capsules are apart is free of those pairs whatever
    the shapes inside them, so only the others need an exact test."""

    parents: np.ndarray  # (J,) joint j's parent (joint 0, the world, its own)
    placements: F64  # (J, 4, 4) joint j's frame in its parent's at zero
    axes: F64  # (J, 3) the unit axis it turns about, its own frame
    joint: np.ndarray  # (N,) each piece's joint
    centers: F64  # (N, 3) and rotations (N, 3, 3): each box in its joint's frame
    rotations: F64
    halves: F64  # (N, 3)
    radius: F64  # (N,) a round piece's capsule (about its box's z axis: a cylinder's, say), -1 for others ...
    segment: F64  # (N,) ... and the half length of the capsule's segment
    pairs: np.ndarray  # (P, 2): two pieces, or a piece and obstacle N + j
    margins: F64  # (P,) m: how far apart the pair keeps (box b grown by it)

    def above(self, Q: F64, heights: Heights, use: np.ndarray, margins: F64) -> np.ndarray:
        """(K,) bool: whether every piece in `use` (N,) bool, its box grown by margins (N,), lies above the height field
        (or off it) at each configuration Q (K, J - 1)."""
        Q = np.ascontiguousarray(np.asarray(Q, dtype=np.float64).reshape(-1, len(self.parents) - 1))
        return _arm_above(Q, self.parents, self.placements, self.axes, self.joint, self.centers, self.rotations, self.halves,
                          np.ascontiguousarray(use, dtype=np.bool_), np.ascontiguousarray(margins, dtype=np.float64),
                          heights.top, heights.origin, heights.resolution)

    def clear(self, Q: F64, obstacles: Boxes) -> np.ndarray:
        """(K,) bool: whether every pair's boxes (or both capsules) are apart at each configuration Q (K, J - 1)."""
        Q = np.ascontiguousarray(np.asarray(Q, dtype=np.float64).reshape(-1, len(self.parents) - 1))
        if not len(self.pairs):
            return np.ones(len(Q), bool)
        return _arm_clear(Q, self.parents, self.placements, self.axes, self.joint, self.centers, self.rotations,
                          self.halves, self.radius, self.segment, obstacles.centers, obstacles.rotations, obstacles.halves,
                          np.ascontiguousarray(self.pairs[:, 0]), np.ascontiguousarray(self.pairs[:, 1]), self.margins)
