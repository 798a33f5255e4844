"""The banded Cholesky of the L0 systems against dense solves, and its refusals."""

import numpy as np
import pytest

from exo_service.perception.banded import shifted_banded_solve


def _band(dense: np.ndarray, kd: int) -> np.ndarray:
    n = len(dense)
    flat = np.zeros((kd + 1) * n)
    for c in range(n):
        for r in range(max(0, c - kd), c + 1):
            flat[c * (kd + 1) + kd + r - c] = dense[r, c]
    return flat


@pytest.mark.parametrize("n, kd", [(1, 0), (2, 1), (40, 3), (500, 111), (300, 299)])
def test_matches_dense_solve(n, kd):
    rng = np.random.default_rng(n + kd)
    a = rng.normal(size=(n, n)) * (np.abs(np.subtract.outer(np.arange(n), np.arange(n))) <= kd // 2)
    g = a @ a.T  # positive semi-definite, band kd
    perm = rng.permutation(n)
    rhs = rng.normal(size=(n, 3))
    x = shifted_banded_solve(_band(g, kd), np.array([0]), np.array([kd]), np.array([0]), np.array([n]), perm,
                             0.7, rhs)
    ref = np.empty_like(rhs)
    ref[perm] = np.linalg.solve(np.eye(n) + 0.7 * g, rhs[perm])
    assert np.abs(x - ref).max() < 1e-9 * max(1.0, np.abs(ref).max())


def test_two_blocks_solve_independently():
    rng = np.random.default_rng(3)
    blocks = [rng.normal(size=(n, n)) for n in (5, 7)]
    grams = [b @ b.T for b in blocks]
    flat = np.r_[_band(grams[0], 4), _band(grams[1], 6)]
    rhs = rng.normal(size=(12, 1))
    x = shifted_banded_solve(flat, np.array([0, 25]), np.array([4, 6]), np.array([0, 5]), np.array([5, 12]),
                             np.arange(12), 2.0, rhs)
    assert np.allclose(x[:5], np.linalg.solve(np.eye(5) + 2 * grams[0], rhs[:5]))
    assert np.allclose(x[5:], np.linalg.solve(np.eye(7) + 2 * grams[1], rhs[5:]))


@pytest.mark.parametrize("change, problem", [
    (dict(offsets=np.array([10])), "reach past"),
    (dict(stops=np.array([4])), "tile"),
    (dict(perm=np.array([0, 1, 2, 3, 9])), "permutation"),
    (dict(kds=np.array([-1])), "negative"),
    (dict(rhs=np.zeros((4, 1))), "rhs"),
    (dict(s=np.nan), "shift"),
    (dict(kds=np.array([2**60 - 1]), flat=np.ones(8)), "wider than its block"),  # (kd + 1) n wraps in int64
    (dict(perm=np.array([0, 0, 1, 1, 2])), "not a permutation"),
    (dict(offsets=np.array([], dtype=int), kds=np.array([], dtype=int), starts=np.array([], dtype=int),
          stops=np.array([], dtype=int)), "no blocks"),
])
def test_inconsistent_structure_is_refused_before_lapack(change, problem):
    args = dict(flat=np.ones(10), offsets=np.array([0]), kds=np.array([1]), starts=np.array([0]),
                stops=np.array([5]), perm=np.arange(5), s=1.0, rhs=np.zeros((5, 1)))
    args.update(change)
    with pytest.raises(ValueError, match=problem):
        shifted_banded_solve(**args)


def test_not_positive_definite_is_an_error():
    flat = np.array([0.0, -5.0])  # kd 0: a diagonal of -5, so 1 + s * -5 < 0
    with pytest.raises(ValueError, match="not positive definite"):
        shifted_banded_solve(flat[1:], np.array([0]), np.array([0]), np.array([0]), np.array([1]), np.arange(1),
                             1.0, np.ones((1, 1)))


def test_what_lapack_would_take_silently_is_refused():
    # Found by review: an inf on the diagonal and an overflowing shift both gave a wrong answer, a complex
    # right-hand side lost its imaginary part, float offsets were truncated.
    from exo_service.perception.banded import BandedSystem

    flat = np.array([0.0, 1.0, -1.0, 2.0, -1.0, 1.0])  # kd = 1, n = 3: a path's Laplacian
    args = dict(offsets=np.array([0]), kds=np.array([1]), starts=np.array([0]), stops=np.array([3]),
                perm=np.arange(3))
    bad = flat.copy()
    bad[3] = np.inf
    with pytest.raises(ValueError, match="real and finite"):
        BandedSystem(bad, **args)
    system = BandedSystem(flat, **args)
    with pytest.raises(ValueError, match="overflows at shift"):
        system.solve(1e308, np.ones((3, 1)))
    with pytest.raises(ValueError, match="rhs must be real"):
        system.solve(1.0, np.ones((3, 1)) * (1 + 1j))
    with pytest.raises(ValueError, match="offsets must be integers"):
        BandedSystem(flat, **dict(args, offsets=np.array([0.0])))
    np.testing.assert_allclose(system.solve(1.0, np.ones((3, 1)))[:, 0], 1.0)  # (I + G) 1 = 1
