"""Angular velocity estimate: finite difference of the angle, through a first-order low-pass. Pure.

Both angle sources (the motor's reply and the AS5048A) give only angle samples with a timestamp, so
one estimator serves both. The default cutoff is 20 Hz: swings are 1.3–2 Hz, so the filter lags
the velocity by about 1/(2π·20 Hz) ≈ 8 ms, while a one-LSB angle step (0.022°) at 500 Hz, 11 deg/s
raw, becomes about 2 deg/s — well below the state machine's deadband (10 deg/s).

The discrete filter is v ← v + α·(raw − v), α = dt/(dt + 1/(2π·f_c)), with dt the time between
samples, so it keeps its cutoff when samples arrive late or the loop rate changes.
"""

from __future__ import annotations

import dataclasses
import math

DEFAULT_CUTOFF_HZ = 20.0


@dataclasses.dataclass(frozen=True)
class VelocityState:
    angle_deg: float = math.nan
    t_s: float = math.nan
    velocity_deg_s: float = 0.0


def step_velocity(
    state: VelocityState, angle_deg: float, t_s: float, cutoff_hz: float = DEFAULT_CUTOFF_HZ
) -> VelocityState:
    """Filtered velocity after the sample (`angle_deg`, `t_s`); a repeated sample changes nothing."""
    if math.isnan(state.t_s):
        return VelocityState(angle_deg, t_s, 0.0)
    dt = t_s - state.t_s
    if dt <= 0.0:
        return state
    raw = (angle_deg - state.angle_deg) / dt
    alpha = dt / (dt + 1.0 / (2.0 * math.pi * cutoff_hz))
    return VelocityState(
        angle_deg, t_s, state.velocity_deg_s + alpha * (raw - state.velocity_deg_s)
    )
