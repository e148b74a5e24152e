"""Grasp database: geometry against ground truth the tests build, an independent re-check,
NMS, symmetry and curation rules."""

from __future__ import annotations

import itertools

import manifold3d
import numpy as np
import pytest
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector  # pure numpy: independent of embree

from pickalo.cli.main import main as cli
from pickalo.runtime.config import compose
from pickalo.runtime.errors import ConfigError, StageError
from pickalo.runtime.geometry import rotation_angle, transform
from pickalo.runtime.grasps import GraspDB, instantiate
from pickalo.runtime.gripper import FLIP, Gripper
from pickalo.runtime.symmetry import ContinuousAxis, SymmetryGroup
from pickalo.tooling.grasps import curation
from pickalo.tooling.grasps.generate import collision_free, generate_grasps

CFG = compose("object", ["grasps.samples=800"])
GRIPPER = Gripper.from_recipe(CFG.gripper)
TRIVIAL = SymmetryGroup()


def cube_group() -> SymmetryGroup:
    """The 24 proper rotations of a cube: signed permutation matrices with det +1."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            R = np.zeros((3, 3))
            R[range(3), perm] = signs
            if np.linalg.det(R) > 0 and not np.allclose(R, np.eye(3)):
                out.append(transform(R))
    assert len(out) == 23
    return SymmetryGroup(tuple(out))


def generate(mesh, group=TRIVIAL, cfg=CFG, seed=0) -> GraspDB:
    return generate_grasps(mesh, group, GRIPPER, cfg.grasps, seed)[0]


@pytest.fixture(scope="module")
def cube() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(0.03, 0.03, 0.03))


@pytest.fixture(scope="module")
def cube_db(cube) -> GraspDB:
    return generate(cube)


@pytest.fixture(scope="module")
def part_c(sample_parts) -> trimesh.Trimesh:
    m = trimesh.load_mesh(sample_parts["part_c"])
    m.apply_scale(1e-3)
    return m


@pytest.fixture(scope="module")
def part_c_db(part_c) -> GraspDB:
    return generate(part_c)


def assert_cube_grasp(T, contacts, normals, width, half=0.015):
    """A grasp on the axis-aligned cube: opposite faces, 30 mm, approach orthogonal."""
    assert abs(width - 2 * half) <= 0.5e-3
    x, z = T[:3, 0], T[:3, 2]
    assert abs(x @ z) < 1e-9 and np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    k = int(np.argmax(np.abs(x)))  # the closing axis is a face normal
    assert abs(x[k]) > 1 - 1e-6
    assert contacts[0, k] == pytest.approx(-np.sign(x[k]) * half, abs=1e-6)  # contact 0 on the -x side
    assert contacts[1, k] == pytest.approx(np.sign(x[k]) * half, abs=1e-6)
    assert np.allclose(normals[0], -x, atol=1e-6) and np.allclose(normals[1], x, atol=1e-6)


def test_cube_every_grasp_is_30mm_on_opposite_faces(cube_db):
    assert len(cube_db) > 20
    for i in range(len(cube_db)):
        assert_cube_grasp(cube_db.T_obj_tcp[i], cube_db.contacts[i], cube_db.normals[i], cube_db.width[i])
    # TCP at the contacts' midpoint moved by the recipe's first depth offset along the approach (a cube's faces leave
    # the fingers room at every offset); descending scores in [0, 1]
    d = float(CFG.grasps.depth_offset[0])
    assert np.allclose(cube_db.T_obj_tcp[:, :3, 3], cube_db.contacts.mean(axis=1) + d * cube_db.approach, atol=1e-9)
    assert np.all(np.diff(cube_db.score) <= 0) and 0 <= cube_db.score.min() and cube_db.score.max() <= 1
    # The gripper comes from outside: the approach points from the TCP toward the centre side.
    assert np.all(np.einsum("ij,ij->i", cube_db.approach, -cube_db.T_obj_tcp[:, :3, 3]) >= -1e-9)
    # All three face pairs are used.
    assert len({int(np.argmax(np.abs(x))) for x in cube_db.closing}) == 3


def test_depth_offset_moves_the_tcp_along_the_approach(cube):
    for d in (0.0, 0.004):
        db = generate(cube, cfg=compose("object", ["grasps.samples=300", f"grasps.depth_offset={d}"]))
        assert np.allclose(db.T_obj_tcp[:, :3, 3], db.contacts.mean(axis=1) + d * db.approach, atol=1e-9)


def test_a_later_depth_offset_adds_only_grasps_the_earlier_ones_cannot_make():
    """Part B's shape: a 24 mm body with a 36 x 5 mm flange. Across the flange's thickness the fingers fit only
    shallow (deeper, they meet the body): at -8 mm no 5 mm grasp exists, with [-8, -12] mm they do, all at -12 mm,
    and every other grasp keeps its -8 mm depth."""
    body = trimesh.creation.cylinder(radius=0.012, height=0.040, sections=64)
    flange = trimesh.creation.cylinder(radius=0.018, height=0.005, sections=64)
    flange.apply_translation((0, 0, 0.0175))
    part = trimesh.Trimesh(*_union(body, flange))

    def depths(db):
        return np.einsum("ki,ki->k", db.T_obj_tcp[:, :3, 3] - db.contacts.mean(axis=1), db.approach)

    one = generate(part, cfg=compose("object", ["grasps.samples=1500", "grasps.depth_offset=-0.008"]))
    two = generate(part, cfg=compose("object", ["grasps.samples=1500", "grasps.depth_offset=[-0.008,-0.012]"]))
    rim = np.abs(two.width - 0.005) < 0.5e-3
    assert not np.any(np.abs(one.width - 0.005) < 0.5e-3) and rim.sum() >= 1
    np.testing.assert_allclose(depths(one), -0.008, atol=1e-9)
    d = depths(two)
    assert np.all(np.isclose(d, -0.008) | np.isclose(d, -0.012)) and np.allclose(d[rim], -0.012)
    shallow = np.isclose(d, -0.012)
    assert shallow.sum() < 0.2 * len(d)  # most keep the deeper grasp
    deeper = two.T_obj_tcp[shallow].copy()
    deeper[:, :3, 3] += 0.004 * deeper[:, :3, 2]  # each shallow grasp's -8 mm copy collides with the part
    opening = np.minimum(two.width[shallow] + 2 * float(CFG.grasps.clearance), GRIPPER.stroke_max)
    assert not collision_free(deeper, opening, GRIPPER, float(CFG.grasps.corridor), part).any()


@pytest.mark.parametrize("bad", ["[]", "[-0.008,deep]", "deep"])
def test_a_depth_offset_that_is_not_distances_is_refused(cube, bad):
    with pytest.raises(ConfigError, match="depth_offset"):
        generate(cube, cfg=compose("object", ["grasps.samples=100", f"grasps.depth_offset={bad}"]))


def _union(a: trimesh.Trimesh, b: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces of the exact boolean union (manifold3d)."""
    m = [manifold3d.Manifold(manifold3d.Mesh(vert_properties=x.vertices.astype(np.float32), tri_verts=x.faces.astype(np.uint32)))
         for x in (a, b)]
    out = (m[0] + m[1]).to_mesh()
    return np.asarray(out.vert_properties, dtype=np.float64)[:, :3], np.asarray(out.tri_verts, dtype=np.int64)


def test_cylinder_widths_are_its_diameter():
    # 20 mm diameter, 100 mm long (beyond the 85 mm stroke): only the diameter can be grasped.
    cyl = trimesh.creation.cylinder(radius=0.01, height=0.1, sections=96)
    db = generate(cyl)
    assert len(db) > 10
    assert np.allclose(db.width, 0.02, atol=0.5e-3)
    assert np.allclose(db.closing[:, 2], 0, atol=1e-6)  # across the axis
    # Both contacts on the mantle, opposite each other (up to the 96-gon's facet width).
    assert np.allclose(np.linalg.norm(db.contacts[..., :2], axis=-1), 0.01, atol=1e-4)
    facet = 2 * np.pi * 0.01 / 96
    assert np.all(np.linalg.norm(db.contacts[:, 0, :2] + db.contacts[:, 1, :2], axis=1) <= facet)


def test_part_wider_than_the_stroke_gives_a_clear_error():
    big = trimesh.creation.icosphere(subdivisions=3, radius=0.06)  # 120 mm everywhere
    with pytest.raises(StageError, match=r"stroke 0-85 mm") as e:
        generate(big)
    assert "robotiq_2f85" in str(e.value)


def test_a_hollow_part_is_grasped_across_its_outside():
    # A tube with a 24 mm bore: no finger (16 x 22 mm) fits in it, so grasps of the wall collide;
    # rays that cross the bore and leave through the far wall give grasps across the outside.
    tube = trimesh.creation.annulus(r_min=0.012, r_max=0.016, height=0.1, sections=96)
    db = generate(tube)
    assert len(db) > 5 and np.allclose(db.width, 0.032, atol=0.5e-3)


def test_independent_recheck_of_random_grasps(part_c, part_c_db):
    """Re-derive a random sample of grasps with other tools: numpy ray casting, nearest-point
    queries and exact boolean intersections (manifold3d) of freshly built gripper boxes."""
    db, mesh = part_c_db, part_c
    rng = np.random.default_rng(7)
    idx = rng.choice(len(db), size=min(25, len(db)), replace=False)
    rays = RayMeshIntersector(mesh)
    mu = CFG.grasps.friction
    clearance = CFG.grasps.clearance
    solid = manifold3d.Manifold(manifold3d.Mesh(vert_properties=mesh.vertices.astype(np.float32), tri_verts=mesh.faces.astype(np.uint32)))
    for i in idx:
        T, c, n, w = db.T_obj_tcp[i], db.contacts[i], db.normals[i], db.width[i]
        x = T[:3, 0]
        # contacts on the surface, with the stored normals of the faces there
        closest, dist, face = trimesh.proximity.closest_point(mesh, c)
        assert dist.max() < 1e-6
        assert np.all(np.einsum("ij,ij->i", mesh.face_normals[face], n) > 0.999)
        # antipodal within the friction cone, width, closing axis and TCP
        assert np.degrees(np.arccos(np.clip(-n[0] @ x, -1, 1))) <= np.degrees(np.arctan(mu)) + 1e-6
        assert np.degrees(np.arccos(np.clip(n[1] @ x, -1, 1))) <= np.degrees(np.arctan(mu)) + 1e-6
        assert np.linalg.norm(c[1] - c[0]) == pytest.approx(w, abs=1e-6)
        assert np.allclose((c[1] - c[0]) / w, x, atol=1e-6)
        assert abs(T[:3, 2] @ x) < 1e-9
        # a fresh ray from contact 0 along the closing axis leaves the part at contact 1
        locs, _, _ = rays.intersects_location(c[:1] + x * 1e-7, x[None], multiple_hits=True)
        assert np.min(np.linalg.norm(locs - c[1], axis=1)) < 1e-6
        # no gripper box, opened to width + 2 clearance, overlaps the part (exact booleans)
        opening = min(w + 2 * clearance, GRIPPER.stroke_max)
        for b in GRIPPER.boxes(opening, corridor=CFG.grasps.corridor):
            bm = b.mesh().apply_transform(T)
            box = manifold3d.Manifold(manifold3d.Mesh(vert_properties=bm.vertices.astype(np.float32), tri_verts=bm.faces.astype(np.uint32)))
            assert (solid ^ box).volume() < 1e-12, f"grasp {db.ids[i]}: {b.name} overlaps the part"
        # the same check does fail for a gripper closed 2 mm into the part
        pads = [b for b in GRIPPER.finger_boxes(w - 0.002) if b.name.startswith("pad")]
        vol = 0.0
        for b in pads:
            bm = b.mesh().apply_transform(T)
            vol += (solid ^ manifold3d.Manifold(manifold3d.Mesh(vert_properties=bm.vertices.astype(np.float32), tri_verts=bm.faces.astype(np.uint32)))).volume()
        assert vol > 1e-10


def test_min_score_keeps_exactly_the_grasps_scoring_that_much(part_c, part_c_db):
    cut = float(np.median(part_c_db.score))
    strong = generate(part_c, cfg=compose("object", ["grasps.samples=800", f"grasps.min_score={cut}"]))
    assert 0 < len(strong) < len(part_c_db) and strong.score.min() >= cut
    assert list(strong.ids) == [i for i, sc in zip(part_c_db.ids, part_c_db.score) if sc >= cut]
    with pytest.raises(StageError, match="min_score"):
        generate(part_c, cfg=compose("object", ["grasps.samples=800", "grasps.min_score=1.01"]))


def pose_close(Ta, Tb, dist, angle) -> bool:
    return np.linalg.norm(Ta[:3, 3] - Tb[:3, 3]) < dist and rotation_angle(Ta, Tb) < angle


def test_nms_leaves_no_two_grasps_within_its_thresholds(part_c_db):
    db = part_c_db
    d, a = CFG.grasps.nms.translation, np.deg2rad(CFG.grasps.nms.angle_deg)
    T = db.T_obj_tcp
    for i in range(len(db)):
        for Ti in (T[i], T[i] @ FLIP):  # the gripper's half-turn is the same grasp
            dt = np.linalg.norm(T[i + 1 :, :3, 3] - Ti[:3, 3], axis=1)
            ang = rotation_angle(T[i + 1 :], Ti)
            assert not np.any((dt < d) & (ang < a)), f"grasps {i} and a later one are duplicates"
    assert len(set(db.ids)) == len(db)


def test_symmetric_cube_stores_one_grasp_per_class(cube, cube_db):
    group = cube_group()
    db = generate(cube, group)
    d, a = CFG.grasps.nms.translation, np.deg2rad(CFG.grasps.nms.angle_deg)
    assert 3 <= len(db) < len(cube_db) / 5
    inst, row = instantiate(db.T_obj_tcp, group)
    assert inst.shape == (24 * len(db), 4, 4) and np.array_equal(inst[: len(db)], db.T_obj_tcp)
    # every instance is itself a valid grasp of the cube
    S = group.expand()
    for k in range(len(inst)):
        Sk = S[k // len(db)]
        c = db.contacts[row[k]] @ Sk[:3, :3].T
        n = db.normals[row[k]] @ Sk[:3, :3].T
        assert_cube_grasp(inst[k], c, n, db.width[row[k]])
    # no two stored grasps are equivalent under the group
    for i, j in itertools.combinations(range(len(db)), 2):
        for Si in S:
            for F in (np.eye(4), FLIP):
                assert not pose_close(Si @ db.T_obj_tcp[i] @ F, db.T_obj_tcp[j], d, a)
    # and the instances cover what the symmetry-blind run found (up to sampling density)
    covered = [any(pose_close(inst[k] @ F, Tg, 2 * d, 2 * a) for k in range(len(inst)) for F in (np.eye(4), FLIP))
               for Tg in cube_db.T_obj_tcp[:40]]
    assert np.mean(covered) > 0.9


def test_continuous_symmetry_canonical_set_and_instances():
    cyl = trimesh.creation.cylinder(radius=0.01, height=0.1, sections=96)
    group = SymmetryGroup((transform(np.diag([1.0, -1.0, -1.0])),), (ContinuousAxis((0.0, 0.0, 1.0), (0.0, 0.0, 0.0)),))
    plain, canon = generate(cyl), generate(cyl, group)
    assert 0 < len(canon) < len(plain) / 3
    inst, _ = instantiate(canon.T_obj_tcp, group, np.deg2rad(10))
    # instances keep their grasp geometry: approach orthogonal to a closing axis across the axis
    assert np.allclose(np.einsum("ni,ni->n", inst[:, :3, 0], inst[:, :3, 2]), 0, atol=1e-9)
    assert np.allclose(inst[:, 2, 0], 0, atol=1e-6)


def test_same_inputs_same_database_and_ids(cube, cube_db):
    again = generate(cube)
    assert np.array_equal(again.ids, cube_db.ids) and np.array_equal(again.T_obj_tcp, cube_db.T_obj_tcp)
    other = generate(cube, seed=1)
    assert not np.array_equal(other.ids, cube_db.ids)


def curate(db, spec, group=TRIVIAL):
    rules = curation.parse(spec)
    return curation.apply(db, rules, group, np.deg2rad(10))


def test_each_curation_rule_removes_exactly_what_it_says(part_c_db):
    db = part_c_db
    n = len(db)
    # exclude by id
    ids = list(db.ids[[0, 5, 9]])
    keep, rep = curate(db, {"rules": [{"exclude": {"ids": [*ids, "nosuchid00"]}}]})
    assert set(db.ids[~keep]) == set(ids) and rep[0]["removed"] == 3 and rep[0]["unknown_ids"] == ["nosuchid00"]
    # keep by id
    keep, _ = curate(db, {"rules": [{"keep": {"ids": ids}}]})
    assert set(db.ids[keep]) == set(ids)
    # region: box (distance 0 inside) within 3 mm
    lo, hi = np.array([0.0, -0.1, -0.1]), np.array([0.1, 0.1, 0.01])
    spec = {"regions": {"slab": {"box": {"min": lo.tolist(), "max": hi.tolist()}}}, "rules": [{"exclude": {"region": "slab", "within": 0.003}}]}
    keep, rep = curate(db, spec)
    d = np.linalg.norm(np.clip(db.contacts, lo, hi) - db.contacts, axis=-1).min(axis=1)
    assert np.array_equal(~keep, d <= 0.003) and 0 < rep[0]["removed"] < n
    # region: plane
    spec = {"regions": {"top": {"plane": {"point": [0, 0, 0.006], "normal": [0, 0, 2]}}}, "rules": [{"exclude": {"region": "top", "within": 0.002}}]}
    keep, _ = curate(db, spec)
    assert np.array_equal(~keep, (np.abs(db.contacts[..., 2] - 0.006) <= 0.002).any(axis=1))
    # approach direction: the gripper comes from +z within 40 degrees (approach ~ -z)
    keep, _ = curate(db, {"rules": [{"keep": {"approach_from": "+z", "max_angle_deg": 40}}]})
    assert np.array_equal(keep, -db.approach[:, 2] >= np.cos(np.deg2rad(40))) and 0 < keep.sum() < n
    # rules compose in order; the report counts what each removed
    keep, rep = curate(db, {"rules": [{"exclude": {"ids": ids}}, {"keep": {"approach_from": [0, 0, 1], "max_angle_deg": 40}}]})
    assert rep[0]["removed"] + rep[1]["removed"] == n - keep.sum() and rep[1]["left"] == keep.sum()


def test_curation_on_a_symmetric_part_matches_any_instance():
    cyl = trimesh.creation.cylinder(radius=0.01, height=0.1, sections=96)
    group = SymmetryGroup((), (ContinuousAxis((0.0, 0.0, 1.0), (0.0, 0.0, 0.0)),))
    db = generate(cyl, group)
    # canonical grasps sit at one azimuth; a box on the other side still matches their instances
    spec = {"regions": {"side": {"box": {"min": [-0.02, -0.02, -0.05], "max": [-0.009, 0.02, 0.05]}}},
            "rules": [{"exclude": {"region": "side", "within": 0.0}}]}
    keep, _ = curate(db, spec, group)
    assert not keep.any()
    keep_plain, _ = curate(db, spec)  # without the group only the grasps touching the box match
    assert keep_plain.any()


@pytest.mark.parametrize("spec, msg", [
    ({"rules": [{"drop": {"ids": []}}]}, "exclude: SELECTOR"),
    ({"rules": [{"exclude": {"region": "nowhere", "within": 0.003}}]}, "nowhere"),
    ({"rules": [{"keep": {"approach_from": "+w", "max_angle_deg": 30}}]}, "approach_from"),
    ({"rules": [{"keep": {"approach_from": "+z"}}]}, "max_angle_deg"),
    ({"regions": {"b": {"box": {"min": [0, 0, 0]}}}, "rules": []}, "region 'b'"),
    ({"rules": [{"exclude": {"colour": "red"}}]}, "unknown selector"),
])
def test_bad_curation_rules_are_refused(spec, msg):
    with pytest.raises(ConfigError, match=msg):
        curation.parse(spec)


@pytest.mark.slow
def test_stage_in_the_pipeline_writes_bundle_files(bundle_factory, sample_parts, tmp_path, capsys):
    stages = "stages=[ingest,symmetry,grasps]"
    b = bundle_factory(sample_parts["part_c"], [stages, "grasps.samples=1000"])
    db = b.grasps
    assert len(db) > 20 and np.all(np.diff(db.score) <= 0)
    for rel in ("grasps.npz", "grasps.json", "grasps_curation.yaml", "inspection/grasps_top.png",
                "inspection/grasps_views.png", "inspection/grasps_contacts.png", "inspection/grasps_hist.png",
                "inspection/grasps.glb"):
        assert b.has(rel), rel
    with np.load(b.path("grasps.npz"), allow_pickle=False) as z:
        assert {"T_obj_tcp", "width", "score", "contacts", "ids"} <= set(z.files)
    scene = trimesh.load(b.path("inspection/grasps.glb"))
    assert len(scene.geometry) == 1 + CFG.grasps.inspection.top_k
    import cv2

    img = cv2.imread(str(b.path("inspection/grasps_top.png")))
    assert img.shape[0] > 500 and len(np.unique(img.reshape(-1, 3), axis=0)) > 50
    # the rules applied go into the bundle with what each removed
    rules_dir = tmp_path / "recipes"
    (rules_dir / "grasps" / "curation").mkdir(parents=True)
    (rules_dir / "grasps" / "curation" / "top_only.yaml").write_text(
        f"regions: {{}}\nrules:\n  - exclude: {{ids: [{db.ids[0]}]}}\n  - keep: {{approach_from: +z, max_angle_deg: 45}}\n")
    cur = bundle_factory(sample_parts["part_c"], [stages, "grasps.samples=1000", f"hydra.searchpath=[file://{rules_dir}]",
                                                  "grasps/curation=top_only"])
    kept = cur.grasps
    expect = (db.ids != db.ids[0]) & (-db.approach[:, 2] >= np.cos(np.deg2rad(45)))
    assert set(kept.ids) == set(db.ids[expect]) and len(kept) == expect.sum()
    report = cur.json("grasps.json")["curation"]
    assert report[0]["removed_ids"] == [db.ids[0]] and report[1]["left"] == len(kept)
    assert db.ids[0] in cur.path("grasps_curation.yaml").read_text()
    # the summary command
    assert cli(["grasps", "show", str(cur.root), "--top", "3"]) == 0
    out = capsys.readouterr().out
    assert kept.ids[0] in out and "curation rule 2" in out
