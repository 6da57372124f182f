"""The control loop: fixed rate from a monotonic clock, one pass of the pure core per cycle.

Each cycle: poll the bus (non-blocking) → read the angle → filter the velocity → step the swing
state machine → evaluate the profile in FORWARD → supervise (clamp, rate limit, faults) → send the
torque → write the log row. The same code runs against the real motor and the simulated one.

Timing: cycle k is due at t0 + k/rate; the loop sleeps until 0.2 ms before the tick and spins
the rest, because sleep wake-ups are late by 0.1–1 ms on a busy machine. A cycle that starts more than half a period after its tick
counts as an overrun; when the loop falls a whole period behind, the missed ticks are skipped (and
counted) rather than run in a burst. Lateness beyond `SafetyLimits.max_lateness_s` trips.

The first `startup.check_s` seconds command zero torque and run the start-up checks
(`startup.py`); assistance then ramps in linearly over `ramp_s` (`transparent` keeps it at zero
for the whole run: the unpowered baseline, or a dry run of everything else).

Every way out goes through the same path: the cycle that sees it commands zero torque, the caller
then disables the motor (zero torque again, exit motor mode) and flushes the log. SIGINT (Ctrl-C)
and SIGTERM are a clean end (exit status 0). SIGHUP (the terminal or SSH session went away),
SIGTSTP (Ctrl-Z: a stopped process would leave the motor holding its last torque) and SIGQUIT
(Ctrl-\\) are trips (`signal`, exit status 3).
"""

from __future__ import annotations

import dataclasses
import math
import signal
import time

import can

from hardware_bridge.encoder import EncoderError
from hardware_bridge.fsm import SwingParams, SwingPhase, SwingState, step_swing
from hardware_bridge.metronome import BeatState, NoMetronome, step_beat
from hardware_bridge.profile import Profile, evaluate_profile
from hardware_bridge.safety import (
    Fault,
    SafetyInputs,
    SafetyLimits,
    SafetyState,
    command_zero,
    supervise,
    trip,
)
from hardware_bridge.startup import StartupExpectations, check_reply_rate, check_start_sample
from hardware_bridge.velocity import DEFAULT_CUTOFF_HZ, VelocityState, step_velocity

CLEAN_SIGNALS = ("SIGINT", "SIGTERM")
TRIP_SIGNALS = {
    "SIGHUP": "the terminal hung up (SSH session dropped?)",
    "SIGTSTP": "Ctrl-Z: a stopped bridge would leave the motor holding its torque",
    "SIGQUIT": "Ctrl-\\ pressed",
}


@dataclasses.dataclass(frozen=True)
class LoopSettings:
    rate_hz: float = 500.0
    duration_s: float | None = None  # None: until Ctrl-C / SIGTERM / a trip
    velocity_cutoff_hz: float = DEFAULT_CUTOFF_HZ
    swing: SwingParams = dataclasses.field(default_factory=SwingParams)
    overrun_fraction: float = 0.5  # a cycle later than this fraction of a period is an overrun
    spin_s: float = 0.0002  # busy-wait the last 0.2 ms before a tick: sleep wake-ups are coarse
    startup: StartupExpectations | None = None  # None: no start-up checks (unit tests)
    ramp_s: float = 0.0  # assistance grows linearly from 0 to 1 over this, after the checks
    transparent: bool = False  # zero torque throughout (every check still runs)
    torque_constant_correction: float = 1.0  # measured torque = firmware estimate x this
    beat_period_s: float | None = None  # metronome: a beat every 1/frequency_hz s; None: none

    def assistance(self, t_s: float) -> float:
        """The fraction of the profile's torque to request at `t_s` (s since the loop start)."""
        if self.transparent:
            return 0.0
        begin = 0.0 if self.startup is None else self.startup.check_s
        if t_s < begin:
            return 0.0
        return 1.0 if self.ramp_s <= 0.0 else min(1.0, (t_s - begin) / self.ramp_s)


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
    """SIGINT/SIGTERM set `reason` (a clean stop); SIGHUP, SIGTSTP and SIGQUIT set `trip_reason`.
    The loop ends at its next cycle either way, commanding zero torque."""

    def __init__(self):
        self.reason: str | None = None
        self.trip_reason: str | None = None
        self._previous = {}

    def request(self, reason: str) -> None:
        if self.reason is None:
            self.reason = reason

    def request_trip(self, reason: str) -> None:
        if self.trip_reason is None:
            self.trip_reason = reason

    @property
    def any(self) -> bool:
        return self.reason is not None or self.trip_reason is not None

    @property
    def fault(self) -> Fault | None:
        return None if self.trip_reason is None else Fault("signal", self.trip_reason)

    def _on_signal(self, signum, frame) -> None:
        name = signal.Signals(signum).name
        if name in TRIP_SIGNALS:
            self.request_trip(f"{name}: {TRIP_SIGNALS[name]}")
        else:
            self.request(name)

    def install(self) -> None:
        for name in (*CLEAN_SIGNALS, *TRIP_SIGNALS):
            sig = getattr(signal, name, None)
            if sig is not None:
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
    metronome=None,
) -> LoopResult:
    """Run cycles until the duration, a stop request or a trip; return why and how it went.

    The motor must already be enabled; disabling it afterwards is the caller's job (always, in a
    `finally`). `direction` maps hip torque to motor torque (motor config `joint.direction`).
    `metronome` (`hardware_bridge.metronome`) is told of each beat of `settings.beat_period_s`
    at the start of its cycle, before anything else, so the beat's latency is one clock read.
    """
    period = 1.0 / settings.rate_hz
    overrun_bound = settings.overrun_fraction * period
    describe_error = motor.config.describe_error
    correction = settings.torque_constant_correction
    startup = settings.startup
    startup_pending = startup is not None
    startup_commands = 0
    startup_replies0 = motor.replies

    velocity = VelocityState()
    swing = SwingState()
    safety = SafetyState()
    cycles = overruns = missed = 0
    max_lateness = 0.0
    work_sum = work_max = 0.0
    reason = None
    beat_state = BeatState()
    beat_period = settings.beat_period_s
    metronome = NoMetronome() if metronome is None else metronome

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
        beat = False
        if beat_period is not None:
            beat_state, beat = step_beat(beat_state, t_s, beat_period, period)
            if beat:
                metronome.beat(t_s)
        metronome.cycle(t_s)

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
        request *= settings.assistance(t_s)
        reply = motor.latest
        reply_age_s = motor.reply_age_s(now)
        inputs = SafetyInputs(
            torque_request_nm=request,
            forward=forward,
            angle_deg=angle,
            sample_t_s=math.nan if sample is None else sample.t_s,
            reply_age_s=reply_age_s,
            motor_error_code=0 if reply is None else reply.error_code,
            motor_error_text=""
            if reply is None or not reply.error_code
            else describe_error(reply.error_code),
            temperature_c=0.0 if reply is None else reply.temperature_c,
            lateness_s=lateness,
            estop=estop.poll(),
            motor_velocity_deg_s=None
            if reply is None
            else direction * math.degrees(reply.velocity_rad_s),
            reply_unchanged_s=motor.reply_unchanged_s(now),
        )
        if startup_pending and reply is not None:
            # Before the supervisor, so that a start-up refusal is named as such.
            shell_fault = shell_fault or check_start_sample(angle, reply.temperature_c, startup)
            if t_s >= startup.check_s:
                startup_pending = False
                replies = motor.replies - startup_replies0
                shell_fault = shell_fault or check_reply_rate(startup_commands, replies, startup)
        shell_fault = shell_fault or stop.fault
        if shell_fault is not None:
            safety = trip(safety, shell_fault)
        safety, torque = supervise(safety, inputs, limits)
        stopping = stop.reason is not None
        if stopping and safety.fault is None:
            torque = 0.0
            safety = command_zero(safety, limits)
        try:
            motor.send_torque(direction * torque)
        except (can.CanError, OSError) as exc:
            safety = trip(safety, Fault("send-failure", f"torque command not sent: {exc}"))
            torque = 0.0
        if startup_pending:
            startup_commands += 1
        measured = None if reply is None else direction * reply.torque_nm * correction
        log.write(
            t_s,
            angle,
            velocity.velocity_deg_s,
            swing.phase.value,
            torque,
            measured,
            "" if safety.fault is None else str(safety.fault),
            temperature_c=None if reply is None else reply.temperature_c,
            error_code=None if reply is None else reply.error_code,
            reply_age_ms=max(reply_age_s, 0.0) * 1e3 if math.isfinite(reply_age_s) else None,
            lateness_ms=lateness * 1e3,
            beat=int(beat),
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
