"""Blended joint trajectories: rest to rest, within the UR5e's limits, no stop at the waypoints."""

from __future__ import annotations

import numpy as np
import pytest

from pickalo.runtime import timing

V, A = np.full(6, np.pi), np.full(6, 5.0)
DT = 1e-3


def rest_to_rest(d: float, v: float, a: float) -> float:
    """The analytic minimum time of one joint moving d from rest to rest."""
    return 2 * np.sqrt(d / a) if d < v * v / a else d / v + v / a


@pytest.mark.parametrize("d", [0.01, 0.5, 3.0])
def test_a_lone_segment_gets_the_trapezoidal_or_triangular_profile(d):
    W = np.zeros((2, 6))
    W[1, 2] = d
    assert timing.duration(W, V, A) == pytest.approx(rest_to_rest(d, np.pi, 5.0), rel=1e-9)
    assert timing.duration(W, V, A, speed=0.5) == pytest.approx(rest_to_rest(d, np.pi / 2, 1.25), rel=1e-9)


def test_random_paths_start_and_end_at_rest_on_their_waypoints_within_the_limits():
    rng = np.random.default_rng(0)
    for _ in range(100):
        W = rng.uniform(-1, 1, (int(rng.integers(2, 9)), 6)) * rng.uniform(0.01, 2.0)
        speed = float(rng.uniform(0.2, 1.0))
        t, q, qd = timing.sample(W, V, A, DT, speed)
        np.testing.assert_allclose(q[0], W[0], atol=1e-12)
        np.testing.assert_allclose(q[-1], W[-1], atol=1e-9)
        assert np.abs(qd[0]).max() < 1e-9 and np.abs(qd[-1]).max() < 1e-9
        assert np.abs(qd).max() <= np.pi * speed * (1 + 1e-9)
        assert np.abs(np.diff(qd, axis=0)).max() / DT <= 5.0 * speed**2 * (1 + 1e-6)  # no velocity jump
        assert np.abs(np.diff(q, axis=0)).max() <= np.pi * speed * DT * (1 + 1e-9)


def test_a_bent_line_is_crossed_without_stopping_and_its_corners_cut_by_at_most_a_b2_over_8():
    s = np.linspace(0.0, 1.0, 6)[:, None]
    W = s * np.array([0.9, -0.5, 0.4, 0.0, 0.2, 0.0])
    W[1:-1] += np.random.default_rng(1).normal(0.0, 0.01, (4, 6))  # a slightly bent line
    stops = sum(rest_to_rest(float(np.max(np.abs(b - a))), np.pi, 5.0) for a, b in zip(W, W[1:]))
    tr = timing.trajectory(W, V, A)
    assert tr.duration < 0.55 * stops  # stopping at each waypoint would take about twice as long ...
    assert tr.duration < 1.2 * rest_to_rest(0.9, np.pi, 5.0)  # ... as the one straight move it nearly is
    q, _ = tr.state(np.linspace(0, tr.duration, 20001))
    for i in range(1, len(W) - 1):
        nearest = np.abs(q - W[i]).max(axis=1).min()
        assert nearest <= 5.0 * tr.b[i] ** 2 / 8 + 1e-6


def test_path_points_are_no_further_apart_than_the_step():
    W = np.array([[0.0] * 6, [1.0, 0.5, 0, 0, 0, 0], [1.0, -0.5, 0.3, 0, 0, 0]])
    P = timing.path_points(timing.trajectory(W, V, A), 0.01)
    assert np.abs(np.diff(P, axis=0)).max() <= 0.01
    np.testing.assert_allclose(P[[0, -1]], W[[0, -1]], atol=1e-9)
    rng = np.random.default_rng(3)
    for _ in range(50):  # any path, any speed
        W = rng.normal(size=(int(rng.integers(2, 7)), 6)) * rng.uniform(0.01, 1.0)
        tr = timing.trajectory(W, V, A, rng.uniform(0.2, 1.0))
        t = timing.path_times(tr, 0.01)
        assert np.all(np.diff(t) >= 0) and t[0] == 0.0 and t[-1] == tr.duration
        assert np.abs(np.diff(tr.state(t)[0], axis=0)).max() <= 0.01


def test_path_points_follow_the_path_not_the_clock():
    # A rest-to-rest move of one joint: as many points as its length needs, though it accelerates for half its time.
    for length in (0.05, 0.5, 2.0):
        W = np.zeros((2, 6))
        W[1, 0] = length
        tr = timing.trajectory(W, V, A)
        assert len(timing.path_points(tr, 0.01)) <= np.ceil(length / 0.01) + 2
        assert tr.duration * np.pi / 0.01 > 1.3 * length / 0.01  # evenly in time: 30-100 % more
