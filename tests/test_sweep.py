"""The main job, run as a user runs it."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

# Every test here runs the sweep in a subprocess.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "sweeps" / "freq_weight.py"

PENDULUM_FIELDS = {
    "cost",
    "positive_work",
    "freq_factor",
    "freq_hz",
    "swing_time_s",
    "time_s",
    "torque_nm",
    "angle_deg",
    "rms_torque_nm",
    "peak_torque_nm",
    "cost_value",
    "terminal_angle_error_deg",
    "terminal_velocity_deg_s",
    "converged",
    "iterations",
}


def run(*args):
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args], capture_output=True, text=True, cwd=ROOT, timeout=600
    )


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke")
    proc = run("--smoke", "--out", str(out))  # every stage
    assert proc.returncode == 0, proc.stderr
    return out, json.loads((out / "summary.json").read_text())


def test_smoke_summary_has_every_field(smoke):
    _, summary = smoke
    assert summary["schema"] == "jaxswing.summary/1"
    assert 1.6 < summary["natural_frequency_hz"] < 1.7
    assert summary["config"]["leg"]["mass_kg"] == pytest.approx(12.88)
    # By default the CPU is split into one JAX device per core, the batches sharded over them.
    assert summary["config"]["devices"] == {
        "platform": "cpu",
        "count": len(os.sched_getaffinity(0)),
    }
    entries = summary["pendulum"]
    assert len(entries) == 6 * 2 * 2  # costs × work modes × smoke frequencies
    for e in entries:
        assert PENDULUM_FIELDS <= set(e)
        assert len(e["torque_nm"]) == len(e["angle_deg"]) == len(e["time_s"]) == 20
        assert e["angle_deg"][0] == pytest.approx(-20.0)
    assert all(e["converged"] for e in entries if e["cost"] in ("rms", "peak"))
    assert {"pendulum", "muscle", "profiles", "total"} <= set(summary["timing"])


def test_smoke_writes_figures(smoke):
    out, _ = smoke
    for cost in ("rms", "peak", "energy", "jerk", "momentum", "impulse"):
        for suffix in ("", "_pw"):
            f = out / "figures" / f"pendulum_{cost}{suffix}.png"
            assert f.stat().st_size > 5000


@pytest.mark.parametrize(
    "args, word",
    [
        (["--freqs", "-0.8"], "--freqs"),
        (["--freqs", "0"], "--freqs"),
        (["--freqs", "0.8,abc"], "--freqs"),
        (["--stages", "pendulum,nope"], "--stages"),
        (["--costs", "rms,beauty"], "--costs"),
        (["--robust-objective", "worst"], "--robust-objective"),
        (["--spread-scale", "-1"], "--spread-scale"),
        (["--cpu-devices", "-1"], "--cpu-devices"),
    ],
)
def test_bad_input_is_one_line_and_status_2(tmp_path, args, word):
    proc = run("--out", str(tmp_path), *args)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and word in lines[0] and "Traceback" not in proc.stderr


def test_unwritable_out_dir(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    proc = run("--out", str(blocker / "sub"), "--smoke")
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "--out" in proc.stderr


MUSCLE_FIELDS = {
    "w",
    "positive_work",
    "freq_factor",
    "time_s",
    "torque_nm",
    "angle_deg",
    "rms_bio_torque_nm",
    "rms_bio_torque_unassisted_nm",
    "pr",
    "motor_effort",
    "timing_error_s",
    "converged",
    "iterations",
}
CALIBRATION_FIELDS = {
    "freq_factor",
    "kp",
    "ki",
    "kd",
    "timing_error_s",
    "timing_error_pct",
    "end_velocity_rad_s",
    "rms_bio_torque_unassisted_nm",
}


def test_smoke_muscle_stage_on_its_own(tmp_path):
    proc = run("--smoke", "--out", str(tmp_path), "--stages", "muscle")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert "pendulum" not in summary  # the stage ran on its own
    assert len(summary["calibration"]) == 2
    for e in summary["calibration"]:
        assert CALIBRATION_FIELDS <= set(e)
        assert abs(e["timing_error_pct"]) < 3.0
    entries = summary["muscle_discrete"]
    assert len(entries) == 2 * 2 * 2  # weights × work modes × smoke frequencies
    for e in entries:
        assert MUSCLE_FIELDS <= set(e)
        assert len(e["torque_nm"]) == 20 and e["converged"]
        assert e["pr"] == pytest.approx(
            e["rms_bio_torque_nm"] / e["rms_bio_torque_unassisted_nm"] - 1.0
        )
    for name in (
        "dismm_discrete.png",
        "dismm_discrete_pw.png",
        "eq3_tradeoff.png",
        "muscle_states.png",
    ):
        assert (tmp_path / "figures" / name).stat().st_size > 5000


PROFILE_FIELDS = {
    "name",
    "family",
    "positive_work",
    "freq_factor",
    "params",
    "fit_rmse_nm",
    "pr",
    "pr_ci95",
    "p_value",
    "file",
}


def test_smoke_profiles_exported_and_tabulated(smoke):
    from hardware_bridge.profile import evaluate_profile, load_profile
    from jaxswing.profiles._export import jax_evaluate

    out, summary = smoke
    entries = summary["profiles"]
    names = {"RMS", "PKK", "DISMM", "RMS-PW", "PKK-PW", "DISMM-PW"}
    assert {e["name"] for e in entries} == names
    assert len(entries) == 6 * 2  # profiles × smoke frequencies
    angle = np.linspace(-25.0, 35.0, 2001)
    for e in entries:
        assert PROFILE_FIELDS <= set(e)
        assert e["pr_ci95"][0] <= e["pr_mean"] <= e["pr_ci95"][1]
        assert 0.0 <= e["p_value"] <= 1.0
        path = out / e["file"]
        assert path.name == f"{e['name']}_{round(100 * e['freq_factor'])}.json"
        profile = load_profile(path)  # validates against the bridge's schema
        diff = np.asarray(jax_evaluate(profile, angle)) - evaluate_profile(profile, angle)
        assert np.max(np.abs(diff)) < 1e-9
        if e["positive_work"]:
            assert np.all(evaluate_profile(profile, angle) >= 0.0)
    table = (out / "table1.md").read_text()
    assert "-37.03%" in table and "DISMM-PW" in table  # the paper's numbers beside ours
    assert (out / "table1.csv").read_text().count("\n") == 1 + len(entries)
    assert "Reproduction report" in (out / "report.md").read_text()
    for name in ("fit_rms.png", "fit_pkk.png", "fit_dismm.png", "table1_heatmap.png"):
        assert (out / "figures" / name).stat().st_size > 5000


def test_smoke_population_and_trials(smoke):
    out, summary = smoke
    for e in summary["profiles"]:
        assert e["pr_p05"] <= e["pr_median"] <= e["pr_p95"]
        assert 0.0 <= e["share_improved"] <= 1.0 and e["n_excluded"] >= 0
        assert e["exported"] and e["export_error"] is None
    assert summary["config"]["subject"]["segment_model"] == "point-mass"
    trials = summary["trials"]
    assert len(trials) == len(summary["profiles"])  # smoke: the headline variant alone
    for t in trials:
        assert {
            "name",
            "freq_factor",
            "predicted_vs_no_exo",
            "predicted_vs_unpowered",
            "variant",
        } <= set(t)
        assert t["headline"] and t["variant"]["segment"] == "winter"
    (f,) = summary["fidelity"]
    assert f["headline"] and -1.0 <= f["spearman_table2"] <= 1.0
    assert "Spearman" in (out / "fidelity.md").read_text()
    assert (out / "figures" / "fidelity_predicted_vs_measured.png").stat().st_size > 5000


ROBUST_BLOCK = {"pr_mean", "pr_ci95", "pr_cvar90", "pr_nominal_subject"}


def test_smoke_robust_stage_on_its_own(smoke, tmp_path):
    from hardware_bridge.profile import load_profile

    src, _ = smoke
    out = tmp_path / "run"
    shutil.copytree(src, out)  # the smoke run's profiles, without touching its folder
    proc = run("--smoke", "--out", str(out), "--stages", "robust")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    entries = summary["robust"]
    assert len(entries) == 6 * 2  # profiles × smoke frequencies
    assert len(summary["profiles"]) == 12  # the earlier stages' results are kept
    for e in entries:
        assert {"name", "freq_factor", "params", "objective", "p_value"} <= set(e)
        assert {"optax_vs_saa_pp", "converged", "file", "adam_swing_margin_deg"} <= set(e)
        assert e["objective"] == "mean"
        for block in ("nominal", "robust"):
            assert ROBUST_BLOCK | {"eq3_mean", "eq3_cvar90"} <= set(e[block])
            assert e[block]["eq3_cvar90"] >= e[block]["eq3_mean"]
            lo, hi = e[block]["pr_ci95"]
            assert lo <= e[block]["pr_mean"] <= hi
            # The worst tenth is no better than the mean.
            assert e[block]["pr_cvar90"] >= e[block]["pr_mean"]
        assert np.isfinite(e["optax_vs_saa_pp"]) and 0.0 <= e["p_value"] <= 1.0
        margin = e["adam_swing_margin_deg"]
        if margin["average"] < 0:  # moved towards the swing row, never further past it
            assert abs(margin["design"]) < abs(margin["average"])
        else:
            assert margin["design"] == margin["average"]
        path = out / e["file"]
        assert path.name == f"{e['name']}-R_{round(100 * e['freq_factor'])}.json"
        profile = load_profile(path)  # the bridge's schema
        assert profile.name == f"{e['name']}-R"
        doc = json.loads(path.read_text())
        assert "Adam" in doc["provenance"]["design"] and doc["provenance"]["objective"] == "mean"
    assert (out / "figures" / "robust_pr_distribution.png").stat().st_size > 5000
    assert "worst tenth" in (out / "robust.md").read_text()
    assert "robust" in summary["timing"]


def test_the_same_subject_file_by_another_path_is_the_same_subject(tmp_path):
    """An earlier run's results apply to the same subject read from another path (a relative
    one, a moved folder); a subject that differs in any field is another subject."""
    import importlib.util

    from jaxswing.models import DEFAULT_SUBJECT_FILE, load_subject

    spec = importlib.util.spec_from_file_location("freq_weight", SCRIPT)
    freq_weight = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(freq_weight)
    copy = tmp_path / "elsewhere" / "paper.toml"
    copy.parent.mkdir()
    shutil.copy(DEFAULT_SUBJECT_FILE, copy)
    default = load_subject().describe()
    moved = load_subject(copy).describe()
    relative = load_subject(Path(os.path.relpath(DEFAULT_SUBJECT_FILE))).describe()
    assert moved["source"] != default["source"] != relative["source"]
    assert freq_weight.same_subject(default, moved) and freq_weight.same_subject(default, relative)
    heavier = copy.read_text().replace("mass_kg = 80.0", "mass_kg = 81.0")
    assert heavier != copy.read_text()
    copy.write_text(heavier)
    assert not freq_weight.same_subject(default, load_subject(copy).describe())


def test_robust_stage_without_profiles_is_refused_in_one_line(tmp_path):
    proc = run("--smoke", "--out", str(tmp_path), "--stages", "robust")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "profiles" in lines[0] and "Traceback" not in proc.stderr
