"""The L0 solver the project does not use, kept to compare against: a banded Cholesky compiled by numba.

Left-looking within each column's skyline. benchmarks/bench_perception.py times it against the one
in use (SciPy's LAPACK wrappers dpbtrf / dpbtrs, exo_service/perception/banded.py) on the same
systems, so the choice is measured again on every run.
"""

import numpy as np
from numba import njit

from exo_service.perception.banded import _check_structure


def solve(flat, offsets, kds, starts, stops, perm, s, rhs):
    """As exo_service.perception.banded.shifted_banded_solve, with the same checks around it."""
    flat = np.ascontiguousarray(flat, dtype=np.float64)
    rhs = np.ascontiguousarray(rhs, dtype=np.float64)
    offsets, kds, starts, stops, perm = (np.ascontiguousarray(a, dtype=np.int64)
                                         for a in (offsets, kds, starts, stops, perm))
    if rhs.ndim != 2 or rhs.shape[0] != len(perm):
        raise ValueError(f"rhs must be (N, C) with N = {len(perm)}, got {rhs.shape}")
    _check_structure(flat, offsets, kds, starts, stops, perm)
    out = np.empty_like(rhs)
    if _solve_blocks(flat, offsets, kds, starts, stops, perm, float(s), rhs, out) >= 0:
        raise ValueError("not positive definite")
    return out


@njit(cache=False, nogil=True)
def _solve_blocks(flat, offsets, kds, starts, stops, perm, s, rhs, out):
    """Factor and solve every block; -1 on success, else the first failing block."""
    nrhs = rhs.shape[1]
    for b in range(len(kds)):
        lo, hi, kd = starts[b], stops[b], kds[b]
        n = hi - lo
        ld = kd + 1
        u = s * flat[offsets[b]:offsets[b] + ld * n]
        for c in range(n):
            u[c * ld + kd] += 1.0
        first = _envelope(u, n, kd)
        if not _factor(u, n, kd, first):
            return b
        y = np.empty(n)
        for j in range(nrhs):
            for r in range(n):
                y[r] = rhs[perm[lo + r], j]
            _substitute(u, n, kd, first, y)
            for r in range(n):
                out[perm[lo + r], j] = y[r]
    return -1


@njit(cache=False, nogil=True)
def _envelope(u, n, kd):
    """Per column, its first row with a non-zero: Cholesky fills nothing above it (the skyline)."""
    ld = kd + 1
    first = np.empty(n, dtype=np.int64)
    for c in range(n):
        col = c * ld + kd - c
        r = max(0, c - kd)
        while r < c and u[col + r] == 0.0:
            r += 1
        first[c] = r
    return first


@njit(cache=False, nogil=True)
def _factor(u, n, kd, first):
    """In place: the upper band of A becomes U with A = U^T U (left-looking, by columns, within the skyline)."""
    ld = kd + 1
    for c in range(n):
        fc = first[c]
        col = c * ld + kd - c  # index of (r, c) is col + r
        for r in range(fc, c):
            rcol = r * ld + kd - r
            acc = u[col + r]
            for i in range(max(fc, first[r]), r):
                acc -= u[rcol + i] * u[col + i]
            u[col + r] = acc / u[rcol + r]
        acc = u[col + c]
        for i in range(fc, c):
            acc -= u[col + i] * u[col + i]
        if not acc > 0.0 or not np.isfinite(acc):
            return False
        u[col + c] = np.sqrt(acc)
    return True


@njit(cache=False, nogil=True)
def _substitute(u, n, kd, first, y):
    """In place: y becomes x with U^T U x = y."""
    ld = kd + 1
    for c in range(n):
        col = c * ld + kd - c
        acc = y[c]
        for r in range(first[c], c):
            acc -= u[col + r] * y[r]
        y[c] = acc / u[col + c]
    for c in range(n - 1, -1, -1):
        col = c * ld + kd - c
        y[c] /= u[col + c]
        x = y[c]
        for r in range(first[c], c):
            y[r] -= u[col + r] * x
