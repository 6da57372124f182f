"""Per-cycle cost of the hardware bridge's control loop, and the overruns of a simulated run.

Prints, for each piece of one control cycle (profile evaluation, codec, state machine, safety,
log write), its median cost and the fraction of the cycle period it takes at 500 Hz and 1 kHz;
then runs `hardware_bridge run --sim` for 10 s and prints its overrun count.

A Raspberry Pi 4 is several times slower than a desktop core: the `x5` column shows the share of
a 1 kHz cycle if everything ran five times slower, to see the room left.

    python sweeps/bridge_benchmark.py [--sim-seconds 10] [--rate 500] [--realtime]

Numpy, python-can and the bridge only; no JAX (the bridge never imports it).
"""

from __future__ import annotations

import argparse
import math
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hardware_bridge import ak70
from hardware_bridge.fsm import SwingState, step_swing
from hardware_bridge.log import CycleLog
from hardware_bridge.profile import EXAMPLES_DIR, evaluate_profile, load_profile
from hardware_bridge.safety import SafetyInputs, SafetyLimits, SafetyState, supervise
from hardware_bridge.velocity import VelocityState, step_velocity

PIECES = (
    "profile evaluation",
    "codec (pack + unpack)",
    "state machine (+ velocity)",
    "safety",
    "log write",
)


def median_cost_s(fn, number: int = 20000, repeats: int = 5) -> float:
    """Median over `repeats` of the mean time of one call, after a warm-up."""
    for _ in range(1000):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        samples.append((time.perf_counter() - t0) / number)
    return statistics.median(samples)


def piece_costs(log_dir: Path) -> dict[str, float]:
    profiles = [load_profile(p) for p in sorted(EXAMPLES_DIR.glob("*.json"))]
    angles = [-17.3, -4.2, 3.3, 11.9, 27.5]
    reply = ak70.pack_reply(1, 0.1, 1.0, 2.0, 35.0, 0)
    limits = SafetyLimits(max_torque_nm=15.0, angle_min_deg=-25.0, angle_max_deg=35.0)
    safety_state = SafetyState(None, 1.0, 1.0, 0.998)
    log = CycleLog(log_dir / "bench.csv")
    counter = [0]

    def profile_eval():
        counter[0] += 1
        return float(
            evaluate_profile(profiles[counter[0] % len(profiles)], angles[counter[0] % len(angles)])
        )

    def codec():
        ak70.pack_torque(2.345)
        return ak70.unpack_reply(reply)

    def state_machine():
        v = step_velocity(VelocityState(1.0, 0.998, 40.0), 1.1, 1.0)
        return step_swing(SwingState(), v.velocity_deg_s, 1.0)

    def safety():
        inputs = SafetyInputs(2.0, True, 1.1, 1.0, 0.001, 0, "", 35.0, 0.0, None)
        return supervise(safety_state, inputs, limits)

    def log_write():
        log.write(1.234567, 12.345678, 101.2345, "FORWARD", 2.345678, 2.3456, "")

    costs = {
        PIECES[0]: median_cost_s(profile_eval),
        PIECES[1]: median_cost_s(codec),
        PIECES[2]: median_cost_s(state_machine),
        PIECES[3]: median_cost_s(safety),
        PIECES[4]: median_cost_s(log_write, number=5000),
    }
    log.close()
    return costs


def simulated_run(seconds: float, rate_hz: float, realtime: bool, log_dir: Path) -> str:
    example = EXAMPLES_DIR / "DISMM-PW_80.json"
    cmd = [
        sys.executable,
        "-m",
        "hardware_bridge",
        "run",
        str(example),
        "--sim",
        "--duration",
        str(seconds),
        "--rate",
        str(rate_hz),
        "--log",
        str(log_dir / "run.csv"),
    ]
    if realtime:
        cmd.append("--realtime")
    proc = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=seconds + 60)
    stats = re.search(r"stats: (.*)", proc.stderr)
    if proc.returncode != 0 or stats is None:
        return f"run failed (exit {proc.returncode}): {proc.stderr.strip()}"
    return stats.group(1)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sim-seconds", type=float, default=10.0)
    parser.add_argument("--rate", type=float, default=500.0, help="rate of the simulated run")
    parser.add_argument("--realtime", action="store_true", help="run the sim with SCHED_FIFO")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        costs = piece_costs(tmp)
        total = sum(costs.values())
        print("per-cycle cost (median), as a fraction of the cycle period")
        print(f"{'piece':30s} {'cost us':>9s} {'500 Hz':>8s} {'1 kHz':>8s} {'1 kHz x5':>9s}")
        for name, cost in [*costs.items(), ("total", total)]:
            print(
                f"{name:30s} {cost * 1e6:9.2f} {cost * 500:8.2%} {cost * 1000:8.2%} "
                f"{cost * 5000:9.2%}"
            )
        print()
        print(
            f"simulated run: {args.sim_seconds:g} s at {args.rate:g} Hz"
            f"{' (SCHED_FIFO)' if args.realtime else ''}"
        )
        result = simulated_run(args.sim_seconds, args.rate, args.realtime, tmp)
        print(f"  {result}")
        print(
            "  (work_* includes the simulated motor and leg, which answer each frame in the "
            "same thread; on the Pi that work is done by the motor)"
        )
        overruns = re.search(r"overruns=(\d+)", result)
        if overruns:
            cycles = int(re.search(r"cycles=(\d+)", result).group(1))
            print(
                f"  overrun count: {overruns.group(1)} of {cycles} cycles "
                f"({int(overruns.group(1)) / max(cycles, 1):.2%})"
            )
    return 0 if not math.isnan(total) else 1


if __name__ == "__main__":
    raise SystemExit(main())
