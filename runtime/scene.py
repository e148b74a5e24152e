"""Scene model for the planner (paper III-E): targets, static objects, occupied voxels.

- targets: the part's mesh at each exposed Pose Buffer track;
- static objects: boxes (bin walls and floor, table) from the cell's calibration / recipe;
- occupied voxels: depth points (every `stride`-th pixel; holes inside parts seen by the
  segmenter that are no target filled from their own nearest depth) that neither a target nor a static
  box explains (farther than `explained` from their surfaces), voxelised at `voxel`, voxels
  with fewer than `min_points_per_voxel` points dropped as noise, each kept voxel solid as the
  `cube` around its points' mean (the surface, averaged: not the whole voxel), carried
  `behind` further along its camera ray (a seen surface has matter behind it: a finger passing
  beside a part seen only from above meets its sides), plus what the cell found occupied (the
  fingers' way on from a stopped approach), as a coal octree (the one collision library of the
  planner).
The scene keeps its view (`View`): the camera and the depth it saw, holes wider than `hole_radius`
filled at their ring's depth, for the planner's hidden-grasp check.
A GLB snapshot shows the three layers in one file.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import coal
import cv2
import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from pickalo.runtime.config import namespace
from pickalo.runtime.errors import ConfigError
from pickalo.runtime.geometry import F64, apply, cell_keys, inverse
from pickalo.runtime.partmodel import PartModel
from pickalo.runtime.render import image_pixels, pixel_rays


@dataclass(frozen=True)
class StaticBox:
    name: str
    extents: tuple[float, float, float]  # m, full side lengths
    T_world_box: F64  # box centre and axes

    def excess(self, points: F64) -> F64:
        """(N, 3) m by which each world point lies beyond the box's faces along each box axis (negative: within)."""
        local = apply(inverse(self.T_world_box), np.asarray(points, dtype=np.float64).reshape(-1, 3))
        return np.abs(local) - np.asarray(self.extents) / 2


@dataclass(frozen=True)
class Target:
    id: int
    T_world_obj: F64
    confidence: float = 1.0


@dataclass(frozen=True)
class View:
    """The camera a scene was seen from, and what it saw: what lies outside its image, or behind a surface it saw, this
    view did not see (a part there is in the scene only as far as an earlier view's voxels hold it)."""

    T_world_cam: F64
    K: F64
    width: int
    height: int
    depth: NDArray[np.float32] | None = field(default=None, repr=False)  # every `stride`-th pixel's depth (m, 0: none)
    stride: int = 1

    @classmethod
    def of(cls, T_world_cam: F64, K: F64, depth: NDArray, stride: int = 1) -> View:
        """The view of a frame: its camera pose, intrinsics, and its depth image (H, W), kept every `stride`-th pixel."""
        d = np.asarray(depth, dtype=np.float32)
        return cls(np.asarray(T_world_cam, dtype=np.float64), np.asarray(K, dtype=np.float64), d.shape[1], d.shape[0],
                   np.ascontiguousarray(d[::stride, ::stride]), int(stride))

    def behind(self, T_world_frame: F64, points: F64) -> tuple[F64, NDArray[np.int64]]:
        """(N,) m by which each of `points` (N, 3, in the frame T_world_frame) lies behind the surface this view saw at
        its pixel (the nearest kept one): its camera-frame z less the depth there, NaN where the view has no depth
        there (a hole, or no depth kept) or the point lies out of its image or behind the camera; and (N, 2) those
        pixels (u, v), (-1, -1) where the point is out of the image."""
        P = apply(inverse(self.T_world_cam) @ np.asarray(T_world_frame, dtype=np.float64), points)
        gap, uv = np.full(len(P), np.nan), np.full((len(P), 2), -1, np.int64)
        if self.depth is None:
            return gap, uv
        z = P[:, 2]
        front = np.flatnonzero(z > 1e-6)
        px = P[front, :2] / z[front, None] @ self.K[:2, :2].T + self.K[:2, 2]
        h, w = self.depth.shape
        cell = np.minimum(np.rint(px / self.stride).astype(np.int64), (w - 1, h - 1))  # (column, row) of the kept pixels
        inside = ((px > -0.5) & (px < (self.width - 0.5, self.height - 0.5))).all(axis=1)
        front, cell = front[inside], cell[inside]
        d = self.depth[cell[:, 1], cell[:, 0]]
        uv[front] = cell * self.stride
        gap[front[d > 0]] = (z[front] - d)[d > 0]
        return gap, uv

    def depth_at(self, uv: NDArray[np.int64]) -> F64:
        """(N,) the depth this view kept at pixels (u, v) that `behind` gave (0: none there, or out of the image)."""
        uv = np.asarray(uv, dtype=np.int64).reshape(-1, 2)
        out = np.zeros(len(uv))
        ok = (uv >= 0).all(axis=1)
        if self.depth is not None:
            out[ok] = self.depth[uv[ok, 1] // self.stride, uv[ok, 0] // self.stride]
        return out

    def sees(self, T_world_frames: F64, points: F64, radius: float) -> NDArray[np.bool_]:
        """(F, N) bool: whether the ball of `radius` (m) around each of `points` (N, 3), given in each of the frames
        T_world_frames (F, 4, 4), lies within the camera's view: in front of it by `radius`, and as far inside each of
        the four planes through the camera centre and the image's outer pixel edges."""
        (fx, _, cx), (_, fy, cy) = self.K[:2]
        planes = np.array([[0.0, 0.0, 1.0], [fx, 0.0, cx + 0.5], [-fx, 0.0, self.width - 0.5 - cx],
                           [0.0, fy, cy + 0.5], [0.0, -fy, self.height - 0.5 - cy]])  # inward normals, camera frame
        planes /= np.linalg.norm(planes, axis=1, keepdims=True)
        T = np.einsum("ij,fjk->fik", inverse(self.T_world_cam), np.asarray(T_world_frames, dtype=np.float64).reshape(-1, 4, 4))
        A = np.einsum("kj,fjl->fkl", planes, T[:, :3, :3]).reshape(-1, 3)  # (F 5, 3): the planes in each frame
        b = (T[:, :3, 3] @ planes.T).ravel() - float(radius)
        P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        d = P[:, :1] * A[:, 0] + P[:, 1:2] * A[:, 1] + P[:, 2:] * A[:, 2] + b  # (N, F 5) signed distances less the radius
        return (d.reshape(len(P), -1, 5).min(axis=2) >= 0).T


@dataclass
class Scene:
    targets: list[Target]
    static: list[StaticBox]
    voxels: F64  # (N, 3) world centres of occupied voxels
    voxel_size: float
    octree: coal.OcTree | None = field(repr=False, default=None)  # None when nothing is left
    view: View | None = None  # the camera of the frame it was built from (None: not known)

    def to_trimesh(self, model: PartModel) -> trimesh.Scene:
        s = trimesh.Scene()
        for t in self.targets:
            m = model.mesh.copy()
            m.visual.face_colors = (220, 160, 40, 255)
            s.add_geometry(m, node_name=f"target_{t.id}", transform=t.T_world_obj)
        for b in self.static:
            box = trimesh.creation.box(b.extents)
            box.visual.face_colors = (90, 110, 170, 120)
            s.add_geometry(box, node_name=f"static_{b.name}", transform=b.T_world_box)
        if len(self.voxels):
            cube = trimesh.creation.box((self.voxel_size,) * 3)
            n, nv = len(self.voxels), len(cube.vertices)
            verts = (cube.vertices[None] + self.voxels[:, None]).reshape(-1, 3)
            faces = (cube.faces[None] + nv * np.arange(n)[:, None, None]).reshape(-1, 3)
            vox = trimesh.Trimesh(verts, faces, process=False)
            vox.visual.face_colors = (200, 60, 60, 255)
            s.add_geometry(vox, node_name="voxels")
        return s

    def save(self, path: Path, **extra: F64) -> None:
        """The scene as one .npz (targets, voxels, its view; the static cell comes from the cell recipe), with `extra`
        arrays (the planner's start joints): what a plan is made from, to plan it again offline."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        if self.view is not None:
            v = self.view
            extra = {**extra, "T_world_cam": v.T_world_cam, "K": v.K, "image_size": np.array([v.width, v.height])}
            if v.depth is not None:  # half floats: 0.25-0.5 mm steps at 0.25-1 m, under the depth's own noise (a plan
                #   made again may still decide a grasp right at planning.ranking.hidden_margin the other way)
                extra = {**extra, "view_depth": v.depth.astype(np.float16), "view_stride": np.array(v.stride)}
        with open(tmp, "wb") as f:
            np.savez_compressed(f, target_ids=np.array([t.id for t in self.targets], dtype=np.int64),
                                target_poses=np.array([t.T_world_obj for t in self.targets], dtype=np.float64).reshape(-1, 4, 4),
                                confidence=np.array([t.confidence for t in self.targets], dtype=np.float64),
                                voxels=np.asarray(self.voxels, dtype=np.float64).reshape(-1, 3), voxel_size=self.voxel_size, **extra)
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path, static: Sequence[StaticBox]) -> tuple[Scene, dict[str, np.ndarray]]:
        """A scene `save` wrote, in the static cell given, and its extra arrays (the view's among them: the camera pose
        T_world_cam, K, image_size, view_depth, view_stride; a scene saved without K and image_size has no view, one
        without view_depth a view with no depth)."""
        with np.load(Path(path)) as z:
            d = {k: z[k] for k in z.files}
        targets = [Target(int(i), T, float(c)) for i, T, c in zip(d.pop("target_ids"), d.pop("target_poses"), d.pop("confidence"))]
        voxels, size = d.pop("voxels"), float(d.pop("voxel_size"))
        view = None
        if {"T_world_cam", "K", "image_size"} <= d.keys():
            depth = d["view_depth"].astype(np.float32) if "view_depth" in d else None
            view = View(d["T_world_cam"], d["K"], *(int(n) for n in d["image_size"]), depth, int(d.get("view_stride", 1)))
        return cls(targets, list(static), voxels, size, coal.makeOctree(voxels, size) if len(voxels) else None, view), d

    def export_glb(self, path: Path, model: PartModel) -> None:
        """Write the scene as one GLB (atomic: temp file, then rename)."""
        path = Path(path)
        tmp = path.with_suffix(".glb.tmp")
        tmp.write_bytes(self.to_trimesh(model).export(file_type="glb"))
        tmp.replace(path)


def _transform(T: F64, points: F64) -> F64:
    """geometry.apply for large clouds: einsum runs single-threaded, where a BLAS matmul of an
    (N, 3) array spins all cores (measured 30x slower on a busy 2-core machine)."""
    return np.einsum("ij,nj->ni", T[:3, :3], points) + T[:3, 3]


def unique_cells(cells: NDArray[np.int64]) -> NDArray[np.int64]:
    """np.unique(cells, axis=0) as a 1-D unique of one key a cell: ~10x faster (the axis form sorts rows as bytes)."""
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 3)
    if not len(cells):
        return cells
    keys, lo, span = cell_keys(cells)
    return np.stack(np.unravel_index(np.unique(keys), span), axis=1) + lo


def fill_holes(depth: NDArray[np.float32], keep: NDArray[np.bool_], radius: int, quantile: float) -> NDArray[np.float32]:
    """`depth` with each hole at least 2 `radius` + 1 px across (what an opening of its no-depth pixels outside `keep`
    leaves) at the `quantile` of the depth on the ring `radius` px around it. A metal part face-on to the emitter returns
    no depth on most of its face, and where the segmenter misses it too, nothing says it is there: fingers were planned
    into it (s33_rep30's one stop). A view that sees a surface there keeps fingers from behind it (the hidden check)."""
    hole = (~(depth > 0) & ~keep).astype(np.uint8)
    if radius <= 0 or not hole.any():
        return depth
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    n, label, stats, _ = cv2.connectedComponentsWithStats(cv2.morphologyEx(hole, cv2.MORPH_OPEN, disk))
    out, h, w = depth.copy(), *depth.shape
    for c in range(1, n):
        x, y, bw, bh = stats[c, :4]
        x0, y0, x1, y1 = max(x - radius, 0), max(y - radius, 0), min(x + bw + radius, w), min(y + bh + radius, h)
        comp = label[y0:y1, x0:x1] == c
        near = depth[y0:y1, x0:x1]
        ring = near[(cv2.dilate(comp.astype(np.uint8), disk) > 0) & (near > 0)]
        if len(ring):
            out[y0:y1, x0:x1][comp] = np.quantile(ring, quantile)
    return out


def fill_within(depth: NDArray[np.float32], region: NDArray[np.bool_], radius: int) -> NDArray[np.float32]:
    """`depth` with its holes (0) inside `region` filled from the region's nearest-to-camera depth within `radius`
    px (a min filter). A shiny part the segmenter sees may return depth on a tenth of its pixels; without the
    fill it left a few voxels, and fingers planned through it."""
    hole = region & ~(depth > 0)
    if radius <= 0 or not hole.any():
        return depth
    src = np.where(region & (depth > 0), depth, np.float32(np.inf)).astype(np.float32)
    near = cv2.erode(src, np.ones((2 * radius + 1, 2 * radius + 1), np.uint8), borderValue=np.inf)
    fill = hole & np.isfinite(near)
    out = depth.copy()
    out[fill] = near[fill]
    return out


class SceneBuilder:
    """Builds a Scene per view; keeps the part's dense surface samples between views."""

    def __init__(self, model: PartModel, cfg: Any) -> None:
        cfg = namespace(cfg)
        if not float(cfg.behind) >= 0:
            raise ConfigError(f"perception recipe scene.behind is a distance (m) >= 0, got {cfg.behind}")
        if not float(cfg.own_tolerance) >= float(cfg.explained):
            raise ConfigError(f"perception recipe scene.own_tolerance ({cfg.own_tolerance} m) must be at least scene.explained "
                              f"({cfg.explained} m)")
        if not float(cfg.stop_memory_s) >= 0:
            raise ConfigError(f"perception recipe scene.stop_memory_s is seconds >= 0, got {cfg.stop_memory_s}")
        if not 0 <= float(cfg.fill_below) <= 1:
            raise ConfigError(f"perception recipe scene.fill_below is a fraction of a mask's pixels in [0, 1], got {cfg.fill_below}")
        if not 0 < float(cfg.cube) <= float(cfg.voxel):
            raise ConfigError(f"perception recipe scene.cube is a side (m) in (0, scene.voxel = {cfg.voxel}], got {cfg.cube}")
        if int(cfg.fill_radius) < 0:
            raise ConfigError(f"perception recipe scene.fill_radius is pixels >= 0, got {cfg.fill_radius}")
        if int(cfg.hole_radius) < 0:
            raise ConfigError(f"perception recipe scene.hole_radius is kept pixels >= 0, got {cfg.hole_radius}")
        if not 0 <= float(cfg.hole_quantile) <= 1:
            raise ConfigError(f"perception recipe scene.hole_quantile is a fraction in [0, 1], got {cfg.hole_quantile}")
        if not isinstance(cfg.carry, bool):
            raise ConfigError(f"perception recipe scene.carry must be true or false, got {cfg.carry!r}")
        if not float(cfg.carry_free_space) > 0:
            raise ConfigError(f"perception recipe scene.carry_free_space is a distance (m) > 0, got {cfg.carry_free_space}")
        self.model, self.cfg = model, cfg
        pts, _ = model.surface_samples(6000, seed=7)
        self._tree = cKDTree(pts)
        lo, hi = model.mesh.bounds
        self._box = (lo - cfg.explained, hi + cfg.explained)

    def on_target(self, depth: NDArray[np.float32], K: F64, T_world_cam: F64, T_world_obj: F64,
                  mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """The pixels of `mask` that the part at T_world_obj explains: no depth, or a depth point within
        `own_tolerance` of its surface. A mask that holds two touching parts (a segmenter's merge) gives only
        the target's share; the other part stays in the scene."""
        v, u = np.nonzero(mask)
        out = np.zeros(mask.shape, bool)
        out[v, u] = self.explains(np.stack([u, v], axis=1), depth[v, u], K, T_world_cam, T_world_obj)
        return out

    def explains(self, uv: NDArray[np.int64], z: NDArray[np.float32], K: F64, T_world_cam: F64, T_world_obj: F64
                 ) -> NDArray[np.bool_]:
        """(N,) for pixels (u, v) of depth z: no depth, or a depth point within `own_tolerance` of the part's surface."""
        out = ~(z > 0)
        if (~out).any():
            P = _transform(T_world_cam, pixel_rays(K, uv[~out]) * z[~out, None].astype(np.float64))
            d, _ = self._tree.query(_transform(inverse(T_world_obj), P), distance_upper_bound=float(self.cfg.own_tolerance))
            out[~out] = np.isfinite(d)
        return out

    def world_points(self, depth: NDArray[np.float32], K: F64, T_world_cam: F64) -> F64:
        h, w = depth.shape
        uv = image_pixels(w, h, int(self.cfg.stride))
        z = depth[uv[:, 1], uv[:, 0]].astype(np.float64)
        ok = z > 0
        return _transform(T_world_cam, pixel_rays(K, uv[ok]) * z[ok, None])

    def explained(self, points: F64, targets: Sequence[Target], static: Sequence[StaticBox]) -> NDArray[np.bool_]:
        """Points within `explained` of a target's surface or inside / on a static box."""
        tol = float(self.cfg.explained)
        done = np.zeros(len(points), bool)
        order = np.argsort(points[:, 0])
        xs = points[order, 0]

        def candidates(T: F64, lo: F64, hi: F64) -> NDArray[np.int64]:
            """Indices of unexplained points in the world AABB of box [lo, hi] (frame T): x by
            binary search in the sorted order, then y and z."""
            c = _transform(T, np.stack(np.meshgrid(*zip(lo, hi), indexing="ij"), -1).reshape(-1, 3))
            a, b = c.min(axis=0), c.max(axis=0)
            idx = order[np.searchsorted(xs, a[0]) : np.searchsorted(xs, b[0], "right")]
            p = points[idx]
            return idx[~done[idx] & (p[:, 1] >= a[1]) & (p[:, 1] <= b[1]) & (p[:, 2] >= a[2]) & (p[:, 2] <= b[2])]

        for box in static:
            half = np.asarray(box.extents) / 2 + tol
            idx = candidates(box.T_world_box, -half, half)
            local = np.abs(_transform(inverse(box.T_world_box), points[idx]))
            done[idx[(local[:, 0] <= half[0]) & (local[:, 1] <= half[1]) & (local[:, 2] <= half[2])]] = True
        lo, hi = self._box
        for t in targets:
            idx = candidates(t.T_world_obj, lo, hi)
            if len(idx) == 0:
                continue
            local = _transform(inverse(t.T_world_obj), points[idx])
            d, _ = self._tree.query(local, distance_upper_bound=tol)
            done[idx[np.isfinite(d)]] = True
        return done

    def carried(self, voxels: F64, depth: NDArray[np.float32], K: F64, T_world_cam: F64, targets: Sequence[Target],
                static: Sequence[StaticBox], away: F64, radius: float) -> F64:
        """The earlier view's voxel centres this view cannot see: hidden behind a nearer surface (its depth at their
        pixel more than `carry_free_space` in front of them), without depth there, or out of its image; and neither
        explained by a target or the static cell nor within `radius` of a centre in `away` (parts picked or grasped
        since: their neighbours may have moved). Where this view sees them (its own voxels hold them) or sees through
        them, they go: from one view a finger's way beside a part is often out of sight."""
        v = np.asarray(voxels, dtype=np.float64).reshape(-1, 3)
        if not len(v):
            return v
        P = _transform(inverse(T_world_cam), v)
        z = P[:, 2]
        front = z > 1e-6
        uv = np.full((len(v), 2), -1, np.int64)
        uv[front] = np.round(P[front, :2] / z[front, None] @ K[:2, :2].T + K[:2, 2]).astype(np.int64)
        h, w = depth.shape
        inside = front & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        seen = np.zeros(len(v))
        seen[inside] = depth[uv[inside, 1], uv[inside, 0]]
        keep = ~(seen > z - float(self.cfg.carry_free_space))  # no depth, or a surface well in front of it
        a = np.asarray(away, dtype=np.float64).reshape(-1, 3)
        if len(a):
            keep &= np.isinf(cKDTree(a).query(v, distance_upper_bound=radius)[0])
        keep[keep] = ~self.explained(v[keep], targets, static)
        return v[keep]

    def build(
        self, depth: NDArray[np.float32], K: F64, T_world_cam: F64, targets: Sequence[Target], static: Sequence[StaticBox],
        fill: NDArray[np.bool_] | None = None, occupied: F64 | None = None, own: NDArray[np.bool_] | None = None,
    ) -> Scene:
        """`fill`: pixels of parts seen in the image, whose holes in `depth` are filled (fill_within, `fill_radius`);
        `occupied`: (N, 3) world points known occupied whatever the view shows (where the cell stopped the fingers);
        `own`: the targets' own pixels (no voxels there, and no hole there is filled in the view)."""
        measured = self.measure(depth, K, T_world_cam, targets, static, fill, own)
        return self.assemble(measured, self.view(T_world_cam, K, depth, own), targets, static, occupied)

    def view(self, T_world_cam: F64, K: F64, depth: NDArray[np.float32], own: NDArray[np.bool_] | None = None) -> View:
        """The frame's View, its large holes that no target's own pixels (`own`) hold filled (fill_holes)."""
        s = int(self.cfg.stride)
        v = View.of(T_world_cam, K, depth, s)
        keep = np.zeros(v.depth.shape, bool) if own is None else np.asarray(own, bool)[::s, ::s]
        return replace(v, depth=fill_holes(v.depth, keep, int(self.cfg.hole_radius), float(self.cfg.hole_quantile)))

    def measure(self, depth: NDArray[np.float32], K: F64, T_world_cam: F64, targets: Sequence[Target],
                static: Sequence[StaticBox], fill: NDArray[np.bool_] | None = None, own: NDArray[np.bool_] | None = None
                ) -> F64:
        """The centres of the occupied cubes this view's depth shows (what neither a target nor the static cell explains),
        the targets' own pixels (`own`) left out."""
        res, cube = float(self.cfg.voxel), float(self.cfg.cube)
        if own is not None:
            depth = np.where(own, 0.0, depth).astype(depth.dtype)
        if fill is not None:
            depth = fill_within(depth, fill, int(self.cfg.fill_radius))
        P = self.world_points(depth, K, T_world_cam)
        rest = P[~self.explained(P, targets, static)]
        cells = np.floor(rest / res).astype(np.int64)
        if not len(cells):
            return np.zeros((0, 3))
        _, inv, counts = np.unique(cell_keys(cells)[0], return_inverse=True, return_counts=True)
        means = np.stack([np.bincount(inv, rest[:, i]) for i in range(3)], axis=1) / counts[:, None]
        # a voxel's points averaged: the surface within the depth noise / sqrt(n), not the voxel's whole extent
        solid = np.floor(means[counts >= self.cfg.min_points_per_voxel] / cube).astype(np.int64)
        return (unique_cells(solid) + 0.5) * cube

    def assemble(self, measured: F64, view: View, targets: Sequence[Target], static: Sequence[StaticBox],
                 occupied: F64 | None = None) -> Scene:
        """The scene of a view's measured cube centres and the points known occupied (`occupied`, no noise to filter),
        each cube carried `behind` along its camera ray, as one octree."""
        T_world_cam = view.T_world_cam
        cube = float(self.cfg.cube)
        solid = np.floor(np.asarray(measured, dtype=np.float64).reshape(-1, 3) / cube).astype(np.int64)
        if occupied is not None and len(occupied):
            solid = np.vstack([solid, np.floor(np.asarray(occupied) / cube).astype(np.int64)])
        centres = (unique_cells(solid) + 0.5) * cube
        if float(self.cfg.behind) > 0 and len(centres):
            ray = centres - T_world_cam[:3, 3]
            ray /= np.linalg.norm(ray, axis=1, keepdims=True)
            steps = cube * np.arange(1, int(np.ceil(float(self.cfg.behind) / cube - 1e-9)) + 1)
            deeper = centres[:, None, :] + ray[:, None, :] * steps[None, :, None]
            centres = (unique_cells(np.floor(np.vstack([centres, deeper.reshape(-1, 3)]) / cube).astype(np.int64)) + 0.5) * cube
        octree = coal.makeOctree(centres, cube) if len(centres) else None
        return Scene(list(targets), list(static), centres, cube, octree, view)
