"""Exact overlap of oriented boxes, compiled: the free gripper's batches against the static cell and the voxels.

A plan screens thousands of grasps (make bench ONLY=replan: ~6800 against the static cell and ~1700 against the
voxels per plan of part B's full bin), and coal spends 5 and 21 us on each through pinocchio. When every piece of the
gripper and every obstacle is a box, overlap is decided exactly by the separating-axis test (Gottschalk et al.'s 15
axes), here at well under a microsecond a grasp. CollisionWorld.gripper_batch takes this path where it applies (box
pieces, no security margin) and coal otherwise. The voxels are coal's octree leaves on a dense grid, with a summed
occupancy table, so a box is split only where it meets occupied cells.
"""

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
def _boxes_hit(T: F64, pc: F64, pR: F64, ph: F64, oc: F64, oR: F64, oh: F64) -> np.ndarray:
    """(K,) bool: the pieces (centres, rotations, half sizes in the TCP frame) at each TCP pose T (K, 4, 4) against
    the obstacles (world frame)."""
    K, n, m = T.shape[0], pc.shape[0], oc.shape[0]
    oe = np.empty((m, 3))  # the obstacles' bounding half sizes, world axes
    for j in range(m):
        for a in range(3):
            oe[j, a] = abs(oR[j, a, 0]) * oh[j, 0] + abs(oR[j, a, 1]) * oh[j, 1] + abs(oR[j, a, 2]) * oh[j, 2]
    out = np.zeros(K, np.bool_)
    c, R, e = np.empty(3), np.empty((3, 3)), np.empty(3)
    Rs, As, ts = np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    for k in range(K):
        for i in range(n):
            _place(T, k, pc[i], pR[i], c, R)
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
def _cells_hit(T: F64, pc: F64, pR: F64, ph: F64, G: np.ndarray, S: np.ndarray, origin: F64, res: float) -> np.ndarray:
    """(K,) bool: the pieces at each TCP pose against the occupied cells."""
    out = np.zeros(T.shape[0], np.bool_)
    c, R = np.empty(3), np.empty((3, 3))
    for k in range(T.shape[0]):
        for i in range(pc.shape[0]):
            _place(T, k, pc[i], pR[i], c, R)
            if _box_meets_cells(c, R, ph[i], G, S, origin, res):
                out[k] = True
                break
    return out


@dataclass(frozen=True)
class Boxes:
    """Oriented boxes: centres (N, 3), rotations (N, 3, 3) whose columns are the box axes, half sizes (N, 3)."""

    centers: F64
    rotations: F64
    halves: F64

    @classmethod
    def of(cls, poses: F64, halves: F64) -> Boxes:
        P = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
        return cls(np.ascontiguousarray(P[:, :3, 3]), np.ascontiguousarray(P[:, :3, :3]),
                   np.ascontiguousarray(np.asarray(halves, dtype=np.float64).reshape(-1, 3)))

    def hit(self, T_world_tcp: F64, obstacles: Boxes | Cells) -> np.ndarray:
        """(K,) bool: these boxes (TCP frame) at each TCP pose overlap an obstacle (world frame) or occupied cell."""
        T = np.ascontiguousarray(np.asarray(T_world_tcp, dtype=np.float64).reshape(-1, 4, 4))
        if isinstance(obstacles, Cells):
            if not len(self.centers) or obstacles.grid.size == 0:
                return np.zeros(len(T), bool)
            return _cells_hit(T, self.centers, self.rotations, self.halves, obstacles.grid, obstacles.summed,
                              obstacles.origin, obstacles.resolution)
        if not len(self.centers) or not len(obstacles.centers):
            return np.zeros(len(T), bool)
        return _boxes_hit(T, self.centers, self.rotations, self.halves, obstacles.centers, obstacles.rotations,
                          obstacles.halves)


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


def warm() -> None:
    """Load (or compile, the first time) the kernels now rather than in a plan: ~0.4 s from numba's cache."""
    one = Boxes.of(np.eye(4)[None], np.full((1, 3), 0.01))
    one.hit(np.eye(4)[None], one)
    one.hit(np.eye(4)[None], Cells.from_leaves(np.array([[0.0, 0.0, 0.0, 0.01, 1.0, 0.5]]), 0.01))
