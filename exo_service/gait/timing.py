"""The time law u(t) along a geometric path q(u): the fastest within joint speed, acceleration and jerk limits.

The time-optimal law is TOPP-RA on a grid (Pham and Pham, "A new approach to time-optimal
path parameterization based on reachability analysis", 2018): with x = du/dt squared and
v = d2u/dt2 piecewise constant between grid points, x[i+1] = x[i] + 2 du v[i]; a backward
pass finds the largest x each grid point may have and still stop at the end, a forward
pass takes the largest v allowed. Joint speed and acceleration bound x and v at every
grid point (|q' du/dt| <= speed, |q' v + q'' x| <= acceleration), and the jerk of a
passage through a point where q' vanishes bounds x there (|q'''| (du/dt)^3 <= jerk).
The law's acceleration then jumps (bang-bang), so it is averaged over a window of
``smoothing_s``: a moving average of u(t), exact for a piecewise-quadratic u, whose
acceleration is continuous and whose jerk is the jump divided by the window. What
remains over a limit after that (a few per cent, where the average meets a sharp bend
of the path) is removed by stretching time uniformly.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# The kernels are cached on disk (cache=True): compiled afresh they cost a new process about 4 s of CPU, which
# the planner's warm-up would take from perception sharing its core.

@njit(cache=True)
def _bounds(dq, ddq, x, amax):
    """The interval of path accelerations v allowed at a grid point with state x (lo > hi: none)."""
    lo, hi = -1e300, 1e300
    for j in range(dq.shape[0]):
        c = ddq[j] * x
        d = dq[j]
        if abs(d) > 1e-12:
            a, b = (-amax - c) / d, (amax - c) / d
            if a > b:
                a, b = b, a
            lo, hi = max(lo, a), min(hi, b)
        elif abs(c) > amax:
            return 1.0, -1.0
    return lo, hi


@njit(cache=True)
def _reachable(dq, ddq, x, amax, delta, k_next):
    lo, hi = _bounds(dq, ddq, x, amax)
    return max(lo, -x / (2.0 * delta)) <= min(hi, (k_next - x) / (2.0 * delta))


@njit(cache=True)
def topp_grid(dq, ddq, xmax, delta, amax):
    """x = (du/dt)^2 (N,) at N grid points du apart, at rest at both ends, the fastest the bounds allow.

    ``dq``, ``ddq``: (N, J) first and second path derivatives; ``xmax`` (N,): the state
    bounds (speed and jerk); ``amax``: the joint acceleration limit.
    """
    n = len(xmax)
    k = np.empty(n)
    k[n - 1] = 0.0
    for i in range(n - 2, -1, -1):
        top = xmax[i]
        if _reachable(dq[i], ddq[i], top, amax, delta, k[i + 1]):
            k[i] = top
            continue
        lo, hi = 0.0, top  # x = 0 (standing still, v = 0) is always reachable
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if _reachable(dq[i], ddq[i], mid, amax, delta, k[i + 1]):
                lo = mid
            else:
                hi = mid
        k[i] = lo
    x = np.empty(n)
    x[0] = 0.0
    for i in range(n - 1):
        lo, hi = _bounds(dq[i], ddq[i], x[i], amax)
        v = min(hi, (k[i + 1] - x[i]) / (2.0 * delta))
        x[i + 1] = min(max(x[i] + 2.0 * delta * v, 0.0), k[i + 1])
    return x


@njit(cache=True)
def lower_over(bound, lo, hi, value):
    """bound[i] = min(bound[i], value[k]) for every i in [lo[k], hi[k]), in place."""
    for k in range(len(lo)):
        for i in range(max(lo[k], 0), min(hi[k], len(bound))):
            if value[k] < bound[i]:
                bound[i] = value[k]


@njit(cache=True)
def _raw_law(tg, u, ud, udd, integral, t, out):
    """u, du/dt, d2u/dt2 and the integral of u of a piecewise-quadratic law (grid times ``tg``) at ``t``
    into ``out`` (4, n): at rest before 0 and after the end."""
    end = tg[-1]
    last = len(udd) - 1
    for n in range(len(t)):
        tn = t[n]
        tc = min(max(tn, 0.0), end)
        i = min(max(np.searchsorted(tg, tc, side="right") - 1, 0), last)
        s = tc - tg[i]
        a = udd[i]
        out[0, n] = u[i] + ud[i] * s + 0.5 * a * s * s
        inside = 0.0 < tn < end
        out[1, n] = ud[i] + a * s if inside else 0.0
        out[2, n] = a if inside else 0.0
        out[3, n] = integral[i] + u[i] * s + ud[i] * s * s / 2.0 + a * s * s * s / 6.0 + u[-1] * max(tn - end, 0.0)


@njit(cache=True)
def averaged_law(tg, u, ud, udd, integral, window, stretch, t, out):
    """u, du/dt and d2u/dt2 of the averaged law (see :class:`OptimalLaw`) at times ``t`` into ``out`` (3, n)."""
    ts = t / stretch
    hi = np.empty((4, len(t)))
    lo = np.empty((4, len(t)))
    _raw_law(tg, u, ud, udd, integral, ts, hi)
    _raw_law(tg, u, ud, udd, integral, ts - window, lo)
    for n in range(len(t)):
        out[0, n] = (hi[3, n] - lo[3, n]) / window
        out[1, n] = (hi[0, n] - lo[0, n]) / window / stretch
        out[2, n] = (hi[1, n] - lo[1, n]) / window / stretch**2


@njit(cache=True)
def limit_excess(tg, u, ud, udd, integral, window, stretch, d1, h, dt, v, a, j, f):
    """How much slower a motion must go at each of its samples ``f`` (n,), every ``dt`` from 0, to keep every
    limit with a small margin: the speed over its limit, or the square or cube root of the acceleration's
    or jerk's share (differences of the sampled rates, as the plan is checked).

    The law as :meth:`OptimalLaw.arrays` gives it; ``d1`` (N, J): the path's first derivative tabulated
    every ``h`` of u from 0, interpolated linearly (as :meth:`.plan.Motion.path`).
    """
    n, joints = len(f), d1.shape[1]
    rates = np.empty((3, n))
    averaged_law(tg, u, ud, udd, integral, window, stretch, np.arange(n) * dt, rates)
    top, last = (len(d1) - 1) * h, len(d1) - 2
    qd = np.empty((n, joints))
    for m in range(n):
        x = min(max(rates[0, m], 0.0), top) / h
        i = min(int(x), last)
        fr = x - i
        for k in range(joints):
            qd[m, k] = (d1[i, k] + fr * (d1[i + 1, k] - d1[i, k])) * rates[1, m]
    vmax, amax, jmax = 0.995 * v, 0.99 * a, 0.98 * j
    for m in range(n):
        top_speed = 0.0
        for k in range(joints):
            if not np.isfinite(qd[m, k]):
                top_speed = np.inf  # max() would drop a NaN: a rate that is none exceeds every limit
                break
            top_speed = max(top_speed, abs(qd[m, k]))
        f[m] = top_speed / vmax
    for m in range(n - 1):
        acc = 0.0
        for k in range(joints):
            acc = max(acc, abs(qd[m + 1, k] - qd[m, k]))
        ra = np.sqrt(acc / dt / amax)
        f[m] = max(f[m], ra)
        f[m + 1] = max(f[m + 1], ra)
    for m in range(n - 2):
        jerk = 0.0
        for k in range(joints):
            jerk = max(jerk, abs((qd[m + 2, k] - qd[m + 1, k]) - (qd[m + 1, k] - qd[m, k])))
        rj = np.cbrt(jerk / dt**2 / jmax)
        for o in range(3):
            f[m + o] = max(f[m + o], rj)


class OptimalLaw:
    """The moving average, over ``window`` s, of a TOPP-RA law on the grid ``u`` (N,) with states ``x``.

    ``u(t)`` for t in [0, duration]: 0 before, ``u[-1]`` after; ``stretch`` > 1 slows it uniformly.
    """

    def __init__(self, u: np.ndarray, x: np.ndarray, window: float):
        du = np.diff(u)
        rate = np.sqrt(np.maximum(x, 0.0))
        dt = 2.0 * du / np.maximum(rate[:-1] + rate[1:], 1e-12)
        self._t = np.concatenate([[0.0], np.cumsum(dt)])
        self._u, self._ud = u, rate
        self._udd = np.diff(x) / (2.0 * du)                                     # per interval
        # The integral of u(t) at every grid time, for the moving average of u itself.
        piece = u[:-1] * dt + rate[:-1] * dt**2 / 2.0 + self._udd * dt**3 / 6.0
        self._int = np.concatenate([[0.0], np.cumsum(piece)])
        self.window = float(window)
        self.stretch = 1.0
        self.topp_duration = float(self._t[-1])

    @property
    def duration(self) -> float:
        return (self.topp_duration + self.window) * self.stretch

    def _raw(self, t: np.ndarray) -> np.ndarray:
        """u, du/dt, d2u/dt2 and the integral of u of the unaveraged law at times t (any), (4, n)."""
        t = np.ascontiguousarray(t, dtype=float).reshape(-1)
        out = np.empty((4, len(t)))
        _raw_law(self._t, self._u, self._ud, self._udd, self._int, t, out)
        return out

    def raw_u(self, t) -> np.ndarray:
        """u of the law before its average, at times ``t`` of the averaged law (unstretched)."""
        return self._raw(np.atleast_1d(np.asarray(t, float)))[0]

    def arrays(self) -> tuple:
        """The law as :func:`averaged_law` takes it."""
        return self._t, self._u, self._ud, self._udd, self._int, self.window, self.stretch

    def __call__(self, t, upto: int = 2) -> list[np.ndarray]:
        """[u, du/dt, d2u/dt2][:upto + 1] at times ``t`` (from the law's start)."""
        t = np.ascontiguousarray(np.atleast_1d(np.asarray(t, float)).reshape(-1))
        out = np.empty((3, len(t)))
        averaged_law(*self.arrays(), t, out)
        return list(out[: upto + 1])


def rest_to_rest_min_time(distance: float, v: float, a: float, j: float) -> float:
    """The least time (s) to move ``distance`` from rest to rest with |speed| <= v, |accel| <= a, |jerk| <= j.

    The seven-segment jerk-limited profile (a lower bound on any motion covering the distance).
    """
    d = abs(distance)
    if d == 0.0:
        return 0.0
    ta = min(a / j, math.sqrt(v / j))             # jerk phase; the acceleration reached is j ta
    ap = j * ta
    tc = max(v / ap - ta, 0.0)                     # constant-acceleration phase at speed v
    vp = ap * (ta + tc)
    d_accel = vp * (2 * ta + tc) / 2.0          # from rest to vp, symmetric: at vp / 2 on average
    if 2.0 * d_accel <= d:
        return 2.0 * (2 * ta + tc) + (d - 2.0 * d_accel) / vp
    # Short: speed v not reached. Search the peak speed by bisection on the distance it covers.
    lo, hi = 0.0, vp
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        ta_m = min(a / j, math.sqrt(mid / j))
        tc_m = max(mid / (j * ta_m) - ta_m, 0.0)
        if mid * (2 * ta_m + tc_m) <= d:
            lo = mid
        else:
            hi = mid
    ta_m = min(a / j, math.sqrt(lo / j))
    tc_m = max(lo / (j * ta_m) - ta_m, 0.0) if lo > 0 else 0.0
    return 2.0 * (2 * ta_m + tc_m)
