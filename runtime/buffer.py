"""Pose Buffer: multi-view fusion of world-frame pose estimates, symmetry-aware (paper III-D).

An estimate joins the track whose fused pose is within `angle_deg` (geodesic, minimum over
the part's symmetry group) and `distance` (between centroids, which every symmetry leaves
in place); one estimate per track and view, nearest pairs first. Each sample is stored as
the alias nearest to the track's fused pose, so averaging never mixes equivalent but
different rotations: the fused translation is the mean centroid, the fused rotation
Markley's quaternion average (the dominant eigenvector of sum q q^T). Alignment and
averaging are iterated twice, the second pass against the first pass's mean.

Only tracks seen in the latest update with at least `min_observations` samples are exposed.
A track is removed when a new view shows free space where its surface should be (observed
depth well behind the rendered part over most of its expected visible pixels), or when the
pick loop reports it picked or its grasp failed (the part may have moved), and so are its
neighbours within `disturbed_radius` then (the pick may have moved them; in simulated runs,
parts whose fused pose kept pre-pick samples failed with higher confidence than the rest).

With `enabled: false` the buffer passes every estimate of the latest view through as a
one-sample track: the paper's "No Memory" ablation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pickalo.runtime.config import namespace
from pickalo.runtime.geometry import F64, inverse, matrix_from_quat, transform
from pickalo.runtime.partmodel import PartModel
from pickalo.runtime.render import footprint
from pickalo.runtime.symmetric import align, centre, rotation_distance


def quats(T: F64) -> F64:
    """(N, 4) quaternions (w, x, y, z) of (N, 4, 4) poses: geometry.quat_from_matrix, batched."""
    R = T[:, :3, :3]
    K = np.stack(
        [
            [R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2], R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]],
            [R[:, 2, 1] - R[:, 1, 2], R[:, 0, 0] - R[:, 1, 1] - R[:, 2, 2], R[:, 0, 1] + R[:, 1, 0], R[:, 0, 2] + R[:, 2, 0]],
            [R[:, 0, 2] - R[:, 2, 0], R[:, 0, 1] + R[:, 1, 0], R[:, 1, 1] - R[:, 0, 0] - R[:, 2, 2], R[:, 1, 2] + R[:, 2, 1]],
            [R[:, 1, 0] - R[:, 0, 1], R[:, 0, 2] + R[:, 2, 0], R[:, 1, 2] + R[:, 2, 1], R[:, 2, 2] - R[:, 0, 0] - R[:, 1, 1]],
        ]
    ).transpose(2, 0, 1)
    _, V = np.linalg.eigh(K)
    q = V[:, :, -1]
    return q * np.where(q[:, :1] >= 0, 1.0, -1.0)


def markley_mean(quats: F64, weights: F64 | None = None) -> F64:
    """Average of (N, 4) unit quaternions (sign-blind): eigenvector of sum w q q^T (Markley 2007)."""
    q = np.asarray(quats, dtype=np.float64)
    w = np.ones(len(q)) if weights is None else np.asarray(weights, dtype=np.float64)
    M = np.einsum("n,ni,nj->ij", w, q, q)
    vals, vecs = np.linalg.eigh(M)
    m = vecs[:, np.argmax(vals)]
    return m if m[0] >= 0 else -m


@dataclass
class Track:
    id: int
    pose: F64  # fused T_world_obj
    samples: list[F64] = field(default_factory=list)  # aligned T_world_obj, newest last
    scores: list[float] = field(default_factory=list)
    observations: int = 0  # all-time count (samples keeps only the newest max_samples)
    last_seen: int = -1
    confidence: float = 0.0


@dataclass(frozen=True)
class ViewEvidence:
    """One view's depth, to test tracks against (free space refutes a track)."""

    depth: NDArray[np.float32]
    K: F64
    T_world_cam: F64


class PoseBuffer:
    def __init__(self, model: PartModel, cfg: Any) -> None:
        self.model, self.cfg = model, namespace(cfg)
        self.tracks: dict[int, Track] = {}
        self.iteration = 0
        self.removed: list[tuple[int, str, int]] = []  # (track id, reason, iteration)
        self._next_id = 0

    # -- the pick loop's side ------------------------------------------------------------
    def invalidate(self, track_id: int, reason: str) -> None:
        """Forget a track: `picked`, `grasp_failed` (it may have moved), `free_space`. A pick or a
        failed grasp also forgets the tracks within `disturbed_radius` (`disturbed`): taking a part
        out of a heap moves its neighbours, and their old samples would drag the fused pose back."""
        tr = self.tracks.pop(track_id, None)
        if tr is None:
            return
        self.removed.append((track_id, reason, self.iteration))
        if reason in ("picked", "grasp_failed") and self.tracks:
            ids = list(self.tracks)
            c = centre(np.stack([self.tracks[i].pose for i in ids]), self.model.centroid)
            near = np.linalg.norm(c - centre(tr.pose, self.model.centroid), axis=1) < float(self.cfg.disturbed_radius)
            for i in np.asarray(ids)[near]:
                self.invalidate(int(i), "disturbed")

    def exposed(self) -> list[Track]:
        """Tracks safe to act on: seen in the latest update, with enough observations."""
        need = int(self.cfg.min_observations) if self.cfg.enabled else 1
        return [t for t in self.tracks.values() if t.last_seen == self.iteration and t.observations >= need]

    def confirmed(self) -> list[Track]:
        """Tracks with at least `min_observations` samples, seen lately or not: what the next view's pose estimates
        may start from (none without memory)."""
        need = int(self.cfg.min_observations)
        return [t for t in self.tracks.values() if t.observations >= need] if self.cfg.enabled else []

    # -- one view ------------------------------------------------------------------------
    def update(self, poses: Sequence[F64], scores: Sequence[float], view: ViewEvidence | None = None) -> list[Track]:
        """Add one view's world-frame estimates; returns the exposed tracks."""
        self.iteration += 1
        if len(poses) != len(scores):
            raise ValueError(f"{len(poses)} poses but {len(scores)} scores")
        if not self.cfg.enabled:
            self.tracks = {}
            for T, s in zip(poses, scores):
                self._new_track(np.asarray(T, dtype=np.float64), float(s))
            return self.exposed()
        if view is not None:
            for tid in self.contradicted(view):
                self.invalidate(tid, "free_space")
        pairs = self._associate(poses)
        for ti, ei in pairs:
            self._add(self.tracks[ti], np.asarray(poses[ei], dtype=np.float64), float(scores[ei]))
        assigned = {ei for _, ei in pairs}
        for ei, (T, s) in enumerate(zip(poses, scores)):
            if ei not in assigned:
                self._new_track(np.asarray(T, dtype=np.float64), float(s))
        return self.exposed()

    def _associate(self, poses: Sequence[F64]) -> list[tuple[int, int]]:
        """(track id, estimate index) pairs within both thresholds, nearest first, one-to-one."""
        pairs: list[tuple[int, int]] = []
        if not self.tracks or not len(poses):
            return pairs
        ids = list(self.tracks)
        P = np.stack([np.asarray(T, dtype=np.float64) for T in poses])
        c_new = centre(P, self.model.centroid)
        max_r, max_t = np.deg2rad(self.cfg.angle_deg), float(self.cfg.distance)
        cand = []
        for tid in ids:
            tr = self.tracks[tid]
            dt = np.linalg.norm(c_new - centre(tr.pose, self.model.centroid), axis=1)
            near = np.nonzero(dt < max_t)[0]
            if len(near) == 0:
                continue
            dr = rotation_distance(P[near], tr.pose, self.model.symmetry)
            for ei, r, t in zip(near, dr, dt[near]):
                if r < max_r:
                    cand.append((r / max_r + t / max_t, tid, int(ei)))
        used_t, used_e = set(), set()
        for _, tid, ei in sorted(cand):
            if tid not in used_t and ei not in used_e:
                used_t.add(tid)
                used_e.add(ei)
                pairs.append((tid, ei))
        return pairs

    def _new_track(self, T: F64, score: float) -> Track:
        tr = Track(self._next_id, T.copy())
        self._next_id += 1
        self.tracks[tr.id] = tr
        self._add(tr, T, score)
        return tr

    def _add(self, tr: Track, T: F64, score: float) -> None:
        tr.samples.append(T)
        tr.scores.append(score)
        keep = int(self.cfg.max_samples)
        tr.samples, tr.scores = tr.samples[-keep:], tr.scores[-keep:]
        tr.observations += 1
        tr.last_seen = self.iteration
        tr.pose = self.fuse(tr.samples, tr.pose)
        n = tr.observations
        tr.confidence = float(np.clip(np.mean(tr.scores), 0.0, 1.0) * n / (n + self.cfg.confidence_half))

    def fuse(self, samples: Sequence[F64], ref: F64) -> F64:
        """Mean centroid and Markley mean rotation of samples aligned (mod symmetry) to ref."""
        S = np.stack(samples)
        c = self.model.centroid
        pose = ref
        for _ in range(2):
            aligned, _ = align(S, pose, self.model.symmetry)
            q = markley_mean(quats(aligned))
            R = matrix_from_quat(q)
            pose = transform(R, centre(aligned, c).mean(axis=0) - R @ c)
        return pose

    def contradicted(self, view: ViewEvidence) -> list[int]:
        """Tracks whose expected visible surface the view sees as free space."""
        return [tid for tid, tr in self.tracks.items() if self.contradicts(tr.pose, view)]

    def contradicts(self, T_world_obj: F64, view: ViewEvidence) -> bool:
        """Whether the view sees free space behind most of where the part at T_world_obj should show (it is gone
        or has moved); a part out of view, or expected on too few pixels, is not contradicted."""
        cfg = self.cfg
        h, w = view.depth.shape
        T = inverse(view.T_world_cam) @ T_world_obj
        box = footprint(self.model.mesh, T, view.K, w, h)
        if box is None:
            return False  # out of view: this view says nothing
        u0, v0, u1, v1 = box
        stride = max(1, int(np.ceil(np.sqrt((u1 - u0) * (v1 - v0) / cfg.free_space_rays))))
        vv, uu = np.mgrid[v0:v1:stride, u0:u1:stride]
        uu, vv = uu.ravel(), vv.ravel()
        z_m = self.model.raycaster.depths(T, view.K, np.stack([uu, vv], axis=1))[0]
        z_o = view.depth[vv, uu]
        expected = (z_m > 0) & (z_o > 0)
        if expected.sum() * stride * stride < cfg.min_expected_px:
            return False
        free = expected & (z_o > z_m + cfg.free_space)
        return bool(free.sum() / expected.sum() > cfg.contradicted)
