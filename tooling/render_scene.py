"""Render one synthetic bin scene with BlenderProc: one process, one shard, then `os._exit`.

`python -m pickalo.tooling.render_scene JOB.json SCENE_ID OUT_DIR` builds a table with a
eurobox, drops N instances of the part (and optional distractors) into it with
BlenderProc's rigid-body physics, randomises metal materials and lights, renders the
views from a hemisphere over the heap's top with the D435i intrinsics and writes the scene in
BOP format into OUT_DIR (rgb, depth, scene_gt, scene_camera through BlenderProc's
`write_bop`; mask, mask_visib, scene_gt_info and COCO annotations computed in bop_gt).
`_shard.json` is written last: a directory without it is not a finished shard.

Same job + scene id, same scene: every random draw comes from a generator seeded by both.
"""

from __future__ import annotations

import json
import random
import shutil
import sys
import time
import traceback
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import trimesh

from pickalo.runtime.files import write_json
from pickalo.runtime.geometry import apply, axis_angle, random_rotation, transform
from pickalo.tooling import bop_gt
from pickalo.tooling.blender import finish, import_blenderproc, init, mesh_object

SHARD_FILE = "_shard.json"
CV_TO_BLENDER = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV camera (z forward, y down) -> Blender's


def intrinsics(cam: dict[str, Any], scale: float) -> tuple[np.ndarray, int, int]:
    """K, width, height of the camera at `scale` times its native resolution."""
    w, h = round(cam["width"] * scale), round(cam["height"] * scale)
    sx, sy = w / cam["width"], h / cam["height"]
    K = np.array(
        [[cam["fx"] * sx, 0.0, (cam["cx"] + 0.5) * sx - 0.5], [0.0, cam["fy"] * sy, (cam["cy"] + 0.5) * sy - 0.5], [0, 0, 1]]
    )
    return K, w, h


def look_at(eye: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    """T_world_cam of an OpenCV camera at `eye` looking at `target`, rolled about its axis."""
    z = target - eye
    z /= np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.99 else np.array([0.0, 1.0, 0.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.column_stack([x, y, z]) @ axis_angle([0, 0, 1], roll)
    return transform(R, eye)


def camera_poses(rng: np.random.Generator, cfg: dict[str, Any], target: np.ndarray, n: int) -> list[np.ndarray]:
    """n views on a hemisphere sector over `target` (the heap's top) at the camera's working distance."""
    c = cfg["camera"]
    poses = []
    for _ in range(n):
        d = rng.uniform(*c["distance"])
        el = np.deg2rad(rng.uniform(*c["elevation_deg"]))
        az = rng.uniform(0.0, 2 * np.pi)
        aim = target + np.append(rng.uniform(-1, 1, 2) * c["target_jitter"], 0.0)
        eye = aim + d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        poses.append(look_at(eye, aim, np.deg2rad(rng.uniform(-c["roll_deg"], c["roll_deg"]))))
    return poses


def heap_top(parts: list, part: trimesh.Trimesh, floor: float, quantile: float) -> float:
    """The heap's top over the bin's floor centre (world z): `quantile` of the dropped parts' highest points.

    The runtime aims its views at the heap's top the same way (planning.viewpoints.follow_quantile of the scene's
    surface heights), so a full bin is seen from the working distance here as there, not from the floor's."""
    top = [apply(np.asarray(obj.get_local2world_mat()), part.vertices)[:, 2].max() for obj in parts]
    return max(floor, float(np.quantile(top, quantile)))


def eurobox(outer: list[float], wall: float, floor: float) -> trimesh.Trimesh:
    """An open-top box (the bin), floor on z = 0, centred on the z axis."""
    L, W, H = outer
    shell = trimesh.creation.box([L, W, H])
    hollow = trimesh.creation.box([L - 2 * wall, W - 2 * wall, H])
    hollow.apply_translation([0, 0, floor])
    box = shell.difference(hollow)
    box.apply_translation([0, 0, H / 2])
    return box


def hsv(rng: np.random.Generator, h: list[float], s: list[float], v: list[float]) -> list[float]:
    bgr = cv2.cvtColor(np.uint8([[[rng.uniform(*h) * 179, rng.uniform(*s) * 255, rng.uniform(*v) * 255]]]), cv2.COLOR_HSV2RGB)
    return [*(bgr[0, 0] / 255.0).tolist(), 1.0]


def material(bproc, rng: np.random.Generator, name: str, m: dict[str, Any]):
    """A principled material drawn from the ranges in `m` (hue/saturation/value, metallic...)."""
    mat = bproc.material.create(name)
    mat.set_principled_shader_value("Base Color", hsv(rng, m["hue"], m["saturation"], m["value"]))
    mat.set_principled_shader_value("Metallic", float(rng.uniform(*m["metallic"])))
    mat.set_principled_shader_value("Roughness", float(rng.uniform(*m["roughness"])))
    mat.set_principled_shader_value("Specular IOR Level", float(rng.uniform(*m["specular"])))
    return mat


def spawn_cells(rng: np.random.Generator, b: dict[str, Any], pitch: float, n: int, clearance: float) -> list[np.ndarray]:
    """n cell centres (bin frame) over the opening, bottom layer first, shuffled per layer."""
    L, W, H = b["outer"]
    nx = max(1, int((L - 2 * b["wall"]) // pitch))
    ny = max(1, int((W - 2 * b["wall"]) // pitch))
    xs = (np.arange(nx) - (nx - 1) / 2) * pitch
    ys = (np.arange(ny) - (ny - 1) / 2) * pitch
    cells: list[np.ndarray] = []
    layer = 0
    while len(cells) < n:
        z = H + clearance + pitch * (layer + 0.5)
        grid = [np.array([x, y, z]) for x in xs for y in ys]
        cells += [grid[i] for i in rng.permutation(len(grid))]
        layer += 1
    return cells[:n]


def build_scene(bproc, rng: np.random.Generator, cfg: dict[str, Any], part: trimesh.Trimesh, category_id: int):
    """Table, bin, lights, dropped parts and distractors; returns the parts that stayed in the bin."""
    import bpy

    b = cfg["bin"]
    table = bproc.object.create_primitive("PLANE", scale=[cfg["table"]["size"] / 2] * 2 + [1])
    table.replace_materials(material(bproc, rng, "table", cfg["table"]["material"]))
    table.enable_rigidbody(active=False, collision_shape="BOX")
    box_mesh = eurobox(b["outer"], b["wall"], b["floor"])
    box = mesh_object(bproc, "bin", box_mesh.vertices, box_mesh.faces)
    box.replace_materials(material(bproc, rng, "bin", b["material"]))
    box.set_rotation_euler([0, 0, rng.uniform(0, 2 * np.pi)])
    box.enable_rigidbody(active=False, collision_shape="MESH")

    p = cfg["physics"]
    L, W, H = b["outer"]
    per_layer = (L - 2 * b["wall"]) * (W - 2 * b["wall"]) / np.prod(np.sort(part.extents)[1:])
    n_parts = int(np.clip(round(rng.uniform(*cfg["fill"]) * per_layer), 1, cfg["max_instances"]))
    proto = mesh_object(bproc, "part_0", part.vertices, part.faces)
    parts = [proto] + [proto.duplicate() for _ in range(n_parts - 1)]  # own mesh data: own material
    for i, obj in enumerate(parts):
        obj.set_name(f"part_{i}")
        obj.set_cp("category_id", category_id)
        obj.replace_materials(material(bproc, rng, f"metal_{i}", cfg["part_material"]))
    distractors = []
    for i in range(int(rng.integers(cfg["distractors"]["count"][0], cfg["distractors"]["count"][1] + 1))):
        shape = str(rng.choice(cfg["distractors"]["shapes"]))
        # Half-extents such that the bounding sphere is `size` part diameters across.
        half = rng.uniform(*cfg["distractors"]["size"]) * float(part.scale) / (2 * np.sqrt(3))
        obj = bproc.object.create_primitive(shape, scale=(half * rng.uniform(0.5, 1.0, 3)).tolist())
        obj.set_name(f"distractor_{i}")
        obj.replace_materials(material(bproc, rng, f"distractor_{i}", cfg["distractors"]["material"]))
        distractors.append(obj)

    # Spawn everything on a grid of cells over the bin opening (layer after layer, free of
    # overlaps by construction, random orientations), then let the physics drop it.
    T_bin = box.get_local2world_mat()
    centre = part.bounds.mean(axis=0)
    dropped = parts + distractors
    for obj, cell in zip(dropped, spawn_cells(rng, b, float(part.scale) * p["spacing"], len(dropped), p["clearance"])):
        R = random_rotation(rng)
        offset = R @ centre if obj in parts else np.zeros(3)
        obj.set_location((T_bin[:3, :3] @ cell + T_bin[:3, 3] - offset).tolist())
        obj.set_rotation_mat(R)
    density = cfg["part_density"]
    for obj in parts:
        obj.enable_rigidbody(True, collision_shape=p["collision_shape"], collision_margin=p["margin"],
                             mass=part.volume * density, friction=p["friction"])
    for obj in distractors:
        obj.enable_rigidbody(True, collision_shape="CONVEX_HULL", collision_margin=p["margin"], friction=p["friction"])
    bproc.object.simulate_physics_and_fix_final_poses(
        min_simulation_time=p["min_time"], max_simulation_time=p["max_time"], check_object_interval=p["check_interval"],
        substeps_per_frame=p["substeps"], solver_iters=p["solver_iters"])

    # Parts that bounced out of the bin are removed: the dataset is about parts in a bin.
    inv_bin = np.linalg.inv(box.get_local2world_mat())
    kept = []
    for obj in parts:
        c = (inv_bin @ np.append(obj.get_location(), 1.0))[:3]
        if abs(c[0]) < L / 2 and abs(c[1]) < W / 2 and -0.01 < c[2] < H + part.extents.max():
            kept.append(obj)
        else:
            obj.delete()
    if not kept:
        raise RuntimeError("no part stayed in the bin after the physics drop")

    lights = cfg["lights"]
    for _ in range(int(rng.integers(lights["count"][0], lights["count"][1] + 1))):
        light = bproc.types.Light()
        light.set_type("POINT")
        az, el = rng.uniform(0, 2 * np.pi), np.deg2rad(rng.uniform(*lights["elevation_deg"]))
        r = rng.uniform(*lights["distance"])
        light.set_location((r * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])).tolist())
        light.set_energy(float(rng.uniform(*lights["energy"])))
        light.set_color(hsv(rng, [0.05, 0.15], lights["saturation"], [1.0, 1.0])[:3])
    bproc.renderer.set_world_background(hsv(rng, [0, 1], [0, 0.2], [0.5, 1.0])[:3], float(rng.uniform(*lights["world_strength"])))
    bpy.context.view_layer.update()
    return kept


def render_scene(job: dict[str, Any], scene_id: int, out: Path) -> dict[str, Any]:
    """Render scene `scene_id` of `job` into the (empty) directory `out`; returns its summary."""
    t0 = time.perf_counter()
    cfg = job["synth"]
    rng = np.random.default_rng([int(job["seed"]), int(scene_id)])
    random.seed(int(rng.integers(2**31)))
    np.random.seed(int(rng.integers(2**31)))  # BlenderProc's own samplers draw from numpy's global state
    part = trimesh.load_mesh(job["mesh"], process=False)
    work = out / ".blender"
    bproc = import_blenderproc(work / "tmp")
    init(bproc, int(job["threads"]))

    parts = build_scene(bproc, rng, cfg, part, int(job["object_id"]))
    aim = np.array([0.0, 0.0, heap_top(parts, part, cfg["bin"]["floor"], float(cfg["camera"]["aim_quantile"]))])
    t_scene = time.perf_counter()
    K, w, h = intrinsics(cfg["camera"], float(cfg["resolution_scale"]))
    bproc.camera.set_intrinsics_from_K_matrix(K, w, h, clip_start=0.05, clip_end=5.0)
    for T_world_cam in camera_poses(rng, cfg, aim, int(cfg["views_per_scene"])):
        bproc.camera.add_camera_pose(T_world_cam @ CV_TO_BLENDER)

    bproc.renderer.set_max_amount_of_samples(int(cfg["samples"]))
    bproc.renderer.set_denoiser(cfg["denoiser"])
    bproc.renderer.set_light_bounces(**cfg["light_bounces"])
    bproc.renderer.enable_depth_output(activate_antialiasing=False)
    bproc.renderer.enable_segmentation_output(map_by=["instance", "name"], default_values={"name": ""})
    data = bproc.renderer.render()
    t_render = time.perf_counter()

    bproc.writer.write_bop(str(work / "bop"), target_objects=parts, depths=data["depth"], colors=data["colors"],
                           color_file_format="PNG", depth_scale=float(cfg["depth_scale"]), annotation_unit="mm",
                           calc_mask_info_coco=False, ignore_dist_thres=100.0)
    for f in (work / "bop" / "train_pbr" / "000000").iterdir():
        shutil.move(str(f), out / f.name)
    names = [p.get_name() for p in parts]
    summary = write_masks(out, part, names, data, float(cfg["min_visib_fract"]), int(job["object_id"]))
    shutil.rmtree(work, ignore_errors=True)
    t1 = time.perf_counter()
    summary.update(scene_id=scene_id, resolution=[w, h], seconds=round(t1 - t0, 2),
                   seconds_scene=round(t_scene - t0, 2), seconds_render=round(t_render - t_scene, 2),
                   seconds_annotate=round(t1 - t_render, 2))
    write_json(out / SHARD_FILE, summary)
    return summary


def write_masks(out: Path, part: trimesh.Trimesh, names: list[str], data: dict, min_visib: float, category_id: int) -> dict:
    """mask/, mask_visib/, scene_gt_info.json and scene_gt_coco.json of a written BOP scene."""
    scene_gt = json.loads((out / "scene_gt.json").read_text())
    scene_cam = json.loads((out / "scene_camera.json").read_text())
    (out / "mask").mkdir()
    (out / "mask_visib").mkdir()
    infos: dict[str, list] = {}
    images, annotations = [], []
    for im_key in sorted(scene_gt, key=int):
        im = int(im_key)
        K = np.array(scene_cam[im_key]["cam_K"]).reshape(3, 3)
        inst = np.asarray(data["instance_segmaps"][im])
        id_of = {a["name"]: a["idx"] for a in data["instance_attribute_maps"][im]}
        depth = np.asarray(data["depth"][im])
        h, w = depth.shape
        valid = np.isfinite(depth) & (depth > 0) & (depth < 5.0)
        gts = scene_gt[im_key]
        if len(gts) != len(names):
            raise RuntimeError(f"write_bop kept {len(gts)} of {len(names)} parts in view {im}")
        images.append({"id": im, "file_name": f"rgb/{im:06d}.png", "width": w, "height": h})
        infos[im_key] = []
        for k, (gt, name) in enumerate(zip(gts, names)):
            T = transform(np.array(gt["cam_R_m2c"]).reshape(3, 3), np.array(gt["cam_t_m2c"]) / 1000.0)
            visib = inst == id_of[name] if name in id_of else np.zeros((h, w), bool)
            full = np.isfinite(bop_gt.silhouette_depth(part, T, K, w, h)) | visib
            cv2.imwrite(str(out / "mask" / f"{im:06d}_{k:06d}.png"), full.astype(np.uint8) * 255)
            cv2.imwrite(str(out / "mask_visib" / f"{im:06d}_{k:06d}.png"), visib.astype(np.uint8) * 255)
            info = bop_gt.gt_info(full, visib, valid)
            infos[im_key].append(info)
            ann = bop_gt.coco_annotation(visib, info, len(annotations) + 1, im, category_id, min_visib)
            if ann is not None:
                annotations.append(ann)
    write_json(out / "scene_gt_info.json", infos)
    coco = {"images": images, "annotations": annotations,
            "categories": [{"id": category_id, "name": "part", "supercategory": "pickalo"}]}
    write_json(out / "scene_gt_coco.json", coco)
    return {"views": len(images), "instances": len(names), "annotations": len(annotations)}


def main(argv: list[str]) -> int:
    job = json.loads(Path(argv[0]).read_text())
    scene_id, out = int(argv[1]), Path(argv[2])
    try:
        summary = render_scene(job, scene_id, out)
        print(f"scene {scene_id}: {summary['views']} views, {summary['instances']} parts, {summary['seconds']} s")
        return 0
    except Exception:
        traceback.print_exc()
        return 1


if __name__ == "__main__":
    finish(main(sys.argv[1:]))
