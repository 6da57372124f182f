"""Bridge-log analysis (hardware_analysis.bridge_log) on logs of real `hardware_bridge run --sim` runs."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hardware_analysis import bridge_log
from hardware_bridge.log import LEGACY_HEADER as HEADER
from hardware_bridge.profile import load_profile

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "hardware_bridge" / "examples" / "RMS_90.json"


def bridge_run(log, *extra):
    # Simulated time: the log's content is then the bridge's doing alone, cycle for cycle,
    # whatever else the host is running (the loop's real-time rate is test_sim_runs' concern).
    cmd = [sys.executable, "-m", "hardware_bridge", "run", str(PROFILE), "--sim"]
    # A 1 s ramp-in after the start-up checks: the run holds both, and full assistance.
    cmd += ["--sim-clock", "simulated", "--duration", "2", "--ramp-s", "1"]
    cmd += ["--log", str(log), *extra]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=120)


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    log = tmp_path_factory.mktemp("bridge") / "X.csv"
    proc = bridge_run(log)
    assert proc.returncode == 0, proc.stderr
    stats = dict(re.findall(r"(\w+)=([\d.]+)", proc.stderr.split("stats:")[1].splitlines()[0]))
    return log, stats


@pytest.mark.slow
def test_timing_summary_is_sane_and_agrees_with_the_loop(sim_log):
    log, stats = sim_log
    timing = bridge_log.cycle_timing(bridge_log.load_log(log))
    assert timing["nominal_rate_hz"] == 500.0
    assert timing["cycles"] == int(stats["cycles"]) == 1000
    assert 1.9 < timing["duration_s"] <= 2.0
    # On simulated time each cycle starts a few microseconds after its tick.
    for key in ("min", "median", "max"):
        assert timing["period_ms"][key] == pytest.approx(2.0, abs=0.01)
    assert 0 <= timing["jitter_ms"] < 0.01
    # The replay of the loop's bookkeeping gives the loop's own counts.
    assert timing["overruns"] == int(stats["overruns"]) == 0
    assert timing["missed_ticks"] == int(stats["missed_ticks"]) == 0
    assert timing["on_time_fraction"] == 1.0


@pytest.mark.slow
def test_forward_torque_follows_the_profile_curve(sim_log):
    log, _ = sim_log
    loaded = bridge_log.load_log(log)
    check = bridge_log.forward_torque_check(loaded, load_profile(PROFILE), 500.0)
    assert check["forward_rows"] > 400  # two forward swings at 1.48 Hz
    assert check["compared_rows"] >= check["forward_rows"] - 20  # only the ramps left out
    assert check["cmd_match_fraction"] == 1.0
    assert check["cmd_max_abs_error_nm"] < 1e-4
    # The measured torque is the motor's 12-bit reply, a cycle or two late.
    assert check["meas_median_abs_error_nm"] < 0.1
    assert 0 <= check["meas_lag_cycles"] <= 5
    faults = bridge_log.fault_summary(loaded)
    assert faults["fault_rows"] == 0 and faults["first"] is None


@pytest.mark.slow
def test_cli_writes_summary_and_figure(sim_log, tmp_path):
    log, _ = sim_log
    proc = subprocess.run(
        [sys.executable, "-m", "hardware_analysis.bridge_log", str(log), "--profile", str(PROFILE),
         "--out", str(tmp_path)],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "FORWARD torque vs RMS" in proc.stdout and "faults: none" in proc.stdout
    assert (tmp_path / "X.png").stat().st_size > 10_000
    assert (tmp_path / "X.summary.json").exists()


@pytest.mark.slow
def test_a_tripped_run_reports_its_fault(tmp_path):
    log = tmp_path / "trip.csv"
    proc = bridge_run(log, "--sim-fault", "reply-timeout@1.0")
    assert proc.returncode == 3, proc.stderr
    summary = bridge_log.analyse(log, PROFILE)
    faults = summary["faults"]
    assert faults["kinds"] == {"reply-timeout": faults["fault_rows"]}
    assert 1.0 < faults["first"]["t_s"] < 1.2
    assert summary["torque"]["cmd_match_fraction"] == 1.0  # up to the trip


def _row(t, angle="0.0", state="BACKWARD", cmd="0.0", meas="0.0", fault=""):
    return f"{t:.6f},{angle},0.0,{state},{cmd},{meas},{fault}"


def test_replayed_bookkeeping_counts_overruns_and_skipped_ticks(tmp_path):
    # 500 Hz: cycle 3 starts 1.5 ms late (an overrun), then a 7 ms stall skips 3 ticks.
    times = [0.0, 0.002, 0.004, 0.0075, 0.008, 0.017, 0.018, 0.020]
    path = tmp_path / "t.csv"
    path.write_text("\n".join([HEADER, *(_row(t) for t in times)]) + "\n")
    timing = bridge_log.cycle_timing(bridge_log.load_log(path), rate_hz=500.0)
    assert timing["overruns"] == 2  # 0.0075 (1.5 ms late) and 0.017 (7 ms late)
    assert timing["missed_ticks"] == 3
    assert timing["period_ms"]["max"] == pytest.approx(9.0)


def test_fault_rows_missing_replies_and_a_truncated_last_row(tmp_path):
    path = tmp_path / "f.csv"
    rows = [
        _row(0.0, angle="", meas=""),
        _row(0.002, meas=""),
        _row(0.004),
        _row(0.006, fault="angle-out-of-range: angle 40.0 deg outside [-25; 35]"),
        "0.008000,1.2,0.0,FORW",  # the process died mid-write
    ]
    path.write_text("\n".join([HEADER, *rows]))
    loaded = bridge_log.load_log(path)
    assert loaded.truncated_last_row and len(loaded.t_s) == 4
    faults = bridge_log.fault_summary(loaded)
    assert faults["kinds"] == {"angle-out-of-range": 1}
    assert faults["first"]["t_s"] == pytest.approx(0.006)
    assert faults["rows_without_angle"] == 1 and faults["rows_without_reply"] == 2


@pytest.mark.slow
def test_assistance_follows_the_start_up_checks_and_the_ramp(sim_log):
    loaded = bridge_log.load_log(sim_log[0])
    check_s = loaded.sidecar["motor_config"]["content"]["startup"]["check_s"]
    ramp_s = loaded.sidecar["options"]["ramp_s"]
    assert check_s > 0 and ramp_s > 0  # the bridge's defaults: both in play over the run
    fraction = loaded.assistance()
    assert np.all(fraction[loaded.t_s < check_s] == 0.0)
    mid = np.argmin(np.abs(loaded.t_s - (check_s + ramp_s / 2)))
    assert fraction[mid] == pytest.approx(0.5, abs=0.01)
    # Every FORWARD command after the checks is that fraction of the profile's torque.
    profile = load_profile(PROFILE)
    fwd = loaded.forward & (loaded.t_s >= check_s)
    expected = bridge_log.profile_torque(profile, loaded.angle_deg) * fraction
    step = bridge_log.DEFAULT_MAX_TORQUE_RATE_NM_S / 500.0
    steady = fwd & (np.abs(np.diff(loaded.torque_cmd_nm, prepend=0.0)) < step * (1 - 1e-6))
    assert steady.sum() > 400
    np.testing.assert_allclose(loaded.torque_cmd_nm[steady], expected[steady], atol=1e-4)


@pytest.mark.slow
def test_appended_columns_are_read_as_numbers(sim_log, tmp_path):
    # The simulated run's log has today's columns after the first seven.
    loaded = bridge_log.load_log(sim_log[0])
    assert {"temperature_c", "reply_age_ms", "lateness_ms"} <= set(loaded.extra)
    assert all(len(v) == len(loaded.t_s) for v in loaded.extra.values())
    # A later column that a cycle leaves empty is NaN; a word there is refused.
    path = tmp_path / "later.csv"
    path.write_text(f"{HEADER},beat\n{_row(0.0)},1\n{_row(0.002)},\n")
    np.testing.assert_array_equal(bridge_log.load_log(path).extra["beat"], [1.0, np.nan])
    path.write_text(f"{HEADER},beat\n{_row(0.0)},yes\n{_row(0.002)},1\n")
    with pytest.raises(bridge_log.BridgeLogError, match="beat: 'yes' is not a number"):
        bridge_log.load_log(path)


def test_clamped_profile_torque():
    profile = load_profile(PROFILE)
    angles = np.array([-20.0, 4.0, 30.0])
    assert bridge_log.profile_torque(profile, angles) == pytest.approx([2.5, 1.0, -1.5])
    assert bridge_log.profile_torque(profile, angles, clamp_nm=1.2) == pytest.approx(
        [1.2, 1.0, -1.2]
    )


@pytest.mark.parametrize(
    "content, words",
    [(None, "log not found"), ("a,b,c\n1,2,3\n", "not a hardware_bridge log"),
     (HEADER + "\n0.0,1.0,0.0,SIDEWAYS,0,0,\n0.002,1.0,0.0,FORWARD,0,0,\n", "unknown state")],
)  # fmt: skip
def test_bad_logs_exit_2_with_one_line(tmp_path, content, words):
    path = tmp_path / "bad.csv"
    if content is not None:
        path.write_text(content)
    with pytest.raises(bridge_log.BridgeLogError, match=words):
        bridge_log.load_log(path)
    assert bridge_log.main([str(path)]) == 2


def test_delivery_reports_the_rig_against_the_design_and_can_fail(sim_log):
    import dataclasses

    log = bridge_log.load_log(sim_log[0])
    report = bridge_log.delivery(log)  # the profile comes from the sidecar
    assert report["profile"] == "RMS" and report["frequency_hz"] == 1.4844
    assert report["on_time_fraction"] == 1.0
    assert report["torque"]["cmd_match_fraction"] > 0.99
    assert abs(report["torque"]["delivered_fraction"] - 1.0) < 0.05
    assert report["metronome"]["from"] == "beat column"
    assert report["metronome"]["beat_period_s"] == pytest.approx(1 / 1.4844, abs=2e-3)
    # a motor that delivers half its command, and a rig stuck in BACKWARD, are seen as such
    weak = dataclasses.replace(log, torque_meas_nm=0.5 * log.torque_meas_nm)
    assert bridge_log.delivery(weak)["torque"]["delivered_fraction"] == pytest.approx(0.5, abs=0.03)
    stuck = dataclasses.replace(log, state=np.full(len(log.t_s), "BACKWARD"))
    assert bridge_log.swing_cycles(stuck)["cycles"] == 0


def test_swing_cycles_measure_forward_share_and_period():
    t = np.arange(0, 4.0, 0.002)
    period_s = 0.8
    forward = ((t - 0.1) % period_s) < 0.3 * period_s  # 30 % of each cycle, from 0.1 s
    log = bridge_log.BridgeLog(
        path="synthetic",
        t_s=t,
        angle_deg=np.zeros_like(t),
        velocity_deg_s=np.zeros_like(t),
        state=np.where(forward, "FORWARD", "BACKWARD"),
        torque_cmd_nm=np.zeros_like(t),
        torque_meas_nm=np.zeros_like(t),
        fault=("",) * len(t),
    )
    swings = bridge_log.swing_cycles(log)
    assert swings["cycles"] == 4
    assert swings["forward_share"]["mean"] == pytest.approx(0.3, abs=0.005)
    assert swings["period_s"] == pytest.approx(period_s, abs=0.002)
    assert swings["half_period_s"] == pytest.approx(period_s / 2, abs=0.001)
