"""Command line: `check` output and the bad-input contract (exit 2, one stderr line, the field)."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from bridge_helpers import DISMM, EXAMPLES, run_bridge

from hardware_bridge.cli import main
from hardware_bridge.profile import curve, load_profile


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_check_json_curve(path, capsys):
    assert main(["check", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is True
    prof = load_profile(path)
    assert out["name"] == prof.name
    angles, torques = out["curve"]["angle_deg"], out["curve"]["torque_nm"]
    assert len(angles) == len(torques) == 101
    assert angles[0] == -20.0 and angles[-1] == 30.0 and angles[1] == -19.5
    np.testing.assert_array_equal(torques, curve(prof, min(prof.max_torque_nm, 25.0))[1])


def test_check_json_applies_max_torque(capsys):
    assert main(["check", str(DISMM), "--json", "--max-torque", "2.5"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert max(out["curve"]["torque_nm"]) == 2.5


def test_check_human_summary(capsys):
    assert main(["check", str(DISMM)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("ok: DISMM-PW")


def test_check_json_bad_input_is_still_one_json_object(tmp_path, capsys):
    path = tmp_path / "p.json"
    path.write_text("{")
    assert main(["check", str(path), "--json"]) == 2
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    assert out["ok"] is False and out["field"] == "file"
    one_line(captured.err)


def _edit(doc_edit):
    def make(doc):
        doc_edit(doc)
        return json.dumps(doc)

    return make


CASES = [
    ("missing file", None, "file"),
    ("not json", lambda d: '{"schema": ', "file"),
    ("not an object", lambda d: "[1, 2]", "(top level)"),
    ("schema violation", _edit(lambda d: d["params"].update(D2="big")), "params.D2"),
    ("nan", lambda d: json.dumps(d).replace('"D2": 3.1', '"D2": NaN'), "params.D2"),
    ("inf", lambda d: json.dumps(d).replace('"D3": 2.4', '"D3": Infinity'), "params.D3"),
    ("beyond profile limit", _edit(lambda d: d["params"].update(D2=16.0)), "params.D2"),
    (
        "beyond motor",
        _edit(lambda d: (d["limits"].update(max_torque_nm=50.0), d["params"].update(D2=26.0))),
        "params.D2",
    ),
    ("unknown family", _edit(lambda d: d.update(family="bezier")), "family"),
    ("out of order", _edit(lambda d: d["params"].update(C1=20.0)), "params.C2"),
    ("outside swing", _edit(lambda d: d["params"].update(C1=-21.0)), "params.C1"),
    ("schema version", _edit(lambda d: d.update(schema="jaxswing.profile/0")), "schema"),
    ("negative in positive work", _edit(lambda d: d["params"].update(D3=-1.0)), "params.D3"),
]


@pytest.mark.parametrize("command", ["check", "run"])
@pytest.mark.parametrize("what, make, field", CASES, ids=[c[0] for c in CASES])
def test_bad_profile_exit_2_one_line_naming_the_field(
    command, what, make, field, tmp_path, dismm_doc, capsys
):
    path = tmp_path / "profile.json"
    if make is not None:
        path.write_text(make(dismm_doc))
    args = [command, str(path)] + (
        ["--sim", "--duration", "0.1", "--log", str(tmp_path / "l.csv")] if command == "run" else []
    )
    assert main(args) == 2
    line = one_line(capsys.readouterr().err)
    assert line.startswith("hardware_bridge: error: ")
    assert f"{field}:" in line


@pytest.mark.parametrize(
    "args, field",
    [
        (["--rate", "-5"], "--rate"),
        (["--rate", "nan"], "--rate"),
        (["--max-torque", "inf"], "--max-torque"),
        (["--motor-id", "300"], "--motor-id"),
        (["--sim-fault", "meteor@1"], "--sim-fault"),
        (["--sim-fault", "estop"], "--sim-fault"),
        (["--sim-fault", "estop@-1"], "--sim-fault"),
        (["--unknown-option"], "unrecognized"),
        (["--motor-config", "/nonexistent/motor.json"], "file"),
        (["--encoder", "magic"], "--encoder"),
        (["--sim-clock", "fast"], "--sim-clock"),
        (["--sim-clock", "simulated", "--sim-threaded"], "--sim-clock"),
    ],
)
def test_bad_options_exit_2_one_line(args, field, tmp_path, capsys):
    argv = [
        "run",
        str(DISMM),
        "--sim",
        "--duration",
        "0.1",
        "--log",
        str(tmp_path / "l.csv"),
        *args,
    ]
    assert main(argv) == 2
    line = one_line(capsys.readouterr().err)
    assert field in line


def test_bad_motor_config_file(tmp_path, capsys):
    cfg = json.loads((DISMM.parents[1] / "ak70_10.json").read_text())
    cfg["ranges"]["torque_nm"] = [-25.0, math.inf]
    path = tmp_path / "motor.json"
    path.write_text(json.dumps(cfg))
    assert main(["check", str(DISMM), "--motor-config", str(path)]) == 2
    assert "ranges.torque_nm[1]" in one_line(capsys.readouterr().err)


def test_motor_config_with_smaller_torque_range_refuses_the_profile(tmp_path, capsys):
    cfg = json.loads((DISMM.parents[1] / "ak70_10.json").read_text())
    cfg["ranges"]["torque_nm"] = [-3.0, 3.0]
    path = tmp_path / "motor.json"
    path.write_text(json.dumps(cfg))
    assert main(["check", str(DISMM), "--motor-config", str(path)]) == 2
    line = one_line(capsys.readouterr().err)
    assert "params.D2" in line and "motor" in line


@pytest.mark.parametrize("args", [["check", "/nonexistent.json"], ["run"], ["frobnicate"]])
def test_real_process_bad_input_is_one_line(args):
    proc = run_bridge(*args)
    assert proc.returncode == 2
    one_line(proc.stderr)


def test_simulated_clock_needs_the_simulated_motor(tmp_path, capsys):
    log = tmp_path / "l.csv"
    assert main(["run", str(DISMM), "--sim-clock", "simulated", "--log", str(log)]) == 2
    assert "--sim-clock" in one_line(capsys.readouterr().err)
    assert not log.exists()


def test_no_log_file_is_written_on_bad_input(tmp_path, capsys):
    log = tmp_path / "l.csv"
    assert main(["run", str(tmp_path / "missing.json"), "--sim", "--log", str(log)]) == 2
    assert not log.exists()


def test_unknown_can_interface_is_bad_input(tmp_path, capsys):
    argv = ["run", str(DISMM), "--interface", "no-such-interface", "--log", str(tmp_path / "l")]
    assert main(argv) == 2
    assert "--interface/--channel" in one_line(capsys.readouterr().err)
    assert not (tmp_path / "l").exists()


def test_console_script_is_installed():
    script = shutil.which("hardware_bridge", path=str(Path(sys.executable).parent))
    if script is None:
        pytest.skip("console script not installed in this environment")
    proc = subprocess.run(
        [script, "check", str(DISMM), "--json"],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0 and json.loads(proc.stdout)["ok"] is True
