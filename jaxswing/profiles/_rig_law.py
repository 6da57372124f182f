"""The bridge's control law, transcribed to JAX so that a simulated trial plays a profile the
way `hardware_bridge.loop` does, inside one compiled scan.

Per loop cycle (default 500 Hz), in the loop's order:

1. velocity: `hardware_bridge.velocity.step_velocity` (finite difference through a
   first-order low-pass, cutoff 20 Hz; the first sample gives 0);
2. phase: `hardware_bridge.fsm.step_swing` (FORWARD above +deadband once BACKWARD has lasted
   the minimum dwell; BACKWARD below −deadband at once);
3. request: the profile's torque at the sampled angle in FORWARD, else 0
   (`hardware_bridge.profile.evaluate_profile`, here from a dense table of it);
4. supervision: `hardware_bridge.safety.clamp_torque` then `rate_limit` (|torque| grows at
   most `max_torque_rate_nm_s / rate_hz` per cycle, a sign change passes through zero,
   release is immediate).

The torque is then held until the next cycle (zero-order hold). Not transcribed, because no
simulated trial reaches them: the trips (a trial that would trip is flagged by the caller: its
angle leaves the window) and the I²t continuous-torque limit (the caller reports the RMS
commanded torque against the motor's continuous rating). `tests/test_trials.py` checks this
transcription against the bridge's own functions on sampled angle traces.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from hardware_bridge.fsm import SwingParams
from hardware_bridge.profile import evaluate_profile
from hardware_bridge.velocity import DEFAULT_CUTOFF_HZ

from .._pytree import pytree_dataclass

PROFILE_TABLE_DEG = (-40.0, 50.0, 0.005)
"""(first, last, step) of the angle grid on which a profile is tabulated [deg]: covers the
angle window with margin; linear interpolation on it reproduces the bridge's evaluation to
1e-3 N·m (checked in tests)."""


@pytree_dataclass
class RigLaw:
    """The bridge's settings that shape the commanded torque (defaults: the bridge's own).

    - `rate_hz`: loop rate; `cutoff_hz`: velocity filter cutoff.
    - `deadband_deg_s`, `min_dwell_s`: the swing state machine's guards (`SwingParams`).
    - `max_torque_nm`: the clamp; `max_torque_rate_nm_s`: the rate limit.
    """

    max_torque_nm: float
    max_torque_rate_nm_s: float
    rate_hz: float = 500.0
    cutoff_hz: float = DEFAULT_CUTOFF_HZ
    deadband_deg_s: float = SwingParams().deadband_deg_s
    min_dwell_s: float = SwingParams().min_dwell_s


@pytree_dataclass
class RigState:
    """The law's memory between cycles (floats, so that it scans and vmaps)."""

    angle_deg: float = 0.0
    t_s: float = 0.0
    velocity_deg_s: float = 0.0
    started: float = 0.0  # 0 before the first sample
    forward: float = 0.0  # 1 in FORWARD; starts BACKWARD like the bridge
    entered_s: float = -1e9  # the bridge's −inf: the first FORWARD is not held by the dwell
    torque_nm: float = 0.0


def rig_law(device) -> RigLaw:
    """The law with the clamp and rate limit of a subject's [`Device`][] (its motor config)."""
    return RigLaw(
        max_torque_nm=device.max_torque_nm, max_torque_rate_nm_s=device.max_torque_rate_nm_s
    )


def profile_table(profile) -> np.ndarray:
    """The bridge's evaluation of `profile` (document or `Profile`) on `PROFILE_TABLE_DEG`."""
    lo, hi, step = PROFILE_TABLE_DEG
    grid = np.linspace(lo, hi, round((hi - lo) / step) + 1)
    return np.asarray(evaluate_profile(profile, grid), float)


def table_torque(table, angle_deg):
    """Linear interpolation of a [`profile_table`][] at `angle_deg` (JAX)."""
    lo, hi, step = PROFILE_TABLE_DEG
    grid = jnp.linspace(lo, hi, round((hi - lo) / step) + 1)
    return jnp.interp(angle_deg, grid, table)


def rig_step(state: RigState, angle_deg, t_s, table, law: RigLaw, assistance=1.0):
    """One loop cycle: the next [`RigState`][] and the torque to hold until the next cycle.

    **Arguments:**

    - `state`: the law's state after the previous cycle.
    - `angle_deg`, `t_s`: this cycle's angle sample and time.
    - `table`: the profile, from [`profile_table`][].
    - `law`: the [`RigLaw`][].
    - `assistance`: the loop's assistance factor (1 once the start-up ramp is over; 0 plays
      the zero-assistance condition through the same law).

    **Returns:** `(state, torque_nm)`.
    """
    # velocity.step_velocity
    dt = t_s - state.t_s
    raw = (angle_deg - state.angle_deg) / jnp.where(dt > 0, dt, 1.0)
    alpha = dt / (dt + 1.0 / (2.0 * math.pi * law.cutoff_hz))
    filtered = state.velocity_deg_s + alpha * (raw - state.velocity_deg_s)
    velocity = jnp.where(state.started > 0, jnp.where(dt > 0, filtered, state.velocity_deg_s), 0.0)
    # fsm.step_swing
    to_backward = (state.forward > 0) & (velocity < -law.deadband_deg_s)
    to_forward = (
        (state.forward <= 0)
        & (velocity > law.deadband_deg_s)
        & (t_s - state.entered_s >= law.min_dwell_s)
    )
    forward = jnp.where(to_backward, 0.0, jnp.where(to_forward, 1.0, state.forward))
    entered = jnp.where(to_backward | to_forward, t_s, state.entered_s)
    # loop: the request, then safety.supervise's clamp and rate limit
    request = jnp.where(forward > 0, table_torque(table, angle_deg), 0.0) * assistance
    request = jnp.clip(request, -law.max_torque_nm, law.max_torque_nm)
    previous = jnp.where(state.torque_nm * request < 0, 0.0, state.torque_nm)
    magnitude = jnp.minimum(
        jnp.abs(request), jnp.abs(previous) + law.max_torque_rate_nm_s / law.rate_hz
    )
    torque = jnp.where(request == 0.0, 0.0, jnp.sign(request) * magnitude)
    new = RigState(
        angle_deg=jnp.asarray(angle_deg, float),
        t_s=jnp.asarray(t_s, float),
        velocity_deg_s=velocity,
        started=jnp.ones_like(velocity),
        forward=forward,
        entered_s=entered,
        torque_nm=torque,
    )
    return new, torque
