"""Depth rendering by ray casting (embree through embreex): the one renderer of the runtime.

Each mesh gets one BVH, built once in its own frame; a pose only transforms the rays, so
scoring hundreds of pose hypotheses costs no rebuild. Depth is the camera-frame z (not the
range along the ray), float32 metres, 0 where nothing is hit: the same convention as a
depth camera. Rays are pinhole rays K^-1 [u, v, 1] through pixel centres (u, v integer).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh
from numpy.typing import ArrayLike, NDArray

from pickalo.runtime.geometry import F64, inverse

MISS = -1


def pixel_rays(K: ArrayLike, uv: ArrayLike) -> F64:
    """Camera-frame ray directions with z = 1 for (N, 2) pixel coordinates (u right, v down)."""
    K = np.asarray(K, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    d = np.ones((len(uv), 3))
    d[:, 0] = (uv[:, 0] - K[0, 2] - K[0, 1] * (uv[:, 1] - K[1, 2]) / K[1, 1]) / K[0, 0]
    d[:, 1] = (uv[:, 1] - K[1, 2]) / K[1, 1]
    return d


def image_pixels(w: int, h: int, stride: int = 1) -> NDArray[np.int64]:
    """(N, 2) integer (u, v) of every `stride`-th pixel, row-major."""
    v, u = np.mgrid[0:h:stride, 0:w:stride]
    return np.stack([u.ravel(), v.ravel()], axis=1)


def footprint(mesh, T_cam_obj: ArrayLike, K: ArrayLike, w: int, h: int) -> tuple[int, int, int, int] | None:
    """(u0, v0, u1, v1): the image window (end exclusive) the mesh's bounding box projects into at T_cam_obj, or None
    where it lies out of view or reaches behind the camera."""
    T, K = np.asarray(T_cam_obj, dtype=np.float64), np.asarray(K, dtype=np.float64)
    p = mesh.bounding_box.vertices @ T[:3, :3].T + T[:3, 3]
    if (p[:, 2] <= 0).any():
        return None
    uv = p[:, :2] / p[:, 2:] * np.diag(K)[:2] + K[:2, 2]
    u0, v0 = np.maximum(np.floor(uv.min(axis=0)).astype(int), 0)
    u1, v1 = np.minimum(np.ceil(uv.max(axis=0)).astype(int) + 1, (w, h))
    return None if u1 <= u0 or v1 <= v0 else (int(u0), int(v0), int(u1), int(v1))


class Raycaster:
    """Ray casting against a set of meshes, each in its own frame, placed by 4x4 poses.

    `cast(T_cam_objs, K, uv)` returns per ray the depth (0 = miss), the index of the mesh hit
    (MISS = -1) and, on request, the camera-frame unit normal of the hit triangle.
    """

    def __init__(self, meshes: Sequence) -> None:
        self.meshes = list(meshes)
        self._scenes = []
        for m in self.meshes:
            s = rtcore_scene.EmbreeScene()
            TriangleMesh(scene=s, vertices=np.asarray(m.vertices, np.float32), indices=np.asarray(m.faces, np.int32))
            self._scenes.append(s)

    def cast(
        self, T_cam_objs: Sequence[ArrayLike], K: ArrayLike, uv: ArrayLike, normals: bool = False
    ) -> tuple[NDArray[np.float32], NDArray[np.int32], NDArray[np.float32] | None]:
        if len(T_cam_objs) != len(self._scenes):
            raise ValueError(f"{len(T_cam_objs)} poses for {len(self._scenes)} meshes")
        d_cam = pixel_rays(K, uv)
        n = len(d_cam)
        depth = np.full(n, np.inf, np.float32)
        index = np.full(n, MISS, np.int32)
        nrm = np.zeros((n, 3), np.float32) if normals else None
        for i, (scene, T) in enumerate(zip(self._scenes, T_cam_objs)):
            T_obj_cam = inverse(T)
            o = np.broadcast_to(T_obj_cam[:3, 3].astype(np.float32), (n, 3))
            d = (d_cam @ T_obj_cam[:3, :3].T).astype(np.float32)  # keeps z_cam = 1 scaling
            r = scene.run(np.ascontiguousarray(o), d, output=1)
            t = np.where(r["geomID"] != MISS, r["tfar"], np.inf).astype(np.float32)
            closer = t < depth
            depth[closer] = t[closer]
            index[closer] = i
            if normals:
                ng = r["Ng"][closer] @ np.asarray(T, np.float32)[:3, :3].T
                ng /= np.maximum(np.linalg.norm(ng, axis=1, keepdims=True), 1e-12)
                # Face the camera: embree's winding convention does not matter then.
                ng *= -np.sign(np.einsum("ij,ij->i", ng, d_cam[closer]))[:, None]
                nrm[closer] = ng
        depth[~np.isfinite(depth)] = 0.0
        return depth, index, nrm

    def depths(self, T_cam_objs: ArrayLike, K: ArrayLike, uv: ArrayLike) -> NDArray[np.float32]:
        """(H, N) depth (0 = miss) of the first mesh placed at each of H poses T_cam_obj, along the rays of pixels
        uv (N, 2): one cast for all of them (a pose hypothesis's score costs ~45 us of embree, ~90 of call overhead)."""
        T_obj_cam = inverse(np.asarray(T_cam_objs, dtype=np.float64).reshape(-1, 4, 4))
        d_cam = pixel_rays(K, uv)
        H, n = len(T_obj_cam), len(d_cam)
        o = np.repeat(T_obj_cam[:, :3, 3], n, axis=0).astype(np.float32)
        d = (d_cam @ T_obj_cam[:, :3, :3].transpose(0, 2, 1)).reshape(H * n, 3).astype(np.float32)  # z_cam = 1 scaling
        t = self._scenes[0].run(o, d, query="DISTANCE").reshape(H, n)
        return np.where(t < 1e30, t, 0.0).astype(np.float32)  # embree leaves a miss at its initial 1e37


class SceneCaster:
    """Many meshes placed once in a common frame, in one BVH: a view costs one cast.

    `cast(T_ref_cam, K, uv)` returns what `Raycaster.cast` does; the index is the mesh's
    position in the list given here.
    """

    def __init__(self, meshes: Sequence, T_ref_objs: Sequence[ArrayLike]) -> None:
        self._scene = rtcore_scene.EmbreeScene()
        for m, T in zip(meshes, T_ref_objs, strict=True):
            v = np.asarray(m.vertices, np.float64) @ np.asarray(T)[:3, :3].T + np.asarray(T)[:3, 3]
            TriangleMesh(scene=self._scene, vertices=v.astype(np.float32), indices=np.asarray(m.faces, np.int32))

    def cast(
        self, T_ref_cam: ArrayLike, K: ArrayLike, uv: ArrayLike, normals: bool = False
    ) -> tuple[NDArray[np.float32], NDArray[np.int32], NDArray[np.float32] | None]:
        T = np.asarray(T_ref_cam, dtype=np.float64)
        d_cam = pixel_rays(K, uv)
        o = np.broadcast_to(T[:3, 3].astype(np.float32), (len(d_cam), 3))
        r = self._scene.run(np.ascontiguousarray(o), (d_cam @ T[:3, :3].T).astype(np.float32), output=1)
        hit = r["geomID"] != MISS
        depth = np.where(hit, r["tfar"], 0.0).astype(np.float32)
        index = np.where(hit, r["geomID"], MISS).astype(np.int32)
        if not normals:
            return depth, index, None
        ng = r["Ng"] @ T[:3, :3].astype(np.float32)  # ref -> cam: R^T n, as row vectors
        ng /= np.maximum(np.linalg.norm(ng, axis=1, keepdims=True), 1e-12)
        ng *= -np.sign(np.einsum("ij,ij->i", ng, d_cam))[:, None]
        ng[~hit] = 0.0
        return depth, index, ng.astype(np.float32)


def render_scene(
    meshes: Sequence, T_cam_objs: Sequence[ArrayLike], K: ArrayLike, w: int, h: int, normals: bool = False
) -> tuple[NDArray[np.float32], NDArray[np.int32], NDArray[np.float32] | None]:
    """(h, w) depth (0 = nothing), (h, w) mesh index (-1 = nothing) and optional (h, w, 3) normals."""
    depth, index, nrm = SceneCaster(meshes, T_cam_objs).cast(np.eye(4), K, image_pixels(w, h), normals)
    return depth.reshape(h, w), index.reshape(h, w), None if nrm is None else nrm.reshape(h, w, 3)


def render_depth(mesh, T_cam_obj: ArrayLike, K: ArrayLike, w: int, h: int) -> NDArray[np.float32]:
    """(h, w) float32 depth in metres of one mesh at `T_cam_obj` (0 = background)."""
    return render_scene([mesh], [T_cam_obj], K, w, h)[0]
