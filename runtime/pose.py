"""6D pose estimation of segmented instances from depth, on CPU, with no learned weights.

`geometric`, per instance mask:
1. the segmented cloud: mask (eroded: border pixels mix two surfaces) x valid depth, depth
   outliers dropped; normals by PCA over each point's nearest observed neighbours;
2. coarse poses by point-pair-feature voting (Drost et al. 2010; compiled, runtime/ppf.py): model pairs hashed by the
   quantised feature (|d|, angle(n1, d), angle(n2, d), angle(n1, n2)); every scene pair of a
   reference point votes for (model point, alpha), one vote per matching model pair, at most
   `max_matches` of them per key (a strided subset: the coplanar pairs of a flat part share
   a few huge keys);
3. the voted poses are clustered modulo the symmetry group (equivalent rotations are one
   hypothesis, so the hypothesis budget is not spent on aliases) and the best few refined
   together by trimmed point-to-plane ICP (compiled, runtime/icp.py; model points facing away from the camera
   are not matched);
4. each refined pose is scored by depth consistency: the model is ray cast at the pose over
   the mask's box and compared with the observed depth: `fit` (mask pixels the model
   explains) minus `front_weight` x `front` (model surface in front of the observed surface,
   which the camera proves empty). If the best score stays low, the best pose turned by
   quarter and half turns about the part's principal axes is refined and scored too (the
   confusions noisy depth leaves: a plate's sides, a bracket's flip). The best pose gets a
   final, longer ICP on more points, unless it scores below `coarse_min_score` (that ICP
   rarely adds more than a few hundredths: such a mask would not reach `min_score`).

With priors (poses the caller already trusts: the pose buffer's tracks that two views
confirmed), a mask that covers a prior's centroid is first refined from the best-scoring
such prior by the final ICP alone (tried turned too if it scores low, as from scratch: a
track that began flipped is set right by a view that tells), and kept if that scores at
least `prior_min_score`: ~2 ms instead of ~15 ms per mask, about as accurate as from scratch
(each view still fits its own depth). Otherwise it is estimated from scratch.

The `PoseEstimator` protocol takes the plain arrays of one view, so a SAM-6D PEM port
(which also wants RGB and the bundle's templates) fits the same seam.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from pickalo.runtime.config import namespace
from pickalo.runtime.errors import ConfigError, InputError
from pickalo.runtime.geometry import F64, cell_keys, rotation_about
from pickalo.runtime.icp import ICP, NearestGrid, symmetry_twists
from pickalo.runtime.partmodel import PartModel
from pickalo.runtime.ppf import PPFModel
from pickalo.runtime.render import pixel_rays
from pickalo.runtime.symmetric import centre, rotation_distance

Mask = NDArray[np.bool_]


@dataclass
class PoseEstimate:
    T_cam_obj: F64
    score: float  # depth consistency in [-front_weight, 1]; 1 = every mask pixel explained
    instance: int  # index of the mask it came from
    info: dict[str, Any] = field(default_factory=dict)


class PoseEstimator(Protocol):
    name: str

    def estimate(
        self, rgb: NDArray[np.uint8] | None, depth: NDArray[np.float32], K: F64, masks: Sequence[Mask],
        priors: Sequence[F64] = (),
    ) -> list[PoseEstimate]:
        """One estimate per mask at most (`instance` its index); `priors`: T_cam_obj the caller already trusts,
        which an estimator may start from."""
        ...


def backproject(depth: NDArray[np.float32], K: F64, v: NDArray, u: NDArray) -> F64:
    """Camera-frame points of pixels (v, u) of a depth image."""
    z = depth[v, u].astype(np.float64)
    return pixel_rays(K, np.stack([u, v], axis=1)) * z[:, None]


def mask_box(mask: Mask, margin: int) -> tuple[int, int, int, int]:
    """A non-empty mask's pixel box (u0, v0, u1, v1; u1, v1 exclusive) grown by `margin`, within the image."""
    (v,) = np.nonzero(mask.any(axis=1))
    (u,) = np.nonzero(mask.any(axis=0))
    (h, w) = mask.shape
    return max(u[0] - margin, 0), max(v[0] - margin, 0), min(u[-1] + margin + 1, w), min(v[-1] + margin + 1, h)


def pca_normals(points: F64, queries: F64, k: int) -> F64:
    """Unit normals at `queries` from the k nearest `points`, oriented toward the camera (origin)."""
    k = min(k, len(points))
    _, idx = cKDTree(points).query(queries, k=k)
    nb = points[idx.reshape(len(queries), k)]
    nb = nb - nb.mean(axis=1, keepdims=True)
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))
    n = vecs[:, :, 0]
    return n * -np.sign(np.einsum("ij,ij->i", n, queries))[:, None]


def voxel_subsample(points: F64, size: float, normals: F64 | None = None) -> NDArray[np.int64]:
    """Indices of one point per voxel (per voxel and normal octant, if normals are given)."""
    key = np.floor(points / size).astype(np.int64)
    if normals is not None:
        key = np.c_[key, (normals > 0) @ np.array([1, 2, 4])]
    if not len(key):
        return np.zeros(0, dtype=np.int64)
    _, first = np.unique(cell_keys(key)[0], return_index=True)
    return np.sort(first)


def principal_turns(model: PartModel) -> F64:
    """(9, 4, 4) turns by 90, 180 and 270 degrees about the part's principal axes through its centroid."""
    axes = np.asarray(model.mesh.principal_inertia_vectors) if model.mesh.is_watertight else np.eye(3)
    return np.stack([rotation_about(a, k * np.pi / 2, model.centroid) for a in axes for k in (1, 2, 3)])


class GeometricPoseEstimator:
    """PPF voting + trimmed ICP + depth-consistency scoring; see the module docstring."""

    name = "geometric"

    def __init__(self, model: PartModel, cfg: Any, seed: int = 0) -> None:
        cfg = namespace(cfg)
        self.model, self.cfg, self.seed = model, cfg, seed
        pts, nrm = model.surface_samples(40000, seed)
        keep = voxel_subsample(pts, cfg.ppf.distance_step * model.diameter, nrm)
        if len(keep) > cfg.ppf.model_points:
            keep = np.random.default_rng(seed).choice(keep, int(cfg.ppf.model_points), replace=False)
        self.ppf = PPFModel(pts[keep], nrm[keep], cfg.ppf, model.diameter)
        pts, nrm = model.surface_samples(int(cfg.icp.model_points), seed + 1)
        try:
            self.turns_below = float(cfg.turns.below)
        except (TypeError, ValueError) as e:
            raise ConfigError(f"perception.pose.turns.below={cfg.turns.below!r}: a score (inf: always, -inf: never)") from e
        self.turns = principal_turns(model) if self.turns_below > -np.inf else None
        try:
            self.prior_min_score = float(cfg.prior_min_score)
        except (TypeError, ValueError) as e:
            raise ConfigError(f"perception.pose.prior_min_score={cfg.prior_min_score!r}: a score (inf: never from a prior)") from e
        try:
            self.coarse_min_score = float(cfg.coarse_min_score)
        except (TypeError, ValueError) as e:
            raise ConfigError(f"perception.pose.coarse_min_score={cfg.coarse_min_score!r}: a score (-inf: every mask's final ICP)") from e
        try:
            converged = float(cfg.icp.converged)  # m
        except (TypeError, ValueError) as e:
            raise ConfigError(f"perception.pose.icp.converged={cfg.icp.converged!r}: a distance in m (0: every iteration)") from e
        if not converged >= 0:
            raise ConfigError(f"perception.pose.icp.converged must be a distance >= 0 m (0: every iteration), got {converged}")
        max_d = cfg.icp.max_distance * model.diameter
        self.refiner = ICP(np.concatenate([pts, nrm], axis=1), NearestGrid(pts, int(cfg.grid_cells), max_d),
                           symmetry_twists(model.symmetry),  # the ICP's steps along these do not count to its convergence
                           float(np.linalg.norm(np.asarray(model.mesh.vertices), axis=1).max()),  # m, the farthest point
                           max_d, float(cfg.icp.trim), float(cfg.icp.damping), converged)

    # -- the observed cloud ------------------------------------------------------------
    def observed(self, depth: NDArray[np.float32], K: F64, mask: Mask) -> F64:
        e = int(self.cfg.mask_erode)
        if not mask.any():
            return np.zeros((0, 3))
        u0, v0, u1, v1 = mask_box(mask, e + 1)  # the work on the mask's box alone: a mask is ~1 % of the image
        m, valid = mask[v0:v1, u0:u1].astype(np.uint8), depth[v0:v1, u0:u1] > 0
        if e > 0:
            eroded = cv2.erode(m, np.ones((2 * e + 1, 2 * e + 1), np.uint8))
            if np.count_nonzero(eroded & valid) >= self.cfg.min_points:
                m = eroded
        v, u = np.nonzero(m.astype(bool) & valid)
        P = backproject(depth, K, v + v0, u + u0)
        if len(P) == 0:
            return P
        z = P[:, 2]
        med = np.median(z)
        mad = 1.4826 * np.median(np.abs(z - med)) + 1e-4
        keep = np.abs(z - med) < self.cfg.outlier_mad * mad
        P = P[keep]
        ctr = np.median(P, axis=0)
        return P[np.linalg.norm(P - ctr, axis=1) < self.model.diameter]

    # -- coarse hypotheses ---------------------------------------------------------------
    def vote(self, P: F64) -> tuple[F64, NDArray[np.float64]]:
        """Coarse poses T_cam_obj (M, 4, 4), with their vote mass, from point-pair-feature voting."""
        c = self.cfg.ppf
        rng = np.random.default_rng(self.seed)
        S = P[voxel_subsample(P, self.ppf.d_step)]
        if len(S) > c.scene_points:
            S = S[np.sort(rng.choice(len(S), int(c.scene_points), replace=False))]
        N = pca_normals(P, S, int(c.normal_neighbours))
        refs = np.sort(rng.choice(len(S), min(int(c.refs), len(S)), replace=False))
        return self.ppf.poses(S, N, refs)

    def cluster(self, poses: F64, votes: NDArray, n: int) -> list[F64]:
        """The best n poses (by votes), distinct modulo the symmetry group."""
        cfg, model = self.cfg, self.model
        order = np.argsort(-votes)
        centres: list[F64] = []
        mass: list[float] = []
        reps: list[F64] = []
        max_t = cfg.cluster_distance * model.diameter
        max_r = np.deg2rad(cfg.cluster_angle_deg)
        for i in order[: 12 * n]:
            T = poses[i]
            c = centre(T, model.centroid)
            if reps:
                dt = np.linalg.norm(np.asarray(centres) - c, axis=1)
                close = np.nonzero(dt < max_t)[0]
                if len(close):
                    dr = rotation_distance(np.stack([reps[j] for j in close]), T, model.symmetry)
                    hit = close[dr < max_r]
                    if len(hit):
                        mass[hit[0]] += votes[i]
                        continue
            reps.append(T)
            centres.append(c)
            mass.append(float(votes[i]))
        best = np.argsort(-np.asarray(mass))[:n]
        return [reps[i] for i in best]

    # -- refinement and scoring ------------------------------------------------------------
    def icp(self, P: F64, T_cam_obj: F64, iterations: int) -> F64:
        """Trimmed point-to-plane ICP (runtime/icp.py) of observed points P (cam frame) from one pose (4, 4) or
        several at once (H, 4, 4); returns T_cam_obj. Correspondences: the nearest model sample (grid lookup) within
        `max_distance`, on the side of the model the camera sees, the `trim` nearest kept."""
        T, _ = self.refiner.refine(P, np.asarray(T_cam_obj, dtype=np.float64).reshape(-1, 4, 4), iterations)
        return T[0] if np.ndim(T_cam_obj) == 2 else T

    def scores(self, T_cam_obj: F64, depth: NDArray[np.float32], K: F64, mask: Mask,
               box: tuple[int, int, int, int]) -> list[dict[str, float]]:
        """Depth consistency of poses (H, 4, 4): `fit`, `front` and `score` = fit - front_weight * front, each."""
        s = self.cfg.score
        u0, v0, u1, v1 = box
        stride = max(int(s.stride), int(np.ceil(np.sqrt((u1 - u0) * (v1 - v0) / s.max_rays))))
        vv, uu = np.mgrid[v0:v1:stride, u0:u1:stride]
        uu, vv = uu.ravel(), vv.ravel()
        z_m = self.model.raycaster.depths(T_cam_obj, K, np.stack([uu, vv], axis=1))  # (H, n)
        z_o = depth[vv, uu]
        inside = mask[vv, uu]
        seen = z_o > 0
        hit = (z_m > 0) & seen
        agree = hit & (np.abs(z_m - z_o) < s.tolerance)
        n_mask = max(int((inside & seen).sum()), 1)
        fit = (agree & inside).sum(axis=1) / n_mask
        front = (hit & (z_m < z_o - s.tolerance)).sum(axis=1) / np.maximum(hit.sum(axis=1), 1)
        return [{"fit": float(f), "front": float(b), "score": float(f - s.front_weight * b)} for f, b in zip(fit, front)]

    def box(self, mask: Mask) -> tuple[int, int, int, int]:
        """The mask's pixel box grown by score.margin_px, what a pose is scored over."""
        return mask_box(mask, int(self.cfg.score.margin_px))

    def with_turns(self, P: F64, refined: list[F64], scores: list[dict[str, float]], depth: NDArray[np.float32],
                   K: F64, mask: Mask, box: tuple[int, int, int, int]) -> int:
        """The index of the best of `refined` once, if it scores below turns.below, it was also tried turned a
        quarter / half turn about the part's principal axes (the coarse ICP from each; appended, with their scores):
        the confusions depth noise leaves open (a plate's sides, a bracket's flip, a bushing end for end)."""
        best = int(np.argmax([s["score"] for s in scores]))
        if self.turns is not None and scores[best]["score"] < self.turns_below:
            turned = list(self.icp(P, refined[best] @ self.turns, int(self.cfg.icp.coarse_iterations)))
            refined += turned
            scores += self.scores(np.stack(turned), depth, K, mask, box)
            best = int(np.argmax([s["score"] for s in scores]))
        return best

    def final(self, P: F64, T: F64, s: dict[str, float], depth: NDArray[np.float32], K: F64, mask: Mask,
              box: tuple[int, int, int, int]) -> tuple[F64, dict[str, float]]:
        """The final, longer ICP from T (scored s), which may only keep or improve its score."""
        T_f = self.icp(P, T, int(self.cfg.icp.iterations))
        s_f = self.scores(T_f, depth, K, mask, box)[0]
        return (T_f, s_f) if s_f["score"] >= s["score"] else (T, s)

    def from_prior(self, P: F64, P_coarse: F64, depth: NDArray[np.float32], K: F64, mask: Mask,
                   box: tuple[int, int, int, int], priors: F64 | None) -> tuple[F64, dict[str, float]] | None:
        """The best-scoring prior refined by the final ICP (and tried turned, if it scores low: a track that began
        flipped is set right by a view that tells), if it scores at least prior_min_score."""
        if priors is None or not len(priors):
            return None
        best = priors[int(np.argmax([s["score"] for s in self.scores(priors, depth, K, mask, box)]))]
        T = self.icp(P, best, int(self.cfg.icp.iterations))
        refined, scores = [T], self.scores(T[None], depth, K, mask, box)
        if (i := self.with_turns(P_coarse, refined, scores, depth, K, mask, box)) > 0:
            T, s = self.final(P, refined[i], scores[i], depth, K, mask, box)
        else:
            s = scores[0]
        return (T, s) if s["score"] >= self.prior_min_score else None

    def estimate_one(self, depth: NDArray[np.float32], K: F64, mask: Mask, instance: int,
                     priors: F64 | None = None) -> PoseEstimate | None:
        """The mask's pose: from the `priors` (T_cam_obj) whose centroid it covers, else from scratch."""
        cfg = self.cfg
        t0 = time.perf_counter()
        P = self.observed(depth, K, mask)
        if len(P) < cfg.min_points:
            return None
        rng = np.random.default_rng(self.seed + instance)
        P_fine = P if len(P) <= cfg.max_points else P[rng.choice(len(P), int(cfg.max_points), replace=False)]
        box = self.box(mask)
        n_c = int(cfg.icp.coarse_points)
        P_coarse = P_fine if len(P_fine) <= n_c else P_fine[rng.choice(len(P_fine), n_c, replace=False)]
        if (got := self.from_prior(P_fine, P_coarse, depth, K, mask, box, priors)) is not None:
            T, s = got
            return PoseEstimate(T, s["score"], instance, {**s, "points": len(P), "prior": True,
                                                          "seconds": time.perf_counter() - t0})
        poses, votes = self.vote(P)
        if not len(poses):
            return None
        hyps = self.cluster(poses, votes, int(cfg.hypotheses))
        refined = list(self.icp(P_coarse, np.stack(hyps), int(cfg.icp.coarse_iterations)))
        scores = self.scores(np.stack(refined), depth, K, mask, box)
        best = self.with_turns(P_coarse, refined, scores, depth, K, mask, box)
        if scores[best]["score"] < self.coarse_min_score:  # the final ICP would not lift it to min_score
            return None
        T, s = self.final(P_fine, refined[best], scores[best], depth, K, mask, box)
        info = {**s, "points": len(P), "hypotheses": len(hyps), "prior": False, "seconds": time.perf_counter() - t0}
        return PoseEstimate(T, s["score"], instance, info)

    def estimate(
        self, rgb: NDArray[np.uint8] | None, depth: NDArray[np.float32], K: F64, masks: Sequence[Mask],
        priors: Sequence[F64] = (),
    ) -> list[PoseEstimate]:
        if depth.ndim != 2:
            raise InputError(f"depth must be an (h, w) image, got shape {depth.shape}")
        prior = np.asarray(priors, dtype=np.float64).reshape(-1, 4, 4)
        c = centre(prior, self.model.centroid)  # each prior's centroid pixel; those in the image are kept
        z = c[:, 2]
        uv = np.floor(c[:, :2] / np.where(z > 0, z, 1.0)[:, None] @ K[:2, :2].T + K[:2, 2]).astype(int)
        h, w = depth.shape
        seen = (z > 0) & (uv >= 0).all(axis=1) & (uv < [w, h]).all(axis=1)
        prior, uv = prior[seen], uv[seen]
        out = []
        for i, mask in enumerate(masks):
            if mask.shape != depth.shape:
                raise InputError(f"mask {i} has shape {mask.shape}, the depth {depth.shape}: they must match")
            est = self.estimate_one(depth, K, mask, i, prior[mask[uv[:, 1], uv[:, 0]]])
            if est is not None and est.score >= self.cfg.min_score:
                out.append(est)
        return out


def make_pose_estimator(model: PartModel, cfg: Any, seed: int = 0) -> PoseEstimator:
    if cfg.method == "geometric":
        return GeometricPoseEstimator(model, cfg, seed)
    raise ConfigError(f"perception.pose.method={cfg.method!r} is not one of: geometric")
