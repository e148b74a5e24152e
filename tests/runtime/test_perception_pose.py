"""The geometric pose estimator on synthetic bins, with oracle masks, against ground truth."""

from __future__ import annotations

import numpy as np
import pytest
import synthetic_bin as sb

from pickalo.runtime.depth import DepthInput, make_depth_estimator
from pickalo.runtime.errors import ConfigError, InputError
from pickalo.runtime.geometry import axis_angle, inverse, random_rotation, rotation_about, rotation_angle, transform
from pickalo.runtime.icp import step_sizes
from pickalo.runtime.pose import make_pose_estimator
from pickalo.runtime.symmetric import align, pose_error, rotation_distance
from pickalo.runtime.symmetry import ContinuousAxis, SymmetryGroup


def bin_errors(name: str, seed: int, depth: str = "raw") -> tuple[np.ndarray, int, int]:
    """(re deg, te mm) per estimated instance >= 50% visible, n such instances, n estimated."""
    model = sb.sample_model(name)
    cfg = sb.perception_cfg(f"depth={depth}")
    rng = np.random.default_rng(seed)
    scene = sb.Scene(model.mesh, sb.drop_pile(model.mesh, 22, rng))
    v = sb.render_view(scene, sb.view_poses(1, rng)[0], rng)
    d = make_depth_estimator(cfg.depth).estimate(DepthInput(v.depth, v.ir_left, v.ir_right, sb.rig())).depth
    ids = [i for i in range(len(scene.poses)) if v.visib[i] >= 0.5]
    est = make_pose_estimator(model, cfg.pose)
    out = []
    for e in est.estimate(v.rgb, d, v.K, [v.mask(i) for i in ids]):
        re, te = pose_error(e.T_cam_obj, inverse(v.T_world_cam) @ scene.poses[ids[e.instance]], model.symmetry, model.centroid)
        out.append((np.rad2deg(re), te * 1000))
    return np.array(out), len(ids), len(out)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["part_a", "part_b"])
def test_median_errors_on_a_bin_with_raw_depth(name):
    err, n, n_est = bin_errors(name, seed=11)
    assert n >= 8 and n_est >= 0.8 * n, f"{n_est} of {n} visible instances got a pose"
    assert np.median(err[:, 1]) <= 3.0, f"median te {np.median(err[:, 1]):.2f} mm"
    assert np.median(err[:, 0]) <= 5.0, f"median re {np.median(err[:, 0]):.2f} deg"
    assert (err[:, 1] < 3.0).mean() > 0.7


@pytest.mark.slow
def test_median_errors_on_a_bin_with_sgbm_depth():
    err, n, n_est = bin_errors("part_c", seed=5, depth="sgbm")
    assert n >= 6 and n_est >= 0.7 * n
    assert np.median(err[:, 1]) <= 3.0 and np.median(err[:, 0]) <= 5.0


def test_symmetric_error_ignores_aliases():
    a = sb.sample_model("part_a")
    T = sb.look_at([0.1, 0.0, 0.4], [0.0, 0.0, 0.0])
    # (1e-6: the symmetry axes fitted to the meshes are exact to ~3e-8 rad, depending on the CPU's float rounding)
    assert pose_error(T @ rotation_about([0, 0, 1], np.pi), T, a.symmetry, a.centroid) == pytest.approx((0, 0), abs=1e-6)
    re, _ = pose_error(T @ rotation_about([0, 0, 1], np.pi / 2), T, a.symmetry, a.centroid)
    assert re == pytest.approx(np.pi / 2)
    b = sb.sample_model("part_b")
    re, te = pose_error(T @ rotation_about([0, 0, 1], 1.234), T, b.symmetry, b.centroid)
    assert re < 1e-6 and te < 1e-6


@pytest.mark.parametrize("flip", [False, True])
def test_rotation_distance_about_an_axis_is_the_aligned_aliases_distance(flip):
    """The closed form (the angle between the rotated axes, over the discrete elements) against `align`'s nearest alias."""
    a = np.array([0.3, -0.2, 0.93]) / np.linalg.norm([0.3, -0.2, 0.93])
    o = np.array([0.01, 0.02, 0.03])
    disc = (rotation_about(np.cross(a, [1, 0, 0]) / np.linalg.norm(np.cross(a, [1, 0, 0])), np.pi, o),) if flip else ()
    group = SymmetryGroup(discrete=disc, continuous=(ContinuousAxis(tuple(a), tuple(o)),))
    rng = np.random.default_rng(3)
    T = np.stack([transform(random_rotation(rng), rng.normal(size=3)) for _ in range(200)])
    ref = transform(random_rotation(rng), rng.normal(size=3))
    aligned, _ = align(T, ref, group)
    assert rotation_distance(T, ref, group) == pytest.approx(rotation_angle(aligned, ref), abs=1e-9)
    alias = ref @ rotation_about(a, 1.1, o) @ (disc[0] if flip else np.eye(4))
    assert rotation_distance(alias, ref, group) == pytest.approx(0, abs=1e-7)


def test_one_cast_at_many_poses_gives_each_pose_its_own_depths():
    """Raycaster.depths (all hypotheses of a mask in one cast) against a cast per pose."""
    model = sb.sample_model("part_b")
    rng = np.random.default_rng(4)
    poses = np.stack([inverse(sb.look_at(rng.normal(scale=0.03, size=3) + [0, 0, 0.4], [0.0, 0.0, 0.0]))
                      @ transform(random_rotation(rng)) for _ in range(5)])  # T_cam_obj
    vv, uu = np.mgrid[150:330:3, 230:410:3]
    uv = np.stack([uu.ravel(), vv.ravel()], axis=1)
    many = model.raycaster.depths(poses, sb.K_RGB, uv)
    for T, z in zip(poses, many):
        one = model.raycaster.cast([T], sb.K_RGB, uv)[0]
        assert (one > 0).sum() > 50 and np.array_equal(one > 0, z > 0)
        assert np.abs(one - z).max() < 1e-6


def test_too_few_points_give_no_estimate_and_bad_masks_are_refused():
    model = sb.sample_model("part_a")
    est = make_pose_estimator(model, sb.perception_cfg().pose)
    depth = np.full((48, 64), 0.4, np.float32)
    tiny = np.zeros((48, 64), bool)
    tiny[10:13, 10:13] = True
    assert est.estimate(None, depth, sb.K_RGB, [tiny]) == []
    with pytest.raises(InputError, match="mask 0 has shape"):
        est.estimate(None, depth, sb.K_RGB, [np.zeros((10, 10), bool)])


def test_a_mask_is_refined_from_a_trusted_prior_and_a_wrong_prior_is_not_kept():
    """Priors near the truth give estimates from them, as accurate as from scratch; a prior turned a quarter turn
    (its centroid still on the mask) scores too low there, and that mask is estimated from scratch."""
    model = sb.sample_model("part_b")
    cfg = sb.perception_cfg()
    rng = np.random.default_rng(3)
    scene = sb.Scene(model.mesh, sb.drop_pile(model.mesh, 14, rng))
    v = sb.render_view(scene, sb.view_poses(1, rng)[0], rng)
    ids = [i for i in range(len(scene.poses)) if v.visib[i] >= 0.7]
    truth = [inverse(v.T_world_cam) @ scene.poses[i] for i in ids]
    nudge = rotation_about([1.0, 0.0, 0.0], np.deg2rad(2.0), model.centroid)
    nudge[:3, 3] += [0.0015, -0.001, 0.0]
    priors = [T @ nudge for T in truth]
    turned = truth[0] @ rotation_about([1.0, 0.0, 0.0], np.pi / 2, model.centroid)  # the centroid stays put
    priors[0] = turned
    est = make_pose_estimator(model, cfg.pose)
    got = est.estimate(v.rgb, v.depth, v.K, [v.mask(i) for i in ids], priors)
    assert len(ids) >= 5 and len(got) >= 0.8 * len(ids)
    by = {e.instance: e for e in got}
    assert not by[0].info["prior"], "a quarter-turned prior was kept"
    assert sum(e.info["prior"] for e in got) >= 0.8 * (len(got) - 1)
    for e in got:
        re, te = pose_error(e.T_cam_obj, truth[e.instance], model.symmetry, model.centroid)
        assert te < 0.004 and np.rad2deg(re) < 6.0, (e.instance, e.info, te, np.rad2deg(re))
    re, _ = pose_error(by[0].T_cam_obj, turned, model.symmetry, model.centroid)
    assert np.rad2deg(re) > 45.0


def test_a_prior_flipped_end_for_end_is_set_right_by_a_view_that_tells():
    """A track that began flipped (part B's bushing end for end: its flange hidden in the views that made it) comes
    back as a prior. With every prior trusted (prior_min_score -inf), the estimate from it is still the truth: a prior
    that scores low there is also tried turned. Without the turns every flipped prior would be kept as it is."""
    model = sb.sample_model("part_b")
    cfg = sb.perception_cfg("perception.pose.prior_min_score=-inf")
    rng = np.random.default_rng(3)
    scene = sb.Scene(model.mesh, sb.drop_pile(model.mesh, 14, rng))
    v = sb.render_view(scene, sb.view_poses(1, rng)[0], rng)
    ids = [i for i in range(len(scene.poses)) if v.visib[i] >= 0.7]
    truth = [inverse(v.T_world_cam) @ scene.poses[i] for i in ids]
    flip = rotation_about([1.0, 0.0, 0.0], np.pi, model.centroid)
    got = make_pose_estimator(model, cfg.pose).estimate(v.rgb, v.depth, v.K, [v.mask(i) for i in ids],
                                                        [T @ flip for T in truth])
    got = [e for e in got if e.info["prior"]]  # (a bushing's centroid may fall in its bore, off the mask)
    assert len(got) >= 0.6 * len(ids) >= 5
    errors = [pose_error(e.T_cam_obj, truth[e.instance], model.symmetry, model.centroid) for e in got]
    right = sum(te < 0.004 and np.rad2deg(re) < 6.0 for re, te in errors)
    assert right >= 0.8 * len(got), [(np.rad2deg(re), te) for re, te in errors]


def test_no_prior_is_used_where_its_centroid_falls_outside_the_mask():
    model = sb.sample_model("part_b")
    rng = np.random.default_rng(3)
    scene = sb.Scene(model.mesh, sb.drop_pile(model.mesh, 14, rng))
    v = sb.render_view(scene, sb.view_poses(1, rng)[0], rng)
    i = int(np.argmax(v.visib))
    T = inverse(v.T_world_cam) @ scene.poses[i]
    far = T.copy()
    far[:3, 3] += [0.2, 0.2, 0.0]  # out of the mask (and of the image)
    est = make_pose_estimator(model, sb.perception_cfg().pose)
    (e,) = est.estimate(v.rgb, v.depth, v.K, [v.mask(i)], [far])
    assert not e.info["prior"]


def test_a_prior_min_score_that_is_no_number_is_refused():
    with pytest.raises(ConfigError, match="prior_min_score"):
        make_pose_estimator(sb.sample_model("part_b"), sb.perception_cfg("perception.pose.prior_min_score=often").pose)


@pytest.mark.parametrize("value", ["soon", -1e-5])
def test_an_icp_convergence_that_is_no_distance_is_refused_when_the_estimator_is_built(value):
    with pytest.raises(ConfigError, match="icp.converged"):
        make_pose_estimator(sb.sample_model("part_b"), sb.perception_cfg(f"perception.pose.icp.converged={value}").pose)


def test_a_turns_threshold_that_is_no_number_is_refused_when_the_estimator_is_built():
    with pytest.raises(ConfigError, match="turns.below"):
        make_pose_estimator(sb.sample_model("part_b"), sb.perception_cfg("perception.pose.turns.below=low").pose)


def test_a_coarse_min_score_that_is_no_number_is_refused_when_the_estimator_is_built():
    with pytest.raises(ConfigError, match="coarse_min_score"):
        make_pose_estimator(sb.sample_model("part_b"), sb.perception_cfg("perception.pose.coarse_min_score=low").pose)


def test_a_mask_no_coarse_hypothesis_fits_gets_no_estimate_without_the_final_icp(monkeypatch):
    """The final ICP (the longest step) only ever adds a few hundredths to a score: a mask whose best coarse
    hypothesis scores below coarse_min_score is dropped before it. A well-seen part is kept; the same mask over
    depth scrambled within its own range fits nothing and is dropped; with the gate at +inf nothing is kept."""
    model = sb.sample_model("part_b")
    rng = np.random.default_rng(3)
    scene = sb.Scene(model.mesh, sb.drop_pile(model.mesh, 14, rng))
    v = sb.render_view(scene, sb.view_poses(1, rng)[0], rng)
    mask = v.mask(int(np.argmax(v.visib)))
    scrambled = v.depth.copy()
    z = scrambled[mask & (v.depth > 0)]
    scrambled[mask & (v.depth > 0)] = rng.uniform(z.min(), z.max(), len(z))
    cfg = sb.perception_cfg()
    calls = []

    def counted(est):
        icp = est.icp
        monkeypatch.setattr(est, "icp", lambda P, T, n: calls.append(n) or icp(P, T, n))
        return est

    final = int(cfg.pose.icp.iterations)
    est = counted(make_pose_estimator(model, cfg.pose))
    (e,) = est.estimate(v.rgb, v.depth, v.K, [mask])
    assert e.score > 0.5 and calls[-1] == final
    calls.clear()
    assert est.estimate(v.rgb, scrambled, v.K, [mask]) == [] and calls and final not in calls
    calls.clear()
    never = counted(make_pose_estimator(model, sb.perception_cfg("perception.pose.coarse_min_score=inf").pose))
    assert never.estimate(v.rgb, v.depth, v.K, [mask]) == [] and final not in calls


def test_the_icp_step_exponential_is_the_rotation_vector_rotation():
    from scipy.spatial.transform import Rotation

    from pickalo.runtime.icp import exp_twist

    xi = np.random.default_rng(0).normal(size=(50, 6)) * [1.0, 1.0, 1.0, 0.01, 0.01, 0.01]
    xi[0] = 0.0  # no turn at all
    xi[1, :3] = [1e-13, 0.0, 0.0]  # below the cutoff
    T = np.full((50, 4, 4), np.nan)
    for x, out in zip(xi, T):
        exp_twist(x, out)
    assert np.allclose(T[:, :3, :3], Rotation.from_rotvec(xi[:, :3]).as_matrix(), atol=1e-12)
    assert np.array_equal(T[:, :3, 3], xi[:, 3:]) and np.array_equal(T[:, 3], np.tile([0.0, 0.0, 0.0, 1.0], (50, 1)))


def test_an_icp_step_counts_what_it_moves_the_part_less_its_turn_about_a_symmetry_axis():
    """A turn about part B's axis (here through an offset point) moves no surface: size 0. A pure translation counts
    its length; a turn about a perpendicular axis its angle times the model's reach. A part with no continuous axis
    counts every turn."""
    model = sb.sample_model("part_b")
    off = np.array([0.0, 0.0, 0.01])
    shifted = sb.PartModel("b_offset", model.mesh, SymmetryGroup((), (ContinuousAxis((0.0, 0.0, 1.0), tuple(off)),)))
    icp = make_pose_estimator(shifted, sb.perception_cfg().pose).refiner
    reach = np.linalg.norm(model.mesh.vertices, axis=1).max()
    assert icp.reach == pytest.approx(reach)
    turn = np.r_[0.0, 0.0, 0.3, np.cross(off, [0.0, 0.0, 0.3])]  # w = 0.3 a, v = c x w
    slide = np.r_[0.0, 0.0, 0.0, 0.003, -0.004, 0.0]
    tilt = np.r_[0.02, 0.0, 0.0, 0.0, 0.0, 0.0]
    size = step_sizes(np.stack([turn, slide, tilt, turn + slide]), icp.twists, icp.reach)
    assert size == pytest.approx([0.0, 0.005, 0.02 * reach, 0.005], abs=1e-12)
    plain = make_pose_estimator(sb.sample_model("part_c"), sb.perception_cfg().pose).refiner
    assert step_sizes(turn[None], plain.twists, plain.reach)[0] > 0.3 * 0.01


def most_visible(name: str, parts: int, seed: int) -> tuple:
    """A pile of `parts` sample parts seen noise-free: the model, the observed cloud of the most visible one (cam
    frame), its true T_cam_obj, and the generator, to go on with."""
    model = sb.sample_model(name)
    rng = np.random.default_rng(seed)
    scene = sb.Scene(model.mesh, sb.drop_pile(model.mesh, parts, rng))
    v = sb.render_view(scene, sb.view_poses(1, rng)[0], rng, noise=0.0)
    i = int(np.argmax(v.visib))
    P = make_pose_estimator(model, sb.perception_cfg().pose).observed(v.depth, v.K, v.mask(i))
    return model, P, inverse(v.T_world_cam) @ scene.poses[i], rng


def test_the_icp_of_a_symmetric_part_settles_before_its_iteration_cap():
    """Part B's ICP used to wander about the axis (steps of ~0.02 rad that move no surface) and run every iteration.
    From a pose 2 deg and 1.5 mm off, on noise-free depth, it now stops early, within 0.1 mm and 0.2 deg of where the
    full 60 iterations take it, and nearer the truth than it started."""
    model, P, truth, _ = most_visible("part_b", 6, 3)
    nudge = rotation_about([1.0, 0.0, 0.0], np.deg2rad(2.0), model.centroid)
    nudge[:3, 3] += [0.0015, 0.0, 0.0]
    est = make_pose_estimator(model, sb.perception_cfg().pose)
    (T,), n = est.refiner.refine(P, (truth @ nudge)[None], 60)
    est.refiner.converged = 0.0  # never settles: every iteration
    (T_full,), n_full = est.refiner.refine(P, (truth @ nudge)[None], 60)
    assert n < 30 and n_full == 60, (n, n_full)
    re, te = pose_error(T, T_full, model.symmetry, model.centroid)
    assert te < 1e-4 and np.rad2deg(re) < 0.2, (te, np.rad2deg(re))
    re0, te0 = pose_error(truth @ nudge, truth, model.symmetry, model.centroid)
    re, te = pose_error(T, truth, model.symmetry, model.centroid)
    assert te < 0.8 * te0 and re < 0.5 * re0, (te, te0, np.rad2deg(re), np.rad2deg(re0))


def test_the_icp_trims_the_farthest_correspondences_and_refines_several_starts_at_once():
    """Part C seen noise-free, its points joined by 4 % stray ones 8 mm in front of its surface (a neighbour's edge
    in its mask): from three starts (3 deg / 2 mm off) refined together, each lands within 0.1 mm and 0.3 deg of the
    truth with the recipe's trim (0.95: the stray points are the farthest), and with every correspondence kept each
    stays more than twice as far off."""
    model, P, truth, rng = most_visible("part_c", 4, 5)
    est = make_pose_estimator(model, sb.perception_cfg().pose)
    stray = P[rng.choice(len(P), len(P) // 25, replace=False)]
    P = np.concatenate([P, stray * (1.0 - 0.008 / np.linalg.norm(stray, axis=1))[:, None]])
    starts = np.stack([truth @ transform(axis_angle(rng.normal(size=3), np.deg2rad(3.0)), rng.normal(size=3) * 0.002 / np.sqrt(3))
                       for _ in range(3)])
    errors = {}
    for trim in (0.95, 1.0):
        est.refiner.trim = trim
        T, _ = est.refiner.refine(P, starts, 40)
        errors[trim] = np.array([pose_error(t, truth, model.symmetry, model.centroid) for t in T])
    re, te = errors[0.95].T
    assert (te < 1e-4).all() and (np.rad2deg(re) < 0.3).all(), errors[0.95]
    assert errors[1.0][:, 1].min() > 2 * te.max(), errors


def test_a_point_pair_is_keyed_by_its_quantised_distance_and_angles():
    """p_i at the origin facing +z, p_j 2.5 distance steps along +x facing +x: |d| in bin 2, angle(n_i, d) = 90 deg,
    angle(n_j, d) = 0, angle(n_i, n_j) = 90 deg; with 12 bins of 30 deg over 2 pi (7 over [0, pi]) the key is
    ((2 * 7 + 3) * 7 + 0) * 7 + 3. Its alpha: p_j about x once n_i lies on +x (p_j goes to -z): -90 deg."""
    from types import SimpleNamespace

    from pickalo.runtime.ppf import PPFModel

    cfg = SimpleNamespace(distance_step=0.1, angle_bins=12, max_matches=100, peaks_per_ref=1)
    ppf = PPFModel(np.array([[0.0, 0.0, 0.0], [0.025, 0.0, 0.0]]), np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]), cfg, 0.1)
    first = ppf.ref == 0
    assert ppf.keys[first].tolist() == [((2 * 7 + 3) * 7 + 0) * 7 + 3]
    assert ppf.alpha[first][0] == pytest.approx(-np.pi / 2)


def test_the_part_s_own_points_moved_vote_for_where_they_were_moved():
    """Part C's PPF samples turned and moved by a known pose are a noise-free scene: the best-voted coarse pose lies
    within one angle bin (12 deg) and one distance step (4 mm) of it."""
    model = sb.sample_model("part_c")
    est = make_pose_estimator(model, sb.perception_cfg().pose)
    ppf, rng = est.ppf, np.random.default_rng(4)
    T = transform(random_rotation(rng), [0.02, -0.01, 0.5])
    S, N = ppf.points @ T[:3, :3].T + T[:3, 3], ppf.normals @ T[:3, :3].T
    poses, votes = ppf.poses(S, N, np.sort(rng.choice(len(S), 10, replace=False)))
    assert poses.shape == (10 * ppf.peaks, 4, 4) and votes.shape == (10 * ppf.peaks,)
    re, te = pose_error(poses[np.argmax(votes)], T, model.symmetry, model.centroid)
    assert np.rad2deg(re) < 360 / ppf.n_angle and te < ppf.d_step, (np.rad2deg(re), te)
