"""The hardware comparison as a user runs it: a generated SYNTHETIC session with planted
reductions → `sweeps/hardware_compare.py` → hardware.json, Tables 2–6 and figures."""

import csv
import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hardware_analysis import paper

ROOT = Path(__file__).resolve().parents[1]
COMPARE = ROOT / "sweeps" / "hardware_compare.py"


def load_script(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "sweeps" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


synthetic_session = load_script("synthetic_session")
hardware_compare = load_script("hardware_compare")


def run_compare(*args):
    return subprocess.run(
        [sys.executable, str(COMPARE), *map(str, args)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """The full default session (the paper's Tables 2–3 planted) with a simulation summary."""
    root = tmp_path_factory.mktemp("session")
    assert synthetic_session.main(["--out", str(root), "--seed", "3"]) == 0
    # A simulation summary with `profiles` entries: here simply the paper's Table 1.
    profiles = [
        {"name": p, "freq_factor": k, "pr": v}
        for p, row in paper.TABLE1.items()
        for k, v in row.items()
    ]
    (root / "summary.json").write_text(
        json.dumps({"schema": "jaxswing.summary/1", "profiles": profiles})
    )
    manifest = json.loads((root / "session.json").read_text())
    assert manifest["synthetic"] is True
    manifest["simulation"] = "summary.json"
    (root / "session.json").write_text(json.dumps(manifest))
    out = root / "out"
    proc = run_compare(root / "session.json", "--out", out)
    assert proc.returncode == 0, proc.stderr
    hardware = json.loads((out / "hardware.json").read_text())
    truth = json.loads((root / "plant.json").read_text())
    return root, out, hardware, truth


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """One profile at one frequency, 21 s at 1 kHz: the smallest valid session."""
    root = tmp_path_factory.mktemp("small")
    plant = json.dumps({"vs_no_exo": {"PKK": {"0.8": -0.2}}, "za_over_ne": {"0.8": 1.1}})
    argv = ["--out", str(root), "--plant", plant, "--rate-hz", "1000", "--duration-s", "21"]
    assert synthetic_session.main(argv) == 0
    return root


def by_cell(results):
    return {(r["profile"], r["freq_factor"]): r for r in results}


def test_planted_reductions_recovered_within_one_point(session):
    _, _, hardware, truth = session
    assert hardware["schema"] == "jaxswing.hardware/1"
    got, planted = by_cell(hardware["results"]), by_cell(truth["results"])
    assert set(got) == set(planted) and len(got) == 24
    for cell, want in planted.items():
        for key in ("vs_no_exo", "vs_unpowered"):
            assert abs(got[cell][key] - want[key]) < 0.01, (cell, key, got[cell][key], want[key])
    # The default plant is the paper's Table 2 (and Table 3 through one ZA level per frequency).
    for (p, k), r in got.items():
        assert r["vs_no_exo"] == pytest.approx(paper.TABLE2[p][k], abs=0.01)
        assert r["vs_unpowered"] == pytest.approx(paper.TABLE3[p][k], abs=0.01)


def test_repeats_combined_by_mean_and_spread_reported(session):
    _, _, hardware, truth = session
    planted = by_cell(truth["results"])
    for r in hardware["results"]:
        assert len(r["repeats"]) == 2
        per_repeat = [x["vs_no_exo"] for x in r["repeats"]]
        assert r["vs_no_exo"] == pytest.approx(np.mean(per_repeat), abs=1e-12)
        for key in ("vs_no_exo", "vs_unpowered"):
            spread = r["repeat_spread"][key]
            assert spread == pytest.approx(np.ptp([x[key] for x in r["repeats"]]), abs=1e-12)
            want = planted[(r["profile"], r["freq_factor"])]["repeat_spread"][key]
            assert abs(spread - want) < 0.01


def _csv_rows(path):
    lines = path.read_text().splitlines()
    assert lines[0].startswith("# ")
    return list(csv.DictReader(lines[1:]))


def test_cell_tables_hold_measured_and_paper_numbers(session):
    _, out, hardware, _ = session
    got = by_cell(hardware["results"])
    for name, key, published in (
        ("table2", "vs_no_exo", paper.TABLE2),
        ("table3", "vs_unpowered", paper.TABLE3),
    ):
        md = (out / f"{name}.md").read_text()
        rows = _csv_rows(out / f"{name}.csv")
        assert [r["profile"] for r in rows] == list(paper.PROFILES)
        for row in rows:
            p = row["profile"]
            for k in paper.FREQUENCY_FACTORS:
                pct = round(100 * k)
                assert float(row[f"paper_{pct}_pct"]) == pytest.approx(100 * published[p][k])
                assert float(row[f"measured_{pct}_pct"]) == pytest.approx(
                    100 * got[(p, k)][key], abs=1e-3
                )
                assert f"{100 * published[p][k]:.2f}" in md
        for k in paper.FREQUENCY_FACTORS:
            assert f"{round(100 * k)}% NF" in md


def test_group_tables_rows_and_paper_numbers(session):
    _, out, hardware, _ = session
    got = by_cell(hardware["results"])
    for table, groups in paper.GROUPS.items():
        rows = {r["row"]: r for r in _csv_rows(out / f"{table}.csv")}
        assert list(rows) == list(paper.ROWS)
        md = (out / f"{table}.md").read_text()
        for group, members in groups.items():
            slug = group.lower().replace(" ", "_")
            for row in paper.ROWS:
                published = paper.GROUP_TABLES[table][row][group]
                assert float(rows[row][f"paper_{slug}_pct"]) == pytest.approx(100 * published)
                assert f"{100 * published:.2f}" in md
            # Simulation: the mean of the summary's pr (here Table 1, so the paper's row back).
            sim = float(rows["Simulation"][f"{slug}_pct"])
            assert sim == pytest.approx(
                100 * np.mean([paper.TABLE1[p][k] for p, k in members]), abs=1e-3
            )
            ne = float(rows["No Device"][f"{slug}_pct"])
            assert ne == pytest.approx(
                100 * np.mean([got[c]["vs_no_exo"] for c in members]), abs=1e-3
            )
            za = float(rows["Unpowered"][f"{slug}_pct"])
            assert za == pytest.approx(
                100 * np.mean([got[c]["vs_unpowered"] for c in members]), abs=1e-3
            )
        for row in paper.ROWS:  # the full session fills every group
            for group, m in hardware["tables"][table][row].items():
                assert m["n_cells"] == m["of"] == len(groups[group])


def test_every_output_is_labelled_synthetic(session, monkeypatch, tmp_path):
    _, out, hardware, _ = session
    assert hardware["synthetic"] is True
    for name in ("table2", "table3", "table4", "table5", "table6"):
        assert "SYNTHETIC DATA" in (out / f"{name}.md").read_text().splitlines()[0]
        assert "SYNTHETIC DATA" in (out / f"{name}.csv").read_text().splitlines()[0]
    assert {Path(f).name for f in hardware["figures"]} == {
        "reduction_by_profile.png",
        "sim_vs_measured.png",
    }
    for f in hardware["figures"]:
        assert (out / f).stat().st_size > 10_000

    # The figures' titles, read off the figures as they are saved.
    import matplotlib.figure

    titles = []

    def record(fig, path, **kwargs):
        texts = [fig._suptitle.get_text()] if fig._suptitle is not None else []
        texts += [ax.get_title() for ax in fig.axes]
        titles.append(" ".join(texts))

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", record)
    summary = json.loads((session[0] / "summary.json").read_text())
    (tmp_path / "figures").mkdir()
    hardware_compare.figures(hardware, summary, tmp_path)
    assert len(titles) == 2 and all("SYNTHETIC DATA" in t for t in titles)


def test_without_simulation_the_simulation_row_is_na(small, tmp_path):
    out = tmp_path / "out"
    hardware = hardware_compare.run(str(small / "session.json"), str(out), make_figures=True)
    rows = {r["row"]: r for r in _csv_rows(out / "table4.csv")}
    assert rows["Simulation"]["low_frequency_pct"] == "n/a"
    assert rows["No Device"]["low_frequency_pct"] != "n/a"
    assert rows["No Device"]["high_frequency_pct"] == "n/a"  # no trial above NF in this session
    assert "| Simulation | n/a | -28.79 | n/a | -13.09 |" in (out / "table4.md").read_text()
    assert hardware["figures"] == ["figures/reduction_by_profile.png"]
    # A summary without `profiles` gives n/a too.
    (small / "summary_noprof.json").write_text(json.dumps({"schema": "jaxswing.summary/1"}))
    manifest = json.loads((small / "session.json").read_text())
    manifest["simulation"] = "summary_noprof.json"
    (small / "nosim.json").write_text(json.dumps(manifest))
    hardware_compare.run(str(small / "nosim.json"), str(tmp_path / "out2"), make_figures=False)
    assert "| Simulation | n/a |" in (tmp_path / "out2" / "table5.md").read_text()


def test_measured_session_is_not_labelled_synthetic(small, tmp_path):
    manifest = json.loads((small / "session.json").read_text())
    manifest["synthetic"] = False
    (small / "real.json").write_text(json.dumps(manifest))
    out = tmp_path / "out"
    hardware = hardware_compare.run(str(small / "real.json"), str(out), make_figures=False)
    assert hardware["synthetic"] is False
    for f in out.glob("table*"):
        assert "SYNTHETIC" not in f.read_text()
    (r,) = hardware["results"]
    assert r["vs_no_exo"] == pytest.approx(-0.2, abs=0.01)
    assert r["vs_unpowered"] == pytest.approx(0.8 / 1.1 - 1, abs=0.01)


def _write(path, t_s, columns):
    header = ",".join(["time_s", *columns])
    block = np.column_stack([t_s, *columns.values()])
    path.write_text(header + "\n" + "\n".join(",".join(f"{v:.7g}" for v in r) for r in block))


def _break_missing(root):
    (root / "pkk_80_2.csv").unlink()
    return "pkk_80_2.csv"


def _break_not_csv(root):
    (root / "za_80.csv").write_bytes(b"PK\x03\x04\x00\x00 a zip file, not a csv")
    return "za_80.csv"


def _break_rate(root):
    t = np.arange(21 * 1200) / 1200.0
    rng = np.random.default_rng(0)
    _write(
        root / "ne_80.csv",
        t,
        {"rf": 1e-4 * rng.standard_normal(len(t)), "bf": 1e-4 * rng.standard_normal(len(t))},
    )
    return "ne_80.csv"


def _break_short(root):
    t = np.arange(12 * 1000) / 1000.0
    rng = np.random.default_rng(0)
    _write(
        root / "pkk_80_1.csv",
        t,
        {"rf": 1e-4 * rng.standard_normal(len(t)), "bf": 1e-4 * rng.standard_normal(len(t))},
    )
    return "pkk_80_1.csv"


def _break_muscle(root):
    lines = (root / "ne_80.csv").read_text().splitlines()
    (root / "ne_80.csv").write_text("\n".join(line.rsplit(",", 1)[0] for line in lines))
    return "ne_80.csv"


@pytest.mark.parametrize(
    "breaker, words",
    [
        (_break_missing, "not found"),
        (_break_not_csv, "not a CSV"),
        (_break_rate, "mismatched sampling rate"),
        (_break_short, "at least 20 s"),
        (_break_muscle, "no BF"),
    ],
    ids=["missing", "not-csv", "rate", "short", "muscle"],
)
def test_bad_input_is_one_line_naming_the_file_exit_2(small, tmp_path, breaker, words):
    root = tmp_path / "s"
    shutil.copytree(small, root)
    name = breaker(root)
    proc = run_compare(root / "session.json", "--out", tmp_path / "out")
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert name in lines[0] and words in lines[0] and "Traceback" not in proc.stderr
    assert not (tmp_path / "out" / "hardware.json").exists()


def test_generator_refuses_an_inconsistent_plant(tmp_path, capsys):
    plant = {
        "vs_no_exo": {"RMS": {"0.8": -0.2}, "PKK": {"0.8": -0.3}},
        "vs_unpowered": {"RMS": {"0.8": -0.1}, "PKK": {"0.8": -0.1}},
    }
    assert synthetic_session.main(["--out", str(tmp_path), "--plant", json.dumps(plant)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ZA" in err[0]


def test_delsys_format_session_gives_the_same_numbers(small, tmp_path):
    # The same seed and plant written as EMGworks-style exports (metadata, X[s] per channel, mV).
    plant = json.dumps({"vs_no_exo": {"PKK": {"0.8": -0.2}}, "za_over_ne": {"0.8": 1.1}})
    argv = ["--out", str(tmp_path), "--plant", plant, "--rate-hz", "1000", "--duration-s", "21"]
    assert synthetic_session.main([*argv, "--format", "delsys"]) == 0
    assert (tmp_path / "ne_80.csv").read_text().startswith("Label: R RECTUS FEMORIS")
    delsys = hardware_compare.run(str(tmp_path / "session.json"), str(tmp_path / "o"), False)
    plain = hardware_compare.run(str(small / "session.json"), str(tmp_path / "p"), False)
    for key in ("vs_no_exo", "vs_unpowered"):
        assert delsys["results"][0][key] == pytest.approx(plain["results"][0][key], abs=1e-6)


# --- a session from `hardware_bridge session` -------------------------------------------------
@pytest.fixture(scope="module")
def rig_session(tmp_path_factory):
    """A simulated session: RMS at 90 % and PKK-PW at 110 % NF, two repeats each, plus ZA."""
    from hardware_bridge import cli
    from hardware_bridge import session as bridge_session
    from hardware_bridge.profile import EXAMPLES_DIR

    root = tmp_path_factory.mktemp("rig")
    for name in ("RMS_90.json", "PKK-PW_110.json"):
        shutil.copy(EXAMPLES_DIR / name, root / name)
    plan = {
        "schema": "hardware_bridge.plan/1",
        "subject": "S01",
        "profiles": ["RMS_90.json", "PKK-PW_110.json"],
        "repeats": 2,
        "baselines": ["NE", "ZA"],
        "trial_s": 5,
        "rest_s": 30,
        "order": "randomised",
        "seed": 7,
    }
    (root / "plan.json").write_text(json.dumps(plan))
    out = root / "out"
    argv = [root / "plan.json", "--out", out, "--yes", "--sim", "--sim-clock", "simulated"]
    options = cli.parse_session_options([*argv, "--no-status", "--ramp-s", "0.5"])
    assert bridge_session.run_session(options) == 0
    return out


def test_session_manifest_before_the_captures_names_the_first_missing_one(rig_session):
    proc = run_compare(rig_session / "session.json", "--out", rig_session / "cmp_missing")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert str(rig_session / "emg" / "mvc_rf.csv") in lines[0] and "not found" in lines[0]
    assert "(and 9 more)" in lines[0]  # 2 MVC + 2 NE + 2 ZA + 2 profiles x 2 repeats


@pytest.mark.slow
def test_session_manifest_with_captures_gives_tables_and_delivery(rig_session):
    argv = ["--into", rig_session / "session.json", "--rate-hz", "1000", "--duration-s", "21"]
    assert synthetic_session.main([str(a) for a in argv]) == 0
    # a second run would overwrite the captures: refused
    assert synthetic_session.main([str(a) for a in argv]) == 2
    out = rig_session / "cmp"
    proc = run_compare(rig_session / "session.json", "--out", out)
    assert proc.returncode == 0, proc.stderr
    for table in ("table2", "table3", "table4", "table5", "table6", "delivery"):
        assert (out / f"{table}.md").read_text().startswith("# SYNTHETIC DATA")
    hardware = json.loads((out / "hardware.json").read_text())
    cells = by_cell(hardware["results"])
    assert set(cells) == {("RMS", 0.9), ("PKK-PW", 1.1)}
    assert cells[("RMS", 0.9)]["vs_no_exo"] == pytest.approx(paper.TABLE2["RMS"][0.9], abs=0.01)
    manifest = json.loads((rig_session / "session.json").read_text())
    reports = hardware["delivery"]
    assert len(reports) == 2 + 4
    logs = {r["log"] for r in reports}
    assert logs == set(manifest["baseline_logs"]["ZA"].values()) | {
        log for t in manifest["trials"] for log in t["bridge_logs"]
    }
    for r in reports:
        assert r["on_time_fraction"] == 1.0  # simulated clock: every cycle on its tick
        swings = r["swings"]
        assert swings["cycles"] >= 3
        # the simulated person swings to the profile's frequency, half of each cycle forward
        assert abs(swings["forward_share"]["mean"] - 0.5) < 0.03
        assert r["metronome"]["from"] == "beat column"
        assert r["metronome"]["beat_period_s"] == pytest.approx(1 / r["frequency_hz"], abs=2e-3)
        assert abs(r["metronome"]["period_ratio"] - 1.0) < 0.02
        if r["condition"] == "ZA":
            assert r["transparent"] and r["commanded_max_abs_nm"] == 0.0
            assert r["torque"]["delivered_fraction"] is None
        else:
            assert r["torque"]["cmd_match_fraction"] > 0.99
            # the simulated motor's estimate follows the command through a 1 ms lag
            assert abs(r["torque"]["delivered_fraction"] - 1.0) < 0.05
    for name in ("delivery_RMS_90.png", "delivery_PKK-PW_110.png"):
        assert (out / "figures" / name).stat().st_size > 10_000
        assert f"figures/{name}" in hardware["figures"]


def test_bridge_session_json_validates_against_the_manifest_schema(rig_session):
    from hardware_analysis import emg
    from hardware_bridge.jsonfile import validate_against

    doc = json.loads((rig_session / "session.json").read_text())
    validate_against(emg.load_manifest_schema(), doc)  # raises on any violation
    manifest = emg.load_manifest(rig_session / "session.json")
    assert all(len(t.bridge_logs) == len(t.files) == 2 for t in manifest.trials)
    assert set(manifest.baseline_logs["ZA"]) == {0.9, 1.1}
