"""EMG pipeline (hardware_analysis.emg): loaders, filters, MVC, eq. 5, manifest; the paper's tables."""

import json
from pathlib import Path

import numpy as np
import pytest

from hardware_analysis import emg, paper

FS = 2000.0


def write_plain(path, t_s, rf, bf=None, header="time_s,rf,bf"):
    cols = [t_s, rf] + ([] if bf is None else [bf])
    block = np.column_stack(cols)
    path.write_text(header + "\n" + "\n".join(",".join(f"{v:.9g}" for v in r) for r in block))
    return path


def noise(n, seed=0):
    return np.random.default_rng(seed).standard_normal(n)


# --- the paper's numbers ------------------------------------------------------------------------
def test_paper_tables_are_fractions_of_the_published_percent():
    assert paper.TABLE1["RMS"][0.8] == pytest.approx(-0.3703)
    assert paper.TABLE1["PKK-PW"][0.9] == pytest.approx(-0.0400)
    assert paper.TABLE2["RMS-PW"][0.9] == pytest.approx(0.1451)
    assert paper.TABLE2["DISMM-PW"][1.2] == pytest.approx(-0.3588)
    assert paper.TABLE3["PKK"][0.9] == pytest.approx(-0.3266)
    for table in (paper.TABLE1, paper.TABLE2, paper.TABLE3):
        assert tuple(table) == paper.PROFILES
        assert all(tuple(row) == paper.FREQUENCY_FACTORS for row in table.values())
    assert paper.TABLE4["Simulation"]["Low Frequency"] == pytest.approx(-0.2879)
    assert paper.TABLE6["Unpowered"]["Muscle Model"] == pytest.approx(-0.2113)


def test_paper_tables_4_to_6_are_the_group_means_of_tables_1_to_3():
    for table, groups in paper.GROUPS.items():
        for row, source in paper.ROW_SOURCE.items():
            cells = {(p, k): v for p, r in source.items() for k, v in r.items()}
            means = emg.group_means(cells, groups)
            for group, m in means.items():
                assert m["n_cells"] == m["of"]
                assert m["value"] == pytest.approx(paper.GROUP_TABLES[table][row][group], abs=1e-4)
    # Section 3.3.1's averages over everything.
    for row, value in paper.AVERAGES.items():
        source = paper.ROW_SOURCE[row]
        assert np.mean([v for r in source.values() for v in r.values()]) == pytest.approx(
            value, abs=1e-4
        )


# --- processing ---------------------------------------------------------------------------------
def test_envelope_ignores_dc_and_drift_and_follows_amplitude():
    t = np.arange(int(20 * FS)) / FS
    x = noise(len(t))
    env_clean = emg.envelope(1e-3 * x, FS)
    dirty = 1e-3 * x + 5e-3 + 3e-3 * np.sin(2 * np.pi * 0.8 * t)  # DC offset + motion artefact
    env_dirty = emg.envelope(dirty, FS)
    core = slice(int(FS), -int(FS))
    np.testing.assert_allclose(env_dirty[core], env_clean[core], rtol=2e-3, atol=1e-8)
    # A 2 Hz amplitude modulation survives the 6 Hz envelope.
    amp = 1.0 + 0.5 * np.sin(2 * np.pi * 2.0 * t)
    env = emg.envelope(1e-3 * amp * x, FS)
    corr = np.corrcoef(env[core], amp[core])[0, 1]
    assert corr > 0.95


def test_rms_and_eq5_scale_exactly():
    t = np.arange(int(20 * FS)) / FS
    x = {"rf": 1e-3 * noise(len(t), 1), "bf": 2e-3 * noise(len(t), 2)}
    mvc = {"rf": 1e-3, "bf": 2e-3}
    base = emg.EMGCapture("a.csv", FS, x, {"rf": "rf", "bf": "bf"})
    less = emg.EMGCapture("b.csv", FS, {m: 0.7 * v for m, v in x.items()}, base.columns)
    na = emg.combined_activity(emg.normalised_rms(base, mvc))
    ap = emg.combined_activity(emg.normalised_rms(less, mvc))
    assert emg.percent_difference(ap, na) == pytest.approx(-0.3, abs=1e-9)
    assert emg.percent_difference(0.75, 1.0) == -0.25


def test_mvc_value_is_the_peak_of_the_moving_average():
    env = np.zeros(int(4 * FS))
    env[int(1 * FS) : int(2 * FS)] = 1.0
    env[int(3 * FS)] = 50.0  # one spike: far shorter than the 500 ms window
    value = emg.mvc_value(env, FS, 0.5)
    assert value == pytest.approx(1.0, abs=1e-9)


# --- loading ------------------------------------------------------------------------------------
def test_plain_csv(tmp_path):
    t = np.arange(4000) / FS
    path = write_plain(tmp_path / "a.csv", t, 1e-3 * noise(4000), 2e-3 * noise(4000, 1))
    cap = emg.load_capture(path)
    assert cap.sampling_rate_hz == pytest.approx(FS)
    assert cap.duration_s == pytest.approx(2.0)
    assert set(cap.signals_v) == {"rf", "bf"}
    assert np.std(cap.signals_v["bf"]) == pytest.approx(2e-3, rel=0.1)


def _emgworks(n, fs):
    t = np.arange(n) / fs
    head = "".join(
        f"Label: {name} Sampling frequency: {fs:g} Number of points: {n} start: 0 Unit: mV "
        "Domain Unit: s\n"
        for name in ("R RECTUS FEMORIS: EMG 1", "R BICEPS FEMORIS: EMG 2")
    )
    head += "\nX[s],R RECTUS FEMORIS: EMG 1,X[s],R BICEPS FEMORIS: EMG 2\n"
    rows = "\n".join(f"{a:.4f},{1.0:.6f},{a:.4f},{-2.0:.6f}" for a in t)
    return head + rows


def _trigno_discover(n, fs):
    # Metadata, a sensor-name row over its channels (RF with its accelerometer), channel names.
    t = np.arange(n) / fs
    lines = [
        "Application: Trigno Discover (1.5.2),Date/Time: 2024-05-01 10:00",
        "Collection Length (seconds): 30",
        "",
        "RF (81234),,,,BF (81235),",
        "EMG 1 (mV),,ACC X (G),,EMG 2 (mV),",
        f"{fs:g} Hz,,148 Hz,,{fs:g} Hz,",
        "X [s],EMG 1 (mV),X [s],ACC X (G),X [s],EMG 2 (mV)",
    ]
    for i, a in enumerate(t):
        acc = f"{a:.5f},0.98" if i < n // 10 else ","  # the accelerometer is slower: it ends early
        lines.append(f"{a:.5f},0.5,{acc},{a:.5f},0.25")
    return "\n".join(lines)


@pytest.mark.parametrize(
    "name, text, rf_v, bf_v",
    [
        ("emgworks", _emgworks(3000, 1925.926), 1e-3, -2e-3),
        ("discover", _trigno_discover(3000, 2148.148), 0.5e-3, 0.25e-3),
        (
            "labels_semicolon",
            "Time (s);RF EMG 1 (V);BF EMG 2 (V)\n"
            + "\n".join(f"{i / FS:.6f};0.001;0.002" for i in range(3000)),
            1e-3,
            2e-3,
        ),
        (
            "muscle_names_tab",
            "time\tRectus Femoris\tBiceps Femoris (uV)\n"
            + "\n".join(f"{i / FS:.6f}\t0.001\t300" for i in range(3000)),
            1e-3,
            300e-6,
        ),
        (
            "decimal_comma",
            "Zeit;meta\nX[s];RF;BF\n" + "\n".join(f"{i / FS:.6f};0,001;0,002" for i in range(3000)),
            1e-3,
            2e-3,
        ),
    ],
)
def test_delsys_like_exports(tmp_path, name, text, rf_v, bf_v):
    path = tmp_path / f"{name}.csv"
    path.write_text(text, encoding="utf-8")
    cap = emg.load_capture(path)
    assert cap.n_samples == 3000
    assert cap.signals_v["rf"] == pytest.approx(np.full(3000, rf_v))
    assert cap.signals_v["bf"] == pytest.approx(np.full(3000, bf_v))


def test_sampling_rate_from_a_rounded_time_column(tmp_path):
    fs = 1925.926  # a Trigno rate, with time printed to 0.1 ms
    t = np.round(np.arange(5000) / fs, 4)
    path = write_plain(tmp_path / "r.csv", t, noise(5000), noise(5000, 1))
    assert emg.load_capture(path).sampling_rate_hz == pytest.approx(fs, rel=1e-4)


def test_explicit_column_mapping(tmp_path):
    t = np.arange(3000) / FS
    header = "t,Sensor 1,Sensor 2,Sensor 3"
    block = np.column_stack([t, np.full(3000, 1.0), np.full(3000, 2.0), np.full(3000, 3.0)])
    path = tmp_path / "m.csv"
    path.write_text(header + "\n" + "\n".join(",".join(f"{v:g}" for v in r) for r in block))
    with pytest.raises(emg.EMGInputError, match="no RF"):
        emg.load_capture(path)
    cap = emg.load_capture(path, columns={"rf": "Sensor 3", "bf": 1})
    assert cap.signals_v["rf"][0] == 3.0 and cap.signals_v["bf"][0] == 1.0
    with pytest.raises(emg.EMGInputError, match="no column labelled 'Sensor 9'"):
        emg.load_capture(path, columns={"rf": "Sensor 9", "bf": 1})


def test_ambiguous_columns_need_a_mapping(tmp_path):
    text = "time_s,RF left,RF right,bf\n" + "\n".join(f"{i / FS},1,2,3" for i in range(100))
    path = tmp_path / "amb.csv"
    path.write_text(text)
    with pytest.raises(emg.EMGInputError, match="explicit column mapping"):
        emg.load_capture(path)
    assert emg.load_capture(path, columns={"rf": "RF right"}).signals_v["rf"][0] == 2.0


def _one_line_naming(exc_info, path):
    message = str(exc_info.value)
    assert "\n" not in message
    assert message.startswith(str(path))


@pytest.mark.parametrize(
    "case, content, match",
    [
        ("missing", None, "file not found"),
        ("binary", b"\x89PNG\r\n\x1a\n\x00\x00\x00", "binary"),
        ("prose", b"this is a report about the session\nnothing numeric here\n", "not a CSV"),
        ("json", b'{"time_s": [0, 1], "rf": [1, 2]}', "not a CSV"),
        ("short", "short", "at least 20 s"),
        ("no_bf", "no_bf", "no BF"),
        ("gap", "gap", "not uniform"),
        ("no_time", "no_time", "no time column"),
        ("hole", "hole", "empty or non-numeric"),
    ],
)
def test_bad_captures_one_line_naming_the_file(tmp_path, case, content, match):
    path = tmp_path / f"{case}.csv"
    n = int(21 * FS)
    t = np.arange(n) / FS
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content == "short":
        write_plain(path, t[: int(10 * FS)], noise(int(10 * FS)), noise(int(10 * FS), 1))
    elif content == "no_bf":
        write_plain(path, t, noise(n), header="time_s,rf")
    elif content == "gap":
        t_gap = t.copy()
        t_gap[n // 2 :] += 0.01
        write_plain(path, t_gap, noise(n), noise(n, 1))
    elif content == "no_time":
        write_plain(path, t, noise(n), noise(n, 1), header="sample,rf,bf")
    elif content == "hole":
        write_plain(path, t, noise(n), noise(n, 1))
        lines = path.read_text().splitlines()
        lines[100] = lines[100].rsplit(",", 1)[0] + ","
        path.write_text("\n".join(lines))
    with pytest.raises(emg.EMGInputError, match=match) as info:
        emg.load_capture(path, min_duration_s=20.0)
    _one_line_naming(info, path)


# --- manifest -----------------------------------------------------------------------------------
GOOD = {
    "subject": "S01",
    "mvc": {"rf": "mvc_rf.csv", "bf": "mvc_bf.csv"},
    "baselines": {"NE": {"0.8": "ne_80.csv"}, "ZA": {"0.8": "za_80.csv"}},
    "trials": [{"profile": "RMS", "freq_factor": 0.8, "files": ["a.csv", "b.csv"]}],
}


def test_manifest_paths_are_relative_to_it(tmp_path):
    (tmp_path / "s").mkdir()
    path = tmp_path / "s" / "session.json"
    path.write_text(json.dumps(GOOD))
    m = emg.load_manifest(path)
    assert m.mvc["rf"] == tmp_path / "s" / "mvc_rf.csv"
    assert m.baselines["ZA"][0.8] == tmp_path / "s" / "za_80.csv"
    assert m.trials[0].files[1] == tmp_path / "s" / "b.csv"
    assert m.simulation is None and m.synthetic is False


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda d: d.pop("mvc"), "mvc: missing"),
        (lambda d: d["mvc"].pop("bf"), "mvc.bf: missing"),
        (lambda d: d["trials"][0].update(profile="RMSPW"), r"trials\[0\].profile"),
        (lambda d: d["trials"][0].update(freq_factor=0.9), "no NE baseline at 0.9"),
        (lambda d: d["trials"][0].update(files=[]), r"trials\[0\].files"),
        (lambda d: d.update(synthetic="yes"), "synthetic"),
        (lambda d: d.update(extra=1), "extra: unknown key"),
        (lambda d: d["trials"].append(dict(d["trials"][0])), "appears twice"),
    ],
)
def test_bad_manifest_names_the_field(tmp_path, change, match):
    doc = json.loads(json.dumps(GOOD))
    change(doc)
    path = tmp_path / "session.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(emg.EMGInputError, match=match) as info:
        emg.load_manifest(path)
    _one_line_naming(info, path)


def test_manifest_not_json(tmp_path):
    path = tmp_path / "session.json"
    path.write_text("{not json")
    with pytest.raises(emg.EMGInputError, match="not JSON") as info:
        emg.load_manifest(path)
    _one_line_naming(info, path)


def test_simulation_cells_from_summary_profiles():
    summary = {
        "profiles": [
            {"name": "RMS", "freq_factor": 0.8, "pr": -0.3},
            {"name": "RMS", "freq_factor": 0.8, "pr": -0.4},  # repeated: averaged
            {"name": "PKK", "freq_factor": 0.9, "pr": None},  # not computed: skipped
        ]
    }
    assert emg.simulation_cells(summary) == {("RMS", 0.8): pytest.approx(-0.35)}
    assert emg.simulation_cells({"pendulum": []}) == {}
    assert emg.simulation_cells(None) == {}


@pytest.mark.parametrize(
    "change, field",
    [
        (lambda d: d.update(schema="jaxswing.session/2"), "schema"),
        (lambda d: d["trials"][0].update(bridge_logs=["a.log.csv", 3]), r"trials\[0\].bridge_logs"),
        (lambda d: d["trials"][0].update(notes="x"), r"trials\[0\].notes"),
        (lambda d: d.update(baseline_logs={"ZA": {"fast": "za.csv"}}), "baseline_logs.ZA"),
        (lambda d: d.update(baseline_logs={"NE": {}}), "baseline_logs.NE"),
        (lambda d: d["mvc"].update(rf=""), "mvc.rf"),
        (lambda d: d.update(subject=12), "subject"),
    ],
)
def test_manifest_is_checked_against_its_published_schema(tmp_path, change, field):
    doc = json.loads(json.dumps(GOOD))
    change(doc)
    path = tmp_path / "session.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(emg.EMGInputError, match=field) as info:
        emg.load_manifest(path)
    _one_line_naming(info, path)


def test_manifest_schema_is_published_and_accepts_bridge_logs(tmp_path):
    import tomllib

    schema = emg.load_manifest_schema()
    assert schema["$id"] == emg.MANIFEST_SCHEMA == "jaxswing.session/1"
    pyproject = tomllib.loads((Path(emg.__file__).parents[1] / "pyproject.toml").read_text())
    assert "*.json" in pyproject["tool"]["setuptools"]["package-data"]["hardware_analysis"]
    doc = json.loads(json.dumps(GOOD))
    doc["schema"] = "jaxswing.session/1"
    doc["trials"][0]["bridge_logs"] = ["a_log.csv", "b_log.csv"]
    doc["baseline_logs"] = {"ZA": {"0.8": "za_log.csv"}}
    path = tmp_path / "session.json"
    path.write_text(json.dumps(doc))
    m = emg.load_manifest(path)
    assert m.trials[0].bridge_logs == (tmp_path / "a_log.csv", tmp_path / "b_log.csv")
    assert m.baseline_logs == {"ZA": {0.8: tmp_path / "za_log.csv"}}
