"""Whole-bridge runs against the simulated motor, through the real command line (subprocesses)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import numpy as np
import pytest
from bridge_helpers import DISMM, REPO, bridge_cmd, read_log, run_bridge, signal_mid_run

from hardware_bridge import ak70
from hardware_bridge.log import COLUMNS, LEGACY_HEADER
from hardware_bridge.motor_config import DEFAULT_MOTOR_CONFIG_PATH, default_motor_config

ZERO_CODE = ak70.float_to_uint(0.0, default_motor_config().limits.torque_nm, ak70.TORQUE_BITS)
PERIOD_S = 1.0 / 500.0
FAULT_AT_S = 0.4  # mid forward swing of DISMM-PW_80: the profile asks for about 2.6 N*m
# Runs that test what the bridge does, not how it keeps time, use simulated time: on a loaded
# host a real-time run can stall for 30 ms, and the watchdog rightly trips.
SIMULATED = ("--sim-clock", "simulated")
# Runs that compare the torque with the profile's: no ramp-in (it is tested on its own).
FULL_ASSIST = ("--ramp-s", "0")
STARTUP_S = default_motor_config().startup.check_s  # zero torque while the start-up checks run
# The faults whose trip is named like the fault and reaches the motor as zero + exit; the newer
# kinds (bus-off, frozen) have tests of their own in test_safe_exits.py.
CLASSIC_FAULTS = (
    "reply-timeout",
    "motor-error",
    "over-temperature",
    "angle-out-of-range",
    "encoder-jump",
    "send-failure",
    "estop",
)


def check_shutdown(report: dict) -> None:
    """The simulated motor saw zero torque, then exit motor mode, and nothing after it."""
    assert report["exit_received"] >= 1
    assert report["last_torque_code_before_exit"] == ZERO_CODE
    assert report["zero_torque_frames_before_exit"] >= 1
    assert report["commands_after_exit"] == 0
    assert report["errors"] == []


@pytest.mark.parametrize("kind", CLASSIC_FAULTS)
def test_injected_fault_trips(kind, tmp_path):
    log, rep = tmp_path / "log.csv", tmp_path / "sim.json"
    proc = run_bridge(
        "run",
        DISMM,
        "--sim",
        "--duration",
        "1.5",
        "--log",
        log,
        "--sim-fault",
        f"{kind}@{FAULT_AT_S}",
        "--sim-report",
        rep,
        *SIMULATED,
        *FULL_ASSIST,
    )
    assert proc.returncode == 3, proc.stderr
    assert f"SAFETY TRIP: {kind}:" in proc.stderr
    assert "Traceback" not in proc.stderr

    rows = read_log(log)
    faulted = [i for i, r in enumerate(rows) if r["fault"]]
    assert faulted, "fault not logged"
    first = faulted[0]
    assert first == len(rows) - 1  # the trip ends the run
    assert rows[first]["fault"].startswith(f"{kind}:")
    assert float(rows[first]["torque_cmd_nm"]) == 0.0  # zero in the very cycle that detects it
    # it was assisting just before (the drifting angle passes +30 deg, where DISMM-PW ends at 0)
    recent = rows[first - 1 : first] if kind != "angle-out-of-range" else rows[first - 30 : first]
    assert max(float(r["torque_cmd_nm"]) for r in recent) > 1.0
    assert all(not r["fault"] for r in rows[:first])

    report = json.loads(rep.read_text())
    check_shutdown(report)
    if kind != "send-failure":  # the bridge-side fault never reaches the motor
        fired = next(f["fired_s"] for f in report["faults"] if f["kind"] == kind)
        assert fired is not None and fired >= FAULT_AT_S
        # time to become detectable: the stale-reply watchdog; the drift reaching the window edge
        detection = {"reply-timeout": 0.03, "angle-out-of-range": 0.05}.get(kind, 0.0)
        delay = report["first_zero_torque_after_fault_t_s"] - fired
        assert delay <= detection + 2 * PERIOD_S, delay  # within one cycle of detectable


def test_end_to_end_rate_and_curve(tmp_path):
    log, rep = tmp_path / "log.csv", tmp_path / "sim.json"
    duration_s = 3.0
    proc = run_bridge(
        "run",
        DISMM,
        "--sim",
        "--duration",
        duration_s,
        "--log",
        log,
        "--sim-report",
        rep,
        "--realtime",
        *FULL_ASSIST,
    )
    assert proc.returncode == 0, proc.stderr
    assert "duration reached" in proc.stderr
    check_shutdown(json.loads(rep.read_text()))

    rows = read_log(log)
    t = np.array([float(r["t_s"]) for r in rows])
    # at the set rate: cycles start on the fixed grid t0 + k/rate; a cycle is on time when it
    # starts within half a period of its tick. >= 95 % of all ticks must get an on-time cycle.
    ticks = round(duration_s / PERIOD_S)
    assert len(rows) <= ticks
    lateness = np.mod(t + 1e-6, PERIOD_S)
    on_time = np.count_nonzero(lateness < 0.5 * PERIOD_S) / ticks
    assert on_time >= 0.95, on_time
    assert np.all(np.diff(np.floor((t + 1e-6) / PERIOD_S)) >= 1)  # one cycle per tick at most

    check = json.loads(run_bridge("check", DISMM, "--json").stdout)
    grid_angle = np.array(check["curve"]["angle_deg"])
    grid_torque = np.array(check["curve"]["torque_nm"])
    torque = np.array([float(r["torque_cmd_nm"]) for r in rows])
    forward = np.array([r["state"] == "FORWARD" for r in rows])
    angle = np.array([float(r["angle_deg"]) for r in rows])
    assert forward.mean() > 0.3 and (~forward).mean() > 0.3  # it really swings
    assert angle.min() < -15 and angle.max() > 25
    assert np.all(torque[~forward] == 0.0)  # torque only in FORWARD

    expected = np.interp(angle, grid_angle, grid_torque)
    expected[t < STARTUP_S] = 0.0  # zero torque while the start-up checks run
    step = 250.0 * PERIOD_S  # the default rate limit per cycle
    previous = np.concatenate([[0.0], torque[:-1]])
    rate_limited = np.isclose(np.abs(torque) - np.abs(previous), step, atol=1e-6)
    matches = np.abs(torque - expected) < 1e-4
    assert np.all(matches[forward] | rate_limited[forward])
    assert matches[forward].mean() > 0.95
    assert np.abs(torque[forward]).max() > 2.5


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_mid_run_stops_cleanly(sig, tmp_path):
    log, rep = tmp_path / "log.csv", tmp_path / "sim.json"
    # 10 simulated minutes: the signal comes long before the end
    args = ("run", DISMM, "--sim", "--duration", "600", "--log", log, "--sim-report", rep)
    status, err = signal_mid_run(bridge_cmd(*args, *SIMULATED), log, sig, 250, 15, REPO)
    assert status == 0, err
    assert f"stopped by {sig.name}" in err
    lines = log.read_text().splitlines()
    assert lines[0].startswith(
        "t_s,angle_deg,velocity_deg_s,state,torque_cmd_nm,torque_meas_nm,fault,"
    )  # the original columns first, unchanged; new ones appended
    assert lines[0].split(",")[:7] == LEGACY_HEADER.split(",")
    assert all(len(line.split(",")) == len(COLUMNS) for line in lines)  # complete rows only
    rows = read_log(log)
    assert len(rows) > 250
    assert float(rows[-1]["torque_cmd_nm"]) == 0.0
    assert all(not r["fault"] for r in rows)
    check_shutdown(json.loads(rep.read_text()))


def test_simulated_time_is_reproducible_to_the_cycle(tmp_path):
    logs = []
    for name in ("a", "b"):
        log = tmp_path / f"{name}.csv"
        proc = run_bridge(
            "run", DISMM, "--sim", "--duration", "2", "--log", log,
            "--sim-fault", "encoder-jump@1.5", *SIMULATED,
        )  # fmt: skip
        assert proc.returncode == 3, proc.stderr
        assert "overruns=0 missed_ticks=0" in proc.stderr
        logs.append(log.read_text())
    assert logs[0] == logs[1]
    rows = read_log(tmp_path / "a.csv")
    t = np.array([float(r["t_s"]) for r in rows])
    assert np.allclose(np.diff(t), PERIOD_S, atol=1e-5)  # every tick, none late
    # the jumped angle arrives with the reply to the next command: the trip is one cycle later
    assert rows[-1]["fault"].startswith("encoder-jump:")
    assert 1.5 < t[-1] <= 1.5 + 2 * PERIOD_S


def test_threaded_simulated_motor(tmp_path):
    log, rep = tmp_path / "log.csv", tmp_path / "sim.json"
    # real time with a second thread: the watchdog's bound is widened (in a bench config, since
    # a flag cannot exceed the config's cap) so that a host stall of 30 ms does not end this
    # test of the threaded motor's replies
    bench = json.loads(DEFAULT_MOTOR_CONFIG_PATH.read_text())
    bench["caps"]["reply_timeout_ms"] = 200.0
    bench_path = tmp_path / "bench.json"
    bench_path.write_text(json.dumps(bench))
    proc = run_bridge(
        "run",
        DISMM,
        "--sim",
        "--sim-threaded",
        "--motor-config",
        bench_path,
        "--reply-timeout-ms",
        "200",
        "--duration",
        "1",
        "--log",
        log,
        "--sim-report",
        rep,
    )
    assert proc.returncode == 0, proc.stderr
    check_shutdown(json.loads(rep.read_text()))
    assert len(read_log(log)) > 400


BLOCKER = r"""
import importlib.abc, sys
BLOCKED = {"jax", "jaxlib", "optax", "diffrax", "equinox", "jaxswing"}
class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{name} is blocked: the bridge must not import it")
        return None
sys.meta_path.insert(0, Blocker())
for name in BLOCKED:
    sys.modules[name] = None
try:
    import jax  # noqa: F401
except ImportError:
    pass
else:
    raise SystemExit("blocker failed")

from hardware_bridge.cli import main
import hardware_bridge.ak70, hardware_bridge.encoder, hardware_bridge.estop  # noqa: F401
import hardware_bridge.fsm, hardware_bridge.log, hardware_bridge.loop  # noqa: F401
import hardware_bridge.motor, hardware_bridge.profile, hardware_bridge.safety  # noqa: F401
import hardware_bridge.sim, hardware_bridge.velocity  # noqa: F401
assert main(["check", sys.argv[1], "--json"]) == 0
# Simulated time: this test is about imports, not the host's timing.
assert main(["run", sys.argv[1], "--sim", "--sim-clock", "simulated", "--duration", "0.5",
             "--log", sys.argv[2]]) == 0
loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED and sys.modules[m] is not None)
assert not loaded, loaded
print("NO-JAX-OK")
"""


def test_bridge_runs_with_jax_and_jaxswing_unimportable(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-c", BLOCKER, str(DISMM), str(tmp_path / "l.csv")],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert proc.returncode == 0, proc.stderr
    assert "NO-JAX-OK" in proc.stdout
    assert len(read_log(tmp_path / "l.csv")) > 200


def test_no_source_file_mentions_a_forbidden_import():
    package = REPO / "hardware_bridge"
    forbidden = ("jax", "optax", "diffrax", "equinox", "jaxswing")
    for path in package.rglob("*.py"):
        for line in path.read_text().splitlines():
            words = line.strip().replace(",", " ").split()
            if words[:1] in (["import"], ["from"]):
                assert words[1].split(".")[0] not in forbidden, (path, line)
