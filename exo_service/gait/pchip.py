"""Monotone piecewise-cubic interpolation (PCHIP), built and sampled cheaply.

The same interpolant as ``scipy.interpolate.PchipInterpolator`` (Fritsch-Carlson
slopes, the one-sided three-point ends of Moler's pchiptx; tests hold the two
equal to rounding). The planner builds one per phase and samples it thousands of
times a step: scipy's validation and generic evaluation took half of a step's
planning time, which is on the way from the confirming frame to the first plan.
"""

from __future__ import annotations

import numpy as np
from numba import njit


def pchip_slopes(h: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Slopes dy/dx (M, K) at the knots, from the spacings ``h`` (M - 1, 1) and the secants ``m`` (M - 1, K)."""
    d = np.empty((len(m) + 1, m.shape[1]))
    if len(m) == 1:
        d[:] = m
        return d
    w1 = 2.0 * h[1:] + h[:-1]
    w2 = h[1:] + 2.0 * h[:-1]
    # Where neighbouring secants differ in sign or one is flat the knot is an extremum: slope 0.
    flat = (np.sign(m[1:]) != np.sign(m[:-1])) | (m[1:] == 0.0) | (m[:-1] == 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        inner = (w1 + w2) / (w1 / m[:-1] + w2 / m[1:])
    d[1:-1] = np.where(flat, 0.0, inner)
    d[0] = _end_slope(h[0], h[1], m[0], m[1])
    d[-1] = _end_slope(h[-1], h[-2], m[-1], m[-2])
    return d


def _end_slope(h0, h1, m0, m1) -> np.ndarray:
    d = ((2.0 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
    # Shape preserving: never against the end secant, nor over three times it past an extremum.
    d = np.where(np.sign(d) != np.sign(m0), 0.0, d)
    return np.where((np.sign(m0) != np.sign(m1)) & (np.abs(d) > 3.0 * np.abs(m0)), 3.0 * m0, d)


class Pchip:
    """q(u) through values ``y`` (M, K) at increasing knots ``x`` (M,), M >= 2; extrapolated by the end cubics."""

    def __init__(self, x, y):
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        if x.ndim != 1 or len(x) < 2 or y.shape[0] != len(x) or y.ndim != 2:
            raise ValueError(f"knots (M,) with M >= 2 and values (M, K) expected, got {x.shape} and {y.shape}")
        if not np.all(np.diff(x) > 0):
            raise ValueError("knots must be strictly increasing")
        h = np.diff(x)[:, None]
        m = np.diff(y, axis=0) / h
        d = pchip_slopes(h, m)
        self.x = x
        # Per interval, in s = u - x_i: y_i + d_i s + c2 s^2 + c3 s^3.
        self.c = np.stack([y[:-1], d[:-1], (3.0 * m - 2.0 * d[:-1] - d[1:]) / h, (d[:-1] + d[1:] - 2.0 * m) / h**2])

    def __call__(self, u, derivative: int = 0) -> np.ndarray:
        """q (or dq/du, d2q/du2) at ``u`` (n,): (n, K)."""
        return self.derivatives(u, derivative)[derivative]

    def derivatives(self, u, upto: int = 2) -> list[np.ndarray]:
        """[q, dq/du, ...] up to the ``upto``-th derivative at ``u`` (n,), each (n, K), from one interval lookup."""
        if upto not in (0, 1, 2):
            raise ValueError("derivative must be 0, 1 or 2")
        u = np.ascontiguousarray(u, dtype=float).reshape(-1)
        out = np.empty((upto + 1, len(u), self.c.shape[2]))
        _evaluate(self.x, self.c, u, out)
        return list(out)


@njit(cache=True)
def _evaluate(x, c, u, out):
    # The interval with x_i <= u < x_(i+1), the last one closed (as scipy's PPoly); outside, the end cubics.
    last = len(x) - 2
    upto = out.shape[0] - 1
    for n in range(len(u)):
        i = min(max(np.searchsorted(x, u[n], side="right") - 1, 0), last)
        s = u[n] - x[i]
        for k in range(c.shape[2]):
            c0, c1, c2, c3 = c[0, i, k], c[1, i, k], c[2, i, k], c[3, i, k]
            out[0, n, k] = c0 + s * (c1 + s * (c2 + s * c3))
            if upto >= 1:
                out[1, n, k] = c1 + s * (2.0 * c2 + 3.0 * s * c3)
            if upto == 2:
                out[2, n, k] = 2.0 * c2 + 6.0 * s * c3
