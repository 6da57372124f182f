"""Safety supervisor: decides the torque actually commanded each cycle. Pure.

`supervise(state, inputs, limits)` returns the next state and the torque to send. Checks, in the
order a trip is named when several fire at once:

1. `estop` — an emergency-stop input is active (GPIO, SIGUSR1/SIGQUIT, stop file);
2. `motor-error` — the motor's reply carries a non-zero error code;
3. `over-temperature` — the reply's temperature is above the motor config's limit;
4. `reply-timeout` — the newest reply is older than `reply_timeout_s` (stale-reply watchdog);
5. `non-finite` — an angle or torque request that is NaN/inf;
6. `encoder-jump` — the angle moved further between two samples than the leg can
   (`max_angle_step_deg` + `max_angular_speed_deg_s`·dt);
7. `angle-out-of-range` — the angle left the window [angle_min_deg, angle_max_deg];
8. `over-speed` — the motor reports a joint speed above `max_speed_deg_s`;
9. `frozen-reply` — replies keep arriving but have not changed by one bit for `frozen_reply_s`
   while torque was commanded (a firmware or bus fault that replays a stale frame: the
   watchdog cannot see it, since the replies are fresh);
10. `loop-overrun` — this cycle started more than `max_lateness_s` after its tick.

The shell adds `send-failure`, `receive-failure`, `encoder-fault`, `signal`, the start-up checks
(`startup.py`) and `internal-error` via `trip`. Every trip latches: from then on the command is
zero, whatever the inputs.

Without a trip the command is the request, but zero outside FORWARD, clamped to
±`max_torque_nm` (the lowest of the motor range, the config's peak-torque cap, the profile limit
and `--max-torque`), rate limited (its magnitude grows by at most `max_torque_rate_nm_s / rate_hz`
per cycle, and a sign change goes through zero), and held under the continuous-torque (I²t)
limit (`i2t.py`). Moving toward zero is never delayed — releasing is the safe direction, and a
trip must reach zero within the cycle.
"""

from __future__ import annotations

import dataclasses
import math

from hardware_bridge.i2t import (
    ContinuousTorqueLimit,
    ContinuousTorqueState,
    account,
    limit_torque,
)


@dataclasses.dataclass(frozen=True)
class Fault:
    """Why the bridge stopped: `kind` (a stable name, as in `--sim-fault`) and a human detail."""

    kind: str
    detail: str

    def __str__(self) -> str:
        return f"{self.kind}: {self.detail}"


@dataclasses.dataclass(frozen=True)
class SafetyLimits:
    """Bounds the supervisor enforces. `max_torque_nm` is the clamp, already the minimum of the
    motor range, the profile's `limits.max_torque_nm` and `--max-torque`."""

    max_torque_nm: float
    angle_min_deg: float
    angle_max_deg: float
    rate_hz: float = 500.0
    max_torque_rate_nm_s: float = 250.0
    reply_timeout_s: float = 0.03
    temperature_limit_c: float = 80.0
    max_angle_step_deg: float = 5.0
    max_angular_speed_deg_s: float = 1500.0
    max_lateness_s: float = 0.05
    max_speed_deg_s: float = math.inf  # the motor's reported joint speed
    frozen_reply_s: float = 0.1
    continuous: ContinuousTorqueLimit | None = None  # I²t; None: no limit

    @property
    def max_step_nm(self) -> float:
        """Largest growth of |torque| from one cycle to the next."""
        return self.max_torque_rate_nm_s / self.rate_hz


@dataclasses.dataclass(frozen=True)
class SafetyInputs:
    """What the supervisor sees in one cycle (all from the shell's sensors and clocks)."""

    torque_request_nm: float  # profile torque (0 outside FORWARD)
    forward: bool
    angle_deg: float | None  # None: no angle sample yet
    sample_t_s: float  # time of the angle sample (monotonic)
    reply_age_s: float  # age of the newest motor reply (inf if none)
    motor_error_code: int | None = 0  # None: the firmware does not report one
    motor_error_text: str = ""
    temperature_c: float | None = 0.0  # None: the firmware does not report it
    lateness_s: float = 0.0
    estop: str | None = None  # reason, if an e-stop input is active
    motor_velocity_deg_s: float | None = None  # joint speed in the motor's reply
    reply_unchanged_s: float = 0.0  # how long the reply's bytes have stayed identical


@dataclasses.dataclass(frozen=True)
class SafetyState:
    fault: Fault | None = None
    torque_nm: float = 0.0  # last commanded torque
    last_angle_deg: float | None = None
    last_sample_t_s: float | None = None
    torque_on_cycles: int = 0  # consecutive cycles with non-zero torque commanded
    thermal: ContinuousTorqueState = ContinuousTorqueState()  # noqa: RUF009 - frozen, immutable


def trip(state: SafetyState, fault: Fault) -> SafetyState:
    """Latch `fault` (the first fault stays the reported one) and command zero."""
    if state.fault is not None:
        return dataclasses.replace(state, torque_nm=0.0)
    return dataclasses.replace(state, fault=fault, torque_nm=0.0)


def rate_limit(previous_nm: float, request_nm: float, max_step_nm: float) -> float:
    """Limit growth of |torque| to `max_step_nm`; shrinking toward zero is immediate."""
    if request_nm == 0.0:
        return 0.0
    if previous_nm * request_nm < 0.0:
        previous_nm = 0.0  # a sign change passes through zero
    magnitude = min(abs(request_nm), abs(previous_nm) + max_step_nm)
    return math.copysign(magnitude, request_nm)


def clamp_torque(torque_nm: float, max_torque_nm: float) -> float:
    return min(max(torque_nm, -max_torque_nm), max_torque_nm)


def check_inputs(state: SafetyState, inputs: SafetyInputs, limits: SafetyLimits) -> Fault | None:
    """The first fault among the inputs, or None."""
    if inputs.estop:
        return Fault("estop", f"emergency stop ({inputs.estop})")
    if inputs.motor_error_code:
        text = f" ({inputs.motor_error_text})" if inputs.motor_error_text else ""
        return Fault("motor-error", f"motor reported error code {inputs.motor_error_code}{text}")
    if inputs.temperature_c is not None and not inputs.temperature_c <= limits.temperature_limit_c:
        return Fault(
            "over-temperature",
            f"motor temperature {inputs.temperature_c:.0f} C above "
            f"the limit {limits.temperature_limit_c:.0f} C",
        )
    if not inputs.reply_age_s <= limits.reply_timeout_s or inputs.angle_deg is None:
        return Fault(
            "reply-timeout",
            f"no motor reply for {inputs.reply_age_s * 1e3:.1f} ms "
            f"(limit {limits.reply_timeout_s * 1e3:.0f} ms)",
        )
    angle = inputs.angle_deg
    if not (math.isfinite(angle) and math.isfinite(inputs.torque_request_nm)):
        return Fault(
            "non-finite", f"angle {angle!r} deg, torque request {inputs.torque_request_nm!r} N*m"
        )
    if state.last_angle_deg is not None and inputs.sample_t_s != state.last_sample_t_s:
        dt = max(inputs.sample_t_s - state.last_sample_t_s, 0.0)
        step = abs(angle - state.last_angle_deg)
        allowed = limits.max_angle_step_deg + limits.max_angular_speed_deg_s * dt
        if step > allowed:
            return Fault(
                "encoder-jump",
                f"angle jumped {step:.2f} deg in {dt * 1e3:.1f} ms "
                f"(from {state.last_angle_deg:.2f} to {angle:.2f} deg; "
                f"plausible at most {allowed:.2f} deg)",
            )
    if not limits.angle_min_deg <= angle <= limits.angle_max_deg:
        return Fault(
            "angle-out-of-range",
            f"angle {angle:.2f} deg outside the window "
            f"[{limits.angle_min_deg}, {limits.angle_max_deg}] deg",
        )
    speed = inputs.motor_velocity_deg_s
    if speed is not None and not abs(speed) <= limits.max_speed_deg_s:
        return Fault(
            "over-speed",
            f"motor reports {speed:.0f} deg/s, beyond the limit {limits.max_speed_deg_s:g} deg/s",
        )
    torque_on_s = state.torque_on_cycles / limits.rate_hz
    if min(torque_on_s, inputs.reply_unchanged_s) >= limits.frozen_reply_s:
        return Fault(
            "frozen-reply",
            f"replies identical for {inputs.reply_unchanged_s * 1e3:.0f} ms while torque was "
            f"commanded (limit {limits.frozen_reply_s * 1e3:.0f} ms)",
        )
    if inputs.lateness_s > limits.max_lateness_s:
        return Fault(
            "loop-overrun",
            f"cycle started {inputs.lateness_s * 1e3:.1f} ms late "
            f"(bound {limits.max_lateness_s * 1e3:.0f} ms)",
        )
    return None


def supervise(
    state: SafetyState, inputs: SafetyInputs, limits: SafetyLimits
) -> tuple[SafetyState, float]:
    """One cycle of supervision: (next state, torque to command in N·m)."""
    if state.fault is None:
        fault = check_inputs(state, inputs, limits)
        if fault is not None:
            state = trip(state, fault)
    if state.fault is not None:
        return _zero(state, limits), 0.0
    request = inputs.torque_request_nm if inputs.forward else 0.0
    torque = rate_limit(
        state.torque_nm, clamp_torque(request, limits.max_torque_nm), limits.max_step_nm
    )
    thermal = state.thermal
    if limits.continuous is not None:
        thermal, torque = limit_torque(thermal, torque, limits.continuous)
    return (
        SafetyState(
            None,
            torque,
            inputs.angle_deg,
            inputs.sample_t_s,
            state.torque_on_cycles + 1 if torque != 0.0 else 0,
            thermal,
        ),
        torque,
    )


def _zero(state: SafetyState, limits: SafetyLimits) -> SafetyState:
    thermal = state.thermal
    if limits.continuous is not None:
        thermal = account(thermal, 0.0, limits.continuous)
    return dataclasses.replace(state, torque_nm=0.0, torque_on_cycles=0, thermal=thermal)


def command_zero(state: SafetyState, limits: SafetyLimits) -> SafetyState:
    """The state after a cycle in which the shell commanded zero (a stop, the start-up checks)."""
    return _zero(state, limits)
