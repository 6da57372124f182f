"""Continuous-torque (I²t) limit: properties over arbitrary torque requests."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware_bridge.i2t import (
    ContinuousTorqueLimit,
    ContinuousTorqueState,
    allowed_torque_nm,
    limit_torque,
)
from hardware_bridge.safety import SafetyInputs, SafetyLimits, SafetyState, supervise


def play(requests, limit):
    state, out = ContinuousTorqueState(), []
    for request in requests:
        state, torque = limit_torque(state, request, limit)
        out.append(torque)
    return np.array(out)


def sliding_mean_square(torque, n):
    squares = np.concatenate([[0.0], np.cumsum(np.square(torque))])
    return (squares[n:] - squares[:-n]) / n


limits = st.builds(
    lambda rated, buckets, b: ContinuousTorqueLimit(rated, buckets * b, b),
    st.floats(0.5, 10.0),
    st.integers(1, 6),
    st.integers(1, 5),
)


@settings(max_examples=200, deadline=None)
@given(limit=limits, data=st.data())
def test_never_above_the_rated_torque_on_average_over_its_window(limit, data):
    peak = 3.0 * limit.rated_nm
    requests = data.draw(st.lists(st.floats(-peak, peak), min_size=1, max_size=200))
    torque = play(requests, limit)
    # never larger than asked, never the other sign
    assert np.all(np.abs(torque) <= np.abs(requests) + 1e-12)
    assert np.all(torque * np.array(requests) >= 0.0)
    n = limit.window_cycles
    if len(torque) >= n:
        assert sliding_mean_square(torque, n).max() <= limit.rated_nm**2 * (1 + 1e-9)
    # a window still filling up holds no more than a full one may
    head = np.cumsum(np.square(torque))[: n - 1]
    assert np.all(head <= limit.budget * (1 + 1e-9))


@settings(max_examples=50, deadline=None)
@given(limit=limits, fraction=st.floats(0.0, 0.999), cycles=st.integers(1, 300))
def test_a_steady_request_within_the_documented_margin_is_never_reduced(limit, fraction, cycles):
    # the bucketed history is conservative by one bucket: rated * sqrt(N / (N + b))
    n, b = limit.window_cycles, limit.bucket_cycles
    request = fraction * limit.rated_nm * np.sqrt(n / (n + b))
    torque = play([request] * cycles, limit)
    assert np.allclose(torque, request, rtol=1e-9)


def test_cold_motor_gets_its_peak_for_the_stored_budget_then_the_rated_torque():
    limit = ContinuousTorqueLimit.from_seconds(8.3, 10.0, 500.0)
    torque = play([24.8] * 20000, limit)
    at_peak = np.count_nonzero(torque[: limit.window_cycles] > 24.8 - 1e-9)
    assert at_peak == pytest.approx(limit.window_cycles * (8.3 / 24.8) ** 2, rel=0.02)
    assert np.sqrt(np.mean(np.square(torque[-limit.window_cycles :]))) <= 8.3 + 1e-9
    assert allowed_torque_nm(ContinuousTorqueState(), limit) > 24.8


def test_supervisor_applies_the_limit():
    limit = ContinuousTorqueLimit(1.0, 10, 2)
    safety_limits = SafetyLimits(
        max_torque_nm=10.0, angle_min_deg=-25, angle_max_deg=35, continuous=limit,
        max_torque_rate_nm_s=1e6,
    )  # fmt: skip
    state, out = SafetyState(), []
    for k in range(100):
        inputs = SafetyInputs(
            torque_request_nm=5.0, forward=True, angle_deg=0.0, sample_t_s=k * 0.002,
            reply_age_s=0.0, temperature_c=30.0, reply_unchanged_s=0.0,
        )  # fmt: skip
        state, torque = supervise(state, inputs, safety_limits)
        out.append(torque)
    assert state.fault is None
    assert sliding_mean_square(np.array(out), 10).max() <= 1.0 + 1e-9
    assert max(out) > 1.0  # the peak is allowed while the budget lasts
