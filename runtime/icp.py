"""Trimmed point-to-plane ICP, compiled: the geometric pose estimator's refinement (runtime/pose.py).

The estimator refines ~10 hypotheses of every mask and then the best one longer, ~50 masks a view, and its
numpy form spent ~7 ms a call on array passes over (hypotheses x points) per iteration: ~40 % of the estimator's
time, on the pick loop's critical path whenever a job outlasts the pick it overlaps. Here each hypothesis's
iteration is two loops over its points. The arithmetic is the numpy form's, step for step: the nearest model
sample from a grid, the trimmed correspondences, the damped Gauss-Newton step and the same convergence test."""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from pickalo.runtime.box_overlap import rotate
from pickalo.runtime.geometry import F64, inverse
from pickalo.runtime.symmetry import SymmetryGroup


class NearestGrid:
    """Nearest dense surface sample of every cell of a grid around the part (obj frame): a constant-time stand-in for
    a KD-tree query in the ICP loop (a point beyond the grid takes its border cell's)."""

    def __init__(self, points: F64, cells: int, margin: float) -> None:
        lo, hi = points.min(axis=0) - margin, points.max(axis=0) + margin
        self.res = float((hi - lo).max() / cells)
        self.lo = lo
        self.shape = np.ceil((hi - lo) / self.res).astype(int) + 1
        g = np.stack(np.meshgrid(*[np.arange(n) for n in self.shape], indexing="ij"), -1).reshape(-1, 3)
        _, idx = cKDTree(points).query(lo + (g + 0.5) * self.res)
        self.index = idx.astype(np.int32)  # flat, C order
        self.top = (self.shape - 1).astype(np.float64)
        self.strides = np.array([self.shape[1] * self.shape[2], self.shape[2], 1], np.float64)


def symmetry_twists(group: SymmetryGroup) -> F64:
    """(k, 6) unit twists (w, v) of the turns about the group's continuous axes, in the object frame: x -> R x + v
    turning about the line through c along a is w = a, v = c x a to first order. Such a step moves no surface."""
    return np.array([np.r_[a, np.cross(np.asarray(c.offset, dtype=np.float64), a)]
                     for c in group.continuous for a in [np.asarray(c.axis, dtype=np.float64)]]).reshape(-1, 6)


@njit(cache=True)
def step_sizes(xi: F64, twists: F64, reach: float) -> F64:
    """(H,) m: how far ICP steps (H, 6) move a model point at most (`reach`: the model's farthest point), each
    step's turns about the continuous symmetry axes (`twists`, symmetry_twists) left out: that moves no surface, and
    on a symmetric part the ICP wanders along it and never settles. (A sphere's axes are orthogonal, so one
    projection after another is the whole.)"""
    out = np.empty(len(xi))
    x = np.empty(6)
    for h in range(len(xi)):
        x[:] = xi[h]
        for g in twists:
            a = x[0] * g[0] + x[1] * g[1] + x[2] * g[2]
            for i in range(6):
                x[i] -= a * g[i]
        out[h] = np.sqrt(x[3] ** 2 + x[4] ** 2 + x[5] ** 2) + np.sqrt(x[0] ** 2 + x[1] ** 2 + x[2] ** 2) * reach
    return out


@njit(cache=True)
def exp_twist(xi: F64, out: F64) -> None:
    """`out` (4, 4): the transform of a twist (rotation vector w, translation v), [exp(w), v] (Rodrigues)."""
    th = np.sqrt(xi[0] ** 2 + xi[1] ** 2 + xi[2] ** 2)
    rotate(xi[:3] / (th if th >= 1e-12 else 1.0), th, out[:3, :3])
    out[:3, 3] = xi[3:]
    out[3, :3] = 0.0
    out[3, 3] = 1.0


@njit(cache=True)
def _solve(A: F64, b: F64, out: F64) -> None:
    """out = A^-1 b for a symmetric positive definite A (6, 6) of which the lower triangle is filled (Cholesky)."""
    n = len(b)
    L = np.zeros((n, n))
    for j in range(n):
        v = A[j, j]
        for k in range(j):
            v -= L[j, k] * L[j, k]
        L[j, j] = np.sqrt(v)
        for i in range(j + 1, n):
            v = A[i, j]
            for k in range(j):
                v -= L[i, k] * L[j, k]
            L[i, j] = v / L[j, j]
    for i in range(n):
        v = b[i]
        for k in range(i):
            v -= L[i, k] * out[k]
        out[i] = v / L[i, i]
    for i in range(n - 1, -1, -1):
        v = out[i]
        for k in range(i + 1, n):
            v -= L[k, i] * out[k]
        out[i] = v / L[i, i]


@njit(cache=True)
def _refine(P: F64, T_oc: F64, samples: F64, index: NDArray[np.int32], lo: F64, res: float, top: F64, strides: F64,
            max_d: float, trim: float, damping: float, iterations: int, converged: float, twists: F64,
            reach: float) -> tuple[F64, int]:
    """T_obj_cam (H, 4, 4) after the ICP of points P (N, 3, cam frame), and the steps it took."""
    H, N = len(T_oc), len(P)
    T_oc = T_oc.copy()
    X = np.empty((N, 3))
    near = np.empty(N, np.int64)
    d2 = np.empty(N)
    ok = np.empty(N, np.bool_)
    kept = np.empty(N)
    xi = np.zeros((H, 6))
    A = np.empty((6, 6))
    b = np.empty(6)
    J = np.empty(6)
    E = np.empty((4, 4))
    lo0, lo1, lo2, top0, top1, top2, s0, s1, s2 = lo[0], lo[1], lo[2], top[0], top[1], top[2], strides[0], strides[1], strides[2]
    steps = 0
    for _ in range(iterations):
        for h in range(H):
            r00, r01, r02, t0 = T_oc[h, 0, 0], T_oc[h, 0, 1], T_oc[h, 0, 2], T_oc[h, 0, 3]
            r10, r11, r12, t1 = T_oc[h, 1, 0], T_oc[h, 1, 1], T_oc[h, 1, 2], T_oc[h, 1, 3]
            r20, r21, r22, t2 = T_oc[h, 2, 0], T_oc[h, 2, 1], T_oc[h, 2, 2], T_oc[h, 2, 3]
            count = 0
            for n in range(N):
                p0, p1, p2 = P[n, 0], P[n, 1], P[n, 2]
                x0 = r00 * p0 + r01 * p1 + r02 * p2 + t0
                x1 = r10 * p0 + r11 * p1 + r12 * p2 + t1
                x2 = r20 * p0 + r21 * p1 + r22 * p2 + t2
                X[n, 0], X[n, 1], X[n, 2] = x0, x1, x2
                c0 = np.floor(min(max((x0 - lo0) / res, 0.0), top0))
                c1 = np.floor(min(max((x1 - lo1) / res, 0.0), top1))
                c2 = np.floor(min(max((x2 - lo2) / res, 0.0), top2))
                m = index[int(c0 * s0 + c1 * s1 + c2 * s2)]
                near[n] = m
                e = (x0 - samples[m, 0]) ** 2 + (x1 - samples[m, 1]) ** 2 + (x2 - samples[m, 2]) ** 2
                d2[n] = e
                # a correspondence: near enough, and on the side of the model that faces the camera
                good = e < max_d * max_d and samples[m, 3] * (t0 - x0) + samples[m, 4] * (t1 - x1) + samples[m, 5] * (t2 - x2) > 0
                ok[n] = good
                if good:
                    kept[count] = e
                    count += 1
            k = min(max(int(trim * count), 1), N) - 1
            thr = np.partition(kept[:count], k)[k] if k < count else np.inf
            A[:] = 0.0
            b[:] = 0.0
            if count >= 6:
                for n in range(N):
                    if not (ok[n] and d2[n] <= thr):
                        continue
                    m = near[n]
                    x0, x1, x2 = X[n, 0], X[n, 1], X[n, 2]
                    n0, n1, n2 = samples[m, 3], samples[m, 4], samples[m, 5]
                    J[0], J[1], J[2] = x1 * n2 - x2 * n1, x2 * n0 - x0 * n2, x0 * n1 - x1 * n0
                    J[3], J[4], J[5] = n0, n1, n2
                    e = (x0 - samples[m, 0]) * n0 + (x1 - samples[m, 1]) * n1 + (x2 - samples[m, 2]) * n2
                    for i in range(6):
                        b[i] -= J[i] * e
                        for j in range(i + 1):
                            A[i, j] += J[i] * J[j]
            for i in range(6):
                A[i, i] = A[i, i] * (1.0 + damping) + 1e-12
            _solve(A, b, xi[h])
        for h in range(H):
            exp_twist(xi[h], E)
            T_oc[h] = E @ T_oc[h]
        steps += 1
        if step_sizes(xi, twists, reach).max() < converged:
            break
    return T_oc, steps


class ICP:
    """The ICP against one part's dense samples (M, 6: point and normal, obj frame); its settings from
    perception.pose.icp (see runtime/pose.py)."""

    def __init__(self, samples: F64, grid: NearestGrid, twists: F64, reach: float, max_distance: float, trim: float,
                 damping: float, converged: float) -> None:
        self.samples, self.grid, self.twists, self.reach = np.ascontiguousarray(samples), grid, twists, reach
        self.max_distance, self.trim, self.damping, self.converged = max_distance, trim, damping, converged
        self.refine(self.samples[:6, :3], np.eye(4)[None], 1)  # compiled (or loaded from numba's cache) now, not in a job

    def refine(self, P: F64, T_cam_obj: F64, iterations: int) -> tuple[F64, int]:
        """Poses T_cam_obj (H, 4, 4) fitted to points P (N, 3, cam frame) together, and the steps taken: each step
        solves the Gauss-Newton normal equations of the rows J = [x x n, n] with Marquardt damping, so directions the
        view leaves unconstrained (sliding on a face) take small steps. It stops once a step moves no model point
        farther than `converged` (step_sizes), or after `iterations`."""
        g = self.grid
        T_oc, steps = _refine(np.ascontiguousarray(P, dtype=np.float64), inverse(T_cam_obj), self.samples, g.index,
                              g.lo, g.res, g.top, g.strides, self.max_distance, self.trim, self.damping, int(iterations),
                              self.converged, self.twists, self.reach)
        return inverse(T_oc), steps
