"""Fixtures the simulated-cell tests share: sample part A's bundle and the sim recipe."""

from __future__ import annotations

import pytest

from sim_helpers import sim_recipe


@pytest.fixture(scope="module")
def part_a(bundle_factory, sample_parts):
    return bundle_factory(sample_parts["part_a"], ["stages=[ingest]"])


@pytest.fixture(scope="module")
def recipe(tmp_path_factory):
    """The `sim` recipe with a private cache of convex decompositions."""
    return sim_recipe(tmp_path_factory.mktemp("simcache"))
