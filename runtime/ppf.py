"""Point-pair features (Drost et al. 2010), compiled: the part's hash table and a view's voting.

A pair of oriented points (p_i, n_i), (p_j, n_j) is keyed by its quantised feature (|d|, angle(n_i, d),
angle(n_j, d), angle(n_i, n_j)), d = p_j - p_i, and carries alpha: the angle of p_j about x once p_i is taken to
the origin with n_i on +x. The part's pairs are hashed once; every scene pair of a reference point then votes for
(model point, alpha_scene - alpha_model), one vote per matching model pair, at most `max_matches` of them per key
(a strided subset: the coplanar pairs of a flat part share a few huge keys). The votes of each reference point are
counted in its own accumulator, whose highest peaks are its poses. Compiled, a mask's voting costs ~2.6 ms instead
of ~8 (the numpy form built every pair's arrays and one accumulator of all references)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from pickalo.runtime.geometry import F64


def rotations_to_x(n: F64) -> F64:
    """(N, 3, 3) rotations taking unit vectors n to +x (Rodrigues about n x x; antiparallel: about z)."""
    axis = np.stack([np.zeros(len(n)), n[:, 2], -n[:, 1]], axis=1)  # n x (1, 0, 0)
    s = np.linalg.norm(axis, axis=1)
    k = np.where(s[:, None] > 1e-9, axis / np.maximum(s, 1e-12)[:, None], np.array([0.0, 0.0, 1.0]))
    angle = np.arctan2(s, n[:, 0])
    K = np.zeros((len(k), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    return np.eye(3) + np.sin(angle)[:, None, None] * K + (1.0 - np.cos(angle))[:, None, None] * (K @ K)


@njit(cache=True)
def _angle(a0: float, a1: float, a2: float, b0: float, b1: float, b2: float) -> float:
    c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    return np.arctan2(np.sqrt(c0 * c0 + c1 * c1 + c2 * c2), a0 * b0 + a1 * b1 + a2 * b2)


@njit(cache=True)
def _feature(p: F64, n: F64, R: F64, i: int, j: int, d_step: float, a_step: float, nb: int) -> tuple[int, float]:
    """The hash key of pair (i, j) of points p, normals n (R: the rotations taking each normal to +x), and its
    alpha."""
    d0, d1, d2 = p[j, 0] - p[i, 0], p[j, 1] - p[i, 1], p[j, 2] - p[i, 2]
    f0 = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) / d_step
    f1 = _angle(n[i, 0], n[i, 1], n[i, 2], d0, d1, d2) / a_step
    f2 = _angle(n[j, 0], n[j, 1], n[j, 2], d0, d1, d2) / a_step
    f3 = _angle(n[i, 0], n[i, 1], n[i, 2], n[j, 0], n[j, 1], n[j, 2]) / a_step
    b0 = min(int(np.floor(f0)), np.iinfo(np.int64).max // nb ** 3)
    b1, b2, b3 = min(int(np.floor(f1)), nb - 1), min(int(np.floor(f2)), nb - 1), min(int(np.floor(f3)), nb - 1)
    q1 = R[i, 1, 0] * d0 + R[i, 1, 1] * d1 + R[i, 1, 2] * d2
    q2 = R[i, 2, 0] * d0 + R[i, 2, 1] * d1 + R[i, 2, 2] * d2
    return ((b0 * nb + b1) * nb + b2) * nb + b3, np.arctan2(q2, q1)


@njit(cache=True)
def _table(p: F64, n: F64, R: F64, d_step: float, a_step: float, nb: int) -> tuple[NDArray[np.int64], F64, NDArray[np.int32]]:
    """Every ordered pair's key and alpha, and its first point."""
    m = len(p)
    keys, alpha, ref = np.empty(m * (m - 1), np.int64), np.empty(m * (m - 1)), np.empty(m * (m - 1), np.int32)
    k = 0
    for i in range(m):
        for j in range(m):
            if i != j:
                keys[k], alpha[k] = _feature(p, n, R, i, j, d_step, a_step, nb)
                ref[k] = i
                k += 1
    return keys, alpha, ref


@njit(cache=True)
def _vote(S: F64, N: F64, Rs: F64, refs: NDArray[np.int64], reach: float, d_step: float, a_step: float, nb: int,
          n_angle: int, keys: NDArray[np.int64], ref: NDArray[np.int32], alpha: F64, m: int, max_matches: int,
          n_peaks: int) -> tuple[NDArray[np.int64], NDArray[np.int64], F64]:
    """Each reference point's `n_peaks` highest accumulator cells (model point * n_angle + alpha bin; ties: the
    lowest cell) and their votes, (len(refs) * n_peaks,) each."""
    cells = np.empty(len(refs) * n_peaks, np.int64)
    votes = np.zeros(len(refs) * n_peaks)
    acc = np.zeros(m * n_angle)
    for a in range(len(refs)):
        r = refs[a]
        acc[:] = 0.0
        for j in range(len(S)):
            if j == r:
                continue
            d0, d1, d2 = S[j, 0] - S[r, 0], S[j, 1] - S[r, 1], S[j, 2] - S[r, 2]
            if np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) > reach:
                continue
            key, alpha_s = _feature(S, N, Rs, r, j, d_step, a_step, nb)
            lo = np.searchsorted(keys, key, "left")
            span = np.searchsorted(keys, key, "right") - lo
            cnt = min(span, max_matches)
            for k in range(cnt):
                e = lo + (k * span) // cnt
                b = int(np.floor((alpha_s - alpha[e] + np.pi) / a_step)) % n_angle
                acc[ref[e] * n_angle + b] += 1.0
        for p in range(n_peaks):  # the highest first
            best = 0
            for c in range(1, len(acc)):
                if acc[c] > acc[best]:
                    best = c
            cells[a * n_peaks + p], votes[a * n_peaks + p] = best, acc[best]
            acc[best] = -1.0
    return cells, votes


class PPFModel:
    """The part's point-pair features, hashed: sorted keys with (model point, alpha_m)."""

    def __init__(self, points: F64, normals: F64, cfg: Any, diameter: float) -> None:
        self.d_step = cfg.distance_step * diameter
        self.n_angle = int(cfg.angle_bins)
        self.a_step = 2 * np.pi / self.n_angle
        self.nb = self.n_angle // 2 + 1  # bins of an angle in [0, pi]
        self.diameter, self.max_matches, self.peaks = float(diameter), int(cfg.max_matches), int(cfg.peaks_per_ref)
        self.points, self.normals = np.ascontiguousarray(points), np.ascontiguousarray(normals)
        self.R_to_x = rotations_to_x(self.normals)
        keys, alpha, ref = _table(self.points, self.normals, self.R_to_x, self.d_step, self.a_step, self.nb)
        order = np.argsort(keys, kind="stable")
        self.keys, self.ref, self.alpha = keys[order], ref[order], alpha[order]
        self.poses(self.points[:2], self.normals[:2], np.arange(1))  # the voting compiled (or loaded) now, not in a job

    def poses(self, S: F64, N: F64, refs: NDArray[np.int64]) -> tuple[F64, F64]:
        """Coarse poses T_cam_obj (M, 4, 4) and their votes from scene points S (cam frame, normals N) with reference
        points `refs` (indices into S), each paired with every scene point within the part's diameter: the
        `peaks_per_ref` highest accumulator cells of each reference (none if no pair matched)."""
        Rs = rotations_to_x(N)
        cells, votes = _vote(np.ascontiguousarray(S), np.ascontiguousarray(N), Rs, refs.astype(np.int64), self.diameter,
                             self.d_step, self.a_step, self.nb, self.n_angle, self.keys, self.ref, self.alpha,
                             len(self.points), self.max_matches, self.peaks)
        if not votes.any():
            return np.zeros((0, 4, 4)), np.zeros(0)
        # Each peak (reference r, model point mi, angle a): the scene's r taken to the origin with its normal on +x,
        # turned by a about x, is the model's mi taken there the same way: R = Rs[r]^T Rx(a) R_to_x[mi].
        r = np.repeat(refs, self.peaks)
        mi, ab = np.divmod(cells, self.n_angle)
        a = (ab + 0.5) * self.a_step - np.pi
        Rx = np.zeros((len(a), 3, 3))
        Rx[:, 0, 0] = 1.0
        Rx[:, 1, 1], Rx[:, 1, 2], Rx[:, 2, 1], Rx[:, 2, 2] = np.cos(a), -np.sin(a), np.sin(a), np.cos(a)
        poses = np.tile(np.eye(4), (len(a), 1, 1))
        poses[:, :3, :3] = Rs[r].transpose(0, 2, 1) @ Rx @ self.R_to_x[mi]
        poses[:, :3, 3] = S[r] - np.einsum("nij,nj->ni", poses[:, :3, :3], self.points[mi])
        return poses, votes
