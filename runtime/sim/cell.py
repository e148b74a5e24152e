"""`SimCell`: the simulated cell assembled from the recipes, for one bundle's part.

It holds the world (physics), and the three devices the pick loop talks to through the
protocols of pickalo.runtime.cell: `camera`, `robot`, `gripper`. Ground truth (part poses,
clean depth, masks, camera pose) comes from `truth()`, for tests and evaluation only.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pickalo.runtime.bundle import Bundle
from pickalo.runtime.cell import pose_from_recipe
from pickalo.runtime.gripper import Gripper
from pickalo.runtime.sim.camera import SimCamera, Truth
from pickalo.runtime.sim.gripper import SimGripper
from pickalo.runtime.sim.robot import SimRobot, cell_urdf, write_cell_urdf
from pickalo.runtime.sim.world import World


class SimCell:
    """World + camera + robot + gripper. `cfg` has the sections cell, camera, robot, gripper."""

    def __init__(self, cfg: Any, bundle: Bundle, seed: int | None = None, parts: int | None = None) -> None:
        self.cfg = cfg
        self.bundle = bundle
        cache = Path(cfg.cell.cache_dir)
        self.gripper_model = Gripper.from_recipe(cfg.gripper)
        T_flange_cam = pose_from_recipe(cfg.robot.T_flange_cam)
        urdf = write_cell_urdf(cell_urdf(self.gripper_model, T_flange_cam, cfg.camera.body), cache)
        self.world = World(cfg.cell, bundle.mesh, float(bundle.part["mass"]), urdf, cache)
        try:
            self.robot = SimRobot(self.world, cfg.robot, cfg.cell)
            self.gripper = SimGripper(self.world, self.robot, self.gripper_model, cfg.cell.gripper)
            self.camera = SimCamera(self.world, self.robot, cfg.camera, T_flange_cam, cfg.cell)
            self.reset(seed, parts)
        except BaseException:  # a refused recipe (or Ctrl-C while filling the bin) leaves no simulation open
            self.world.close()
            raise

    def reset(self, seed: int | None = None, parts: int | None = None) -> None:
        """A new bin (the recipe's seed first, then the next seed each time, unless given)."""
        self.world.reset(seed, parts)

    def truth(self) -> Truth:
        """Ground truth of the last captured frame (tests and evaluation only)."""
        return self.camera.truth()

    def close(self) -> None:
        self.world.close()
