"""Poses compared modulo a part's symmetry group: alias alignment, distances, errors.

A pose T (obj -> some frame) and T @ G, for G in the group, look the same. Aligning T to a
reference picks the alias whose rotation is nearest to the reference's: over the discrete
elements by enumeration, and about each continuous axis in closed form (the angle phi that
maximises trace(R_ref^T R Rc(phi) D) is atan2(B, A), see `_best_axis_angle`), so a
cylinder's alignment is exact rather than limited by a sampling step.

Translations are compared at the part's centroid, which every symmetry leaves fixed, so the
translation distance does not depend on the alias nor on where the CAD origin lies.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from pickalo.runtime.geometry import F64, rotation_angle
from pickalo.runtime.symmetry import SymmetryGroup


def _skew(a: F64) -> F64:
    x, y, z = a
    return np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])


def _best_axis_angle(M: F64, axis: F64) -> F64:
    """phi maximising trace(M Rc(phi)) for rotations Rc about `axis`; M is (..., 3, 3).

    trace(M Rc) = a^T M a + cos(phi) (tr M - a^T M a) + sin(phi) tr(M [a]x).
    """
    aMa = np.einsum("i,...ij,j->...", axis, M, axis)
    A = np.trace(M, axis1=-2, axis2=-1) - aMa
    B = np.einsum("...ij,ji->...", M, _skew(axis))
    return np.arctan2(B, A)


def _about_axis(a: F64, o: F64, phi: F64) -> F64:
    """(..., 4, 4) rotations by angles `phi` about the line through o along unit axis a."""
    c, s = np.cos(phi)[..., None, None], np.sin(phi)[..., None, None]
    R = c * np.eye(3) + s * _skew(a) + (1 - c) * np.outer(a, a)
    T = np.zeros((*np.shape(phi), 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = o - R @ o
    T[..., 3, 3] = 1.0
    return T


def align(T: ArrayLike, T_ref: ArrayLike, group: SymmetryGroup) -> tuple[F64, F64]:
    """Aliases of poses T (N, 4, 4) or (4, 4) nearest in rotation to T_ref: (T @ G, G)."""
    T = np.asarray(T, dtype=np.float64)
    single = T.ndim == 2
    T = T.reshape(-1, 4, 4)
    R_ref = np.asarray(T_ref, dtype=np.float64)[:3, :3]
    n = len(T)
    if len(group.continuous) >= 2:  # a sphere: every rotation about its centre is a symmetry
        o = np.asarray(group.continuous[0].offset)
        GR = np.einsum("nji,jk->nik", T[:, :3, :3], R_ref)  # R^T R_ref
        G = np.tile(np.eye(4), (n, 1, 1))
        G[:, :3, :3] = GR
        G[:, :3, 3] = o - GR @ o
    else:
        discrete = np.stack([np.eye(4), *group.discrete])  # (D, 4, 4)
        cands = np.tile(discrete, (n, 1, 1, 1))  # (N, D, 4, 4)
        if group.continuous:
            c = group.continuous[0]
            a = np.asarray(c.axis, dtype=np.float64)
            # alias R Rc(phi) D: maximise trace(D_R R_ref^T R Rc(phi))
            M = np.einsum("dij,kj,nkl->ndil", discrete[:, :3, :3], R_ref, T[:, :3, :3])
            cands = _about_axis(a, np.asarray(c.offset, dtype=np.float64), _best_axis_angle(M, a)) @ discrete
        Rc = np.einsum("nij,ndjk->ndik", T[:, :3, :3], cands[..., :3, :3])
        tr = np.einsum("ij,ndij->nd", R_ref, Rc)
        G = cands[np.arange(n), np.argmax(tr, axis=1)]
    out = T @ G
    return (out[0], G[0]) if single else (out, G)


def rotation_distance(T: ArrayLike, T_ref: ArrayLike, group: SymmetryGroup) -> F64:
    """Geodesic angle (rad) between T's nearest alias and T_ref; T may be (N, 4, 4).

    About one continuous axis a, the nearest alias is what `align` finds, in closed form: the aliases
    R Rc(phi) D are R D Rc'(phi) about D^T a, whose nearest to R_ref is as far from it as R a lies from
    R_ref D^T a. No alias is built: the pose estimator's clustering asks this thousands of times a view.
    """
    if len(group.continuous) != 1:
        aligned, _ = align(T, T_ref, group)
        return rotation_angle(aligned, np.asarray(T_ref)[:3, :3])
    a = np.asarray(group.continuous[0].axis, dtype=np.float64)
    b = np.stack([a, *(np.asarray(D)[:3, :3].T @ a for D in group.discrete)])  # D^T a per element
    Ra = np.asarray(T, dtype=np.float64)[..., :3, :3] @ a  # (..., 3)
    cos = (Ra @ (np.asarray(T_ref, dtype=np.float64)[:3, :3] @ b.T)).max(axis=-1)
    return np.arccos(np.clip(cos, -1.0, 1.0))


def centre(T: ArrayLike, centroid: ArrayLike) -> F64:
    """The part's centroid (obj frame) placed by pose(s) T: (3,) or (N, 3)."""
    T = np.asarray(T, dtype=np.float64)
    return np.einsum("...ij,j->...i", T[..., :3, :3], np.asarray(centroid, dtype=np.float64)) + T[..., :3, 3]


def pose_error(T_est: ArrayLike, T_gt: ArrayLike, group: SymmetryGroup, centroid: ArrayLike) -> tuple[float, float]:
    """(symmetry-aware rotation error in rad, centroid translation error in m)."""
    re = float(rotation_distance(T_est, T_gt, group))
    te = float(np.linalg.norm(centre(T_est, centroid) - centre(T_gt, centroid)))
    return re, te
