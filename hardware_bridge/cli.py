"""Command line: `hardware_bridge check|run|session|probe|zero`. The work is in `runner`; `run` is also
callable from Python (`runner.run(parse_run_options([...]))`).

Exit status: 0 clean end (duration reached, Ctrl-C or SIGTERM), 2 bad input (one stderr line naming
the problem and the field), 3 safety trip (zero torque commanded, motor mode exited, reason on
stderr and in the log), 1 internal error (the motor is made safe first, then the traceback).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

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


def _finite(name):
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{name} must be a finite number, got {text!r}")
        return value

    return parse


def _non_negative(name):
    def parse(text):
        value = _finite(name)(text)
        if value < 0:
            raise argparse.ArgumentTypeError(f"{name} must be >= 0, got {text!r}")
        return value

    return parse


def _rig_options(parser) -> None:
    """Bus, motor and simulator options shared by run, probe and zero."""
    parser.add_argument("--interface", default="socketcan", help="python-can interface")
    parser.add_argument("--channel", default="can0", help="CAN channel")
    parser.add_argument("--motor-id", type=_motor_id, default=1)
    parser.add_argument(
        "--motor-config",
        metavar="FILE|NAME",
        help="motor/rig config: a file, or a shipped one (ak70_10 default, ak60_6, ak80_9, ak10_9)",
    )
    parser.add_argument("--rate", type=_positive_float("--rate"), default=500.0, metavar="HZ")
    parser.add_argument("--sim", action="store_true", help="simulated motor and leg (virtual CAN)")
    parser.add_argument(
        "--sim-threaded",
        action="store_true",
        help="run the simulated motor in its own thread (default: answer each "
        "frame synchronously, deterministic timing)",
    )
    parser.add_argument(
        "--sim-clock",
        choices=("wall", "simulated"),
        default="wall",
        help="--sim on real time (default) or on simulated time: reproducible to the cycle "
        "and as fast as the loop computes",
    )
    parser.add_argument(
        "--sim-reply-bytes",
        type=int,
        choices=(6, 8),
        help="reply length of the simulated firmware (default: the motor config's)",
    )
    parser.add_argument(
        "--sim-start-angle",
        type=_finite("--sim-start-angle"),
        metavar="DEG",
        help="hip angle the simulated leg starts at (default -20)",
    )
    parser.add_argument(
        "--sim-temperature",
        type=_finite("--sim-temperature"),
        metavar="C",
        help="temperature the simulated motor reports (default 35)",
    )
    parser.add_argument(
        "--sim-torque-lag-ms",
        type=_non_negative("--sim-torque-lag-ms"),
        metavar="MS",
        help="first-order torque lag of the simulated motor (default 1)",
    )
    parser.add_argument(
        "--sim-friction-nm",
        type=_non_negative("--sim-friction-nm"),
        metavar="NM",
        help="Coulomb friction of the simulated gearbox (default 0.1)",
    )
    parser.add_argument(
        "--sim-torque-constant-error",
        type=_finite("--sim-torque-constant-error"),
        metavar="FRACTION",
        help="real / firmware torque constant - 1 of the simulated motor (default 0.05)",
    )


def _play_options(parser, metronome_default: str) -> None:
    """What `run` and `session` share beyond the rig: ramp, limits, encoder, e-stop, metronome."""
    parser.add_argument(
        "--ramp-s",
        type=_non_negative("--ramp-s"),
        default=3.0,
        metavar="S",
        help="ramp the assistance in over S seconds after the start-up checks (default 3)",
    )
    caps = parser.add_argument_group(
        "limits", "each narrows the motor config's cap; a value beyond the cap is refused"
    )
    caps.add_argument(
        "--max-torque",
        type=_positive_float("--max-torque"),
        metavar="NM",
        help="torque clamp in N*m (the lowest of this, the profile and the config's cap)",
    )
    caps.add_argument(
        "--max-torque-rate",
        type=_positive_float("--max-torque-rate"),
        metavar="NM_S",
        help="torque rate limit (default: the cap, 250 N*m/s in the shipped configs)",
    )
    caps.add_argument(
        "--reply-timeout-ms",
        type=_positive_float("--reply-timeout-ms"),
        metavar="MS",
        help="stale-reply watchdog (default: the cap, 30 ms in the shipped configs)",
    )
    for name, what in (
        ("--angle-min-deg", "angle window, lower end"),
        ("--angle-max-deg", "angle window, upper end"),
        ("--start-min-deg", "start window, lower end"),
        ("--start-max-deg", "start window, upper end"),
    ):
        caps.add_argument(name, type=_finite(name), metavar="DEG", help=what)
    caps.add_argument(
        "--temperature-limit-c",
        type=_finite("--temperature-limit-c"),
        metavar="C",
        help="over-temperature trip",
    )
    caps.add_argument(
        "--continuous-torque-nm",
        type=_positive_float("--continuous-torque-nm"),
        metavar="NM",
        help="continuous-torque (I2t) limit: RMS torque over the config's window",
    )
    caps.add_argument(
        "--max-speed-deg-s",
        type=_positive_float("--max-speed-deg-s"),
        metavar="DEG_S",
        help="over-speed trip on the motor's reported speed",
    )
    parser.add_argument(
        "--velocity-cutoff-hz",
        type=_positive_float("--velocity-cutoff-hz"),
        default=20.0,
        metavar="HZ",
        help="velocity low-pass cutoff (default 20 Hz)",
    )
    parser.add_argument(
        "--encoder",
        default="motor",
        metavar="motor|as5048a[:BUS.DEV]",
        help="angle source (default: the motor's reply)",
    )
    parser.add_argument(
        "--estop-gpio",
        type=int,
        metavar="BCM_PIN",
        help="e-stop input: normally-closed contact to GND (Pi only)",
    )
    parser.add_argument("--estop-file", metavar="PATH", help="trip when PATH exists")
    parser.add_argument(
        "--realtime",
        type=int,
        nargs="?",
        const=40,
        metavar="PRIORITY",
        help="run the loop SCHED_FIFO at PRIORITY with memory locked (default 40: below the "
        "kernel's CAN IRQ thread at 50; needs root or CAP_SYS_NICE; recommended on the Pi)",
    )
    parser.add_argument(
        "--no-status", action="store_true", help="no live status line (off anyway without a tty)"
    )
    parser.add_argument(
        "--sim-fault",
        action="append",
        default=[],
        metavar="KIND@SECONDS",
        help="inject a fault in --sim (repeatable)",
    )
    parser.add_argument(
        "--metronome",
        default=metronome_default,
        metavar="sound|gpio:PIN|none",
        help="a beat at every swing reversal, every 1/frequency_hz s: a click through the "
        f"audio output (aplay), a buzzer on a BCM pin, or none (default {metronome_default}; "
        "the log's beat column marks the beats either way)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog=PROG,
        description="Play a jaxswing torque profile on an AK-series "
        "hip exoskeleton motor (or its simulation).",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    check = sub.add_parser("check", help="validate a profile and summarise its torque curve")
    check.add_argument("profile", metavar="PROFILE.json")
    check.add_argument("--json", action="store_true", help="print one JSON object")
    check.add_argument("--motor-config", metavar="FILE|NAME", help="motor config (default AK70-10)")
    check.add_argument(
        "--max-torque",
        type=_positive_float("--max-torque"),
        metavar="NM",
        help="extra torque clamp in N*m",
    )

    run = sub.add_parser("run", help="play a profile on the motor (or --sim)")
    run.add_argument("profile", metavar="PROFILE.json")
    _rig_options(run)
    run.add_argument(
        "--duration",
        type=_positive_float("--duration"),
        metavar="S",
        help="stop cleanly after S seconds (default: run until Ctrl-C)",
    )
    run.add_argument("--log", metavar="FILE", help="CSV log (default bridge_YYYYmmdd-HHMMSS.csv)")
    run.add_argument(
        "--transparent",
        action="store_true",
        help="zero torque through the whole loop (the unpowered baseline; a dry run)",
    )
    _play_options(run, metronome_default="none")
    run.add_argument("--sim-report", metavar="FILE", help="write what the simulated motor saw")

    session = sub.add_parser(
        "session",
        help="run a session plan (MVC, NE, ZA, every profile x repeat) trial by trial",
    )
    session.add_argument("plan", metavar="PLAN.json")
    session.add_argument("--out", required=True, metavar="DIR", help="where every file goes")
    session.add_argument(
        "--yes",
        action="store_true",
        help="do not wait for Enter between trials: count down the plan's rest_s instead",
    )
    session.add_argument(
        "--resume",
        action="store_true",
        help="continue the session in DIR from its first unfinished trial",
    )
    _rig_options(session)
    _play_options(session, metronome_default="sound")

    probe = sub.add_parser("probe", help="enter, stream zero torque briefly, print the replies")
    _rig_options(probe)
    probe.add_argument("--duration", type=_positive_float("--duration"), default=0.2, metavar="S")
    probe.add_argument("--json", action="store_true", help="print one JSON object")

    zero = sub.add_parser("zero", help="make the current position the motor's zero")
    _rig_options(zero)
    zero.add_argument(
        "--tolerance-deg",
        type=_positive_float("--tolerance-deg"),
        default=0.5,
        metavar="DEG",
        help="how close to 0 the angle must read afterwards (default 0.5)",
    )
    return parser


def parse_run_options(argv, command_line=None):
    """Parsed `run` options from a list like `["PROFILE.json", "--sim"]` (without "run"),
    for callers of `runner.run` from Python. `command_line` is recorded in the sidecar."""
    options = build_parser().parse_args(["run", *map(str, argv)])
    options.command_line = list(command_line) if command_line else [PROG, "run", *map(str, argv)]
    return options


def parse_session_options(argv, command_line=None):
    """Parsed `session` options from a list like `["PLAN.json", "--out", "DIR", "--sim"]`."""
    options = build_parser().parse_args(["session", *map(str, argv)])
    options.command_line = (
        list(command_line) if command_line else [PROG, "session", *map(str, argv)]
    )
    return options


def _say(message: str) -> None:
    print(f"{PROG}: {message}", file=sys.stderr, flush=True)


def _bad_input(exc: BadInputError) -> int:
    _say(f"error: {exc}")
    return EXIT_BAD_INPUT


# --- check -------------------------------------------------------------------------------------
def _clamp_nm(profile, motor_config, max_torque_nm) -> float:
    from hardware_bridge.limits import narrow_upper

    cap = motor_config.torque_cap_nm
    flag = narrow_upper("--max-torque", max_torque_nm, cap, "N*m", motor_config, "peak_torque_nm")
    return min(profile.max_torque_nm, flag)


def cmd_check(args) -> int:
    try:
        motor_config = load_motor_config(args.motor_config)
        prof = profile_mod.load_profile(args.profile, motor_config.torque_cap_nm)
        clamp = _clamp_nm(prof, motor_config, args.max_torque)
    except BadInputError as exc:
        if args.json:
            print(json.dumps({"ok": False, "error": str(exc), "field": exc.field}))
        return _bad_input(exc)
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
        f"(motor {motor_config.name} ±{motor_config.torque_cap_nm:g})"
    )
    print(f"torque in FORWARD: min {torques.min():.3f}, max {torques.max():.3f} N*m")
    for angle, torque in zip(angles[::10], torques[::10], strict=True):
        bar = "#" * round(abs(torque) / max(clamp, 1e-9) * 40)
        print(f"  {angle:6.1f} deg {torque:8.3f} N*m {'-' if torque < 0 else ' '}{bar}")
    return EXIT_OK


def main(argv=None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except BadInputError as exc:
        return _bad_input(exc)
    try:
        if args.command == "check":
            return cmd_check(args)
        from hardware_bridge import runner

        if args.command == "probe":
            return runner.probe(args)
        if args.command == "zero":
            return runner.zero(args)
        args.command_line = [PROG, *(sys.argv[1:] if argv is None else map(str, argv))]
        if args.command == "session":
            from hardware_bridge import session

            return session.run_session(args)
        return runner.run(args).status
    except BrokenPipeError:  # `check ... | head`: the reader left, nothing is wrong
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - silence the exit-time flush
        return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
