"""Safety supervisor: unit checks of every trip, and a property test over arbitrary sensor streams."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware_bridge.safety import (
    Fault,
    SafetyInputs,
    SafetyLimits,
    SafetyState,
    rate_limit,
    supervise,
    trip,
)

LIMITS = SafetyLimits(
    max_torque_nm=10.0,
    angle_min_deg=-25.0,
    angle_max_deg=35.0,
    rate_hz=500.0,
    max_torque_rate_nm_s=250.0,
)
STEP = LIMITS.max_step_nm  # 0.5 N*m per cycle


def ok_inputs(**changes) -> SafetyInputs:
    base = SafetyInputs(
        torque_request_nm=2.0,
        forward=True,
        angle_deg=0.0,
        sample_t_s=1.0,
        reply_age_s=0.002,
        temperature_c=35.0,
    )
    return dataclasses.replace(base, **changes)


def test_clean_inputs_give_the_rate_limited_request():
    state = SafetyState()
    torques = []
    for k in range(8):
        state, torque = supervise(state, ok_inputs(sample_t_s=1.0 + 0.002 * k), LIMITS)
        torques.append(torque)
    assert torques == pytest.approx([0.5, 1.0, 1.5, 2.0, 2.0, 2.0, 2.0, 2.0])
    assert state.fault is None


def test_clamp_and_zero_outside_forward():
    state = SafetyState(torque_nm=9.9)
    _, torque = supervise(state, ok_inputs(torque_request_nm=50.0), LIMITS)
    assert torque == 10.0
    _, torque = supervise(state, ok_inputs(torque_request_nm=-50.0), LIMITS)
    assert torque == -STEP  # sign change goes through zero, then grows at the rate limit
    _, torque = supervise(state, ok_inputs(forward=False), LIMITS)
    assert torque == 0.0  # release is immediate


@pytest.mark.parametrize(
    "changes, kind",
    [
        ({"estop": "signal SIGUSR1"}, "estop"),
        ({"motor_error_code": 2, "motor_error_text": "over current"}, "motor-error"),
        ({"temperature_c": 81.0}, "over-temperature"),
        ({"temperature_c": math.nan}, "over-temperature"),
        ({"reply_age_s": 0.031}, "reply-timeout"),
        ({"reply_age_s": math.inf}, "reply-timeout"),
        ({"angle_deg": None}, "reply-timeout"),
        ({"angle_deg": math.nan}, "non-finite"),
        ({"torque_request_nm": math.inf}, "non-finite"),
        ({"angle_deg": 9.0, "sample_t_s": 1.002}, "encoder-jump"),
        ({"angle_deg": 35.5, "sample_t_s": 1.2}, "angle-out-of-range"),
        ({"angle_deg": -25.5, "sample_t_s": 1.2}, "angle-out-of-range"),
        ({"lateness_s": 0.051}, "loop-overrun"),
    ],
)
def test_every_trip_commands_zero_at_once_and_latches(changes, kind):
    state = SafetyState(torque_nm=5.0, last_angle_deg=0.0, last_sample_t_s=1.0)
    state, torque = supervise(state, ok_inputs(**changes), LIMITS)
    assert torque == 0.0
    assert state.fault is not None and state.fault.kind == kind
    assert kind in str(state.fault)
    for _ in range(3):  # latched: clean inputs do not bring torque back
        state, torque = supervise(state, ok_inputs(), LIMITS)
        assert torque == 0.0 and state.fault.kind == kind


def test_slow_angle_change_over_a_long_gap_is_not_a_jump():
    state = SafetyState(torque_nm=0.0, last_angle_deg=0.0, last_sample_t_s=1.0)
    state, _ = supervise(state, ok_inputs(angle_deg=12.0, sample_t_s=1.02), LIMITS)
    assert state.fault is None


def test_trip_keeps_the_first_fault():
    state = trip(SafetyState(torque_nm=3.0), Fault("send-failure", "x"))
    state = trip(state, Fault("estop", "y"))
    assert state.fault.kind == "send-failure" and state.torque_nm == 0.0


@given(prev=st.floats(-20, 20), req=st.floats(-20, 20))
def test_rate_limit_only_limits_growth(prev, req):
    out = rate_limit(prev, req, STEP)
    assert abs(out) <= abs(req) + 1e-12
    if prev * req >= 0:
        assert abs(out) <= abs(prev) + STEP + 1e-12
    else:
        assert abs(out) <= STEP + 1e-12
    assert out == 0.0 or math.copysign(1, out) == math.copysign(1, req)


# --- property test over arbitrary sensor streams ------------------------------------------------
cycle = st.fixed_dictionaries(
    {
        "torque_request_nm": st.one_of(st.floats(-40, 40), st.sampled_from([0.0, 1e9, -1e9])),
        "forward": st.booleans(),
        "angle_step_deg": st.one_of(st.floats(-2.0, 2.0), st.sampled_from([0.0, 0.0, 12.0, -30.0])),
        "new_sample": st.sampled_from([True, True, True, False]),
        "reply_age_s": st.sampled_from([0.0, 0.001, 0.002, 0.002, 0.002, 0.02, 0.04]),
        "motor_error_code": st.sampled_from([0] * 30 + [1, 5]),
        "temperature_c": st.sampled_from([30.0] * 30 + [85.0]),
        "lateness_s": st.sampled_from([0.0] * 20 + [0.0015, 0.06]),
        "estop": st.sampled_from([None] * 40 + ["gpio"]),
    }
)


@settings(max_examples=300, deadline=None)
@given(
    start_angle=st.floats(-30.0, 40.0),
    cycles=st.lists(cycle, min_size=1, max_size=150),
    clamp=st.floats(0.5, 25.0),
)
def test_property_torque_stays_within_clamp_rate_and_window(start_angle, cycles, clamp):
    limits = dataclasses.replace(LIMITS, max_torque_nm=clamp)
    state = SafetyState()
    angle, t_sample, previous = start_angle, 0.0, 0.0
    tripped = False
    for k, c in enumerate(cycles):
        if c["new_sample"]:
            angle += c["angle_step_deg"]
            t_sample = k / limits.rate_hz
        inputs = SafetyInputs(
            torque_request_nm=c["torque_request_nm"],
            forward=c["forward"],
            angle_deg=angle,
            sample_t_s=t_sample,
            reply_age_s=c["reply_age_s"],
            motor_error_code=c["motor_error_code"],
            temperature_c=c["temperature_c"],
            lateness_s=c["lateness_s"],
            estop=c["estop"],
        )
        state, torque = supervise(state, inputs, limits)
        # never beyond the clamp
        assert abs(torque) <= clamp
        # never grows faster than the rate limit (moving toward zero is always allowed)
        if torque * previous >= 0:
            assert abs(torque) <= abs(previous) + limits.max_step_nm + 1e-12
        else:
            assert abs(torque) <= limits.max_step_nm + 1e-12
        # zero outside FORWARD and outside the angle window
        if not c["forward"] or not limits.angle_min_deg <= angle <= limits.angle_max_deg:
            assert torque == 0.0
        # a trip latches
        if tripped:
            assert torque == 0.0 and state.fault is not None
        tripped = state.fault is not None
        if tripped:
            assert torque == 0.0
        assert state.torque_nm == torque
        previous = torque
