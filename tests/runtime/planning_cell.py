"""The planning tests' (and the planning benchmark's) cell: the sim cell recipe's table, bin
and tray, the UR5e recipe, the gripper, and a part whose grasps the helper constructs.

The part is a 36 mm x 45 mm cylinder (z its axis, symmetric about it), so every number is
known: each grasp closes across the diameter (width 36 mm), either from the top face along
-z or from the side toward the axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from omegaconf import OmegaConf

from pickalo.runtime.collision import CollisionWorld, cell_geometry, octree
from pickalo.runtime.config import RECIPES
from pickalo.runtime.geometry import apply, axis_angle, transform
from pickalo.runtime.grasp_planning import Candidates, GraspPlanner
from pickalo.runtime.gripper import Gripper
from pickalo.runtime.kinematics import Kinematics
from pickalo.runtime.scene import Scene, Target
from pickalo.runtime.symmetry import ContinuousAxis, SymmetryGroup

RADIUS, LENGTH = 0.018, 0.045
CYLINDER = SymmetryGroup((), (ContinuousAxis((0.0, 0.0, 1.0), (0.0, 0.0, 0.0)),))


def recipes():
    """(planning, robot, cell) recipe sections as DictConfigs."""
    return (OmegaConf.load(RECIPES / "planning" / "default.yaml"), OmegaConf.load(RECIPES / "robot" / "ur5e.yaml"),
            OmegaConf.load(RECIPES / "cell" / "sim.yaml"))


def part_mesh() -> trimesh.Trimesh:
    return trimesh.creation.cylinder(RADIUS, LENGTH, sections=24)


def cylinder_grasps(n_yaw: int = 12) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T_obj_tcp (N,4,4), width (N,), ids (N,)): even rows from the top (TCP 12 mm below the
    top face, approach -z), odd rows from the side (TCP at the centre, approach toward the axis)."""
    Ts = []
    for k in range(n_yaw):
        a = 2 * np.pi * k / n_yaw
        Ts.append(transform(axis_angle([0, 0, 1], a) @ np.diag([1.0, -1.0, -1.0]), (0.0, 0.0, LENGTH / 2 - 0.012)))
        d = np.array([np.cos(a), np.sin(a), 0.0])  # approach, toward the axis
        x = np.array([-np.sin(a), np.cos(a), 0.0])  # closing, tangent
        Ts.append(transform(np.column_stack([x, np.cross(d, x), d])))
    T = np.stack(Ts)
    return T, np.full(len(T), 2 * RADIUS), np.array([f"g{i:03d}" for i in range(len(T))])


@dataclass
class Cell:
    planning: object
    robot: object
    gripper: Gripper
    kin: Kinematics
    world: CollisionWorld
    planner: GraspPlanner
    static: list
    T_world_bin: np.ndarray
    home: np.ndarray


def make_cell(planning=None, grasps=None, symmetry: SymmetryGroup = CYLINDER, depth=None) -> Cell:
    """Everything planning needs, built from the recipes (planning may be an edited copy); `depth`: the
    grasps' depth offsets (GraspDB.depth; default all equal)."""
    default, robot, cell = recipes()
    planning = default if planning is None else planning
    gripper = Gripper.load("robotiq_2f85")
    kin = Kinematics.from_recipes(robot, gripper, planning)
    home = np.array(robot.home, dtype=float)
    mesh = part_mesh()
    world = CollisionWorld.from_recipe(kin, gripper, (mesh.vertices, mesh.faces), planning.grasp, home)
    static, T_world_bin, rim_z = cell_geometry(cell)
    T, w, ids = cylinder_grasps() if grasps is None else grasps
    cand = Candidates.build(T, w, ids, np.zeros(len(ids)) if depth is None else depth, symmetry, np.deg2rad(planning.ranking.symmetry_step_deg))
    planner = GraspPlanner(kin, world, gripper, cand, np.zeros(3), T_world_bin, rim_z, GraspPlanner.place_pose(planning), planning,
                           np.array(robot.speed, dtype=float), np.array(robot.acceleration, dtype=float), part_mesh=mesh)
    return Cell(planning, robot, gripper, kin, world, planner, static, T_world_bin, home)


def pile(n: int, T_world_bin: np.ndarray, seed: int = 0, inner=(0.55, 0.35)) -> np.ndarray:
    """(n, 4, 4) non-overlapping part poses in the bin (its frame's x: the long side), lying
    or standing, in layers of 14."""
    rng = np.random.default_rng(seed)
    poses, centres = [], []
    tries = 0
    while len(poses) < n and tries < 20000:
        tries += 1
        standing = rng.random() < 0.3
        x = rng.uniform(-inner[0] / 2 + 0.03, inner[0] / 2 - 0.03)
        y = rng.uniform(-inner[1] / 2 + 0.03, inner[1] / 2 - 0.03)
        layer = len(poses) // 14
        yaw = axis_angle([0, 0, 1], rng.uniform(0, 2 * np.pi))
        R, z = (yaw, LENGTH / 2) if standing else (yaw @ axis_angle([1, 0, 0], np.pi / 2), RADIUS)
        c = np.array([x, y, z + layer * 0.04])
        if any(np.linalg.norm(c - o) < 1.5 * LENGTH for o in centres):
            continue
        poses.append(T_world_bin @ transform(R, c))
        centres.append(c)
    return np.stack(poses)


def surface_points(poses: np.ndarray, per_part: int = 400) -> np.ndarray:
    """World points on the surfaces of parts at `poses` (what depth sees of undetected parts)."""
    mesh = part_mesh()
    return np.concatenate([apply(T, trimesh.sample.sample_surface(mesh, per_part, seed=k)[0]) for k, T in enumerate(poses)])


def scene(poses, confidence=None, static=(), voxel_points=None, voxel_size: float = 0.005, ids=None) -> Scene:
    """A runtime.scene.Scene of parts at `poses` (track ids 0.. unless given) and occupied voxels."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    conf = np.ones(len(poses)) if confidence is None else np.asarray(confidence, dtype=np.float64)
    ids = range(len(poses)) if ids is None else ids
    targets = [Target(int(i), T, float(c)) for i, T, c in zip(ids, poses, conf)]
    if voxel_points is None or len(voxel_points) == 0:
        return Scene(targets, list(static), np.zeros((0, 3)), voxel_size, None)
    pts = np.asarray(voxel_points, dtype=np.float64)
    return Scene(targets, list(static), pts, voxel_size, octree(pts, voxel_size))
