"""The control loop: fixed rate from a monotonic clock, one pass of the pure core per cycle.

Each cycle: poll the bus (non-blocking) → read the angle → filter the velocity → step the swing
state machine → evaluate the profile in FORWARD → supervise (clamp, rate limit, faults) → send the
torque → write the log row. The same code runs against the real motor and the simulated one.

Timing: cycle k is due at t0 + k/rate; the loop sleeps until 0.2 ms before the tick and spins
the rest, because sleep wake-ups are late by 0.1–1 ms on a busy machine. A cycle that starts more than half a period after its tick
counts as an overrun; when the loop falls a whole period behind, the missed ticks are skipped (and
counted) rather than run in a burst. Lateness beyond `SafetyLimits.max_lateness_s` trips.

SIGINT (Ctrl-C) and SIGTERM end the run cleanly: the cycle that sees the request commands zero
torque, the caller then disables the motor (zero torque again, exit motor mode) — exit status 0.
"""

from __future__ import annotations

import dataclasses
import math
import signal
import time

import can

from hardware_bridge.encoder import EncoderError
from hardware_bridge.fsm import SwingParams, SwingPhase, SwingState, step_swing
from hardware_bridge.profile import Profile, evaluate_profile
from hardware_bridge.safety import Fault, SafetyInputs, SafetyLimits, SafetyState, supervise, trip
from hardware_bridge.velocity import DEFAULT_CUTOFF_HZ, VelocityState, step_velocity


@dataclasses.dataclass(frozen=True)
class LoopSettings:
    rate_hz: float = 500.0
    duration_s: float | None = None  # None: until Ctrl-C / SIGTERM / a trip
    velocity_cutoff_hz: float = DEFAULT_CUTOFF_HZ
    swing: SwingParams = dataclasses.field(default_factory=SwingParams)
    overrun_fraction: float = 0.5  # a cycle later than this fraction of a period is an overrun
    spin_s: float = 0.0002  # busy-wait the last 0.2 ms before a tick: sleep wake-ups are coarse


@dataclasses.dataclass(frozen=True)
class LoopResult:
    reason: str  # "duration", "interrupted" or "fault"
    fault: Fault | None
    cycles: int
    overruns: int
    missed_ticks: int
    max_lateness_s: float
    stop_reason: str | None = None
    mean_work_s: float = 0.0  # time from cycle start to the end of its log write
    max_work_s: float = 0.0

    @property
    def on_time_fraction(self) -> float:
        return 1.0 - self.overruns / self.cycles if self.cycles else 0.0


class StopRequest:
    """SIGINT/SIGTERM set `reason`; the loop ends at the start of its next cycle."""

    def __init__(self):
        self.reason: str | None = None
        self._previous = {}

    def request(self, reason: str) -> None:
        if self.reason is None:
            self.reason = reason

    def _on_signal(self, signum, frame) -> None:
        self.request(signal.Signals(signum).name)

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._on_signal)

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


def run_loop(
    motor,
    angle_source,
    profile: Profile,
    limits: SafetyLimits,
    settings: LoopSettings,
    log,
    estop,
    stop: StopRequest,
    direction: int = 1,
    clock=time.monotonic,
    sleep=time.sleep,
) -> LoopResult:
    """Run cycles until the duration, a stop request or a trip; return why and how it went.

    The motor must already be enabled; disabling it afterwards is the caller's job (always, in a
    `finally`). `direction` maps hip torque to motor torque (motor config `joint.direction`).
    """
    period = 1.0 / settings.rate_hz
    overrun_bound = settings.overrun_fraction * period
    describe_error = motor.config.describe_error

    velocity = VelocityState()
    swing = SwingState()
    safety = SafetyState()
    cycles = overruns = missed = 0
    max_lateness = 0.0
    work_sum = work_max = 0.0
    reason = None

    t0 = clock()
    deadline = t0
    end = math.inf if settings.duration_s is None else t0 + settings.duration_s - 0.5 * period
    while True:
        now = clock()
        lateness = now - deadline
        if lateness >= period:  # skip the ticks we can no longer serve
            skipped = int(lateness // period)
            missed += skipped
            deadline += skipped * period
        if lateness > overrun_bound:
            overruns += 1
        max_lateness = max(max_lateness, lateness)
        t_s = now - t0

        shell_fault = None
        try:
            motor.poll()
        except (can.CanError, OSError, ValueError) as exc:
            shell_fault = Fault("receive-failure", f"CAN receive failed: {exc}")
        try:
            sample = angle_source.read()
        except EncoderError as exc:
            shell_fault = shell_fault or Fault("encoder-fault", str(exc))
            sample = None
        if sample is not None:
            velocity = step_velocity(
                velocity, sample.angle_deg, sample.t_s, settings.velocity_cutoff_hz
            )
        swing = step_swing(swing, velocity.velocity_deg_s, t_s, settings.swing)
        forward = swing.phase is SwingPhase.FORWARD
        angle = None if sample is None else sample.angle_deg
        request = 0.0
        if forward and angle is not None and math.isfinite(angle):
            request = float(evaluate_profile(profile, angle))
        reply = motor.latest
        inputs = SafetyInputs(
            torque_request_nm=request,
            forward=forward,
            angle_deg=angle,
            sample_t_s=math.nan if sample is None else sample.t_s,
            reply_age_s=motor.reply_age_s(now),
            motor_error_code=0 if reply is None else reply.error_code,
            motor_error_text=""
            if reply is None or reply.error_code == 0
            else describe_error(reply.error_code),
            temperature_c=0.0 if reply is None else reply.temperature_c,
            lateness_s=lateness,
            estop=estop.poll(),
        )
        if shell_fault is not None:
            safety = trip(safety, shell_fault)
        safety, torque = supervise(safety, inputs, limits)
        stopping = stop.reason is not None
        if stopping and safety.fault is None:
            torque = 0.0
            safety = dataclasses.replace(safety, torque_nm=0.0)
        try:
            motor.send_torque(direction * torque)
        except (can.CanError, OSError) as exc:
            safety = trip(safety, Fault("send-failure", f"torque command not sent: {exc}"))
            torque = 0.0
        measured = None if reply is None else direction * reply.torque_nm
        log.write(
            t_s,
            angle,
            velocity.velocity_deg_s,
            swing.phase.value,
            torque,
            measured,
            "" if safety.fault is None else str(safety.fault),
        )
        cycles += 1
        work = clock() - now
        work_sum += work
        work_max = max(work_max, work)

        if safety.fault is not None:
            reason = "fault"
        elif stopping:
            reason = "interrupted"
        elif deadline + period >= end:
            reason = "duration"
        if reason is not None:
            return LoopResult(
                reason,
                safety.fault,
                cycles,
                overruns,
                missed,
                max_lateness,
                stop.reason,
                work_sum / cycles,
                work_max,
            )

        deadline += period
        remaining = deadline - clock() - settings.spin_s
        if remaining > 0.0:
            sleep(remaining)
        while clock() < deadline:
            pass
