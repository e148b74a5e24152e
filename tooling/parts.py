"""Three parametric sample parts like the paper's test objects, as STL in millimetres.

A: a cuboid plate with four through holes (square part); B: a flanged bushing
(cylindrical part); C: an L-bracket with holes and a stiffening rib (complex part).
Built with manifold3d booleans, so each is a closed manifold solid by construction.
"""

from __future__ import annotations

from pathlib import Path

import manifold3d as mf
import numpy as np
import trimesh

from pickalo.runtime.geometry import rotation_about
from pickalo.runtime.symmetry import ContinuousAxis, SymmetryGroup

SEGMENTS = 64


def _cyl(h: float, r: float, center: bool = True) -> mf.Manifold:
    return mf.Manifold.cylinder(h, r, r, SEGMENTS, center)


def part_a() -> mf.Manifold:
    """50 x 30 x 15 mm block with four 6 mm through holes: symmetry group of order 4."""
    body = mf.Manifold.cube([50.0, 30.0, 15.0], True)
    holes = [_cyl(20.0, 3.0).translate([x, y, 0.0]) for x in (-16.0, 16.0) for y in (-8.0, 8.0)]
    return body - mf.Manifold.batch_boolean(holes, mf.OpType.Add)


def part_b() -> mf.Manifold:
    """Flanged bushing: 24 mm body x 40 mm, 36 mm x 5 mm flange, 14 mm bore; axial symmetry."""
    body = _cyl(40.0, 12.0, center=False)
    flange = _cyl(5.0, 18.0, center=False)
    bore = _cyl(50.0, 7.0).translate([0.0, 0.0, 20.0])
    return (body + flange) - bore


def part_c() -> mf.Manifold:
    """L-bracket 60 x 40 x 40 mm, 6 mm thick, two holes per leg and a triangular rib."""
    base = mf.Manifold.cube([60.0, 40.0, 6.0])
    wall = mf.Manifold.cube([6.0, 40.0, 40.0])
    rib = mf.Manifold.extrude(mf.CrossSection([[[6.0, 6.0], [30.0, 6.0], [6.0, 30.0]]]), 4.0)
    rib = rib.rotate([90.0, 0.0, 0.0]).translate([0.0, 22.0, 0.0])
    holes = [_cyl(20.0, 3.5).translate([x, y, 3.0]) for x, y in ((25.0, 10.0), (48.0, 30.0))]
    holes += [_cyl(20.0, 3.5).rotate([0.0, 90.0, 0.0]).translate([3.0, y, z]) for y, z in ((10.0, 28.0), (30.0, 20.0))]
    return (base + wall + rib) - mf.Manifold.batch_boolean(holes, mf.OpType.Add)


SAMPLES = {"part_a": part_a, "part_b": part_b, "part_c": part_c}

# The sample parts' proper symmetry groups, known by construction (tooling/parts.py):
# A is a centred plate with holes at (+-16, +-8): the three 180-degree turns; B is a bushing
# turned about z through the origin, flange at one end: the continuous z axis; C has none.
SAMPLE_SYMMETRIES = {
    "part_a": SymmetryGroup(tuple(rotation_about(a, np.pi) for a in ((1, 0, 0), (0, 1, 0), (0, 0, 1)))),
    "part_b": SymmetryGroup((), (ContinuousAxis((0.0, 0.0, 1.0), (0.0, 0.0, 0.0)),)),
    "part_c": SymmetryGroup(),
}


def to_trimesh(solid: mf.Manifold) -> trimesh.Trimesh:
    m = solid.to_mesh()
    return trimesh.Trimesh(np.asarray(m.vert_properties)[:, :3], np.asarray(m.tri_verts), process=True)


def write_sample_parts(out: Path) -> dict[str, Path]:
    """Write the three sample STLs (millimetres) into `out`; existing files are kept."""
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, build in SAMPLES.items():
        p = out / f"{name}.stl"
        if not p.is_file():
            tmp = p.with_suffix(".stl.tmp")
            to_trimesh(build()).export(tmp, file_type="stl")
            tmp.replace(p)
        paths[name] = p
    return paths
