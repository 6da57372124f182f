"""`hardware_bridge session`: plans, the order of trials, the metronome, files, resume, trips.

Every session here runs on the simulated motor and the simulated clock, so it takes only the
loop's computing time and gives the same logs on any machine.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from bridge_helpers import PKK, RMS, read_log

from hardware_bridge import cli, plan, session
from hardware_bridge.metronome import (
    BeatState,
    SoundMetronome,
    parse_metronome,
    step_beat,
)

RATE_HZ = 500.0
SIM = ["--sim", "--sim-clock", "simulated", "--no-status", "--ramp-s", "0.2"]


def write_plan(folder: Path, **changes) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for src in (RMS, PKK):
        shutil.copy(src, folder / src.name)
    doc = {
        "schema": "hardware_bridge.plan/1",
        "subject": "S01",
        "profiles": [RMS.name, PKK.name],
        "repeats": 2,
        "baselines": ["ZA"],
        "trial_s": 1.2,
        "rest_s": 30,
        "order": "randomised",
        "seed": 7,
    }
    doc.update(changes)
    doc = {k: v for k, v in doc.items() if v is not None}
    path = folder / "plan.json"
    path.write_text(json.dumps(doc))
    return path


def main(*args) -> int:
    return cli.main([str(a) for a in args])


def start(plan_path, out, *extra, answers=None):
    options = cli.parse_session_options([plan_path, "--out", out, *SIM, *extra])
    read_line = None
    if answers is not None:
        queue = list(answers)

        def read_line(prompt):
            return queue.pop(0) if queue else "q"

    return session.run_session(options, read_line=read_line)


def digest(path: Path) -> tuple[str, int]:
    return hashlib.sha256(path.read_bytes()).hexdigest(), path.stat().st_mtime_ns


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    root = tmp_path_factory.mktemp("session")
    plan_path = write_plan(root / "plan")
    out = root / "out"
    assert start(plan_path, out, "--yes", "--metronome", "sound") == 0
    return plan_path, out


# --- the plan -------------------------------------------------------------------------------------
def test_plan_steps_mvc_then_baselines_then_every_repeat(tmp_path):
    p = plan.load_plan(write_plan(tmp_path, baselines=["NE", "ZA"], order="as-listed", seed=None))
    steps = plan.plan_steps(p)
    names = [s.name for s in steps]
    assert names[:2] == ["mvc_rf", "mvc_bf"]
    assert names[2:] == [
        "trial_01_NE_90",
        "trial_02_NE_110",
        "trial_03_ZA_90",
        "trial_04_ZA_110",
        "trial_05_RMS_90_rep1",
        "trial_06_PKK-PW_110_rep1",
        "trial_07_RMS_90_rep2",
        "trial_08_PKK-PW_110_rep2",
    ]
    assert [s.number for s in steps] == list(range(1, 11))
    za = [s for s in steps if s.kind == "ZA"]
    assert [s.frequency_hz for s in za] == [1.4844, 1.8143]  # from the profiles at those factors


def _profile_order(tmp_path, seed):
    p = plan.load_plan(write_plan(tmp_path / f"seed{seed}", seed=seed))
    return [s.name.split("_", 2)[2] for s in plan.plan_steps(p) if s.kind == "profile"]


def test_same_seed_same_order_and_another_seed_another(tmp_path):
    order7 = _profile_order(tmp_path, 7)
    assert order7 == _profile_order(tmp_path / "again", 7)
    assert sorted(order7) == sorted(
        ["RMS_90_rep1", "RMS_90_rep2", "PKK-PW_110_rep1", "PKK-PW_110_rep2"]
    )
    assert _profile_order(tmp_path, 8) != order7
    # and not one fixed permutation whatever the seed
    assert len({tuple(_profile_order(tmp_path, s)) for s in range(10)}) > 3


def test_session_order_file_follows_the_seed(full, tmp_path):
    plan_path, out = full
    # order.csv is written before the first step: stopping at once is enough to compare.
    again = tmp_path / "again"
    assert start(plan_path, again, answers=["q"]) == 0
    assert (again / "order.csv").read_text() == (out / "order.csv").read_text()
    other = tmp_path / "other"
    assert start(write_plan(tmp_path / "p8", seed=8), other, answers=["q"]) == 0
    assert (other / "order.csv").read_text() != (out / "order.csv").read_text()


@pytest.mark.parametrize(
    "change, field",
    [
        ({"profiles": ["RMS_90.json", "nope.json"]}, "profiles[1]"),
        ({"repeats": 0}, "repeats"),
        ({"trial_s": -5}, "trial_s"),
        ({"trial_s": 0}, "trial_s"),
        ({"rest_s": -1}, "rest_s"),
        ({"baselines": ["ZA", "XX"]}, "baselines[1]"),
        ({"seed": None}, "seed"),
        ({"schema": "hardware_bridge.plan/2"}, "schema"),
        ({"profiles": ["RMS_90.json", "RMS_90.json"]}, "profiles[1]"),
        ({"extra": 1}, "extra"),
    ],
)
def test_bad_plan_is_one_line_and_exit_2(tmp_path, capsys, change, field):
    plan_path = write_plan(tmp_path / "plan", **change)
    out = tmp_path / "out"
    assert main("session", plan_path, "--out", out, *SIM, "--yes") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "error" in err[0] and field in err[0] and "Traceback" not in err[0]
    assert not out.exists()


def test_a_flag_beyond_a_cap_is_refused_before_the_first_trial(tmp_path, capsys):
    out = tmp_path / "out"
    rc = main("session", write_plan(tmp_path / "p"), "--out", out, *SIM, "--max-torque", "99")
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--max-torque" in err[0]
    assert not out.exists()


@pytest.mark.parametrize("text", ["buzz", "gpio:", "gpio:x", "gpio:99", "sound:1"])
def test_bad_metronome_is_bad_input(tmp_path, capsys, text):
    rc = main(
        "session", write_plan(tmp_path / "p"), "--out", tmp_path / "o", "--sim", "--metronome", text
    )
    assert rc == 2
    assert "--metronome" in capsys.readouterr().err


# --- a whole session ------------------------------------------------------------------------------
def test_simulated_session_writes_every_file(full):
    _, out = full
    order = [r["name"] for r in session._read_csv(out / "order.csv")]
    assert len(order) == 2 + 2 + 4
    for name in ("plan.json", "order.csv", "attempts.csv", "session.json"):
        assert (out / name).is_file()
    assert (out / "emg").is_dir()
    attempts = session._read_csv(out / "attempts.csv")
    assert [a["name"] for a in attempts] == order
    assert {a["status"] for a in attempts} == {"done"}
    for name in order[2:]:
        log = out / f"{name}.csv"
        assert len(read_log(log)) == round(1.2 * RATE_HZ)
        sidecar = json.loads((out / f"{name}.csv.json").read_text())
        assert sidecar["end"]["exit_status"] == 0 and sidecar["end"]["reason"] == "duration"
        assert sidecar["options"]["transparent"] is ("_ZA_" in name)
        assert sidecar["metronome"]["output"] == "sound"
        assert sidecar["metronome"]["emitted_through"] == "none"  # --sim: no audio needed
    manifest = json.loads((out / "session.json").read_text())
    assert manifest["schema"] == "jaxswing.session/1" and manifest["subject"] == "S01"
    assert manifest["synthetic"] is True and manifest["session"]["complete"] is True
    assert manifest["mvc"] == {"rf": "emg/mvc_rf.csv", "bf": "emg/mvc_bf.csv"}
    za = {s.split("_")[3]: s for s in order if "_ZA_" in s}
    assert manifest["baselines"]["ZA"] == {
        "0.9": f"emg/{za['90']}.csv",
        "1.1": f"emg/{za['110']}.csv",
    }
    assert manifest["baseline_logs"]["ZA"]["0.9"] == f"{za['90']}.csv"
    # NE is not in this plan: named all the same, for a capture made outside the session
    assert manifest["baselines"]["NE"] == {"0.9": "emg/NE_90.csv", "1.1": "emg/NE_110.csv"}
    trials = {(t["profile"], t["freq_factor"]): t for t in manifest["trials"]}
    assert set(trials) == {("RMS", 0.9), ("PKK-PW", 1.1)}
    rms = trials[("RMS", 0.9)]
    reps = [next(n for n in order if n.endswith(f"RMS_90_rep{r}")) for r in (1, 2)]
    assert rms["files"] == [f"emg/{n}.csv" for n in reps]
    assert rms["bridge_logs"] == [f"{n}.csv" for n in reps]


def test_za_commands_zero_torque_throughout_and_profiles_do_not(full):
    _, out = full
    for log_path in sorted(out.glob("trial_*.csv")):
        rows = read_log(log_path)
        torque = np.array([float(r["torque_cmd_nm"]) for r in rows])
        forward = np.array([r["state"] == "FORWARD" for r in rows])
        if "_ZA_" in log_path.name:
            assert forward.any()  # the leg swung, the state machine ran
            assert np.all(torque == 0.0), log_path.name
        else:
            assert np.abs(torque[forward]).max() > 1.0, log_path.name


def test_beats_fall_every_period_within_one_control_cycle(full):
    _, out = full
    for log_path in sorted(out.glob("trial_*.csv")):
        sidecar = json.loads(Path(f"{log_path}.json").read_text())
        frequency_hz = json.loads(sidecar["profile"]["content"])["frequency_hz"]
        rows = read_log(log_path)
        t_s = np.array([float(r["t_s"]) for r in rows])
        beat = np.array([int(r["beat"]) for r in rows])
        beats = t_s[beat == 1]
        k = np.arange(len(beats))
        assert len(beats) == math.floor((t_s[-1] + 0.5 / RATE_HZ) * frequency_hz) + 1
        assert np.all(np.abs(beats - k / frequency_hz) <= 1.0 / RATE_HZ), log_path.name
        assert set(beat) == {0, 1}


def test_step_beat_skips_missed_beats_instead_of_bunching():
    state, beat = step_beat(BeatState(), 0.0, 0.5, 0.002)
    assert beat and state.next_index == 1
    state, beat = step_beat(state, 0.498, 0.5, 0.002)
    assert not beat
    state, beat = step_beat(state, 0.4995, 0.5, 0.002)  # within half a cycle: this cycle
    assert beat and state.next_index == 2
    state, beat = step_beat(state, 2.3, 0.5, 0.002)  # a stall over beats 2..4
    assert beat and state.next_index == 5
    state, beat = step_beat(state, 2.302, 0.5, 0.002)
    assert not beat


def test_parse_metronome():
    assert str(parse_metronome("gpio:18")) == "gpio:18"
    assert parse_metronome("sound").kind == "sound" and parse_metronome("none").kind == "none"


def test_sound_metronome_never_waits_for_its_player(tmp_path):
    marks = tmp_path / "marks"
    player = tmp_path / "player.sh"
    player.write_text(f'#!/bin/sh\nsleep 0.3\necho "$2" >> {marks}\n')
    player.chmod(0o755)
    metronome = SoundMetronome(player=str(player))
    assert metronome.wav.read_bytes()[:4] == b"RIFF"
    t0 = time.perf_counter()
    for i in range(3):
        metronome.beat(float(i))
    elapsed = time.perf_counter() - t0
    assert elapsed < 0.05  # the player sleeps 0.3 s per beat: nobody waited for it
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and (
        not marks.exists() or len(marks.read_text().splitlines()) < 3
    ):
        time.sleep(0.05)
    metronome.close()
    assert len(marks.read_text().splitlines()) == 3
    assert metronome.problems == []


def test_ne_step_plays_the_metronome_and_logs_its_beats(tmp_path):
    plan_path = write_plan(tmp_path / "p", profiles=[RMS.name], repeats=1, baselines=["NE"])
    out = tmp_path / "out"
    assert start(plan_path, out, "--yes", "--metronome", "none") == 0
    beats = session._read_csv(out / "trial_01_NE_90_beats.csv")
    t_s = np.array([float(b["t_s"]) for b in beats])
    assert [int(b["beat"]) for b in beats] == list(range(len(beats)))
    assert len(beats) == math.floor(1.2 * 1.4844) + 1
    assert np.all(np.abs(t_s - np.arange(len(t_s)) / 1.4844) <= session.NE_TICK_S)
    assert not (out / "trial_01_NE_90.csv").exists()  # manual: no bridge run
    manifest = json.loads((out / "session.json").read_text())
    assert manifest["baselines"]["NE"] == {"0.9": "emg/trial_01_NE_90.csv"}
    assert manifest["baselines"]["ZA"] == {"0.9": "emg/ZA_90.csv"}


# --- stop, resume, trips --------------------------------------------------------------------------
def test_resume_after_a_stop_finishes_without_touching_finished_trials(tmp_path):
    plan_path = write_plan(tmp_path / "p", rest_s=0)
    out = tmp_path / "out"
    # MVC rf, MVC bf, ZA 90, ZA 110, the first profile trial; then q
    assert start(plan_path, out, "--metronome", "none", answers=["", "", "", "", "", "q"]) == 0
    attempts = session._read_csv(out / "attempts.csv")
    assert len(attempts) == 5
    manifest = json.loads((out / "session.json").read_text())
    assert manifest["session"]["complete"] is False
    finished = {p: digest(p) for p in out.glob("trial_*.csv*")}
    assert len(finished) == 3 * 2
    # Without --resume the folder is refused: nothing is overwritten.
    assert start(plan_path, out, "--yes") == 2
    assert start(plan_path, out, "--yes", "--resume") == 0
    for path, before in finished.items():
        assert digest(path) == before, path.name
    attempts = session._read_csv(out / "attempts.csv")
    names = [a["name"] for a in attempts]
    assert len(names) == len(set(names)) == 8  # each step once
    assert {a["status"] for a in attempts} == {"done"}
    manifest = json.loads((out / "session.json").read_text())
    assert manifest["session"]["complete"] is True
    assert sum(len(t["files"]) for t in manifest["trials"]) == 4


def test_resume_refuses_a_changed_plan(tmp_path, capsys):
    plan_path = write_plan(tmp_path / "p", rest_s=0)
    out = tmp_path / "out"
    assert start(plan_path, out, answers=["", "q"]) == 0
    plan_path = write_plan(tmp_path / "p", rest_s=0, seed=8)
    capsys.readouterr()
    assert start(plan_path, out, "--yes", "--resume") == 2
    assert "order differs" in capsys.readouterr().err


def test_a_trip_marks_the_trial_failed_and_it_can_be_repeated(tmp_path):
    plan_path = write_plan(tmp_path / "p", profiles=[RMS.name], repeats=1, baselines=[], rest_s=0)
    out = tmp_path / "out"
    fault = ["--sim-fault", "motor-error@0.5"]
    # MVC rf, MVC bf, start the trial (it trips), repeat it at once (it trips again), stop
    assert start(plan_path, out, *fault, answers=["", "", "", "", "q"]) == 3
    attempts = session._read_csv(out / "attempts.csv")
    trial = [a for a in attempts if a["name"] == "trial_01_RMS_90_rep1"]
    assert [a["status"] for a in trial] == ["failed", "failed"]
    assert all("motor-error" in a["reason"] and a["exit_status"] == "3" for a in trial)
    first, second = out / "trial_01_RMS_90_rep1.csv", out / "trial_01_RMS_90_rep1_try2.csv"
    assert first.exists() and second.exists()
    before = {p: digest(p) for p in (first, second)}
    for path in before:
        rows = read_log(path)
        assert rows[-1]["fault"].startswith("motor-error")
        assert float(rows[-1]["torque_cmd_nm"]) == 0.0
    manifest = json.loads((out / "session.json").read_text())
    assert manifest["trials"] == []  # no completed repeat yet
    # With --yes a trip stops the session (exit 3) rather than retrying on its own.
    assert start(plan_path, out, "--resume", "--yes", *fault) == 3
    assert (out / "trial_01_RMS_90_rep1_try3.csv").exists()
    assert start(plan_path, out, "--resume", "--yes") == 0
    for path, digest_before in before.items():
        assert digest(path) == digest_before
    manifest = json.loads((out / "session.json").read_text())
    assert manifest["trials"][0]["files"] == ["emg/trial_01_RMS_90_rep1_try4.csv"]
    assert manifest["trials"][0]["bridge_logs"] == ["trial_01_RMS_90_rep1_try4.csv"]


def test_skipped_trial_is_finished_and_left_out_of_the_manifest(tmp_path):
    plan_path = write_plan(tmp_path / "p", profiles=[RMS.name], baselines=[], rest_s=0)
    out = tmp_path / "out"
    assert start(plan_path, out, answers=["", "", "s", ""]) == 0
    attempts = session._read_csv(out / "attempts.csv")
    assert [a["status"] for a in attempts] == ["done", "done", "skipped", "done"]
    manifest = json.loads((out / "session.json").read_text())
    assert manifest["session"]["complete"] is True
    (trial,) = manifest["trials"]
    assert len(trial["files"]) == 1


def test_run_logs_a_beat_every_period_from_the_first_cycle(tmp_path):
    from hardware_bridge import runner

    log = tmp_path / "run.csv"
    options = cli.parse_run_options([PKK, "--duration", 4, "--log", log, *SIM])
    assert runner.run(options).status == 0
    rows = read_log(log)
    t_s = np.array([float(r["t_s"]) for r in rows])
    beats = t_s[np.array([r["beat"] == "1" for r in rows])]
    frequency_hz = 1.8143
    assert rows[0]["beat"] == "1"
    assert len(beats) == 8  # 0, 1/f, ..., 7/f < 4 s
    assert np.all(np.abs(beats - np.arange(8) / frequency_hz) <= 1.0 / RATE_HZ)
    assert np.all(np.abs(np.diff(beats) - 1.0 / frequency_hz) <= 1.0 / RATE_HZ)
