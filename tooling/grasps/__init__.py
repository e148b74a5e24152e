"""Grasps stage: an antipodal grasp database for the parallel-jaw gripper of the recipe.

After Kleeberger et al. 2021, as the paper's "Generation of Grasp Candidates":
1. sample N surface points; from each cast a ray (embree) into the part along the inverted
   normal; each point where it leaves the part (the first, and past a bore the next ones)
   is an opposite contact. Keep the pair if the normals lie in the friction cone
   (half-angle atan mu) of the closing line and the width fits the stroke with a margin;
2. closing axis x along the contacts' line; approach z orthogonal to it at several angles
   about it, kept where it points from outside toward the part's centre (the gripper comes
   from the outside); TCP at the contacts' midpoint + depth offset along z;
3. collision check (coal) of the pads, fingers (opened to width + 2 clearance), body and
   the straight approach corridor against the part's BVH;
4. quality in [0, 1]: friction-cone margin, pad contact coverage (rays from the pad faces)
   and the grasp axis' distance from the centre of mass, weighted by the recipe;
5. greedy SE(3) non-maximum suppression, where two grasps are the same if any pair of
   their instances under the part's symmetry group and the gripper's half-turn is closer
   than the thresholds; one canonical representative per class is stored;
6. curation rules (`curation.py`), then descending score order; inspection (`views.py`).

The package's files and the runtime gripper / grasp modules make the stage's code version
(its cache key).
"""

from __future__ import annotations

import numpy as np
import trimesh

from pickalo.runtime.config import to_plain
from pickalo.runtime.errors import StageError
from pickalo.runtime.files import read_json, write_json
from pickalo.runtime.gripper import Gripper
from pickalo.runtime.symmetry import SymmetryGroup
from pickalo.tooling.grasps import curation, views
from pickalo.tooling.grasps.generate import generate_grasps
from pickalo.tooling.stage import StageContext

NEEDS = ("ingest", "symmetry")
CONFIG = ("grasps", "gripper", "seed")
CODE = ("pickalo.runtime.gripper", "pickalo.runtime.grasps")


def run(ctx: StageContext) -> None:
    g = ctx.cfg.grasps
    mesh = trimesh.load_mesh(ctx.input("ingest", "bundle/mesh.ply"), process=False)
    group = SymmetryGroup.from_models_info(read_json(ctx.input("symmetry", "bundle/symmetry.json")))
    gripper = Gripper.from_recipe(ctx.cfg.gripper)
    db, stats = generate_grasps(mesh, group, gripper, g, int(ctx.cfg.seed), lambda it, n, what: ctx.track(it, n, what))
    np.savez_compressed(ctx.out / "grasps_uncurated.npz", **db.arrays())
    rules = curation.parse(g.curation)
    keep, report = curation.apply(db, rules, group, np.deg2rad(float(g.symmetry_step_deg)))
    for line in curation.describe(report):
        ctx.log(f"    {line}")
    curated = db.take(keep).sorted()
    if len(curated) == 0:
        raise StageError(f"the curation rules removed all {len(db)} grasps; loosen recipes/grasps/curation (grasps/curation)")
    ctx.log(
        f"    {stats['samples']} samples -> {stats['fit_stroke']} antipodal pairs in the stroke -> {stats['candidates']} "
        f"candidates -> {stats['collision_free']} collision-free -> {stats['after_nms']} after NMS -> {stats['strong']} scoring at least min_score -> {len(curated)} curated"
    )
    out = ctx.bundle_dir
    np.savez_compressed(out / "grasps.npz", **curated.arrays())
    (out / "grasps_curation.yaml").write_text(curation.to_yaml(g.curation))
    write_json(out / "grasps.json", {
        "gripper": to_plain(ctx.cfg.gripper),
        "frame": "TCP: z approach (gripper -> part), x closing axis (contact 0 at -x, 1 at +x), origin between the pads",
        "symmetry": {"canonical": not group.is_trivial, "order": None if group.continuous else int(group.order),
                     "continuous_axes": len(group.continuous)},
        "counts": {**stats, "curated": len(curated)},
        "curation": report,
    })
    views.write_inspection(out / "inspection", mesh, curated, gripper, group, g)

