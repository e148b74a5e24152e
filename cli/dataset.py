"""`pickalo dataset generate out=DIR [MESH|BUNDLE ...] [scenes=N] [views=V] [key=value ...]`.

Writes a small dataset in the XYZ-IBD layout (recipes/generate.yaml). Objects are mesh files
(in `units`, default mm) or bundle directories (their mesh and, where built, their symmetry);
with none given, the three sample parts with their symmetry groups by construction.
"""

from __future__ import annotations

import time
from pathlib import Path

import trimesh
from rich.console import Console
from rich.progress import track

from pickalo.datasets.bop import BopDataset
from pickalo.datasets.generate import Part, generate_from_config
from pickalo.runtime.bundle import MANIFEST, load_bundle
from pickalo.runtime.config import compose
from pickalo.runtime.errors import InputError
from pickalo.runtime.symmetry import SymmetryGroup
from pickalo.tooling.parts import SAMPLE_SYMMETRIES, write_sample_parts

USAGE = "usage: pickalo dataset generate out=DIR [MESH|BUNDLE ...] [scenes=N] [views=V] [key=value ...]"

def _load(path: Path, units: str) -> tuple[trimesh.Trimesh, SymmetryGroup]:
    if (path / MANIFEST).is_file():
        b = load_bundle(path)
        return b.mesh, b.symmetry if b.has("symmetry.json") else SymmetryGroup()
    if not path.is_file():
        raise InputError(f"{path}: neither a mesh file nor a bundle directory")
    scale = {"mm": 1e-3, "m": 1.0}.get(units)
    if scale is None:
        raise InputError(f"units={units!r}: use mm or m")
    mesh = trimesh.load(path, force="mesh")
    mesh.apply_scale(scale)
    return mesh, SymmetryGroup()


def main(args: list[str]) -> int:
    if not args or args[0] != "generate":
        raise InputError(USAGE)
    paths = [Path(a) for a in args[1:] if "=" not in a]
    cfg = compose("generate", [a for a in args[1:] if "=" in a])
    if not cfg.out:
        raise InputError(f"out=DIR is required; {USAGE}")
    if paths:
        loaded = [_load(p, cfg.units) for p in paths]
    else:
        samples = write_sample_parts(Path("work/parts"))
        loaded = [(_load(p, "mm")[0], SAMPLE_SYMMETRIES[name]) for name, p in samples.items()]
    ids = list(cfg.obj_ids) if cfg.obj_ids else list(cfg.dataset.obj_ids)[: len(loaded)]
    if len(ids) != len(loaded):
        raise InputError(f"obj_ids={ids} gives {len(ids)} ids for {len(loaded)} objects")
    parts = [Part(int(i), mesh, sym) for i, (mesh, sym) in zip(ids, loaded)]
    console = Console(highlight=False)
    t0 = time.perf_counter()

    def progress(items, total, what):
        return track(items, total=total, description=f"rendering {what}", console=console)

    out = generate_from_config(cfg, parts, progress)
    ds = BopDataset(out, cfg.split, cfg.sensors[0])
    n_gt = sum(len(ds.scene(s).gt.get(i, [])) for s, i in ds.images())
    console.print(
        f"{out}: split {cfg.split}, sensors {list(cfg.sensors)}, {len(ds.scene_ids)} scenes x {cfg.views} views, "
        f"{n_gt} GT instances per sensor, objects {ids}; {time.perf_counter() - t0:.1f} s"
    )
    return 0
