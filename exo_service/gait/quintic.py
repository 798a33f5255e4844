"""Quintic polynomials with position, velocity and acceleration fixed at both ends."""

from __future__ import annotations

import numpy as np


def quintic_coefficients(p0, p1, duration: float, v0=0.0, v1=0.0, a0=0.0, a1=0.0) -> np.ndarray:
    """Coefficients c (6, ...) of p(s) = sum c_i s^i, s in [0, duration], meeting the six end conditions.

    The ends may be arrays (one polynomial per element).
    """
    if not duration > 0:
        raise ValueError(f"a phase needs a positive duration, got {duration}")
    p0, p1, v0, v1, a0, a1 = (np.asarray(x, float) for x in (p0, p1, v0, v1, a0, a1))
    t = duration
    d = p1 - p0 - v0 * t - 0.5 * a0 * t**2
    dv = v1 - v0 - a0 * t
    da = a1 - a0
    c3 = (10 * d - 4 * dv * t + 0.5 * da * t**2) / t**3
    c4 = (-15 * d + 7 * dv * t - da * t**2) / t**4
    c5 = (6 * d - 3 * dv * t + 0.5 * da * t**2) / t**5
    return np.stack(np.broadcast_arrays(p0, v0, 0.5 * a0, c3, c4, c5))


def quintic_eval(c: np.ndarray, s, derivative: int = 0) -> np.ndarray:
    """The polynomial (or its first or second derivative) at times ``s`` (shape (...,) + c.shape[1:])."""
    s = np.asarray(s, float)[(Ellipsis,) + (None,) * (c.ndim - 1)]
    if derivative == 0:
        powers = [s**i for i in range(6)]
        return sum(c[i] * powers[i] for i in range(6))
    if derivative == 1:
        return sum(i * c[i] * s ** (i - 1) for i in range(1, 6))
    if derivative == 2:
        return sum(i * (i - 1) * c[i] * s ** (i - 2) for i in range(2, 6))
    raise ValueError("derivative must be 0, 1 or 2")


def rest_to_rest(tau, derivative: int = 0) -> np.ndarray:
    """The normalised time law 10 tau^3 - 15 tau^4 + 6 tau^5 (or a derivative in tau), tau clipped to [0, 1].

    It goes from 0 to 1 with zero velocity and acceleration at both ends; outside
    [0, 1] it is flat (0 or 1, derivatives 0). Factored forms: the planner calls
    this a thousand times a step, and the general polynomial cost three times as much.
    """
    t = np.clip(np.asarray(tau, float), 0.0, 1.0)
    if derivative == 0:
        return t**3 * (10.0 + t * (6.0 * t - 15.0))
    w = t * (1.0 - t)
    if derivative == 1:
        return 30.0 * w * w
    if derivative == 2:
        return 60.0 * w * (1.0 - 2.0 * t)
    raise ValueError("derivative must be 0, 1 or 2")


def peak_speed_factor() -> float:
    """Peak |p'| of a rest-to-rest quintic is this times |p1 - p0| / duration (15/8, at mid-phase)."""
    return 15.0 / 8.0
