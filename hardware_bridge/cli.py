"""Command line: `hardware_bridge check PROFILE.json` and `hardware_bridge run PROFILE.json`.

Exit status: 0 clean end (duration reached, Ctrl-C or SIGTERM), 2 bad input (one stderr line naming
the problem and the field), 3 safety trip (zero torque commanded, motor mode exited, reason on
stderr and in the log), 1 internal error (the motor is made safe first, then the traceback).
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import signal
import sys
import time
import traceback

from hardware_bridge import profile as profile_mod
from hardware_bridge.errors import BadInputError
from hardware_bridge.motor_config import load_motor_config

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT, EXIT_TRIP = 0, 1, 2, 3
PROG = "hardware_bridge"


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (and exit status 2), like every other bad input."""

    def error(self, message):
        raise BadInputError("command line", message)


def _positive_float(name):
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"{name} must be a finite number > 0, got {text!r}")
        return value

    return parse


def _motor_id(text):
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--motor-id must be an integer, got {text!r}") from None
    if not 1 <= value <= 127:
        raise argparse.ArgumentTypeError(f"--motor-id must be 1..127, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog=PROG,
        description="Play a jaxswing torque profile on an AK70-10 "
        "hip exoskeleton (or its simulation).",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    check = sub.add_parser("check", help="validate a profile and summarise its torque curve")
    check.add_argument("profile", metavar="PROFILE.json")
    check.add_argument("--json", action="store_true", help="print one JSON object")
    check.add_argument("--motor-config", metavar="FILE", help="motor config (default AK70-10)")
    check.add_argument(
        "--max-torque",
        type=_positive_float("--max-torque"),
        metavar="NM",
        help="extra torque clamp in N*m",
    )

    run = sub.add_parser("run", help="play a profile on the motor (or --sim)")
    run.add_argument("profile", metavar="PROFILE.json")
    run.add_argument("--interface", default="socketcan", help="python-can interface")
    run.add_argument("--channel", default="can0", help="CAN channel")
    run.add_argument("--motor-id", type=_motor_id, default=1)
    run.add_argument("--motor-config", metavar="FILE", help="motor config (default AK70-10)")
    run.add_argument("--rate", type=_positive_float("--rate"), default=500.0, metavar="HZ")
    run.add_argument(
        "--duration",
        type=_positive_float("--duration"),
        metavar="S",
        help="stop cleanly after S seconds (default: run until Ctrl-C)",
    )
    run.add_argument("--log", metavar="FILE", help="CSV log (default bridge_YYYYmmdd-HHMMSS.csv)")
    run.add_argument(
        "--max-torque",
        type=_positive_float("--max-torque"),
        metavar="NM",
        help="torque clamp in N*m (the lower of this, the profile and the motor)",
    )
    run.add_argument(
        "--max-torque-rate",
        type=_positive_float("--max-torque-rate"),
        default=250.0,
        metavar="NM_S",
        help="torque rate limit (default 250 N*m/s)",
    )
    run.add_argument(
        "--reply-timeout-ms",
        type=_positive_float("--reply-timeout-ms"),
        default=30.0,
        metavar="MS",
        help="stale-reply watchdog (default 30 ms)",
    )
    run.add_argument(
        "--velocity-cutoff-hz",
        type=_positive_float("--velocity-cutoff-hz"),
        default=20.0,
        metavar="HZ",
        help="velocity low-pass cutoff (default 20 Hz)",
    )
    run.add_argument(
        "--encoder",
        default="motor",
        metavar="motor|as5048a[:BUS.DEV]",
        help="angle source (default: the motor's reply)",
    )
    run.add_argument(
        "--estop-gpio",
        type=int,
        metavar="BCM_PIN",
        help="e-stop input: normally-closed contact to GND (Pi only)",
    )
    run.add_argument("--estop-file", metavar="PATH", help="trip when PATH exists")
    run.add_argument(
        "--realtime",
        type=int,
        nargs="?",
        const=50,
        metavar="PRIORITY",
        help="run the loop SCHED_FIFO at PRIORITY (default 50; needs root or "
        "CAP_SYS_NICE; recommended on the Pi)",
    )
    run.add_argument("--sim", action="store_true", help="simulated motor and leg (virtual CAN)")
    run.add_argument(
        "--sim-fault",
        action="append",
        default=[],
        metavar="KIND@SECONDS",
        help="inject a fault in --sim (repeatable)",
    )
    run.add_argument(
        "--sim-threaded",
        action="store_true",
        help="run the simulated motor in its own thread (default: answer each "
        "frame synchronously, deterministic timing)",
    )
    run.add_argument(
        "--sim-clock",
        choices=("wall", "simulated"),
        default="wall",
        help="--sim on real time (default) or on simulated time: reproducible to the cycle "
        "and as fast as the loop computes",
    )
    run.add_argument("--sim-report", metavar="FILE", help="write what the simulated motor saw")
    return parser


def _say(message: str) -> None:
    print(f"{PROG}: {message}", file=sys.stderr, flush=True)


def _bad_input(exc: BadInputError) -> int:
    _say(f"error: {exc}")
    return EXIT_BAD_INPUT


# --- check -------------------------------------------------------------------------------------
def _clamp_nm(profile, motor_config, max_torque_nm) -> float:
    clamp = min(profile.max_torque_nm, motor_config.max_torque_nm)
    return clamp if max_torque_nm is None else min(clamp, max_torque_nm)


def cmd_check(args) -> int:
    try:
        motor_config = load_motor_config(args.motor_config)
        prof = profile_mod.load_profile(args.profile, motor_config.max_torque_nm)
    except BadInputError as exc:
        if args.json:
            print(json.dumps({"ok": False, "error": str(exc), "field": exc.field}))
        return _bad_input(exc)
    clamp = _clamp_nm(prof, motor_config, args.max_torque)
    angles, torques = profile_mod.curve(prof, clamp)
    if args.json:
        print(
            json.dumps(
                {
                    "ok": True,
                    "name": prof.name,
                    "family": prof.family,
                    "positive_work": prof.positive_work,
                    "frequency_hz": prof.frequency_hz,
                    "clamp_nm": clamp,
                    "curve": {"angle_deg": angles.tolist(), "torque_nm": torques.tolist()},
                }
            )
        )
        return EXIT_OK
    params = ", ".join(f"{k}={v:g}" for k, v in prof.params.items())
    print(
        f"ok: {prof.name} ({prof.family}{', positive work' if prof.positive_work else ''}) "
        f"at {prof.frequency_hz:g} Hz ({prof.frequency_factor:g} x NF)"
    )
    print(f"params: {params}")
    print(
        f"swing {prof.swing_start_deg:g}..{prof.swing_end_deg:g} deg, window "
        f"{prof.angle_min_deg:g}..{prof.angle_max_deg:g} deg, clamp {clamp:g} N*m "
        f"(motor {motor_config.name} ±{motor_config.max_torque_nm:g})"
    )
    print(f"torque in FORWARD: min {torques.min():.3f}, max {torques.max():.3f} N*m")
    for angle, torque in zip(angles[::10], torques[::10], strict=True):
        bar = "#" * round(abs(torque) / max(clamp, 1e-9) * 40)
        print(f"  {angle:6.1f} deg {torque:8.3f} N*m {'-' if torque < 0 else ' '}{bar}")
    return EXIT_OK


# --- run ---------------------------------------------------------------------------------------
def _angle_source(args, motor, motor_config):
    from hardware_bridge.encoder import As5048aAngleSource, MotorAngleSource

    kind, _, where = args.encoder.partition(":")
    if kind == "motor" and not where:
        return MotorAngleSource(motor, motor_config)
    if kind == "as5048a":
        try:
            bus, _, dev = (where or "0.0").partition(".")
            bus, dev = int(bus), int(dev or 0)
        except ValueError:
            raise BadInputError("--encoder", f"expected as5048a[:BUS.DEV], got {args.encoder!r}")
        try:
            return As5048aAngleSource(
                bus, dev, motor_config.direction, motor_config.zero_offset_deg
            )
        except (ImportError, OSError) as exc:
            raise BadInputError("--encoder", f"cannot open AS5048A on SPI {bus}.{dev}: {exc}")
    raise BadInputError("--encoder", f"expected motor or as5048a[:BUS.DEV], got {args.encoder!r}")


def _enter_realtime(priority: int) -> None:
    """SCHED_FIFO for this thread, so other processes cannot delay the loop's wake-ups."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        _say(f"real-time scheduling: SCHED_FIFO priority {priority}")
    except (AttributeError, OSError, ValueError) as exc:
        _say(f"warning: --realtime not available ({exc}); running with normal scheduling")


def cmd_run(args) -> int:
    import can

    from hardware_bridge import sim as sim_mod
    from hardware_bridge.estop import EStop
    from hardware_bridge.log import CycleLog
    from hardware_bridge.loop import LoopSettings, StopRequest, run_loop
    from hardware_bridge.motor import Ak70Motor, MotorNotResponding
    from hardware_bridge.safety import SafetyLimits

    try:
        motor_config = load_motor_config(args.motor_config)
        prof = profile_mod.load_profile(args.profile, motor_config.max_torque_nm)
        if args.rate > 5000:
            raise BadInputError("--rate", f"{args.rate:g} Hz is above 5000 Hz")
        faults = [sim_mod.parse_sim_fault(text) for text in args.sim_fault]
        if faults and not args.sim:
            raise BadInputError("--sim-fault", "only with --sim")
        if args.sim and args.encoder != "motor":
            raise BadInputError("--encoder", "--sim simulates the motor's own encoder only")
        if args.sim_clock == "simulated" and (not args.sim or args.sim_threaded):
            raise BadInputError(
                "--sim-clock",
                "simulated time needs --sim with the synchronous motor (no --sim-threaded)",
            )
    except BadInputError as exc:
        return _bad_input(exc)

    limits = SafetyLimits(
        max_torque_nm=_clamp_nm(prof, motor_config, args.max_torque),
        angle_min_deg=prof.angle_min_deg,
        angle_max_deg=prof.angle_max_deg,
        rate_hz=args.rate,
        max_torque_rate_nm_s=args.max_torque_rate,
        reply_timeout_s=args.reply_timeout_ms / 1e3,
        temperature_limit_c=motor_config.temperature_limit_c,
    )
    # Simulated time reaches every part that reads a clock or waits: motor, bus, leg and loop.
    # Its sleep ends exactly on time, so the loop's busy-wait before a tick would only cost.
    clock, sleep, spin_s = time.monotonic, time.sleep, LoopSettings.spin_s
    if args.sim_clock == "simulated":
        clock = sim_mod.SimulatedClock()
        sleep, spin_s = clock.sleep, 0.0
    settings = LoopSettings(
        rate_hz=args.rate,
        duration_s=args.duration,
        velocity_cutoff_hz=args.velocity_cutoff_hz,
        spin_s=spin_s,
    )

    log_path = args.log or time.strftime("bridge_%Y%m%d-%H%M%S.csv")
    log = None
    stop = StopRequest()
    estop = None
    sim_motor = None
    bus = None
    motor = None
    angle_source = None
    status = EXIT_INTERNAL
    try:
        try:
            estop = EStop(gpio_pin=args.estop_gpio, file_path=args.estop_file)
        except (ImportError, RuntimeError, OSError) as exc:
            raise BadInputError("--estop-gpio", f"cannot use GPIO {args.estop_gpio}: {exc}")
        if args.sim:
            channel = sim_mod.virtual_channel_name()
            plant = sim_mod.LegPlant(sim_mod.LegPlantParams(), prof.frequency_hz)
            if hasattr(signal, "SIGUSR1"):

                def on_estop():
                    os.kill(os.getpid(), signal.SIGUSR1)
            else:

                def on_estop():
                    estop.trigger("simulated e-stop")

            sim_motor = sim_mod.SimulatedAk70(
                channel,
                args.motor_id,
                motor_config,
                plant,
                faults=faults,
                on_estop=on_estop,
                clock=clock,
                threaded=args.sim_threaded,
            ).start()
            send_fail = next((f.at_s for f in faults if f.kind == "send-failure"), None)
            bus = sim_mod.SimBus(
                can.Bus(interface="virtual", channel=channel), sim_motor, send_fail, clock
            )
        else:
            try:
                bus = can.Bus(
                    interface=args.interface, channel=args.channel, bitrate=motor_config.bitrate
                )
            except (can.CanError, OSError, ValueError, ImportError) as exc:
                raise BadInputError(
                    "--interface/--channel",
                    f"cannot open {args.interface} bus {args.channel!r}: {exc}",
                )
        motor = Ak70Motor(
            bus, args.motor_id, motor_config, clock, send_timeout_s=0.5 / args.rate, sleep=sleep
        )
        angle_source = _angle_source(args, motor, motor_config)
        try:
            log = CycleLog(log_path)
        except OSError as exc:
            raise BadInputError("--log", f"cannot write {log_path}: {exc}")
        if not args.sim and args.estop_gpio is None and args.estop_file is None:
            _say(
                "warning: no hardware e-stop configured (--estop-gpio); SIGUSR1 and "
                "Ctrl-\\ still trip"
            )

        stop.install()
        estop.install()
        _say(
            f"{'simulated ' if args.sim else ''}{motor_config.name} id {args.motor_id}, "
            f"profile {prof.name}, {args.rate:g} Hz, clamp {limits.max_torque_nm:g} N*m, "
            f"log {log_path}"
        )
        try:
            motor.enable(should_abort=lambda: stop.reason is not None)
        except MotorNotResponding as exc:
            if stop.reason is not None:
                _say(f"end: stopped by {stop.reason} while enabling; exit motor mode sent")
                status = EXIT_OK
                return status
            _say(f"SAFETY TRIP: reply-timeout: {exc}; exit motor mode sent")
            log.write(0.0, None, 0.0, "BACKWARD", 0.0, None, f"reply-timeout: {exc}")
            status = EXIT_TRIP
            return status
        except can.CanError as exc:
            _say(f"SAFETY TRIP: send-failure: enter motor mode not sent: {exc}")
            log.write(0.0, None, 0.0, "BACKWARD", 0.0, None, f"send-failure: {exc}")
            status = EXIT_TRIP
            return status

        if args.realtime is not None:
            _enter_realtime(args.realtime)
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
            direction=motor_config.direction,
            clock=clock,
            sleep=sleep,
        )
        problems = motor.disable()
        motor = None
        if result.fault is not None:
            _say(
                f"SAFETY TRIP: {result.fault} (after {result.cycles} cycles); commanded zero "
                "torque and exited motor mode"
            )
            status = EXIT_TRIP
        else:
            what = (
                "duration reached"
                if result.reason == "duration"
                else f"stopped by {result.stop_reason}"
            )
            _say(f"end: {what}; zero torque commanded and motor mode exited")
            status = EXIT_OK
        _say(
            f"stats: cycles={result.cycles} overruns={result.overruns} "
            f"missed_ticks={result.missed_ticks} max_lateness_ms={result.max_lateness_s * 1e3:.2f}"
            f" on_time={100 * result.on_time_fraction:.1f}% rate_hz={args.rate:g}"
            f" work_mean_us={result.mean_work_s * 1e6:.0f} work_max_us={result.max_work_s * 1e6:.0f}"
        )
        for problem in problems:
            _say(f"SAFETY: {problem}")
        if problems:
            status = EXIT_TRIP
        return status
    except BadInputError as exc:
        status = EXIT_BAD_INPUT
        return _bad_input(exc)
    except Exception:  # noqa: BLE001 - any bug: make the motor safe, then show the traceback
        status = EXIT_INTERNAL
        if motor is not None:
            for problem in motor.disable():
                _say(f"SAFETY: {problem}")
            motor = None
        _say("internal error (motor disabled: zero torque, exit motor mode); traceback follows")
        traceback.print_exc()
        return status
    finally:
        if motor is not None:  # any early return after enabling
            for problem in motor.disable():
                _say(f"SAFETY: {problem}")
        gc.unfreeze()
        stop.restore()
        if estop is not None:
            estop.restore()
        if angle_source is not None:
            angle_source.close()
        if sim_motor is not None:
            report = sim_motor.stop()
            report["bridge_exit_status"] = status
            last = report["last_torque_before_exit_nm"]
            _say(
                f"sim motor: {report['commands_received']} commands, exit motor mode "
                f"{'received' if report['exit_received'] else 'NOT received'}, last torque "
                f"before exit {'none' if last is None else f'{last:.4f}'} N*m, "
                f"{report['zero_torque_frames_before_exit']} zero-torque frames before exit"
            )
            if args.sim_report:
                sim_mod.write_report(args.sim_report, report)
        if bus is not None:
            bus.shutdown()
        if log is not None:
            log.close()


def main(argv=None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except BadInputError as exc:
        return _bad_input(exc)
    if args.command == "check":
        try:
            return cmd_check(args)
        except BrokenPipeError:  # `check ... | head`: the reader left, nothing is wrong
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - silence the exit-time flush
            return EXIT_OK
    return cmd_run(args)


if __name__ == "__main__":
    raise SystemExit(main())
