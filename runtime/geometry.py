"""Rigid transforms and rotations: the conventions of the whole code base live here.

- `T_a_b` is a 4x4 float64 mapping points from frame b to frame a: p_a = T_a_b @ p_b.
- Quaternions are (w, x, y, z), scalar first, unit norm. This is the only order used.
- Units are metres and radians.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]


def transform(R: ArrayLike | None = None, t: ArrayLike | None = None) -> F64:
    """A 4x4 transform from a rotation matrix and a translation."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = np.asarray(R, dtype=np.float64)
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def inverse(T: ArrayLike) -> F64:
    """Inverse of a rigid transform (or a stack of them), exact for rotations."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Ti = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    Ti[..., :3, :3] = Rt
    Ti[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    Ti[..., 3, 3] = 1.0
    return Ti


def apply(T: ArrayLike, points: ArrayLike) -> F64:
    """Apply a 4x4 transform to an (N, 3) array of points.

    einsum, not `@`: on this 2-core machine multi-threaded BLAS contends with embree's
    threads and made `P @ R.T` ~30x slower on large clouds.
    """
    T = np.asarray(T, dtype=np.float64)
    P = np.asarray(points, dtype=np.float64)
    return np.einsum("ij,...j->...i", T[:3, :3], P) + T[:3, 3]


def box_corners(lo: ArrayLike, hi: ArrayLike) -> F64:
    """(8, 3) corners of the axis-aligned box lo..hi."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    pick = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=bool)
    return np.where(pick, hi, lo)


def axis_angle(axis: ArrayLike, angle: float) -> F64:
    """Rotation matrix about a (not necessarily unit) axis by `angle` radians (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    n = np.linalg.norm(a)
    if n == 0:
        raise ValueError("rotation axis has zero length")
    x, y, z = a / n
    K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


def rotation_about(axis: ArrayLike, angle: float, point: ArrayLike = (0, 0, 0)) -> F64:
    """4x4 rotation about the line through `point` along `axis`."""
    R = axis_angle(axis, angle)
    p = np.asarray(point, dtype=np.float64)
    return transform(R, p - R @ p)


def rotation_angle(R_a: ArrayLike, R_b: ArrayLike | None = None) -> F64:
    """Geodesic angle (radians) of R_a, or between R_a and R_b; broadcasts over stacks."""
    R_a = np.asarray(R_a, dtype=np.float64)[..., :3, :3]
    if R_b is not None:
        R_b = np.asarray(R_b, dtype=np.float64)[..., :3, :3]
        tr = np.einsum("...ij,...ij->...", R_a, R_b)  # trace(R_a R_b^T)
    else:
        tr = np.trace(R_a, axis1=-2, axis2=-1)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def quat_from_matrix(R: ArrayLike) -> F64:
    """(w, x, y, z) unit quaternion of a rotation matrix, w >= 0."""
    R = np.asarray(R, dtype=np.float64)[:3, :3]
    # Shepperd's method via the symmetric 4x4 matrix's dominant eigenvector: robust everywhere.
    K = np.array(
        [
            [R[0, 0] + R[1, 1] + R[2, 2], R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]],
            [R[2, 1] - R[1, 2], R[0, 0] - R[1, 1] - R[2, 2], R[0, 1] + R[1, 0], R[0, 2] + R[2, 0]],
            [R[0, 2] - R[2, 0], R[0, 1] + R[1, 0], R[1, 1] - R[0, 0] - R[2, 2], R[1, 2] + R[2, 1]],
            [R[1, 0] - R[0, 1], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1], R[2, 2] - R[0, 0] - R[1, 1]],
        ]
    ) / 3.0
    w, V = np.linalg.eigh(K)
    q = V[:, np.argmax(w)]
    return q if q[0] >= 0 else -q


def matrix_from_quat(q: ArrayLike) -> F64:
    """Rotation matrix of a (w, x, y, z) quaternion (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def random_rotation(rng: np.random.Generator) -> F64:
    """A rotation drawn uniformly from SO(3)."""
    q = rng.normal(size=4)
    return matrix_from_quat(q)


def orthonormalize(R: ArrayLike) -> F64:
    """The nearest rotation matrix (SVD projection), for matrices read from text."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64)[:3, :3])
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def cell_keys(cells: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """One int per row of (N, D) grid cells, ordered as the rows lexicographically, with the grid's corner and span
    (np.unravel_index turns a key back): a 1-D np.unique of them is ~7x faster than np.unique(cells, axis=0)."""
    lo = cells.min(axis=0)
    span = cells.max(axis=0) - lo + 1
    return np.ravel_multi_index((cells - lo).T, span), lo, span
