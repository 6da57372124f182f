"""Every way out ends at zero torque: signals to a real process, the new faults, start-up
refusals, firmware variants, probe/zero, the sidecar — all against the simulated motor."""

from __future__ import annotations

import json
import signal
import subprocess
import time

import numpy as np
import pytest
from bridge_helpers import DISMM, REPO, bridge_cmd, read_log, run_bridge, signal_mid_run
from test_sim_runs import SIMULATED, check_shutdown

from hardware_bridge.cli import main
from hardware_bridge.log import COLUMNS
from hardware_bridge.motor_config import DEFAULT_MOTOR_CONFIG_PATH

ZERO_NM = 0.0062  # |decoded zero-torque code| (0x7FF is -0.0061 N*m)


def six_byte_config(tmp_path):
    doc = json.loads(DEFAULT_MOTOR_CONFIG_PATH.read_text())
    doc["firmware"] = {"name": "MIT mode, 6-byte reply", "reply_bytes": 6}
    path = tmp_path / "six.json"
    path.write_text(json.dumps(doc))
    return path


def sim_run(tmp_path, *args, duration="1.0"):
    """In-process run on simulated time: returns (status, rows, report, stderr via capsys)."""
    log, rep = tmp_path / "log.csv", tmp_path / "sim.json"
    status = main(
        ["run", str(DISMM), "--sim", "--duration", duration, "--log", str(log),
         "--sim-report", str(rep), "--no-status", *SIMULATED, *map(str, args)]
    )  # fmt: skip
    rows = read_log(log) if log.exists() else []
    report = json.loads(rep.read_text()) if rep.exists() else None
    return status, rows, report


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGTSTP, signal.SIGQUIT])
def test_trip_signals_to_a_real_process_end_at_zero_torque(sig, tmp_path):
    log, rep = tmp_path / "log.csv", tmp_path / "sim.json"
    args = ("run", DISMM, "--sim", "--duration", "600", "--log", log, "--sim-report", rep)
    status, err = signal_mid_run(
        bridge_cmd(*args, *SIMULATED, "--ramp-s", "0"), log, sig, 300, 20, REPO
    )
    assert status == 3, err
    assert f"SAFETY TRIP: signal: {sig.name}" in err
    rows = read_log(log)
    assert rows[-1]["fault"].startswith(f"signal: {sig.name}")
    assert float(rows[-1]["torque_cmd_nm"]) == 0.0
    assert all(not r["fault"] for r in rows[:-1])
    check_shutdown(json.loads(rep.read_text()))
    side = json.loads((tmp_path / "log.csv.json").read_text())
    assert side["end"]["exit_status"] == 3 and side["end"]["fault"].startswith("signal:")


@pytest.mark.slow
def test_persistent_bus_off_trips_loudly_and_exits_within_a_second(tmp_path):
    log, rep = tmp_path / "log.csv", tmp_path / "sim.json"
    proc = subprocess.Popen(
        bridge_cmd("run", DISMM, "--sim", "--duration", "600", "--log", log, "--sim-report", rep,
                   "--sim-fault", "bus-off@1.0", "--ramp-s", "0"),
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and proc.poll() is None:
            rows = read_log(log) if log.exists() else []
            if rows and float(rows[-1]["t_s"]) > 0.9:
                break
            time.sleep(0.01)
        t_fault = time.monotonic()
        _, err = proc.communicate(timeout=15)
        elapsed = time.monotonic() - t_fault
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 3, err
    assert elapsed < 1.5  # 0.1 s to the fault, then out within a second (slack for a busy host)
    assert "SAFETY TRIP: send-failure" in err
    assert "ZERO TORQUE WAS NEVER SENT" in err and "CUT MOTOR POWER" in err
    rows = read_log(log)
    assert rows[-1]["fault"].startswith("send-failure") and float(rows[-1]["torque_cmd_nm"]) == 0
    report = json.loads(rep.read_text())
    assert report["exit_received"] == 0  # nothing could reach it: hence the loud message
    side = json.loads((tmp_path / "log.csv.json").read_text())
    assert any("CUT MOTOR POWER" in p for p in side["end"]["shutdown_problems"])


def test_frozen_replies_trip_while_torque_is_commanded(tmp_path):
    status, rows, report = sim_run(tmp_path, "--sim-fault", "frozen@0.4", "--ramp-s", "0")
    assert status == 3
    assert rows[-1]["fault"].startswith("frozen-reply:")
    assert float(rows[-1]["torque_cmd_nm"]) == 0.0
    t_trip = float(rows[-1]["t_s"])
    assert 0.5 <= t_trip <= 0.55  # 100 ms of identical replies, then the next cycle
    check_shutdown(report)


def test_over_speed_trips(tmp_path):
    status, rows, report = sim_run(tmp_path, "--max-speed-deg-s", "100", "--ramp-s", "0")
    assert status == 3 and rows[-1]["fault"].startswith("over-speed:")
    check_shutdown(report)


@pytest.mark.parametrize(
    "args, kind",
    [
        (["--sim-start-angle", "16"], "start-window"),  # -20 deg read 36 deg off
        (["--sim-temperature", "95"], "start-temperature"),
        (["--sim-temperature", "-30"], "start-temperature"),
    ],
)
def test_start_up_checks_refuse_before_any_non_zero_torque(args, kind, tmp_path, capsys):
    status, rows, report = sim_run(tmp_path, *args, "--ramp-s", "0")
    assert status == 3
    err = capsys.readouterr().err
    (line,) = [x for x in err.splitlines() if "SAFETY TRIP" in x]
    assert f"SAFETY TRIP: {kind}:" in line and "expected" in line
    assert rows[-1]["fault"].startswith(f"{kind}:")
    assert all(float(r["torque_cmd_nm"]) == 0.0 for r in rows)
    assert report["max_torque_received_nm"] <= ZERO_NM  # the motor never saw a non-zero torque
    check_shutdown(report)


def test_six_byte_firmware_runs(tmp_path):
    cfg = six_byte_config(tmp_path)
    status, rows, report = sim_run(
        tmp_path, "--motor-config", cfg, "--sim-reply-bytes", "6", "--ramp-s", "0",
        duration="1.5",
    )  # fmt: skip
    assert status == 0
    assert all(r["temperature_c"] == "" and r["error_code"] == "" for r in rows)
    assert max(float(r["torque_cmd_nm"]) for r in rows) > 1.0
    check_shutdown(report)


def test_reply_length_mismatch_says_what_arrived(tmp_path, capsys):
    status, _, report = sim_run(tmp_path, "--sim-reply-bytes", "6")
    assert status == 3
    err = capsys.readouterr().err
    assert "did not answer" in err and "6 bytes" in err and "sends 8" in err
    assert report["exit_received"] >= 1


def test_transparent_run_commands_zero_throughout(tmp_path):
    status, rows, report = sim_run(tmp_path, "--transparent", duration="2")
    assert status == 0
    assert all(float(r["torque_cmd_nm"]) == 0.0 for r in rows)
    assert any(r["state"] == "FORWARD" for r in rows)  # the whole loop ran
    assert report["max_torque_received_nm"] <= ZERO_NM


def test_ramp_brings_assistance_in_gradually(tmp_path):
    status, rows, _ = sim_run(tmp_path, "--ramp-s", "2", duration="4")
    assert status == 0
    t = np.array([float(r["t_s"]) for r in rows])
    torque = np.array([float(r["torque_cmd_nm"]) for r in rows])
    early, late = torque[t < 0.8].max(), torque[t > 2.2].max()
    assert 0 < early < 0.5 * late


def test_measured_torque_is_the_lagged_firmware_estimate_not_the_command(tmp_path):
    status, rows, _ = sim_run(tmp_path, "--ramp-s", "0", "--sim-torque-lag-ms", "5")
    cmd = np.array([float(r["torque_cmd_nm"]) for r in rows])
    meas = np.array([float(r["torque_meas_nm"]) for r in rows])
    assert status == 0 and cmd.max() > 1.0
    assert np.abs(meas - cmd).max() > 0.1  # a lag, not a copy
    assert np.corrcoef(meas, cmd)[0, 1] > 0.9


def test_sidecar_has_every_field(tmp_path):
    status, _, _ = sim_run(tmp_path, duration="0.3")
    assert status == 0
    side = json.loads((tmp_path / "log.csv.json").read_text())
    for field in ("started_utc", "command_line", "profile", "motor_config", "bridge_version",
                  "host", "limits", "log", "end"):  # fmt: skip
        assert side[field], field
    import hashlib

    assert side["profile"]["sha256"] == hashlib.sha256(DISMM.read_bytes()).hexdigest()
    assert side["profile"]["content"] == DISMM.read_text()
    assert side["started_utc"].endswith("+00:00") and "T" in side["started_utc"]
    assert side["command_line"][:2] == ["hardware_bridge", "run"]
    assert side["motor_config"]["content"]["name"] == "AK70-10"
    assert list(side["log"]["columns"]) == list(COLUMNS)
    assert "firmware's torque estimate" in side["log"]["columns"]["torque_meas_nm"]
    assert side["end"]["exit_status"] == 0 and side["end"]["log_rows"] > 100


def test_run_is_callable_from_python(tmp_path):
    from hardware_bridge.cli import parse_run_options
    from hardware_bridge.runner import run

    log = tmp_path / "r.csv"
    opts = parse_run_options([DISMM, "--sim", "--transparent", "--duration", "0.2", "--log", log,
                              "--no-status", *SIMULATED])  # fmt: skip
    outcome = run(opts)
    assert outcome.status == 0 and outcome.log_path == str(log)
    assert outcome.sidecar_path == f"{log}.json"
    assert len(read_log(log)) > 50


def test_probe_against_the_simulator(capsys):
    assert main(["probe", "--sim", "--sim-clock", "simulated", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["motor"] == "AK70-10" and out["error_code"] == 0
    assert out["angle_deg"] == pytest.approx(-20.0, abs=0.5)
    assert out["temperature_c"] == 35.0
    assert out["replies"] >= 0.9 * out["commands"] and out["reply_rate_hz"] > 400


def test_zero_against_the_simulator(capsys):
    assert main(["zero", "--sim", "--sim-clock", "simulated", "--sim-start-angle", "-12"]) == 0
    assert "zero set" in capsys.readouterr().out


@pytest.mark.slow
def test_probe_reports_a_silent_bus():
    # the simulated motor answers on another id than the one probed
    proc = run_bridge("probe", "--sim", "--sim-clock", "simulated", "--motor-id", "1",
                      "--motor-config", DEFAULT_MOTOR_CONFIG_PATH, "--sim-reply-bytes", "6")  # fmt: skip
    assert proc.returncode == 3
    assert "did not answer" in proc.stderr and "wrong length" in proc.stderr
