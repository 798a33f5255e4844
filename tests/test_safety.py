"""The safety layer: limits, the speed limit between setpoints, and holding."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_service.service.safety import SafetyLayer, SafetyLimits

LIMITS = SafetyLimits.from_degrees([-20, 110], [0, 120], 3.0)
DT = 0.002


@settings(max_examples=200, deadline=None)
@given(st.lists(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=4, max_size=4),
                min_size=1, max_size=30))
def test_no_setpoint_leaves_the_limits_or_outruns_the_speed_limit(wanted):
    layer = SafetyLayer(LIMITS)
    prev = None
    for q in wanted:
        out, v = layer.filter(np.array(q), DT)
        assert np.all(np.isfinite(out)) and np.all(np.isfinite(v))
        assert np.all(out >= LIMITS.lower) and np.all(out <= LIMITS.upper)
        if prev is not None:
            assert np.all(np.abs(out - prev) <= LIMITS.max_speed_rad_s * DT + 1e-12)
        prev = out


def test_a_non_finite_setpoint_holds_the_last_safe_posture_for_good():
    layer = SafetyLayer(LIMITS)
    first, _ = layer.filter(np.full(4, 0.1), DT)
    held, v = layer.filter(np.array([0.1, np.nan, 0.1, 0.1]), DT)
    assert layer.holding and layer.faults == ["non-finite setpoint"]
    assert np.array_equal(held, first) and np.all(v == 0)
    again, _ = layer.filter(np.full(4, 0.2), DT)
    assert np.array_equal(again, first)


def test_clamps_and_rate_limits_are_counted():
    layer = SafetyLayer(LIMITS)
    layer.filter(np.zeros(4), DT)
    out, v = layer.filter(np.array([1.0, 0.0, 0.0, 0.0]), DT)
    assert layer.rate_limits == 1 and out[0] == pytest.approx(3.0 * DT) and v[0] == pytest.approx(3.0)
    layer.filter(np.array([0.0, -1.0, 0.0, 0.0]), DT)
    assert layer.clamps == 1
