"""The planner's PCHIP against scipy's PchipInterpolator, which it replaces on the hot path."""

import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator

from exo_service.gait.pchip import Pchip


@pytest.mark.parametrize("m", [2, 3, 5, 97])
def test_pchip_matches_scipy_with_its_derivatives(m):
    rng = np.random.default_rng(m)
    x = np.sort(rng.uniform(0.0, 1.0, m)) if m > 3 else np.linspace(0.0, 1.0, m)
    # Monotone columns, wiggling ones, a flat run and a sign change: every branch of the slope rule.
    y = np.stack([np.cumsum(rng.uniform(0, 1, m)), rng.normal(size=m),
                  np.where(np.arange(m) < m // 2, 1.0, np.arange(m, dtype=float)), (-1.0) ** np.arange(m)], axis=1)
    u = np.concatenate([np.linspace(x[0], x[-1], 1001), x, [x[0] - 0.1, x[-1] + 0.1]])
    ours, ref = Pchip(x, y), PchipInterpolator(x, y, axis=0)
    got = ours.derivatives(u, 2)
    for d in range(3):
        assert np.allclose(got[d], ref(u, d), rtol=1e-10, atol=1e-9), d
        assert np.allclose(ours(u, d), got[d])


def test_pchip_refuses_bad_knots():
    with pytest.raises(ValueError, match="strictly increasing"):
        Pchip([0.0, 0.5, 0.5], np.zeros((3, 1)))
    with pytest.raises(ValueError, match="M >= 2"):
        Pchip([0.0], np.zeros((1, 1)))
    with pytest.raises(ValueError, match="derivative"):
        Pchip([0.0, 1.0], np.zeros((2, 1)))(np.zeros(2), 3)
