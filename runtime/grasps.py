"""The grasp database of a bundle (`grasps.npz`) and its instantiation under symmetry.

Each row is one grasp of the parallel-jaw gripper in the object (CAD) frame: `T_obj_tcp`
places the TCP frame of `pickalo.runtime.gripper` (z = approach, x = closing axis, origin
between the pads). Rows are sorted by descending score. For a symmetric part the database
holds one canonical representative per class of equivalent grasps; `instantiate` expands
them into every equivalent grasp, which is what the pick loop must consider, because a pose
estimate of a symmetric part is only known up to the symmetry group.

Read it with `load_bundle(path).grasps` (or `load_grasps(bundle)`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from pickalo.runtime.errors import BundleError
from pickalo.runtime.geometry import F64
from pickalo.runtime.symmetry import SymmetryGroup

QUALITY = ("friction", "coverage", "torque")  # the columns of `quality`, each in [0, 1]


@dataclass(frozen=True)
class GraspDB:
    T_obj_tcp: F64  # (N, 4, 4) metres
    width: F64  # (N,) m, distance between the two contacts (the object's width there)
    score: F64  # (N,) in [0, 1], the weighted quality
    contacts: F64  # (N, 2, 3) m; contact 0 at TCP x < 0, contact 1 at x > 0
    normals: F64  # (N, 2, 3) outward surface normals at the contacts
    quality: F64  # (N, 3) friction-cone margin, pad coverage, COM-torque term (QUALITY)
    ids: np.ndarray  # (N,) str, stable across rebuilds with the same inputs

    def __post_init__(self) -> None:
        n = len(self.ids)
        shapes = {"T_obj_tcp": (n, 4, 4), "width": (n,), "score": (n,), "contacts": (n, 2, 3),
                  "normals": (n, 2, 3), "quality": (n, len(QUALITY)), "ids": (n,)}
        for name, shape in shapes.items():
            if np.shape(getattr(self, name)) != shape:
                raise BundleError(f"grasps: {name} has shape {np.shape(getattr(self, name))}, expected {shape}")

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def approach(self) -> F64:
        """(N, 3) approach directions (TCP z) in the object frame."""
        return self.T_obj_tcp[:, :3, 2]

    @property
    def depth(self) -> F64:
        """(N,) m, the TCP's offset from the contacts' midpoint along the approach (the recipe's
        grasps.depth_offset that made the grasp: the larger, the deeper the pads reach over the part)."""
        return np.einsum("ni,ni->n", self.T_obj_tcp[:, :3, 3] - self.contacts.mean(axis=1), self.approach)

    @property
    def closing(self) -> F64:
        """(N, 3) closing axes (TCP x) in the object frame."""
        return self.T_obj_tcp[:, :3, 0]

    def take(self, idx: Any) -> GraspDB:
        """The rows `idx` (indices or a boolean mask), in that order."""
        return GraspDB(**{f.name: np.asarray(getattr(self, f.name))[idx] for f in fields(self)})

    def sorted(self) -> GraspDB:
        """Descending score; ties broken by id so the order is reproducible."""
        return self.take(np.lexsort((self.ids, -self.score)))

    def arrays(self) -> dict[str, np.ndarray]:
        """The npz content (no object arrays: loadable with allow_pickle=False)."""
        out = {f.name: np.asarray(getattr(self, f.name)) for f in fields(self)}
        out["ids"] = out["ids"].astype("U")
        return out

    @classmethod
    def from_arrays(cls, d: dict[str, np.ndarray]) -> GraspDB:
        missing = [f.name for f in fields(cls) if f.name not in d]
        if missing:
            raise BundleError(f"grasps.npz lacks {', '.join(missing)}; rebuild the bundle with the grasps stage")
        return cls(**{f.name: d[f.name] for f in fields(cls)})

    @classmethod
    def empty(cls) -> GraspDB:
        z = np.zeros
        return cls(z((0, 4, 4)), z(0), z(0), z((0, 2, 3)), z((0, 2, 3)), z((0, len(QUALITY))), np.zeros(0, dtype="U10"))


def load_grasps(bundle) -> GraspDB:
    """The grasp database of a `Bundle` (`bundle.grasps` caches it); BundleError if it has none."""
    return GraspDB.from_arrays(bundle.npz("grasps.npz"))


def instantiate(T_obj_tcp: np.ndarray, group: SymmetryGroup, step_rad: float = np.deg2rad(10.0)) -> tuple[F64, np.ndarray]:
    """Every grasp equivalent to the stored ones under the part's symmetry.

    Returns (T (N*M, 4, 4), row (N*M,)) with T[k] = S @ T_obj_tcp[row[k]] for S in
    `group.expand(step_rad)` (identity first, so the first N are the stored grasps).
    A continuous axis is sampled every `step_rad`.
    """
    S = group.expand(step_rad)
    T = np.einsum("mij,njk->mnik", S, np.asarray(T_obj_tcp, dtype=np.float64))
    return T.reshape(-1, 4, 4), np.tile(np.arange(len(T_obj_tcp)), len(S))
