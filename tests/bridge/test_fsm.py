"""Swing state machine (with the velocity filter): no chatter, no FORWARD while moving backward."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from hardware_bridge.fsm import SwingParams, SwingPhase, SwingState, step_swing
from hardware_bridge.velocity import VelocityState, step_velocity

PARAMS = SwingParams()
RATE_HZ = 500.0
POSITION_LSB_DEG = math.degrees(25.0 / 65535)  # the AK70-10 reply's position resolution


def run_swing(noise_deg: float, seconds: float = 4.0, frequency_hz: float = 1.32, seed: int = 0):
    """Angle θ = 5 − 25·cos(π f t) sampled at 500 Hz with noise and 16-bit quantisation."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * RATE_HZ)) / RATE_HZ
    true_angle = 5.0 - 25.0 * np.cos(np.pi * frequency_hz * t)
    true_velocity = 25.0 * np.pi * frequency_hz * np.sin(np.pi * frequency_hz * t)
    measured = true_angle + rng.normal(0.0, noise_deg, t.shape)
    measured = np.round(measured / POSITION_LSB_DEG) * POSITION_LSB_DEG
    vel, state = VelocityState(), SwingState()
    phases, filtered = [], []
    for ti, angle in zip(t, measured, strict=True):
        vel = step_velocity(vel, float(angle), float(ti))
        state = step_swing(state, vel.velocity_deg_s, float(ti), PARAMS)
        phases.append(state.phase)
        filtered.append(vel.velocity_deg_s)
    return t, true_velocity, np.array(filtered), phases


def transitions(t, phases):
    return [(t[i], phases[i]) for i in range(1, len(phases)) if phases[i] != phases[i - 1]]


def test_no_chatter_at_reversal_under_measurement_noise():
    frequency_hz = 1.32
    for seed, noise in enumerate([0.0, 0.01, 0.02, 0.04]):
        t, _, _, phases = run_swing(noise, frequency_hz=frequency_hz, seed=seed)
        switches = transitions(t, phases)
        # one switch per reversal: forward swings start at 0, 2/f, 4/f ...; reversals every 1/f
        expected = math.floor(t[-1] * frequency_hz) + 1
        assert len(switches) == expected, (noise, switches)
        gaps = np.diff([0.0] + [s[0] for s in switches])
        assert (gaps[1:] > 0.5 / frequency_hz).all()
        kinds = [s[1] for s in switches]
        assert kinds[::2] == [SwingPhase.FORWARD] * len(kinds[::2])
        assert kinds[1::2] == [SwingPhase.BACKWARD] * len(kinds[1::2])


def test_phase_follows_true_velocity_within_the_filter_lag():
    t, true_velocity, _, phases = run_swing(0.02, seed=7)
    forward = np.array([p is SwingPhase.FORWARD for p in phases])
    lag_samples = int(0.04 * RATE_HZ)  # filter lag (8 ms) + time to cross the deadband
    clearly_back = true_velocity < -30.0
    clearly_forward = true_velocity > 30.0
    # allow the lag right after each true reversal
    for i in np.flatnonzero(clearly_back & forward):
        assert (true_velocity[max(0, i - lag_samples) : i] >= 0).any(), t[i]
    for i in np.flatnonzero(clearly_forward & ~forward):
        assert (true_velocity[max(0, i - lag_samples) : i] <= 0).any(), t[i]


def test_never_forward_while_filtered_velocity_is_backward():
    _, _, filtered, phases = run_swing(0.05, seed=3)
    for v, phase in zip(filtered, phases, strict=True):
        if v < -PARAMS.deadband_deg_s:
            assert phase is SwingPhase.BACKWARD


@given(st.lists(st.floats(-500, 500), min_size=1, max_size=300))
def test_property_backward_velocity_is_never_forward(velocities):
    state = SwingState()
    last_switch_to_forward = -math.inf
    last_backward_entry = -math.inf
    for k, v in enumerate(velocities):
        t = k / RATE_HZ
        new = step_swing(state, v, t, PARAMS)
        if v < -PARAMS.deadband_deg_s:
            assert new.phase is SwingPhase.BACKWARD
        if new.phase is SwingPhase.FORWARD and state.phase is SwingPhase.BACKWARD:
            assert v > PARAMS.deadband_deg_s
            assert t - last_backward_entry >= PARAMS.min_dwell_s - 1e-12
            last_switch_to_forward = t
        if new.phase is SwingPhase.BACKWARD and state.phase is SwingPhase.FORWARD:
            last_backward_entry = t
        state = new
    assert last_switch_to_forward <= len(velocities) / RATE_HZ


def test_non_finite_velocity_drops_forward():
    state = step_swing(SwingState(), 50.0, 1.0)
    assert state.phase is SwingPhase.FORWARD
    assert step_swing(state, math.nan, 1.002).phase is SwingPhase.BACKWARD


def test_velocity_filter_cutoff():
    """A 20 Hz sine through the filter is attenuated to about 1/sqrt(2) (first order)."""
    f = 20.0
    t = np.arange(5000) / 5000.0
    angle = np.sin(2 * np.pi * f * t)
    vel, out = VelocityState(), []
    for ti, a in zip(t, angle, strict=True):
        vel = step_velocity(vel, float(a), float(ti), cutoff_hz=f)
        out.append(vel.velocity_deg_s)
    steady = np.array(out[2500:])
    gain = steady.max() / (2 * np.pi * f)
    assert 0.65 < gain < 0.76
