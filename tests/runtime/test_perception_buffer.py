"""The Pose Buffer: fusion mod symmetry, association, exposure, invalidation, pass-through."""

from __future__ import annotations

import numpy as np
import pytest
import synthetic_bin as sb
import trimesh

from pickalo.runtime.buffer import PoseBuffer, ViewEvidence, markley_mean
from pickalo.runtime.geometry import axis_angle, matrix_from_quat, quat_from_matrix, random_rotation, rotation_about, transform
from pickalo.runtime.partmodel import PartModel
from pickalo.runtime.symmetric import pose_error


def noisy(T: np.ndarray, rng: np.random.Generator, rot_deg: float, trans: float, about=(0.0, 0.0, 0.0)) -> np.ndarray:
    """T turned by a random angle (sigma rot_deg) about the obj-frame point `about` and shifted."""
    turn = rotation_about(rng.normal(size=3), np.deg2rad(rng.normal(0, rot_deg)), about)
    return transform(t=rng.normal(0, trans, 3)) @ T @ turn


def errors(model: PartModel, T: np.ndarray, T_gt: np.ndarray) -> tuple[float, float]:
    re, te = pose_error(T, T_gt, model.symmetry, model.centroid)
    return np.rad2deg(re), te


def test_markley_mean_is_sign_blind_and_exact_for_equal_rotations():
    rng = np.random.default_rng(0)
    q = quat_from_matrix(random_rotation(rng))
    assert np.allclose(markley_mean(np.stack([q, -q, q])), q)


@pytest.mark.parametrize("name", ["part_a", "part_b"])
def test_five_noisy_views_of_a_symmetric_part_beat_single_views(name):
    model = sb.sample_model(name)
    cfg = sb.perception_cfg("perception.buffer.max_samples=5").buffer  # all five views fused
    rng = np.random.default_rng(1)
    single, fused = [], []
    for trial in range(20):
        T_gt = transform(random_rotation(rng), rng.uniform(-0.1, 0.1, 3))
        buf = PoseBuffer(model, cfg)
        views = []
        for _ in range(5):
            # each view returns an arbitrary symmetric alias of the part, plus noise
            aliases = model.symmetry.expand(np.deg2rad(5.0))
            views.append(noisy(T_gt @ aliases[rng.integers(len(aliases))], rng, 2.5, 0.002, model.centroid))
            buf.update([views[-1]], [0.9])
        assert len(buf.tracks) == 1, "all five views must join one track"
        single += [errors(model, T, T_gt) for T in views]
        fused.append(errors(model, buf.exposed()[0].pose, T_gt))
    single, fused = np.array(single), np.array(fused)
    assert fused[:, 0].mean() < 0.6 * single[:, 0].mean()
    assert fused[:, 1].mean() < 0.6 * single[:, 1].mean()


def test_cube_estimates_rotated_by_90_degrees_average_to_the_true_pose():
    cube = PartModel("cube", trimesh.creation.box((0.04, 0.04, 0.04)), sb.cube_group())
    cfg = sb.perception_cfg().buffer
    rng = np.random.default_rng(2)
    T_gt = transform(random_rotation(rng), [0.05, 0.0, 0.1])
    turns = [axis_angle(a, k * np.pi / 2) for a, k in (((0, 0, 1), 1), ((1, 0, 0), 1), ((0, 1, 0), 2), ((0, 0, 1), 3), ((1, 0, 0), 0))]
    views = [noisy(T_gt @ transform(R), rng, 1.0, 0.001) for R in turns]
    buf = PoseBuffer(cube, cfg)
    for T in views:
        buf.update([T], [0.9])
    (track,) = buf.tracks.values()
    re, te = errors(cube, track.pose, T_gt)
    assert re < 1.5 and te < 0.0015
    # averaging the raw quaternions, without aligning the aliases, lands far from any alias
    naive = matrix_from_quat(markley_mean(np.stack([quat_from_matrix(T) for T in views])))
    assert errors(cube, transform(naive, T_gt[:3, 3]), T_gt)[0] > 10


def test_two_neighbouring_parts_are_never_merged():
    model = sb.sample_model("part_a")  # 50 x 30 x 15 mm
    cfg = sb.perception_cfg("perception.buffer.max_samples=5").buffer  # all five views fused
    rng = np.random.default_rng(3)
    side = transform(random_rotation(rng), [0.0, 0.0, 0.05])
    pairs = [  # touching side by side (30 mm apart), and stacked (15 mm apart, same rotation)
        (side, side @ transform(t=[0.0, 0.030, 0.0])),
        (side, side @ transform(t=[0.0, 0.0, 0.015])),
    ]
    for A, B in pairs:
        buf = PoseBuffer(model, cfg)
        for _ in range(5):
            order = [noisy(A, rng, 2.0, 0.002), noisy(B, rng, 2.0, 0.002)]
            rng.shuffle(order)
            buf.update(order, [0.9, 0.9])
        tracks = buf.exposed()
        assert len(tracks) == 2 and all(t.observations == 5 for t in tracks)
        got = sorted(errors(model, t.pose, A)[1] for t in tracks)
        assert got[0] < 0.003, "one track is part A"
        assert min(errors(model, t.pose, B)[1] for t in tracks) < 0.003, "the other is part B"


def test_exposure_needs_two_observations_and_the_latest_view():
    model = sb.sample_model("part_c")
    cfg = sb.perception_cfg().buffer
    rng = np.random.default_rng(4)
    A, B = transform(random_rotation(rng), [0, 0, 0.05]), transform(random_rotation(rng), [0.1, 0, 0.05])
    buf = PoseBuffer(model, cfg)
    assert buf.update([A], [0.8]) == []  # seen once: not yet trusted
    (t,) = buf.update([noisy(A, rng, 1, 0.001), B], [0.8, 0.7])
    assert t.observations == 2 and errors(model, t.pose, A)[1] < 0.002
    conf_2 = t.confidence
    assert buf.update([B], [0.7])[0].observations == 2  # A not seen in this view: not exposed
    assert len(buf.tracks) == 2
    (a,) = [t for t in buf.update([A, B], [0.8, 0.7]) if errors(model, t.pose, A)[1] < 0.003]
    assert a.observations == 3 and conf_2 < a.confidence <= 1  # more views, more confidence
    buf.update([], [])  # a view that sees neither: no longer exposed, still the next view's priors
    assert buf.exposed() == [] and len(buf.confirmed()) == 2
    buf.update([transform(random_rotation(rng), [-0.1, 0, 0.05])], [0.9])  # seen once: no prior yet
    assert len(buf.confirmed()) == 2


def test_a_part_that_moved_is_followed_once_max_samples_views_show_it_there():
    """A track fuses only its newest max_samples views: a part nudged 4 mm by the picks around it is where the third
    view since says with 3 of them; with 20, the ten views from before the move hold the fused pose ~3 mm back."""
    model = sb.sample_model("part_b")
    rng = np.random.default_rng(6)
    before = transform(random_rotation(rng), [0.0, 0.0, 0.05])
    after = transform(t=[0.004, 0.0, 0.0]) @ before
    lag = {}
    for keep in (3, 20):
        buf = PoseBuffer(model, sb.perception_cfg(f"perception.buffer.max_samples={keep}").buffer)
        for T in [before] * 10 + [after] * 3:
            buf.update([noisy(T, rng, 0.2, 0.0002, model.centroid)], [0.8])
        (track,) = buf.exposed()
        assert track.observations == 13 and len(track.samples) == min(keep, 13)
        lag[keep] = errors(model, track.pose, after)[1]
    assert lag[3] < 0.0007 and lag[20] > 0.0025


def test_picked_parts_and_free_space_invalidate_tracks():
    model = sb.sample_model("part_a")
    cfg = sb.perception_cfg().buffer
    cfg.disturbed_radius = 0.0  # the pile's neighbours stay (test_a_pick_forgets_the_tracks_it_may_have_disturbed)
    rng = np.random.default_rng(5)
    scene = sb.Scene(model.mesh, sb.drop_pile(model.mesh, 6, rng))
    T_cam = sb.view_poses(1, rng)[0]
    buf = PoseBuffer(model, cfg)
    for _ in range(2):
        buf.update([noisy(T, rng, 0.5, 0.0005) for T in scene.poses], [0.9] * len(scene.poses))
    assert len(buf.exposed()) == len(scene.poses)
    gone = buf.exposed()[0]
    buf.invalidate(gone.id, "picked")
    assert gone.id not in buf.tracks and buf.removed[-1][:2] == (gone.id, "picked")
    # part 1 leaves the bin; part 2 gets covered by a box: a new view must drop 1 and keep 2
    ids = {int(np.argmin([np.linalg.norm(t.pose[:3, 3] - T[:3, 3]) for T in scene.poses])): t.id for t in buf.tracks.values()}
    kept = [T for i, T in enumerate(scene.poses) if i != 1]
    p2 = scene.poses[2][:3, 3]
    lid = (trimesh.creation.box((0.08, 0.08, 0.004)), transform(t=[p2[0], p2[1], 0.095]))
    after = sb.Scene(model.mesh, kept, distractors=[lid])
    v = sb.render_view(after, T_cam, rng)
    ev = ViewEvidence(v.depth, v.K, v.T_world_cam)
    contradicted = buf.contradicted(ev)
    assert ids[1] in contradicted and ids[2] not in contradicted
    buf.update([noisy(T, rng, 0.5, 0.0005) for i, T in enumerate(scene.poses) if i not in (0, 1, 2)], [0.9] * 3, ev)
    assert ids[1] not in buf.tracks and ids[2] in buf.tracks
    assert (ids[1], "free_space") in [(r[0], r[1]) for r in buf.removed]


def test_a_pick_forgets_the_tracks_it_may_have_disturbed():
    """Neighbours within disturbed_radius of a picked (or failed) part lose their old samples, so a part
    the pick moved is fused from new views only; farther tracks and free-space removals keep theirs."""
    model = sb.sample_model("part_a")
    cfg = sb.perception_cfg().buffer
    r = float(cfg.disturbed_radius)
    at = [0.0, 0.6 * r, 2.0 * r, -2.0 * r]  # along x: picked, a neighbour, two far away
    poses = [transform(t=(x, 0.0, 0.0)) for x in at]
    buf = PoseBuffer(model, cfg)
    for _ in range(2):
        buf.update(poses, [0.9] * 4)
    ids = [min(buf.tracks.values(), key=lambda t: abs(t.pose[0, 3] - x)).id for x in at]
    buf.invalidate(ids[3], "free_space")  # no neighbour within reach, and free space disturbs nothing
    assert set(buf.tracks) == set(ids[:3])
    buf.invalidate(ids[0], "picked")
    assert set(buf.tracks) == {ids[2]} and (ids[1], "disturbed") in [(t, why) for t, why, _ in buf.removed]
    moved = transform(t=(0.6 * r + 0.004, 0.0, 0.0))  # the neighbour, pushed 4 mm by the pick
    buf.update([moved, poses[2]], [0.9, 0.9])
    assert [t.pose[0, 3] for t in buf.exposed()] == [2.0 * r]  # the neighbour needs two new views ...
    buf.update([moved, poses[2]], [0.9, 0.9])
    fresh = [t for t in buf.exposed() if t.id not in ids]
    assert len(fresh) == 1 and np.allclose(fresh[0].pose, moved)  # ... and is then where it now lies


def test_buffer_off_passes_every_estimate_through():
    model = sb.sample_model("part_a")
    cfg = sb.perception_cfg("buffer=false").buffer
    rng = np.random.default_rng(6)
    A = transform(random_rotation(rng), [0, 0, 0.05])
    buf = PoseBuffer(model, cfg)
    out = buf.update([A, noisy(A, rng, 1, 0.001)], [0.9, 0.8])
    assert len(out) == 2 and all(t.observations == 1 for t in out)
    assert np.allclose(out[0].pose, A)
    assert len(buf.update([A], [0.9])) == 1
    assert buf.confirmed() == []  # no memory: no track is any view's prior
