"""Fixtures of the dataset tests: the sample parts as dataset objects, a generated dataset."""

from __future__ import annotations

import pytest
import trimesh

from pickalo.tooling.parts import SAMPLE_SYMMETRIES
from pickalo.datasets.bop import BopDataset
from pickalo.datasets.generate import Part, generate_from_config
from pickalo.datasets.metrics import Params
from pickalo.runtime.config import compose

OBJ_IDS = {"part_a": 1, "part_b": 2, "part_c": 4}  # XYZ-IBD's first ids: not contiguous


@pytest.fixture(scope="session")
def parts(sample_parts) -> dict[str, Part]:
    out = {}
    for name, path in sample_parts.items():
        mesh = trimesh.load(path, force="mesh")
        mesh.apply_scale(0.001)
        out[name] = Part(OBJ_IDS[name], mesh, SAMPLE_SYMMETRIES[name])
    return out


@pytest.fixture(scope="session")
def generated(tmp_path_factory, parts):
    """2 val scenes x 2 views x 3 sensors at 1/5 resolution, and 1 train_pbr scene."""
    out = tmp_path_factory.mktemp("xyzibd") / "xyzibd"
    cfg = compose("generate", [f"out={out}", "scale=0.2", "scenes=2", "views=2", "pbr_scenes=1", "scene.instances=6"])
    generate_from_config(cfg, list(parts.values()))
    return out, cfg


@pytest.fixture(scope="session")
def val(generated) -> BopDataset:
    return BopDataset(generated[0], "val", "xyz")


@pytest.fixture(scope="session")
def params() -> Params:
    return Params.from_config(compose("metrics/bop").metrics)
