"""The simulated bin: parts dropped come to rest inside it, apart, and the same seed repeats it."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from pickalo.runtime.geometry import apply, axis_angle, transform
from pickalo.runtime.sim.cell import SimCell
from pickalo.runtime.sim.hulls import decompose


@pytest.fixture(scope="module")
def cell50(recipe, part_a):
    cell = SimCell(recipe, part_a, seed=11, parts=50)
    yield cell
    cell.close()


def test_fifty_parts_rest_inside_the_bin(cell50, part_a):
    w = cell50.world
    assert len(w.parts) == 50 and w.at_rest()
    # Every vertex of every part lies inside the bin's inner volume (2 mm slack for contact).
    verts = part_a.mesh.vertices
    for pid, T in w.part_poses().items():
        assert w.bin.contains(apply(T, verts), tol=0.002).all(), f"part {pid} pokes out of the bin"
    # At rest for real: woken up and simulated for half a second, nothing moves much.
    before = w.part_poses()
    for pid in list(w.parts):
        w._wake(pid)
    w.step(120)
    after = w.part_poses()
    moved = np.sort([np.linalg.norm(after[p][:3, 3] - before[p][:3, 3]) for p in before])
    # A woken part perched on an edge may slip a little further (two of fifty, 7 and 12 mm, on an AMD EPYC host, whose
    # float rounding settles the same drop differently); the heap as a whole does not move.
    assert moved[-3] < 0.005 and moved[-1] < 0.02 and np.median(moved) < 0.001, f"parts still moving: {moved[-3:]} m"


def test_no_two_parts_interpenetrate(cell50):
    w, c = cell50.world, cell50.world.client
    bodies = list(w.parts.values())
    deepest = 0.0
    for i, a in enumerate(bodies):
        for b in bodies[i + 1:] + list(w.static):
            for cp in pb.getClosestPoints(a, b, 0.0, physicsClientId=c):
                deepest = min(deepest, cp[8])
    assert deepest > -0.002, f"interpenetration of {-deepest * 1000:.1f} mm"


def test_same_seed_same_bin_other_seed_other_bin(recipe, part_a):
    a, b = SimCell(recipe, part_a, seed=5, parts=20), SimCell(recipe, part_a, seed=5, parts=20)
    try:
        pa, pb_ = a.world.part_poses(), b.world.part_poses()
        assert pa.keys() == pb_.keys()
        assert all(np.allclose(pa[k], pb_[k], atol=1e-9) for k in pa)
        b.reset(seed=6, parts=20)
        pc = b.world.part_poses()
        assert max(np.linalg.norm(pa[k][:3, 3] - pc[k][:3, 3]) for k in pa) > 0.01
        b.reset(seed=5, parts=20)  # a reset rebuilds from scratch: the same bin again
        assert all(np.allclose(pa[k], b.world.part_poses()[k], atol=1e-9) for k in pa)
    finally:
        a.close()
        b.close()


def test_convex_decomposition_is_computed_once_and_covers_the_part(recipe, part_a, tmp_path):
    import trimesh

    hulls, visual = decompose(part_a.mesh, recipe.cell.decomposition, tmp_path)
    stamp = hulls.stat().st_mtime_ns
    again, _ = decompose(part_a.mesh, recipe.cell.decomposition, tmp_path)
    assert again == hulls and hulls.stat().st_mtime_ns == stamp  # cached, not recomputed
    pieces = [np.array([[float(x) for x in ln.split()[1:]] for ln in block.splitlines() if ln.startswith("v ")])
              for block in hulls.read_text().split("o hull")[1:]]
    assert len(pieces) >= 2  # a plate with holes is not one convex hull
    volume = sum(trimesh.convex.convex_hull(v).volume for v in pieces)
    assert part_a.mesh.volume <= volume * 1.02 and volume < 1.3 * part_a.mesh.volume
    assert np.allclose(trimesh.load(visual, process=False).bounds, part_a.mesh.bounds, atol=1e-6)


def test_a_part_outside_the_bin_leaves_it(recipe, part_a):
    cell = SimCell(recipe, part_a, seed=1, parts=3)
    try:
        w = cell.world
        tray = np.array([*recipe.cell.place.center, recipe.cell.table.top_z + recipe.cell.place.height + 0.05])
        w.place(2, transform(t=tray))
        w.step(60)
        assert sorted(w.parts) == [1, 3] and w.removed == [2]
    finally:
        cell.close()


@pytest.mark.slow
def test_default_fill_fills_most_of_the_bin(recipe, part_a):
    cell = SimCell(recipe, part_a)
    try:
        w = cell.world
        assert len(w.parts) == w.auto_count() > 200  # small parts: a few hundred, like the paper's bins
        tops = np.array([apply(T, part_a.mesh.vertices)[:, 2].max() for T in w.part_poses().values()])
        height = (np.percentile(tops, 95) - w.bin.T_world_bin[2, 3]) / w.bin.inner[2]
        assert 0.5 < height < 0.95, f"heap fills {height:.2f} of the bin's height"
    finally:
        cell.close()


def test_the_physical_part_is_where_its_pose_says(recipe, bundle_factory, sample_parts):
    """Part B's centre of mass lies 17 mm up its axis from its frame's origin: the hulls pybullet
    simulates must still sit where part_pose() (and so the camera, the oracle, the truth) puts the mesh."""
    part_b = bundle_factory(sample_parts["part_b"], ["stages=[ingest]"])
    assert np.linalg.norm(part_b.mesh.center_mass) > 0.01
    cell = SimCell(recipe, part_b, seed=3, parts=6)
    try:
        w = cell.world
        verts = part_b.mesh.vertices
        floor = w.bin.T_world_bin[2, 3]
        lowest = min(apply(T, verts)[:, 2].min() for T in w.part_poses().values())
        assert abs(lowest - floor) < 0.002, f"the lowest part's mesh is {1e3 * (lowest - floor):.1f} mm off the bin floor"
        # Lifted clear of the heap, tilted: rays down and up onto the drawn mesh's extremes hit the physical part there.
        T = transform(axis_angle((1, 0, 0), 2.0), (*recipe.cell.place.center, 0.3))
        w.place(1, T)
        v = apply(T, verts)
        for sign, extreme in ((1, v[:, 2].max()), (-1, v[:, 2].min())):
            at = v[np.abs(v[:, 2] - extreme) < 1e-3]
            p = at.mean(axis=0)
            p = p + 1e-3 * (v.mean(axis=0) - p) * [1, 1, 0]  # a hair inside the outline
            hit = pb.rayTest([p[0], p[1], p[2] + sign * 0.05], [p[0], p[1], p[2] - sign * 0.05], physicsClientId=w.client)[0]
            assert hit[0] == w.parts[1], f"the ray onto the drawn part hit body {hit[0]}"
            assert abs(hit[3][2] - p[2]) < 0.002, f"the physical part's surface is {1e3 * (hit[3][2] - p[2]):.1f} mm off"
    finally:
        cell.close()
