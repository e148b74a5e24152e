"""The physical world of the simulated cell: table, eurobox, place tray, robot and parts.

pybullet in DIRECT mode (no GUI, no OpenGL). `reset(seed)` rebuilds the whole simulation
from scratch and fills the bin by dropping the part in layers and simulating until every
part is at rest, so the same seed gives the same bin. The world owns the simulated clock:
every physics step advances it, and the robot's and gripper's motions are physics steps.

Part collision shapes are a convex decomposition (hulls.py) of the bundle's mesh; their
rendering uses the mesh itself. Part ids are 1..N in drop order; `part_poses()` gives
T_world_obj in the bundle's CAD frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as pb

from pickalo.runtime.errors import ConfigError
from pickalo.runtime.geometry import F64, axis_angle, inverse, matrix_from_quat, quat_from_matrix, random_rotation, transform
from pickalo.runtime.sim.hulls import decompose


# Collision groups: awake parts touch everything; frozen parts and the static cell only
# touch awake parts and the robot (a frozen pair costs nothing); the robot touches all.
AWAKE, STILL, ROBOT = 1, 2, 4
EVERYTHING = AWAKE | STILL | ROBOT


def pose_of(position, orientation_xyzw) -> F64:
    """4x4 pose from pybullet's position and (x, y, z, w) quaternion."""
    x, y, z, w = orientation_xyzw
    return transform(matrix_from_quat((w, x, y, z)), position)


def pb_pose(T: F64) -> tuple[list[float], list[float]]:
    """pybullet's (position, (x, y, z, w) quaternion) of a 4x4 pose."""
    w, x, y, z = quat_from_matrix(T[:3, :3])
    return list(map(float, T[:3, 3])), [float(x), float(y), float(z), float(w)]


@dataclass(frozen=True)
class BinGeometry:
    """The eurobox: bin frame at the inner floor centre, x along the long side, z up."""

    T_world_bin: F64
    inner: tuple[float, float, float]  # inner length, width, height (m)
    wall: float
    floor: float

    def contains(self, points_world: F64, tol: float = 0.0) -> np.ndarray:
        """Which world points lie inside the bin's inner volume (up to the rim), with `tol` slack."""
        p = (np.asarray(points_world) - self.T_world_bin[:3, 3]) @ self.T_world_bin[:3, :3]
        lx, ly, h = self.inner
        return (np.abs(p[:, 0]) <= lx / 2 + tol) & (np.abs(p[:, 1]) <= ly / 2 + tol) & (p[:, 2] >= -tol) & (p[:, 2] <= h + tol)


class World:
    """One pybullet simulation of the cell. `cfg` is the cell recipe (recipes/cell/sim.yaml)."""

    def __init__(self, cfg: Any, mesh, mass: float, robot_urdf: Path | None = None, cache_dir: Path | None = None) -> None:
        if not float(cfg.physics.wake_force) >= 0:
            raise ConfigError(f"cell recipe physics.wake_force is a force (N) >= 0, got {cfg.physics.wake_force}")
        self.cfg = cfg
        self.mesh = mesh
        self.mass = float(mass)
        self.robot_urdf = robot_urdf
        self.hulls, self.visual = decompose(mesh, cfg.decomposition, Path(cache_dir or cfg.cache_dir))
        self.T_obj_com = transform(t=np.asarray(mesh.center_mass if mesh.is_volume else mesh.centroid))
        self.T_com_obj = inverse(self.T_obj_com)
        self.diameter = float(np.linalg.norm(mesh.extents))
        self.client = pb.connect(pb.DIRECT)
        self.dt = float(cfg.physics.timestep)
        self.time = 0.0
        self.seed: int | None = None  # of the current bin
        self.hooks: list[Callable[[], None]] = []  # called after every physics step
        self.on_build: list[Callable[[], None]] = []  # called after a reset built the cell, before the drop
        b = cfg.bin
        yaw = float(b.yaw)
        T = transform(axis_angle((0, 0, 1), yaw), (*b.center, float(cfg.table.top_z) + float(b.floor)))
        o = [float(v) for v in b.outer]
        self.bin = BinGeometry(T, (o[0] - 2 * b.wall, o[1] - 2 * b.wall, o[2] - b.floor), float(b.wall), float(b.floor))
        self._tray = np.asarray(cfg.place.center, dtype=np.float64), np.asarray(cfg.place.size, dtype=np.float64) / 2
        self.parts: dict[int, int] = {}  # part id -> body id
        self._awake: dict[int, float] = {}
        self._pid: dict[int, int] = {}
        self._steps = 0
        self.landed: dict[int, str] = {}  # part id that left the bin -> "tray" | "table": where it was falling to
        self.static: dict[int, str] = {}  # body id -> "table" | "bin" | "place"
        self.robot: int | None = None

    # -- building -----------------------------------------------------------------------
    def close(self) -> None:
        """Disconnect (once: pybullet reuses client ids, so a second disconnect could end another world)."""
        if self.client is not None:
            pb.disconnect(self.client)
            self.client = None

    def __del__(self) -> None:  # pragma: no cover - interpreter shutdown order varies
        try:
            self.close()
        except Exception:
            pass

    def reset(self, seed: int | None = None, parts: int | None = None) -> None:
        """A new bin: rebuild the simulation, drop `parts` parts (recipe default) and settle.

        Without a seed: the recipe's seed the first time, then the next seed each time.
        """
        if seed is None:
            seed = int(self.cfg.seed) if self.seed is None else self.seed + 1
        self.seed = int(seed)
        c = self.client
        pb.resetSimulation(physicsClientId=c)
        pb.setGravity(0, 0, -float(self.cfg.physics.gravity), physicsClientId=c)
        pb.setPhysicsEngineParameter(fixedTimeStep=self.dt, numSolverIterations=int(self.cfg.physics.solver_iterations),
                                     deterministicOverlappingPairs=1, physicsClientId=c)
        self.time = 0.0
        self.parts, self.static, self.landed = {}, {}, {}
        self._awake: dict[int, float] = {}  # awake part id -> clock time it last moved
        self._pid: dict[int, int] = {}  # body id -> part id
        self._steps = 0
        self.boxes: list[tuple[str, list[float], F64]] = []  # static boxes (name, size, T_world_box), for rendering
        self._build_static()
        self.robot = None
        if self.robot_urdf is not None:
            self.robot = pb.loadURDF(str(self.robot_urdf), useFixedBase=True, physicsClientId=c)
            for link in range(-1, pb.getNumJoints(self.robot, physicsClientId=c)):
                pb.setCollisionFilterGroupMask(self.robot, link, ROBOT, EVERYTHING, physicsClientId=c)
        for build in self.on_build:
            build()
        n = self.auto_count() if parts is None and self.cfg.parts is None else int(parts if parts is not None else self.cfg.parts)
        if n < 0:
            raise ConfigError(f"parts={n}: the number of parts must be >= 0")
        self._drop(n, np.random.default_rng(self.seed))

    def auto_count(self) -> int:
        """Parts that fill the bin to `fill_height` of its inner height at the recipe's packing."""
        lx, ly, h = self.bin.inner
        n = float(self.cfg.packing) * lx * ly * h * float(self.cfg.fill_height) / float(self.mesh.volume)
        return int(max(1, min(int(self.cfg.max_parts), round(n))))

    def _box(self, name: str, half: list[float], T: F64, color, friction: float, restitution: float = 0.0) -> int:
        c = self.client
        self.boxes.append((name, [2 * float(h) for h in half], T))
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=list(color), physicsClientId=c)
        pos, orn = pb_pose(T)
        body = pb.createMultiBody(0, col, vis, pos, orn, physicsClientId=c)
        pb.changeDynamics(body, -1, lateralFriction=friction, restitution=restitution, physicsClientId=c)
        pb.setCollisionFilterGroupMask(body, -1, STILL, AWAKE | ROBOT, physicsClientId=c)
        self.static[body] = name
        return body

    def _build_static(self) -> None:
        cfg = self.cfg
        t = cfg.table
        top = float(t.top_z)
        self._box("table", [t.size[0] / 2, t.size[1] / 2, t.thickness / 2], transform(t=(*t.center, top - t.thickness / 2)),
                  t.color, float(t.friction))
        b, (lx, ly, h) = cfg.bin, self.bin.inner
        w, fl = self.bin.wall, self.bin.floor
        Tb = self.bin.T_world_bin
        pieces = [  # (half extents, centre) in the bin frame
            ([lx / 2 + w, ly / 2 + w, fl / 2], (0, 0, -fl / 2)),
            ([w / 2, ly / 2 + w, h / 2], (lx / 2 + w / 2, 0, h / 2)),
            ([w / 2, ly / 2 + w, h / 2], (-lx / 2 - w / 2, 0, h / 2)),
            ([lx / 2, w / 2, h / 2], (0, ly / 2 + w / 2, h / 2)),
            ([lx / 2, w / 2, h / 2], (0, -ly / 2 - w / 2, h / 2)),
        ]
        c = self.client
        self.boxes += [("bin", [2 * v for v in he], Tb @ transform(t=ctr)) for he, ctr in pieces]
        # One body for the bin: a compound of five boxes (floor and walls).
        col = pb.createCollisionShapeArray([pb.GEOM_BOX] * 5, halfExtents=[he for he, _ in pieces],
                                           collisionFramePositions=[list(ctr) for _, ctr in pieces], physicsClientId=c)
        vis = pb.createVisualShapeArray([pb.GEOM_BOX] * 5, halfExtents=[he for he, _ in pieces],
                                        visualFramePositions=[list(ctr) for _, ctr in pieces],
                                        rgbaColors=[list(b.color)] * 5, physicsClientId=c)
        pos, orn = pb_pose(Tb)
        body = pb.createMultiBody(0, col, vis, pos, orn, physicsClientId=c)
        pb.changeDynamics(body, -1, lateralFriction=float(b.friction), restitution=float(b.restitution), physicsClientId=c)
        pb.setCollisionFilterGroupMask(body, -1, STILL, AWAKE | ROBOT, physicsClientId=c)
        self.static[body] = "bin"
        p = cfg.place  # one solid box up to the tray's rim
        ph = float(p.height)
        self._box("place", [float(p.size[0]) / 2, float(p.size[1]) / 2, ph / 2], transform(t=(*p.center, top + ph / 2)), p.color, 0.5)

    def _drop(self, n: int, rng: np.random.Generator) -> None:
        """Drop n parts in layers of a grid over the bin, settling after each batch."""
        cfg, c = self.cfg, self.client
        lx, ly, _ = self.bin.inner
        D = self.diameter
        pitch = float(cfg.drop.spacing) * D
        nx, ny = max(1, int((lx - D) / pitch) + 1), max(1, int((ly - D) / pitch) + 1)
        grid = np.array([((i - (nx - 1) / 2) * pitch, (j - (ny - 1) / 2) * pitch) for i in range(nx) for j in range(ny)])
        # The body's frame is the part's centre of mass (pybullet's inertial frame), so the hulls, given in the
        # object frame, sit at -com in it: the physical part is where part_pose() says (and the camera draws it).
        col = pb.createCollisionShape(pb.GEOM_MESH, fileName=str(self.hulls),
                                      collisionFramePosition=(-self.T_obj_com[:3, 3]).tolist(), physicsClientId=c)
        per_batch = len(grid) * int(cfg.drop.layers_per_batch)
        top = 0.0  # heap top in the bin frame
        while len(self.parts) < n:
            for k in range(min(per_batch, n - len(self.parts))):
                layer, cell = divmod(k, len(grid))
                jitter = rng.uniform(-0.5, 0.5, 2) * (pitch - D)
                z = top + float(cfg.drop.clearance) + D / 2 + layer * pitch
                T_bin_obj = transform(random_rotation(rng), (*(grid[cell] + jitter), z))
                pos, orn = pb_pose(self.bin.T_world_bin @ T_bin_obj @ self.T_obj_com)
                body = pb.createMultiBody(self.mass, col, -1, pos, orn, useMaximalCoordinates=1, physicsClientId=c)
                pb.changeDynamics(body, -1, lateralFriction=float(cfg.part.friction), restitution=float(cfg.part.restitution),
                                  rollingFriction=float(cfg.part.rolling_friction), frictionAnchor=1, physicsClientId=c)
                pid = len(self.parts) + 1
                self.parts[pid] = body
                self._pid[body] = pid
                self._awake[pid] = self.time
            self.settle(float(cfg.physics.settle_time))
            top = self._heap_top()
        self.settle(float(cfg.physics.final_settle_time))

    def _heap_top(self) -> float:
        if not self.parts:
            return 0.0
        tops = [pb.getAABB(b, physicsClientId=self.client)[1][2] for b in self.parts.values()]
        return float(max(tops) - self.bin.T_world_bin[2, 3])

    # -- simulation ---------------------------------------------------------------------
    # Parts at rest are frozen (static, and ignored by other frozen parts and the cell), so a
    # full bin costs what its moving parts cost. Anything moving wakes the frozen parts its
    # neighbourhood touches, the robot wakes the parts near its links, and a part that has
    # been at rest for `freeze_after` seconds, touching no robot link, freezes again:
    # Bullet's own sleeping, but with islands as small as the motion that needs them.
    def _freeze(self, pid: int) -> None:
        body, c = self.parts[pid], self.client
        pb.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        pb.changeDynamics(body, -1, mass=0.0, physicsClientId=c)
        pb.setCollisionFilterGroupMask(body, -1, STILL, AWAKE | ROBOT, physicsClientId=c)
        del self._awake[pid]

    def _wake(self, pid: int) -> None:
        body, c = self.parts[pid], self.client
        pb.changeDynamics(body, -1, mass=self.mass, physicsClientId=c)
        pb.setCollisionFilterGroupMask(body, -1, AWAKE, EVERYTHING, physicsClientId=c)
        pb.changeDynamics(body, -1, activationState=pb.ACTIVATION_STATE_WAKE_UP, physicsClientId=c)
        self._awake[pid] = self.time

    def _wake_overlapping(self, lo, hi, margin: float) -> None:
        hits = pb.getOverlappingObjects(np.subtract(lo, margin).tolist(), np.add(hi, margin).tolist(), physicsClientId=self.client)
        for body, _ in hits or ():
            pid = self._pid.get(body)
            if pid is not None and pid not in self._awake:
                self._wake(pid)

    def _wake_pressed(self, body: int, force: float) -> None:
        """Wake the frozen parts an awake one presses on harder than `force`: a part a finger pushes slowly into
        the heap moves its neighbours, not a wall (frozen, they would hold it, and the finger, immovably)."""
        pushed: dict[int, float] = {}
        for cp in pb.getContactPoints(bodyA=body, physicsClientId=self.client):
            pid = self._pid.get(cp[2])
            if pid is not None and pid not in self._awake:
                pushed[pid] = pushed.get(pid, 0.0) + float(cp[9])
        for pid, f in pushed.items():
            if f > force:
                self._wake(pid)

    def _tick(self) -> None:
        """Wake what motion reaches, remove what left the bin, freeze what has rested long enough."""
        c, ph = self.client, self.cfg.physics
        margin, v_rest, w_rest = float(ph.wake_margin), float(ph.rest_speed), float(ph.rest_spin)
        force, v_wake, frozen_after = float(ph.wake_force), float(ph.wake_speed), float(ph.freeze_after)
        reach = float(ph.tick_steps) * self.dt
        if self.robot is not None:  # parts a robot link comes within the margin of (not just its box)
            for link in range(-1, pb.getNumJoints(self.robot, physicsClientId=c)):
                lo, hi = pb.getAABB(self.robot, link, physicsClientId=c)
                for body, _ in pb.getOverlappingObjects(np.subtract(lo, margin).tolist(), np.add(hi, margin).tolist(), physicsClientId=c) or ():
                    pid = self._pid.get(body)
                    if pid is not None and pid not in self._awake and pb.getClosestPoints(
                            self.robot, body, margin, linkIndexA=link, physicsClientId=c):
                        self._wake(pid)
        for pid in [p for p in self._awake if p not in self.parts]:  # taken out by a caller
            del self._awake[pid]
        self.remove_delivered()
        resting = []
        for pid in list(self._awake):
            body = self.parts[pid]
            self._wake_pressed(body, force)
            lin, ang = pb.getBaseVelocity(body, physicsClientId=c)
            speed = float(np.linalg.norm(lin))
            if speed > v_rest or np.linalg.norm(ang) > w_rest:
                self._awake[pid] = self.time
                if speed > v_wake:  # jiggles do not propagate through the heap
                    self._wake_overlapping(*pb.getAABB(body, physicsClientId=c), margin + speed * reach)
            elif self.time - self._awake[pid] >= frozen_after:
                resting.append(pid)
        # Freeze like Bullet's islands sleep: only parts whose awake neighbours all rest too
        # (a part frozen under a neighbour still settling would hold it up unphysically).
        rest = set(resting)
        for pid in resting:
            touching = {cp[2] for cp in pb.getContactPoints(self.parts[pid], physicsClientId=c)}
            if self.robot in touching:
                continue
            if all(self._pid.get(b) in rest or self._pid.get(b) not in self._awake for b in touching):
                self._freeze(pid)

    def step(self, n: int = 1) -> None:
        every = int(self.cfg.physics.tick_steps)
        for _ in range(n):
            pb.stepSimulation(physicsClientId=self.client)
            self.time += self.dt
            self._steps += 1
            if self._steps % every == 0:
                self._tick()
            for hook in self.hooks:
                hook()

    def awake_count(self) -> int:
        """Parts the physics currently simulates (the others are frozen)."""
        return len(self._awake)

    def at_rest(self) -> bool:
        """Every part frozen: nothing in the bin moves."""
        return not self._awake

    def settle(self, max_time: float) -> float:
        """Step until every part is at rest (frozen) or `max_time` passed; the time taken."""
        t0, every = self.time, int(self.cfg.physics.tick_steps)
        while self.time - t0 < max_time and not self.at_rest():
            self.step(every)
        return self.time - t0

    # -- state --------------------------------------------------------------------------
    def part_pose(self, pid: int) -> F64:
        pos, orn = pb.getBasePositionAndOrientation(self.parts[pid], physicsClientId=self.client)
        return pose_of(pos, orn) @ self.T_com_obj

    def place(self, pid: int, T_world_obj: F64) -> None:
        """Teleport a part (awake, at rest) to a pose: for scripted scenes in tests."""
        if pid not in self._awake:
            self._wake(pid)
        pos, orn = pb_pose(np.asarray(T_world_obj) @ self.T_obj_com)
        pb.resetBasePositionAndOrientation(self.parts[pid], pos, orn, physicsClientId=self.client)
        pb.resetBaseVelocity(self.parts[pid], [0, 0, 0], [0, 0, 0], physicsClientId=self.client)

    def part_poses(self) -> dict[int, F64]:
        """T_world_obj of every part still in the world, by part id."""
        return {pid: self.part_pose(pid) for pid in self.parts}

    def name_of(self, body: int) -> str:
        if body in self.static:
            return self.static[body]
        pid = self._pid.get(body)
        if pid is not None:
            return f"part:{pid}"
        return "robot" if body == self.robot else f"body:{body}"

    def remove(self, pid: int) -> None:
        """Take a part out of the world (as if a hand had picked it)."""
        body = self.parts.pop(pid)
        pb.removeBody(body, physicsClientId=self.client)
        self._pid.pop(body, None)
        self._awake.pop(pid, None)

    def remove_delivered(self) -> list[int]:
        """Remove awake parts that left the bin's footprint, held by nothing (dropped on the
        tray, or on the table: `landed`, by where they are over); their ids."""
        out = []
        tray_c, tray_half = self._tray
        for pid in list(self._awake):
            body = self.parts[pid]
            centre = np.array(pb.getBasePositionAndOrientation(body, physicsClientId=self.client)[0])
            p = (centre - self.bin.T_world_bin[:3, 3]) @ self.bin.T_world_bin[:3, :3]
            lx, ly, _ = self.bin.inner
            inside = abs(p[0]) <= lx / 2 + self.bin.wall and abs(p[1]) <= ly / 2 + self.bin.wall
            if inside or (self.robot is not None and pb.getContactPoints(body, self.robot, physicsClientId=self.client)):
                continue
            self.remove(pid)
            out.append(pid)
            self.landed[pid] = "tray" if np.all(np.abs(centre[:2] - tray_c) <= tray_half) else "table"
        return out

    @property
    def removed(self) -> list[int]:
        """Part ids that left the bin, in that order."""
        return list(self.landed)
