"""Time a joint path like a UR `movej` sequence with blending: one motion, no stop at the waypoints.

The path is the waypoints joined by straight joint-space segments, each crossed at a
constant velocity; at every waypoint a parabolic blend of constant acceleration turns one
segment's velocity into the next (linear segments with parabolic blends through via
points). The robot starts and ends at rest, exactly on the first and last waypoint;
inside, a blend cuts its waypoint's corner by at most a * b^2 / 8 per joint (b: the
blend's duration), so a nearly straight run of a few waypoints takes about as long as one
segment would. Segment durations start at the fastest the speed limits allow and grow
until the blends fit between them within the acceleration limits (a blend spans at most
half of each neighbouring segment, so many very short segments are crossed slower); a lone
segment gets the rest-to-rest trapezoidal (or, when short, triangular) profile. All joints share the segment and blend
times, so every joint is within its limits. The planner validates these exact samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from pickalo.runtime.errors import InputError
from pickalo.runtime.geometry import F64

_ITERATIONS = 30  # local refinements of too-short segments, before one global scaling makes all fit


@dataclass(frozen=True)
class Trajectory:
    """Linear segments (velocities V, durations T) joined by parabolic blends (durations b, centred at tau)."""

    W: F64  # (n + 1, dof) waypoints, repeated ones dropped
    V: F64  # (n, dof) segment velocities
    T: F64  # (n,) segment durations (waypoint to waypoint, of the unblended lines)
    b: F64  # (n + 1,) blend durations, one per waypoint
    tau: F64  # (n + 1,) times at which the lines pass the waypoints

    @property
    def duration(self) -> float:
        return float(self.tau[-1] + self.b[-1] / 2) if len(self.T) else 0.0

    @property
    def V_rest(self) -> F64:
        """(n + 2, dof) the segment velocities with rest before and after: each blend's in and out velocity."""
        rest = np.zeros((1, self.W.shape[1]))
        return np.vstack([rest, self.V, rest])

    def state(self, t: ArrayLike) -> tuple[F64, F64]:
        """Joint positions and velocities at times t (clipped to the motion)."""
        t = np.clip(np.asarray(t, dtype=np.float64).reshape(-1), 0.0, self.duration)
        W, V, tau, b = self.W, self.V, self.tau, self.b
        if not len(V):
            return np.repeat(W[:1], len(t), axis=0), np.zeros((len(t), W.shape[1]))
        seg = np.clip(np.searchsorted(tau, t, side="right") - 1, 0, len(V) - 1)
        return _state(t, seg, np.ascontiguousarray(W), np.ascontiguousarray(self.V_rest), tau, b)


@njit(cache=True)
def _state(t: F64, seg: np.ndarray, W: F64, Vp: F64, tau: F64, b: F64) -> tuple[F64, F64]:
    """Trajectory.state's positions and velocities at times t on lines seg (Vp: V_rest), compiled: on the line, then
    inside any blend whose span holds t (the later blend wins where two spans touch)."""
    K, dof = t.shape[0], W.shape[1]
    q, qd = np.empty((K, dof)), np.empty((K, dof))
    for k in range(K):
        i = seg[k]
        for j in range(dof):
            q[k, j] = W[i, j] + Vp[i + 1, j] * (t[k] - tau[i])
            qd[k, j] = Vp[i + 1, j]
        for i in range(b.shape[0]):
            if not b[i] > 0 or not abs(t[k] - tau[i]) <= b[i] / 2 + 1e-12:  # rounding must not drop the end point
                continue
            s = min(max(t[k] - tau[i] + b[i] / 2, 0.0), b[i])
            for j in range(dof):
                acc = (Vp[i + 1, j] - Vp[i, j]) / b[i]
                q[k, j] = W[i, j] + Vp[i, j] * (t[k] - tau[i]) + 0.5 * acc * s * s
                qd[k, j] = Vp[i, j] + acc * s
    return q, qd


@njit(cache=True)
def _segment_times(D: F64, v: F64, a: F64, iterations: int) -> F64:
    """trajectory()'s segment durations: each at the fastest the speed limits allow, then grown until half of each
    neighbouring blend fits in it (compiled: ~10 refinements of a 3-waypoint path cost ~0.3 ms in numpy)."""
    n, dof = D.shape
    T = np.zeros(n)
    for i in range(n):
        for j in range(dof):
            T[i] = max(T[i], abs(D[i, j]) / v[j])  # cruise at the speed limit
    for _ in range(iterations):
        need = _needs(D, T, a)
        short = need > T * (1 + 1e-9)
        if not short.any():
            break
        # A lone segment's need falls as 1/T: the geometric mean lands on its fixed point at once.
        T = np.where(short, np.sqrt(T * need), T)
    need = _needs(D, T, a)
    worst = 0.0
    for i in range(n):
        worst = max(worst, need[i] / T[i])
    return T * max(1.0, np.sqrt(worst))  # every T times k: every need over k; all fit


@njit(cache=True)
def _needs(D: F64, T: F64, a: F64) -> F64:
    """The time each segment must last so that half of each neighbouring blend fits in it."""
    b = _blends(D / T.reshape(-1, 1), a)
    return (b[:-1] + b[1:]) / 2


@njit(cache=True)
def _blends(V: F64, a: F64) -> F64:
    """Blend durations at the waypoints: the velocity change at full acceleration (rest at both ends)."""
    n, dof = V.shape
    b = np.zeros(n + 1)
    for i in range(n + 1):
        for j in range(dof):
            vi = V[i, j] if i < n else 0.0
            vp = V[i - 1, j] if i > 0 else 0.0
            b[i] = max(b[i], abs(vi - vp) / a[j])
    return b


def _check(waypoints: ArrayLike, vmax: ArrayLike, amax: ArrayLike, speed: float) -> tuple[F64, F64, F64]:
    W = np.asarray(waypoints, dtype=np.float64)
    if W.ndim != 2 or W.shape[0] < 1 or not np.all(np.isfinite(W)):
        raise InputError(f"a joint trajectory is an (N, dof) array of finite angles, got shape {W.shape}")
    v = np.broadcast_to(np.asarray(vmax, dtype=np.float64), W.shape[1:]) * speed
    a = np.broadcast_to(np.asarray(amax, dtype=np.float64), W.shape[1:]) * speed * speed
    if not 0.0 < speed <= 1.0 or np.any(v <= 0) or np.any(a <= 0):
        raise InputError(f"speed must be in (0, 1] and the limits positive; got speed={speed}")
    return W, v, a


def trajectory(waypoints: ArrayLike, vmax: ArrayLike, amax: ArrayLike, speed: float = 1.0) -> Trajectory:
    """The blended, time-parameterised motion through the waypoints at a fraction `speed` of the limits."""
    W, v, a = _check(waypoints, vmax, amax, speed)
    keep = np.concatenate([[True], np.max(np.abs(np.diff(W, axis=0)), axis=1) > 1e-12])
    W = W[keep]
    D = np.diff(W, axis=0)
    if not len(D):  # standing still
        return Trajectory(W, np.zeros((0, W.shape[1])), np.zeros(0), np.zeros(1), np.zeros(1))
    T = _segment_times(np.ascontiguousarray(D), np.ascontiguousarray(v), np.ascontiguousarray(a), _ITERATIONS)
    V = D / T[:, None]
    b = _blends(np.ascontiguousarray(V), np.ascontiguousarray(a))
    tau = b[0] / 2 + np.concatenate([[0.0], np.cumsum(T)])
    return Trajectory(W, V, T, b, tau)


def duration(waypoints: ArrayLike, vmax: ArrayLike, amax: ArrayLike, speed: float = 1.0) -> float:
    """Seconds the blended motion takes, from rest to rest."""
    return trajectory(waypoints, vmax, amax, speed).duration


def sample(waypoints: ArrayLike, vmax: ArrayLike, amax: ArrayLike, dt: float, speed: float = 1.0) -> tuple[F64, F64, F64]:
    """(t, q, qd) sampled every `dt` seconds over the whole motion, end point included."""
    tr = trajectory(waypoints, vmax, amax, speed)
    t = np.arange(max(1, int(np.ceil(tr.duration / dt))) + 1) * dt
    q, qd = tr.state(t)  # the last sample, at or just past the end, is the end at rest
    return t, q, qd


def path_times(tr: Trajectory, step: float) -> F64:
    """Times along a motion at which its configurations are at most `step` apart (max-norm), spaced by the path the
    joints cover rather than by the clock: a rest-to-rest move spends much of its time accelerating, and samples
    evenly spaced in time would check its slow ends about twice as densely as needed."""
    if tr.duration <= 0.0:
        return np.zeros(1)
    # The motion's pieces, in order: blend 0, line 0, blend 1, ..., blend n. On each, the fastest joint's speed f is
    # at most the chord between its end values: constant on a line, and on a blend (every joint's velocity linear
    # in t) a maximum of convex functions. S, the integral of that chord, bounds every joint's travel.
    n = len(tr.T)
    speed = np.max(np.abs(tr.V_rest), axis=1)  # (n + 2,)
    ta = np.empty(2 * n + 1)
    ta[0::2], ta[1::2] = tr.tau - tr.b / 2, tr.tau[:-1] + tr.b[:-1] / 2
    fa, fb = np.empty(2 * n + 1), np.empty(2 * n + 1)
    fa[0::2], fb[0::2] = speed[:-1], speed[1:]
    fa[1::2] = fb[1::2] = speed[1:-1]
    d = np.maximum(np.diff(np.append(ta, tr.duration)), 0.0)
    S0 = np.concatenate([[0.0], np.cumsum(d * (fa + fb) / 2)])
    # Levels `step` apart along S; each one's time solves fa u + (fb - fa) u^2 / (2 d) = x on its piece.
    spacing = step * (1 - 1e-9)  # rounding must not stretch a gap past the step
    L = np.arange(1, int(np.ceil(S0[-1] / spacing))) * spacing
    p = np.clip(np.searchsorted(S0, L, side="right") - 1, 0, len(d) - 1)
    x, c = L - S0[p], np.where(d[p] > 0, (fb[p] - fa[p]) / (2 * np.maximum(d[p], 1e-300)), 0.0)
    root = fa[p] + np.sqrt(np.maximum(fa[p] ** 2 + 4 * c * x, 0.0))
    u = np.where(root > 0, 2 * x / np.maximum(root, 1e-300), 0.0)
    return np.concatenate([[0.0], np.minimum(ta[p] + np.minimum(u, d[p]), tr.duration), [tr.duration]])


def path_points(tr: Trajectory, step: float) -> F64:
    """Configurations along a motion at most `step` apart (max-norm): what collision checks must see."""
    return tr.state(path_times(tr, step))[0]
