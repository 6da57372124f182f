"""The imperative shell of `run`, `probe` and `zero`: open the bus (or the simulator), drive the
motor, and make every way out end at zero torque with the motor out of motor mode.

`run(options)` is callable from Python: it takes the parsed options (`cli.parse_run_options`)
and returns a `RunOutcome` with the exit status and the paths it wrote, so that other commands
(a protocol of trials, say) can build on it without going through argv.

Exit status: 0 clean end, 2 bad input (one stderr line), 3 safety trip, 1 internal error.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import math
import os
import signal
import sys
import time
import traceback

import can

from hardware_bridge import __version__, sidecar
from hardware_bridge import profile as profile_mod
from hardware_bridge import sim as sim_mod
from hardware_bridge.encoder import joint_angle_deg
from hardware_bridge.errors import BadInputError
from hardware_bridge.metronome import open_metronome, parse_metronome
from hardware_bridge.motor import Ak70Motor, MotorNotResponding
from hardware_bridge.motor_config import MotorConfig, load_motor_config

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT, EXIT_TRIP = 0, 1, 2, 3
PROG = "hardware_bridge"


def say(message: str) -> None:
    print(f"{PROG}: {message}", file=sys.stderr, flush=True)


def bad_input(exc: BadInputError) -> int:
    say(f"error: {exc}")
    return EXIT_BAD_INPUT


@dataclasses.dataclass(frozen=True)
class RunOutcome:
    """What `run` did: the exit status, why, and the files it wrote (None: not written)."""

    status: int
    reason: str
    fault: str | None = None
    log_path: str | None = None
    sidecar_path: str | None = None
    sim_report_path: str | None = None


# --- the rig: a real bus, or the simulated motor --------------------------------------------------
@dataclasses.dataclass
class Rig:
    bus: object
    motor: Ak70Motor
    sim_motor: sim_mod.SimulatedAk70 | None
    clock: object
    sleep: object

    def close(self) -> dict | None:
        report = self.sim_motor.stop() if self.sim_motor is not None else None
        self.bus.shutdown()
        return report


def _clock(options):
    if getattr(options, "sim_clock", "wall") == "simulated":
        clock = sim_mod.SimulatedClock()
        return clock, clock.sleep
    return time.monotonic, time.sleep


def check_sim_options(options) -> None:
    """Simulator flags without `--sim` are bad input: they would silently do nothing."""
    if options.sim:
        if getattr(options, "encoder", "motor") != "motor":
            raise BadInputError("--encoder", "--sim simulates the motor's own encoder only")
        if options.sim_clock == "simulated" and options.sim_threaded:
            raise BadInputError(
                "--sim-clock",
                "simulated time needs --sim with the synchronous motor (no --sim-threaded)",
            )
        return
    for flag in (
        "sim_fault",
        "sim_reply_bytes",
        "sim_start_angle",
        "sim_temperature",
        "sim_torque_lag_ms",
        "sim_friction_nm",
        "sim_torque_constant_error",
        "sim_report",
    ):
        if getattr(options, flag, None) not in (None, []):
            raise BadInputError("--" + flag.replace("_", "-"), "only with --sim")
    if options.sim_clock == "simulated":
        raise BadInputError(
            "--sim-clock",
            "simulated time needs --sim with the synchronous motor (no --sim-threaded)",
        )


def open_rig(options, config: MotorConfig, frequency_hz: float, faults=(), on_estop=None) -> Rig:
    """The bus and the motor driver; with `--sim`, the simulated motor on a virtual bus."""
    clock, sleep = _clock(options)
    sim_motor = None
    if options.sim:
        channel = sim_mod.virtual_channel_name()
        start_deg = options.sim_start_angle if options.sim_start_angle is not None else -20.0
        params = sim_mod.LegPlantParams()
        if frequency_hz == 0.0:  # a person holding the leg still, where it starts
            params = dataclasses.replace(
                params, person_low_deg=start_deg, person_high_deg=start_deg + 50.0
            )
        plant = sim_mod.LegPlant(params, frequency_hz, theta0_deg=start_deg)
        defaults = sim_mod.MotorModelParams()
        model = sim_mod.MotorModelParams(
            torque_lag_s=defaults.torque_lag_s
            if options.sim_torque_lag_ms is None
            else options.sim_torque_lag_ms / 1e3,
            friction_nm=defaults.friction_nm
            if options.sim_friction_nm is None
            else options.sim_friction_nm,
            torque_constant_error=defaults.torque_constant_error
            if options.sim_torque_constant_error is None
            else options.sim_torque_constant_error,
            reply_bytes=config.reply_bytes
            if options.sim_reply_bytes is None
            else options.sim_reply_bytes,
            temperature_c=defaults.temperature_c
            if options.sim_temperature is None
            else options.sim_temperature,
        )
        sim_motor = sim_mod.SimulatedAk70(
            channel,
            options.motor_id,
            config,
            plant,
            faults=faults,
            on_estop=on_estop,
            clock=clock,
            threaded=options.sim_threaded,
            model=model,
        ).start()
        at = {f.kind: f.at_s for f in faults}
        bus = sim_mod.SimBus(
            can.Bus(interface="virtual", channel=channel),
            sim_motor,
            at.get("send-failure"),
            clock,
            bus_off_at_s=at.get("bus-off"),
        )
    else:
        try:
            bus = can.Bus(
                interface=options.interface, channel=options.channel, bitrate=config.bitrate
            )
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise BadInputError(
                "--interface/--channel",
                f"cannot open {options.interface} bus {options.channel!r}: {exc}",
            ) from None
    motor = Ak70Motor(
        bus, options.motor_id, config, clock, send_timeout_s=0.5 / options.rate, sleep=sleep
    )
    return Rig(bus, motor, sim_motor, clock, sleep)


def _disable(motor) -> list[str]:
    problems = motor.disable() if motor is not None and motor.enabled else []
    for problem in problems:
        say(f"SAFETY: {problem}")
    return problems


# --- run ------------------------------------------------------------------------------------------
def _angle_source(options, motor, config):
    from hardware_bridge.encoder import As5048aAngleSource, MotorAngleSource

    kind, _, where = options.encoder.partition(":")
    if kind == "motor" and not where:
        return MotorAngleSource(motor, config)
    if kind == "as5048a":
        try:
            bus, _, dev = (where or "0.0").partition(".")
            bus, dev = int(bus), int(dev or 0)
        except ValueError:
            raise BadInputError(
                "--encoder", f"expected as5048a[:BUS.DEV], got {options.encoder!r}"
            ) from None
        try:
            return As5048aAngleSource(bus, dev, config.direction, config.zero_offset_deg)
        except (ImportError, OSError) as exc:
            raise BadInputError(
                "--encoder", f"cannot open AS5048A on SPI {bus}.{dev}: {exc}"
            ) from None
    raise BadInputError(
        "--encoder", f"expected motor or as5048a[:BUS.DEV], got {options.encoder!r}"
    )


def _prepare_run(options):
    from hardware_bridge.limits import resolve_limits

    config = load_motor_config(options.motor_config)
    prof = profile_mod.load_profile(options.profile, config.torque_cap_nm)
    if options.rate > 5000:
        raise BadInputError("--rate", f"{options.rate:g} Hz is above 5000 Hz")
    faults = [sim_mod.parse_sim_fault(text) for text in options.sim_fault]
    check_sim_options(options)
    limits = resolve_limits(config, prof, options, options.rate)
    parse_metronome(getattr(options, "metronome", "none"))
    return config, prof, faults, limits


def run(options) -> RunOutcome:
    """Play a profile (or zero torque, `transparent`) on the motor or the simulator.

    **Arguments:** the parsed `run` options (`cli.parse_run_options([...])`).

    **Returns:** a `RunOutcome`: exit status, reason, fault, and the log, sidecar and sim-report
    paths written.
    """
    from hardware_bridge.estop import EStop
    from hardware_bridge.log import BackgroundLog, CycleLog, StatusLine
    from hardware_bridge.loop import LoopSettings, StopRequest, run_loop
    from hardware_bridge.realtime import enter_realtime
    from hardware_bridge.startup import StartupExpectations

    try:
        config, prof, faults, run_limits = _prepare_run(options)
    except BadInputError as exc:
        return RunOutcome(bad_input(exc), "bad-input")
    limits = run_limits.safety

    clock, sleep = _clock(options)
    settings = LoopSettings(
        rate_hz=options.rate,
        duration_s=options.duration,
        velocity_cutoff_hz=options.velocity_cutoff_hz,
        # simulated sleep ends exactly on time: a busy-wait before each tick would only cost
        spin_s=0.0 if options.sim_clock == "simulated" else LoopSettings.spin_s,
        startup=StartupExpectations.from_config(config, run_limits.start_window_deg),
        ramp_s=options.ramp_s,
        transparent=options.transparent,
        torque_constant_correction=config.torque_constant_correction,
        beat_period_s=1.0 / prof.frequency_hz,
    )
    log_path = options.log or time.strftime("bridge_%Y%m%d-%H%M%S.csv")
    side_path = str(sidecar.sidecar_path(log_path))
    outcome = {"status": EXIT_INTERNAL, "reason": "internal-error", "fault": None}
    stop = StopRequest()
    stop.install()  # first: a signal from here on ends the run through the same path
    estop = rig = log = angle_source = doc = metronome = None
    problems = []
    try:
        try:
            estop = EStop(gpio_pin=options.estop_gpio, file_path=options.estop_file)
        except (ImportError, RuntimeError, OSError) as exc:
            raise BadInputError(
                "--estop-gpio", f"cannot use GPIO {options.estop_gpio}: {exc}"
            ) from None

        def on_estop():
            if hasattr(signal, "SIGUSR1"):
                os.kill(os.getpid(), signal.SIGUSR1)
            else:
                estop.trigger("simulated e-stop")

        rig = open_rig(options, config, prof.frequency_hz, faults, on_estop)
        clock, sleep, motor = rig.clock, rig.sleep, rig.motor
        angle_source = _angle_source(options, motor, config)
        # Before SCHED_FIFO, like the log writer: the sound player's worker keeps normal priority.
        spec = parse_metronome(getattr(options, "metronome", "none"))
        metronome, note = open_metronome(spec, options.sim, options.estop_gpio)
        if note:
            say(note)
        try:
            cycle_log = CycleLog(log_path)
        except OSError as exc:
            raise BadInputError("--log", f"cannot write {log_path}: {exc}") from None
        # Started before the loop goes SCHED_FIFO, so the writer keeps normal priority.
        status_line = None if options.no_status else StatusLine(1.0 / options.rate)
        log = BackgroundLog(cycle_log, status_line)
        doc = sidecar.start_document(
            command_line=getattr(options, "command_line", None) or [PROG, *sys.argv[1:]],
            profile_path=options.profile,
            motor_config=config,
            limits={"safety": limits, "start_window_deg": run_limits.start_window_deg},
            log_path=log_path,
            options=_options_dict(options),
            version=__version__,
        )
        doc["metronome"] = {
            "output": str(spec),
            "emitted_through": "none" if note else str(spec),
            "note": note,
            "beat_period_s": settings.beat_period_s,
            "first_beat_t_s": 0.0,
        }
        sidecar.write(side_path, doc)
        if not options.sim and options.estop_gpio is None and options.estop_file is None:
            say(
                "warning: no hardware e-stop configured (--estop-gpio); SIGUSR1 and "
                "Ctrl-\\ still trip, but only a switch that cuts motor power is an e-stop"
            )
        estop.install()
        say(
            f"{'simulated ' if options.sim else ''}{config.name} id {options.motor_id}, "
            f"profile {prof.name}{' (transparent: zero torque)' if options.transparent else ''}, "
            f"{options.rate:g} Hz, clamp {limits.max_torque_nm:g} N*m, log {log_path}"
        )
        try:
            motor.enable(should_abort=lambda: stop.any)
        except MotorNotResponding as exc:
            if stop.reason is not None:
                say(f"end: stopped by {stop.reason} while enabling; exit motor mode sent")
                outcome.update(status=EXIT_OK, reason="interrupted")
                return _outcome(outcome, log_path, side_path, options)
            fault = stop.fault or _fault("reply-timeout", str(exc))
            return _enable_trip(fault, log, outcome, log_path, side_path, options)
        except can.CanError as exc:
            fault = _fault("send-failure", f"enter motor mode not sent: {exc}")
            return _enable_trip(fault, log, outcome, log_path, side_path, options)

        if options.realtime is not None:
            for message in enter_realtime(options.realtime):
                say(message)
        gc.collect()
        gc.freeze()  # fewer, shorter collector pauses inside the loop
        result = run_loop(
            motor,
            angle_source,
            prof,
            limits,
            settings,
            log,
            estop,
            stop,
            direction=config.direction,
            clock=clock,
            sleep=sleep,
            metronome=metronome,
        )
        problems = _disable(motor)
        if result.fault is not None:
            say(
                f"SAFETY TRIP: {result.fault} (after {result.cycles} cycles); commanded zero "
                "torque and exited motor mode"
                + ("" if not problems else " -- BUT SEE BELOW: FRAMES COULD NOT BE SENT")
            )
            outcome.update(status=EXIT_TRIP, reason="fault", fault=str(result.fault))
        else:
            what = (
                "duration reached"
                if result.reason == "duration"
                else f"stopped by {result.stop_reason}"
            )
            say(f"end: {what}; zero torque commanded and motor mode exited")
            outcome.update(status=EXIT_OK, reason=result.reason)
        say(
            f"stats: cycles={result.cycles} overruns={result.overruns} "
            f"missed_ticks={result.missed_ticks} max_lateness_ms={result.max_lateness_s * 1e3:.2f}"
            f" on_time={100 * result.on_time_fraction:.1f}% rate_hz={options.rate:g}"
            f" work_mean_us={result.mean_work_s * 1e6:.0f} work_max_us={result.max_work_s * 1e6:.0f}"
        )
        outcome["stats"] = dataclasses.asdict(result)
        if problems:
            outcome["status"] = EXIT_TRIP
        return _outcome(outcome, log_path, side_path, options)
    except BadInputError as exc:
        outcome.update(status=bad_input(exc), reason="bad-input")
        return _outcome(outcome, None, None, options)
    except Exception:  # noqa: BLE001 - any bug: make the motor safe, then show the traceback
        problems = _disable(None if rig is None else rig.motor)
        say("internal error (motor disabled: zero torque, exit motor mode); traceback follows")
        traceback.print_exc()
        outcome.update(status=EXIT_INTERNAL, reason="internal-error", fault=traceback.format_exc())
        return _outcome(outcome, log_path if log else None, side_path if doc else None, options)
    finally:
        if rig is not None:
            problems += _disable(rig.motor)  # any early return after enabling
        gc.unfreeze()
        stop.restore()
        if estop is not None:
            estop.restore()
        if angle_source is not None:
            angle_source.close()
        if metronome is not None:
            metronome.close()
            for problem in metronome.problems:
                say(f"metronome: {problem}")
        report = rig.close() if rig is not None else None
        if report is not None:
            report["bridge_exit_status"] = outcome["status"]
            last = report["last_torque_before_exit_nm"]
            say(
                f"sim motor: {report['commands_received']} commands, exit motor mode "
                f"{'received' if report['exit_received'] else 'NOT received'}, last torque "
                f"before exit {'none' if last is None else f'{last:.4f}'} N*m, "
                f"{report['zero_torque_frames_before_exit']} zero-torque frames before exit"
            )
            if options.sim_report:
                sim_mod.write_report(options.sim_report, report)
        if log is not None:
            log.close()
        if doc is not None:
            doc["end"] = {
                "ended_utc": sidecar.utc_now(),
                "exit_status": outcome["status"],
                "reason": outcome["reason"],
                "fault": outcome["fault"],
                "shutdown_problems": problems,
                "stats": outcome.get("stats"),
                "log_rows": None if log is None else log.rows,
                "metronome_problems": [] if metronome is None else list(metronome.problems),
            }
            sidecar.write(side_path, doc)


def _fault(kind, detail):
    from hardware_bridge.safety import Fault

    return Fault(kind, detail)


def _enable_trip(fault, log, outcome, log_path, side_path, options) -> RunOutcome:
    say(f"SAFETY TRIP: {fault}; exit motor mode sent")
    log.write(0.0, None, 0.0, "BACKWARD", 0.0, None, str(fault))
    outcome.update(status=EXIT_TRIP, reason="fault", fault=str(fault))
    return _outcome(outcome, log_path, side_path, options)


def _outcome(outcome, log_path, side_path, options) -> RunOutcome:
    return RunOutcome(
        outcome["status"],
        outcome["reason"],
        outcome["fault"],
        log_path,
        side_path,
        getattr(options, "sim_report", None),
    )


def _options_dict(options) -> dict:
    return {k: v for k, v in vars(options).items() if k not in ("func",)}


# --- probe and zero -------------------------------------------------------------------------------
def _stream_zero(motor, cycles: int, rate_hz: float, clock, sleep, stop) -> tuple[int, int]:
    """Send `cycles` zero-torque commands at the rate; return (commands, replies)."""
    period = 1.0 / rate_hz
    replies0 = motor.replies
    sent = 0
    deadline = clock()
    for _ in range(cycles):
        if stop.any:
            break
        motor.poll(raise_on_error_frame=False)
        motor.send_torque(0.0)
        sent += 1
        deadline += period
        remaining = deadline - clock()
        if remaining > 0:
            sleep(remaining)
    motor.poll(raise_on_error_frame=False)
    return sent, motor.replies - replies0


def _reply_summary(motor, config: MotorConfig, commands: int, replies: int, duration_s: float):
    reply = motor.latest
    direction = config.direction
    temperature = reply.temperature_c
    return {
        "motor": config.name,
        "motor_id": motor.motor_id,
        "firmware": config.firmware,
        "angle_deg": joint_angle_deg(reply.position_rad, config),
        "motor_angle_deg": math.degrees(reply.position_rad),
        "velocity_deg_s": direction * math.degrees(reply.velocity_rad_s),
        "torque_nm": direction * reply.torque_nm * config.torque_constant_correction,
        "temperature_c": temperature,
        "error_code": reply.error_code,
        "error": None if reply.error_code is None else config.describe_error(reply.error_code),
        "commands": commands,
        "replies": replies,
        "reply_rate_hz": replies / duration_s if duration_s > 0 else 0.0,
    }


def _print_summary(summary: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary))
        return
    temp = summary["temperature_c"]
    code = summary["error_code"]
    temp_text = "not reported" if temp is None else f"{temp:.0f} C"
    code_text = "not reported" if code is None else f"{code} ({summary['error']})"
    print(
        f"{summary['motor']} id {summary['motor_id']} ({summary['firmware']})\n"
        f"  angle        {summary['angle_deg']:8.2f} deg (motor {summary['motor_angle_deg']:.2f})\n"
        f"  velocity     {summary['velocity_deg_s']:8.2f} deg/s\n"
        f"  torque       {summary['torque_nm']:8.3f} N*m (firmware estimate x correction)\n"
        f"  temperature  {temp_text}\n"
        f"  error code   {code_text}\n"
        f"  replies      {summary['replies']}/{summary['commands']} "
        f"({summary['reply_rate_hz']:.0f} Hz)"
    )


def _rig_command(options, body) -> int:
    """Shared shell of probe and zero: open, run `body(rig, config, stop)`, always disable."""
    from hardware_bridge.loop import StopRequest

    stop = StopRequest()
    stop.install()
    rig = None
    try:
        config = load_motor_config(options.motor_config)
        check_sim_options(options)
        # A person holding still: the simulated leg rests where it starts.
        rig = open_rig(options, config, frequency_hz=0.0)
        return body(rig, config, stop)
    except BadInputError as exc:
        return bad_input(exc)
    except MotorNotResponding as exc:
        say(f"SAFETY TRIP: reply-timeout: {exc}")
        return EXIT_TRIP
    except can.CanError as exc:
        say(f"SAFETY TRIP: send-failure: {exc}")
        return EXIT_TRIP
    finally:
        if rig is not None:
            _disable(rig.motor)
            rig.close()
        stop.restore()


def probe(options) -> int:
    """Enter motor mode, a short burst of zero-torque commands, print what the motor says, exit."""

    def body(rig, config, stop):
        motor = rig.motor
        motor.enable(should_abort=lambda: stop.any)
        cycles = max(1, round(options.duration * options.rate))
        t0 = rig.clock()
        commands, replies = _stream_zero(motor, cycles, options.rate, rig.clock, rig.sleep, stop)
        summary = _reply_summary(motor, config, commands, replies, rig.clock() - t0)
        problems = _disable(motor)
        _print_summary(summary, options.json)
        return EXIT_TRIP if problems else EXIT_OK

    return _rig_command(options, body)


def zero(options) -> int:
    """Exit motor mode, set zero, wait for the firmware, re-enter, check the angle reads ≈ 0."""

    def body(rig, config, stop):
        motor = rig.motor
        motor.send_torque(0.0)
        motor.send_exit()
        motor.send_set_zero()
        say(f"set zero sent; waiting {config.startup.set_zero_wait_s:g} s for the firmware")
        end = rig.clock() + config.startup.set_zero_wait_s
        while rig.clock() < end and not stop.any:
            motor.poll(raise_on_error_frame=False)
            rig.sleep(0.01)
        motor.enable(timeout_s=1.0, should_abort=lambda: stop.any)
        cycles = max(1, round(0.05 * options.rate))
        t0 = rig.clock()
        commands, replies = _stream_zero(motor, cycles, options.rate, rig.clock, rig.sleep, stop)
        summary = _reply_summary(motor, config, commands, replies, rig.clock() - t0)
        problems = _disable(motor)
        reads = summary["motor_angle_deg"]
        if abs(reads) > options.tolerance_deg:
            say(
                f"SAFETY TRIP: zero-check: the motor reads {reads:.2f} deg after set zero, "
                f"expected within ±{options.tolerance_deg:g} deg of 0 (was the leg moving?)"
            )
            return EXIT_TRIP
        print(
            f"zero set: the motor now reads {reads:.3f} deg "
            f"(hip angle {summary['angle_deg']:.3f} deg with joint.zero_offset_deg)"
        )
        return EXIT_TRIP if problems else EXIT_OK

    return _rig_command(options, body)
