"""Swing state machine: FORWARD / BACKWARD on the sign of the filtered hip velocity. Pure.

Torque is applied only in FORWARD. Two guards keep it from chattering at the reversals, where the
velocity crosses zero slowly and measurement noise could flip its sign many times:

- a deadband: FORWARD starts only when velocity > +deadband, BACKWARD only when < −deadband, so
  noise smaller than the deadband cannot switch the state at all (hysteresis of 2·deadband);
- a minimum dwell in BACKWARD: FORWARD cannot start again until the machine has been BACKWARD for
  `min_dwell_s`, so a noise spike larger than the deadband causes at most one blip per dwell.

Leaving FORWARD is never delayed by the dwell: torque while the leg clearly moves backward
(velocity < −deadband) is never wanted, and dropping torque is the safe direction.
"""

from __future__ import annotations

import dataclasses
import enum
import math


class SwingPhase(str, enum.Enum):
    FORWARD = "FORWARD"
    BACKWARD = "BACKWARD"


@dataclasses.dataclass(frozen=True)
class SwingParams:
    """Deadband (deg/s) around zero velocity and minimum dwell (s) in BACKWARD."""

    deadband_deg_s: float = 10.0
    min_dwell_s: float = 0.05


@dataclasses.dataclass(frozen=True)
class SwingState:
    """Current phase and the time it was entered. Starts BACKWARD: no torque until the leg moves."""

    phase: SwingPhase = SwingPhase.BACKWARD
    entered_s: float = -math.inf


def step_swing(
    state: SwingState, velocity_deg_s: float, t_s: float, params: SwingParams = SwingParams()
) -> SwingState:
    """Next state from the filtered velocity (deg/s) at time `t_s` (s)."""
    if not math.isfinite(velocity_deg_s):
        # No trustworthy velocity: no torque. The safety supervisor reports the cause.
        if state.phase is SwingPhase.FORWARD:
            return SwingState(SwingPhase.BACKWARD, t_s)
        return state
    if state.phase is SwingPhase.FORWARD:
        if velocity_deg_s < -params.deadband_deg_s:
            return SwingState(SwingPhase.BACKWARD, t_s)
        return state
    if velocity_deg_s > params.deadband_deg_s and t_s - state.entered_s >= params.min_dwell_s:
        return SwingState(SwingPhase.FORWARD, t_s)
    return state
