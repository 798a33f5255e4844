"""Banded Cholesky of block-diagonal systems (I + s G) x = b, through SciPy's LAPACK wrappers.

Nothing here hands a pointer to native code: SciPy's f2py wrappers of LAPACK's
``dpbtrf`` / ``dpbtrs`` take numpy arrays, check their types and shapes, and derive
the band and sizes from them (numba calling LAPACK through raw addresses crashed
the process). They are called directly, not through ``cholesky_banded`` /
``cho_solve_banded``, whose checks of their own cost more than the solve for the
small blocks here; the block structure is checked here instead, so a bad one is a
ValueError naming what is wrong.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dpbtrf, dpbtrs


class BandedSystem:
    """(I + s G) for block-diagonal banded G, its structure checked once; :meth:`solve` for any shift s.

    ``flat`` holds each block's upper band column-major ((kd + 1) values per column,
    entry (r, c), r <= c, at row kd + r - c of column c), block b at ``offsets[b]``,
    over rows ``starts[b]:stops[b]`` of the system in the order ``perm`` (system row
    r is original row perm[r]). The arrays are copied: what was checked cannot change.
    Raises ValueError when the structure is inconsistent.
    """

    def __init__(self, flat: np.ndarray, offsets: np.ndarray, kds: np.ndarray, starts: np.ndarray,
                 stops: np.ndarray, perm: np.ndarray):
        for name, a in (("offsets", offsets), ("kds", kds), ("starts", starts), ("stops", stops), ("perm", perm)):
            if np.asarray(a).dtype.kind not in "iu":
                raise ValueError(f"banded blocks: {name} must be integers, got {np.asarray(a).dtype}")
        if np.iscomplexobj(flat) or not np.isfinite(flat).all():
            raise ValueError("banded blocks: the bands must be real and finite")
        self._flat = np.array(flat, dtype=np.float64, order="C", copy=True)
        self._offsets, self._kds, self._starts, self._stops, self._perm = (
            np.array(a, dtype=np.int64, order="C", copy=True) for a in (offsets, kds, starts, stops, perm))
        _check_structure(self._flat, self._offsets, self._kds, self._starts, self._stops, self._perm)
        # Per block, in Python integers: (offset, kd, n, its rows).
        self._blocks = [(int(o), int(k), int(b - a), self._perm[a:b])
                        for o, k, a, b in zip(self._offsets, self._kds, self._starts, self._stops) if b > a]
        self.n = len(self._perm)

    def solve(self, s: float, rhs: np.ndarray) -> np.ndarray:
        """x with (I + s G) x = rhs, rhs (N, C). ValueError if the matrix is not positive definite."""
        if np.iscomplexobj(rhs):
            raise ValueError("rhs must be real")
        rhs = np.ascontiguousarray(rhs, dtype=np.float64)
        if rhs.ndim != 2 or rhs.shape[0] != self.n:
            raise ValueError(f"rhs must be (N, C) with N = {self.n}, got {rhs.shape}")
        if not (np.isfinite(s) and s >= 0):
            raise ValueError(f"shift must be finite and >= 0, got {s}")
        out = np.empty_like(rhs)
        flat = self._flat
        for b, (offset, kd, n, rows) in enumerate(self._blocks):
            # Column-major upper band, (kd + 1) values a column, is LAPACK's upper form transposed.
            with np.errstate(over="ignore"):
                ab = (s * flat[offset:offset + (kd + 1) * n]).reshape(n, kd + 1).T.copy()
            ab[kd] += 1.0
            if not np.isfinite(ab).all():
                raise ValueError(f"banded system of block {b} overflows at shift {s:g}")
            # ab is (kd + 1, n), rhs[rows] (n, C): the wrappers take kd and n from these shapes.
            factor, info = dpbtrf(ab, lower=0, overwrite_ab=1)
            if info != 0:
                raise ValueError(f"banded system of block {b} is not positive definite" if info > 0 else
                                 f"dpbtrf refused block {b} (argument {-info})")
            x, info = dpbtrs(factor, rhs[rows], lower=0, overwrite_b=1)
            if info != 0:
                raise ValueError(f"dpbtrs refused block {b} (argument {-info})")
            out[rows] = x
        if not np.isfinite(out).all():
            raise ValueError("banded solve gave non-finite values (non-finite bands or right-hand side)")
        return out


def shifted_banded_solve(flat: np.ndarray, offsets: np.ndarray, kds: np.ndarray, starts: np.ndarray,
                         stops: np.ndarray, perm: np.ndarray, s: float, rhs: np.ndarray) -> np.ndarray:
    """Solve (I + s G) x = rhs once (see :class:`BandedSystem`) and return x."""
    rhs = np.asarray(rhs)
    if rhs.ndim != 2 or rhs.shape[0] != len(perm):
        raise ValueError(f"rhs must be (N, C) with N = {len(perm)}, got {rhs.shape}")
    return BandedSystem(flat, offsets, kds, starts, stops, perm).solve(s, rhs)


def _check_structure(flat, offsets, kds, starts, stops, perm) -> None:
    nb = len(kds)
    if not (len(offsets) == len(starts) == len(stops) == nb):
        raise ValueError("banded blocks: offsets, kds, starts and stops differ in length")
    if nb == 0:
        if len(perm):
            raise ValueError("banded blocks: no blocks for a system of rows")
        return
    sizes = stops - starts
    if np.any(kds < 0) or np.any(sizes < 0) or np.any(offsets < 0):
        raise ValueError("banded blocks: negative band, size or offset")
    if np.any(kds > np.maximum(sizes - 1, 0)):
        raise ValueError("banded blocks: a band wider than its block")
    if starts[0] != 0 or np.any(starts[1:] != stops[:-1]) or stops[-1] != len(perm):
        raise ValueError("banded blocks must tile the system's rows in order")
    # Python integers: the extent of a block cannot wrap around.
    if any(int(o) + (int(k) + 1) * int(n) > len(flat) for o, k, n in zip(offsets, kds, sizes)):
        raise ValueError("banded blocks reach past the band storage")
    if len(perm) and (perm.min() < 0 or perm.max() >= len(perm)
                      or np.any(np.bincount(perm, minlength=len(perm)) != 1)):
        raise ValueError("banded blocks: perm is not a permutation of the rows")
