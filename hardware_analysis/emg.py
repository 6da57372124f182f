"""EMG processing for the hardware side of the comparison (paper §2.3.4, eq. 5; docs/hardware.md).

numpy + scipy.signal only. Per capture and muscle, every filter zero-phase (`sosfiltfilt`: run
forward and backward, so no lag and the magnitude response is squared):

1. **DC removal**: subtract the capture's mean (also keeps the filter's edge transients small).
2. **Band-pass 20–450 Hz**, Butterworth from `butter(4, [20, 450], "bandpass")` (a 4th-order
   prototype: 4 poles at each edge), zero-phase. It removes motion artefact and baseline drift
   below 20 Hz and noise above the surface-EMG band. Below 1000 Hz sampling the upper edge is
   lowered to 0.45·fs.
3. **Full-wave rectification**, |x|.
4. **Envelope**: low-pass 6 Hz, 4th-order Butterworth, zero-phase (the usual gait-EMG linear
   envelope; swing bursts at 1.3–2 Hz pass).
5. **MVC normalisation**: each muscle's envelope is divided by its MVC value. The MVC value is the
   peak of the 500 ms centred moving average of that muscle's envelope over its MVC capture,
   after the same steps 1–4. Averaging first means a single spike is not taken as the maximum.
6. **RMS** of the normalised envelope over the whole capture, per muscle (a fraction of MVC).

The combined activity of a capture is the mean of the RF and BF RMS. Eq. 5 gives the change
(AP − NA)/NA as a fraction (−0.25 = 25 % less activity), with NA the no-exoskeleton (NE) or
zero-assistance (ZA) baseline at the same frequency. Each profile is applied twice: the repeats
are combined by their mean (which equals eq. 5 on the mean activity, since NA is shared) and
their spread (max − min over the repeats) is reported.

**Input files.** `load_capture` reads

- plain CSV `time_s,rf,bf` (volts), and
- Delsys exports (EMGworks / Trigno): any number of metadata rows, then a header row, then
  numbers; one time column per sensor or one for all. Comma, semicolon or tab separated.

The *header row* is the last row before the first row of numbers. A **time column** is one
labelled `time…`, `t`, `t_s`, `t (s)`, `X[s]` or `X [s]`; a signal uses the nearest time column
to its left. A **muscle column** is chosen by its label (the header cell plus any metadata cells
directly above it), compared case-insensitively with punctuation turned into spaces:
RF = the word `rf` or `rectus` or the words `rectus femoris`; BF = the word `bf`, `biceps`,
`bicep` or `hamstring(s)`. Columns whose label has a word `acc`, `gyro`, `mag`, `imu`, `quat` or
`orientation` (the other channels of a Trigno sensor) are never muscles. If several columns
match a muscle and exactly one of them says `emg`, that one is taken; otherwise the file is
ambiguous and an explicit mapping is needed: `columns={"time": "X[s]", "rf": "Sensor 4",
"bf": 7}` (a header label, or a 0-based column index). Units come from the label — `(V)`,
`(mV)`, `(uV)`/`(µV)`, or a Delsys `Label: … Unit: mV` line — and are converted to volts;
without a unit, volts are assumed (MVC normalisation cancels the unit as long as a session
uses one).

The **sampling rate** comes from the time column: (n − 1)/(t_last − t_first). Every step must be
within half a sample of 1/fs (a gap or a stuck clock is refused; export rounding is not).

Every refusal is an `EMGInputError`: one line that starts with the file it is about. Swing
captures (baselines and trials) must last at least 20 s (the paper: the EMG average stabilises
after about 20 s), MVC captures at least 1 s; all captures of a session must share one sampling
rate (to 0.1 %).
"""

from __future__ import annotations

import dataclasses
import functools
import io
import json
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from scipy import signal

from hardware_analysis import paper
from hardware_bridge.errors import BadInputError
from hardware_bridge.jsonfile import validate_against

MUSCLES = ("rf", "bf")
MUSCLE_NAMES = {"rf": "rectus femoris", "bf": "biceps femoris"}
BASELINES = ("NE", "ZA")  # no exoskeleton, zero assistance (unpowered exoskeleton)
HARDWARE_SCHEMA = "jaxswing.hardware/1"
MANIFEST_SCHEMA = "jaxswing.session/1"
MANIFEST_SCHEMA_PATH = Path(__file__).with_name("session.schema.json")
MANIFEST_KEYS = {
    "schema",
    "subject",
    "mvc",
    "baselines",
    "trials",
    "simulation",
    "synthetic",
    "columns",
    "baseline_logs",
    "session",
}


class EMGInputError(ValueError):
    """A file (EMG capture, manifest, summary) the EMG pipeline refuses.

    **Arguments:**

    - `path`: the file the problem is in; the message starts with it.
    - `message`: what is wrong, one line (whitespace is collapsed).
    """

    def __init__(self, path, message: str):
        self.path = str(path)
        self.message = " ".join(str(message).split())
        super().__init__(str(self))

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"


@dataclasses.dataclass(frozen=True)
class EMGSettings:
    """Filter and acceptance settings (defaults as in the module docstring)."""

    band_hz: tuple[float, float] = (20.0, 450.0)
    band_order: int = 4
    envelope_cutoff_hz: float = 6.0
    envelope_order: int = 4
    mvc_window_s: float = 0.5
    min_capture_s: float = 20.0
    min_mvc_capture_s: float = 1.0
    rate_tolerance: float = 1e-3  # relative difference of sampling rates within a session

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class EMGCapture:
    """One loaded capture: raw signals in volts on a uniform time base.

    `signals_v` maps muscle (`"rf"`, `"bf"`) → samples (V); `columns` maps muscle → the column
    label it came from.
    """

    path: str
    sampling_rate_hz: float
    signals_v: Mapping[str, np.ndarray]
    columns: Mapping[str, str]

    @property
    def n_samples(self) -> int:
        return min(len(x) for x in self.signals_v.values())

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.sampling_rate_hz


# --- loading ------------------------------------------------------------------------------------
_TIME_LABEL = re.compile(
    r"^(x\s*\[\s*s\s*\]|time.*|t|t_s|t\s*[\[(]\s*s\s*[\])]|seconds?|sec)$", re.IGNORECASE
)
_NOT_EMG_WORDS = {"acc", "accel", "gyro", "gyr", "mag", "imu", "quat", "orientation"}
_UNIT_SCALE_V = {
    "v": 1.0,
    "volt": 1.0,
    "volts": 1.0,
    "mv": 1e-3,
    "millivolt": 1e-3,
    "millivolts": 1e-3,
    "uv": 1e-6,
    "µv": 1e-6,
    "μv": 1e-6,
    "microvolt": 1e-6,
    "microvolts": 1e-6,
}
_UNIT_IN_LABEL = re.compile(r"[\[(]\s*([a-zµμ]+)\s*[\])]", re.IGNORECASE)
_DELSYS_LABEL_LINE = re.compile(
    r"Label:\s*(.+?)\s+Sampling frequency:.*?Unit:\s*(\S+)", re.IGNORECASE
)
_HEADER_SCAN_LINES = 400  # metadata blocks are short; data must start within these lines


def _words(label: str) -> list[str]:
    return re.sub(r"[^a-z0-9µμ]+", " ", label.lower()).split()


def muscle_of_label(label: str) -> str | None:
    """`"rf"`, `"bf"` or None for a column label, by the rule in the module docstring."""
    words = _words(label)
    if _NOT_EMG_WORDS & set(words):
        return None
    text = " " + " ".join(words) + " "
    rf = "rf" in words or "rectus" in words or " rectus femoris " in text
    bf = bool({"bf", "biceps", "bicep", "hamstring", "hamstrings"} & set(words))
    if rf and not bf:
        return "rf"
    if bf and not rf:
        return "bf"
    return None


def is_time_label(label: str) -> bool:
    """Whether a column label names a time column (`time_s`, `X[s]`, …)."""
    return bool(_TIME_LABEL.match(label.strip()))


def _unit_scale(context: str, header: str, label_units: Mapping[str, str]) -> float | None:
    """Volts per file unit: the first unit in brackets in the column's labels, else the unit of
    a Delsys `Label: <header> … Unit: mV` line; None if neither names one."""
    for match in _UNIT_IN_LABEL.finditer(context):
        if match.group(1).lower() in _UNIT_SCALE_V:
            return _UNIT_SCALE_V[match.group(1).lower()]
    unit = label_units.get(header.strip())
    if unit is not None and unit.lower() in _UNIT_SCALE_V:
        return _UNIT_SCALE_V[unit.lower()]
    return None


def _read_lines(path: Path) -> list[str]:
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise EMGInputError(path, "file not found") from None
    except IsADirectoryError:
        raise EMGInputError(path, "is a directory, not a CSV file") from None
    except OSError as exc:
        raise EMGInputError(path, f"cannot read: {exc.strerror or exc}") from None
    if b"\x00" in raw[:65536]:
        raise EMGInputError(path, "not a CSV file (binary content)")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")  # Windows exports write "µV" in cp1252
    return text.splitlines()


def _split(line: str, delimiter: str) -> list[str]:
    return [cell.strip().strip('"').strip("'").strip() for cell in line.split(delimiter)]


def _numeric_row(line: str, delimiter: str, decimal_comma: bool) -> int:
    """Number of numeric cells if every non-empty cell is a number (else 0)."""
    cells = _split(line, delimiter)
    n = 0
    for cell in cells:
        if not cell:
            continue
        try:
            float(cell.replace(",", ".") if decimal_comma else cell)
        except ValueError:
            return 0
        n += 1
    return n


def _find_data(lines: list[str]) -> tuple[int, str, bool]:
    """(index of the first data row, delimiter, decimal comma).

    The data start at the first row that, with the next two non-empty rows, is all numbers:
    a lone numeric row inside a metadata block (sensor serial numbers) is not the data.
    """
    filled = [i for i, line in enumerate(lines[: _HEADER_SCAN_LINES + 2]) if line.strip()]
    for pos, i in enumerate(filled[:_HEADER_SCAN_LINES]):
        best = None
        for delimiter, decimal_comma in ((",", False), (";", False), ("\t", False), (";", True)):
            n = _numeric_row(lines[i], delimiter, decimal_comma)
            if n >= 2 and (best is None or n > best[0]):
                best = (n, delimiter, decimal_comma)
        if best is None:
            continue
        following = filled[pos + 1 : pos + 3]
        if all(_numeric_row(lines[j], best[1], best[2]) for j in following):
            return i, best[1], best[2]
    return -1, ",", False


def _label_rows(rows: list[list[str]], width: int) -> list[list[str]]:
    """Metadata rows as labels per column. A row with several labels (sensor names over their
    channels, like merged cells) fills each gap from the left; a one-cell row stays in its
    column, so a Delsys `Label: …` line does not land on every column."""
    out = []
    for row in rows:
        row = (row + [""] * width)[:width]
        if sum(1 for cell in row if cell) >= 2:
            last = ""
            for j, cell in enumerate(row):
                last = cell or last
                row[j] = last
        out.append(row)
    return out


def _parse_body(body: list[str], delimiter: str, decimal_comma: bool, path: Path) -> np.ndarray:
    if not decimal_comma:
        try:  # the fast path: a clean rectangular block
            return np.loadtxt(io.StringIO("\n".join(body)), delimiter=delimiter, ndmin=2)
        except ValueError:
            pass
    # Ragged rows (channels of different lengths leave empty cells) or decimal commas.
    rows = []
    for j, line in enumerate(body):
        cells = _split(line, delimiter)
        row = []
        for cell in cells:
            if not cell:
                row.append(math.nan)
                continue
            try:
                row.append(float(cell.replace(",", ".") if decimal_comma else cell))
            except ValueError:
                raise EMGInputError(
                    path, f"data row {j + 1} has a non-numeric value {cell[:30]!r}"
                ) from None
        rows.append(row)
    width = max(len(r) for r in rows)
    data = np.full((len(rows), width), math.nan)
    for j, row in enumerate(rows):
        data[j, : len(row)] = row
    return data


def _resolve_column(spec, header: list[str], path: Path, what: str) -> int:
    if isinstance(spec, bool) or not isinstance(spec, (int, str)):
        raise EMGInputError(path, f"column mapping for {what}: expected a label or an index")
    if isinstance(spec, int):
        if not 0 <= spec < len(header):
            raise EMGInputError(path, f"column mapping for {what}: index {spec} out of range")
        return spec
    wanted = spec.strip().lower()
    hits = [j for j, label in enumerate(header) if label.strip().lower() == wanted]
    if not hits:
        raise EMGInputError(path, f"column mapping for {what}: no column labelled {spec!r}")
    return hits[0]


def _uniform_rate(time_s: np.ndarray, path: Path, label: str) -> float:
    n = len(time_s)
    if n < 2:
        raise EMGInputError(path, f"time column {label!r} has fewer than 2 samples")
    steps = np.diff(time_s)
    if np.any(steps <= 0):
        j = int(np.argmax(steps <= 0))
        raise EMGInputError(
            path,
            f"time column {label!r} is not increasing at data row {j + 2} "
            f"(t = {time_s[j + 1]:.6g} s)",
        )
    fs = (n - 1) / (time_s[-1] - time_s[0])
    deviation = np.abs(steps - 1.0 / fs)
    j = int(np.argmax(deviation))
    if deviation[j] > 0.5 / fs:
        raise EMGInputError(
            path,
            f"time column {label!r} is not uniform: a step of {steps[j] * 1e3:.4g} ms at "
            f"t = {time_s[j]:.6g} s where the rate {fs:.6g} Hz needs {1e3 / fs:.4g} ms",
        )
    return float(fs)


def load_capture(
    path,
    muscles: Sequence[str] = MUSCLES,
    columns: Mapping | None = None,
    min_duration_s: float = 0.0,
) -> EMGCapture:
    """Read one EMG capture (plain `time_s,rf,bf` CSV or a Delsys export).

    **Arguments:**

    - `path`: the CSV file.
    - `muscles`: which muscle columns must be present (`("rf",)` for an RF MVC capture).
    - `columns`: optional explicit mapping `{"time": ..., "rf": ..., "bf": ...}` of header labels
      or 0-based indices; muscles (or the time) it leaves out are found by the label rule.
    - `min_duration_s`: refuse captures shorter than this.

    **Returns:** an `EMGCapture` (signals in volts). **Raises:** `EMGInputError`, one line
    naming `path`.
    """
    path = Path(path)
    columns = dict(columns or {})
    lines = _read_lines(path)
    start, delimiter, decimal_comma = _find_data(lines)
    if start < 0:
        raise EMGInputError(
            path,
            "not a CSV EMG export: no row of numbers (a time column and signal columns) "
            f"in the first {_HEADER_SCAN_LINES} lines",
        )
    meta = [line for line in lines[:start] if line.strip()]
    header = _split(meta[-1], delimiter) if meta else []
    above = [_split(line, delimiter) for line in meta[:-1]]
    label_units = {}
    for line in meta:
        for match in _DELSYS_LABEL_LINE.finditer(line):
            label_units[match.group(1).strip()] = match.group(2).strip().rstrip(",;")

    body = [line for line in lines[start:] if line.strip()]
    data = _parse_body(body, delimiter, decimal_comma, path)
    width = data.shape[1]
    header = header + [""] * (width - len(header))
    above = _label_rows(above, width)
    context = [" ".join([header[j]] + [row[j] for row in above if row[j]]) for j in range(width)]

    time_cols = [j for j, label in enumerate(header) if is_time_label(label)]
    if "time" in columns:
        time_cols = [_resolve_column(columns["time"], header, path, "time")]
    if not time_cols:
        raise EMGInputError(
            path,
            "no time column (expected a column labelled time_s, time, t or X[s]; "
            f"columns are {', '.join(repr(h) for h in header if h) or 'unlabelled'})",
        )

    chosen: dict[str, int] = {}
    for muscle in muscles:
        if muscle in columns:
            chosen[muscle] = _resolve_column(columns[muscle], header, path, muscle)
            continue
        hits = [
            j for j in range(width) if j not in time_cols and muscle_of_label(context[j]) == muscle
        ]
        if len(hits) > 1:
            emg_hits = [j for j in hits if "emg" in _words(context[j])]
            hits = emg_hits if len(emg_hits) == 1 else hits
        if not hits:
            labels = ", ".join(repr(h) for h in header if h) or "unlabelled"
            raise EMGInputError(
                path,
                f"no {muscle.upper()} ({MUSCLE_NAMES[muscle]}) column; columns are "
                f"{labels} (label one, or give an explicit column mapping)",
            )
        if len(hits) > 1:
            raise EMGInputError(
                path,
                f"{len(hits)} columns could be {muscle.upper()} "
                f"({', '.join(repr(header[j]) for j in hits)}); give an explicit column mapping",
            )
        chosen[muscle] = hits[0]

    signals, used, rates = {}, {}, {}
    for muscle, j in chosen.items():
        t_col = max((c for c in time_cols if c < j), default=time_cols[0])
        pair = data[:, [t_col, j]]
        finite = np.isfinite(pair).all(axis=1)
        n = len(finite) if finite.all() else int(np.argmin(finite))
        # Channels of different lengths end in empty cells; anything missing before that is bad.
        if n < len(finite) and finite[n:].any():
            raise EMGInputError(
                path, f"column {header[j] or j!r}: empty or non-numeric value at data row {n + 1}"
            )
        rates[muscle] = _uniform_rate(pair[:n, 0], path, header[t_col] or str(t_col))
        scale = _unit_scale(context[j], header[j], label_units)
        signals[muscle] = pair[:n, 1] * (1.0 if scale is None else scale)
        used[muscle] = header[j] or f"column {j}"
    fs_values = sorted(set(rates.values()))
    if len(fs_values) > 1 and (fs_values[-1] - fs_values[0]) > 1e-3 * fs_values[0]:
        detail = ", ".join(f"{m.upper()} {fs:.6g} Hz" for m, fs in rates.items())
        raise EMGInputError(path, f"mismatched sampling rates inside the file ({detail})")
    fs = float(np.mean(list(rates.values())))
    capture = EMGCapture(str(path), fs, signals, used)
    if capture.duration_s < min_duration_s:
        why = " (the EMG average settles after about 20 s)" if min_duration_s >= 20 else ""
        raise EMGInputError(
            path,
            f"capture lasts {capture.duration_s:.2f} s; at least {min_duration_s:g} s is "
            f"needed{why}",
        )
    return capture


# --- processing ---------------------------------------------------------------------------------
def _band_sos(fs: float, settings: EMGSettings, path: str):
    low, high = settings.band_hz
    high = min(high, 0.45 * fs)
    if not high > 1.5 * low:
        raise EMGInputError(
            path,
            f"sampling rate {fs:.6g} Hz is too low for the {low:g}–{settings.band_hz[1]:g} "
            "Hz EMG band-pass",
        )
    return signal.butter(settings.band_order, [low, high], btype="bandpass", fs=fs, output="sos")


def envelope(signal_v, sampling_rate_hz: float, settings: EMGSettings = EMGSettings(), path=""):
    """Linear envelope (V): DC removed, band-passed, rectified, low-passed; all zero-phase.

    **Arguments:** `signal_v` raw samples (V); `sampling_rate_hz`; `settings`; `path` only names
    the file in errors. **Returns:** an array like `signal_v`.
    """
    x = np.asarray(signal_v, dtype=float)
    x = x - x.mean()
    x = signal.sosfiltfilt(_band_sos(sampling_rate_hz, settings, path), x)
    low = signal.butter(
        settings.envelope_order,
        settings.envelope_cutoff_hz,
        btype="lowpass",
        fs=sampling_rate_hz,
        output="sos",
    )
    return signal.sosfiltfilt(low, np.abs(x))


def mvc_value(env_v, sampling_rate_hz: float, window_s: float = 0.5) -> float:
    """The MVC value (V): peak of the `window_s` centred moving average of an envelope."""
    env_v = np.asarray(env_v, dtype=float)
    width = max(1, round(window_s * sampling_rate_hz))
    if len(env_v) < width:
        raise ValueError(f"envelope shorter than the {window_s:g} s MVC window")
    csum = np.concatenate(([0.0], np.cumsum(env_v)))
    return float(np.max((csum[width:] - csum[:-width]) / width))


def normalised_rms(capture: EMGCapture, mvc_v: Mapping[str, float], settings=EMGSettings()):
    """RMS over the capture of each muscle's envelope divided by its MVC value (fraction)."""
    out = {}
    for muscle, x in capture.signals_v.items():
        env = envelope(x, capture.sampling_rate_hz, settings, capture.path) / mvc_v[muscle]
        out[muscle] = float(np.sqrt(np.mean(env**2)))
    return out


def combined_activity(rms: Mapping[str, float]) -> float:
    """The paper's combined representation: mean of the RF and BF normalised RMS."""
    return 0.5 * (rms["rf"] + rms["bf"])


def percent_difference(assisted: float, non_assisted: float) -> float:
    """Eq. 5 as a fraction: (AP − NA)/NA (−0.25 = 25 % less activity than the baseline)."""
    return (assisted - non_assisted) / non_assisted


# --- session manifest ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Trial:
    """One profile at one frequency, applied once per file (the paper: twice)."""

    profile: str
    freq_factor: float
    files: tuple[Path, ...]
    bridge_logs: tuple[Path, ...] | None = None  # one per file: the bridge's log of that repeat


@dataclasses.dataclass(frozen=True)
class SessionManifest:
    """A parsed session manifest; every path is resolved against the manifest's folder."""

    path: Path
    subject: str
    mvc: Mapping[str, Path]
    baselines: Mapping[str, Mapping[float, Path]]
    trials: tuple[Trial, ...]
    simulation: Path | None = None
    synthetic: bool = False
    columns: Mapping | None = None
    baseline_logs: Mapping[str, Mapping[float, Path]] = dataclasses.field(default_factory=dict)


def freq_key(freq_factor: float) -> float:
    """The frequency factor as a dictionary key (0.8 and "0.80" are the same frequency)."""
    return round(float(freq_factor), 6)


def load_manifest(path) -> SessionManifest:
    """Read a session manifest (JSON, paths relative to it; see `sweeps/hardware_compare.py`).

    **Raises:** `EMGInputError` naming the manifest and the offending field. Only the manifest
    is checked here; the captures are read by `analyse_session`.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise EMGInputError(path, "manifest not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise EMGInputError(path, f"cannot read the manifest: {exc}") from None
    except json.JSONDecodeError as exc:
        raise EMGInputError(path, f"not JSON: {exc.msg} at line {exc.lineno}") from None

    def bad(field, message):
        return EMGInputError(path, f"{field}: {message}")

    if not isinstance(doc, dict):
        raise bad("(top level)", "a manifest must be a JSON object")
    unknown = set(doc) - MANIFEST_KEYS
    if unknown:
        raise bad(min(unknown), f"unknown key (expected {', '.join(sorted(MANIFEST_KEYS))})")
    root = path.parent

    def file_of(field, value):
        if not isinstance(value, str) or not value:
            raise bad(field, "expected a file name (relative to the manifest)")
        return root / value

    for key in ("mvc", "baselines", "trials"):
        if key not in doc:
            raise bad(key, "missing")
    mvc = doc["mvc"]
    if not isinstance(mvc, dict):
        raise bad("mvc", 'expected {"rf": FILE, "bf": FILE}')
    for muscle in MUSCLES:
        if muscle not in mvc:
            raise bad(f"mvc.{muscle}", "missing")
    mvc_files = {m: file_of(f"mvc.{m}", mvc[m]) for m in MUSCLES}

    baselines = doc["baselines"]
    if not isinstance(baselines, dict):
        raise bad("baselines", 'expected {"NE": {"0.8": FILE, ...}, "ZA": {...}}')
    base_files = {}
    for cond in BASELINES:
        entries = baselines.get(cond)
        if not isinstance(entries, dict) or not entries:
            raise bad(f"baselines.{cond}", 'expected {"0.8": FILE, ...}')
        base_files[cond] = {}
        for k, name in entries.items():
            try:
                kf = float(k)
            except ValueError:
                raise bad(f"baselines.{cond}.{k}", "the key must be a frequency factor") from None
            if not (math.isfinite(kf) and kf > 0):
                raise bad(f"baselines.{cond}.{k}", "the frequency factor must be positive")
            base_files[cond][freq_key(kf)] = file_of(f"baselines.{cond}.{k}", name)

    trials_doc = doc["trials"]
    if not isinstance(trials_doc, list) or not trials_doc:
        raise bad("trials", "expected a non-empty list")
    trials, seen = [], set()
    for i, t in enumerate(trials_doc):
        field = f"trials[{i}]"
        if not isinstance(t, dict):
            raise bad(field, 'expected {"profile", "freq_factor", "files"}')
        name = t.get("profile")
        if name not in paper.PROFILES:
            raise bad(f"{field}.profile", f"{name!r} is not one of {', '.join(paper.PROFILES)}")
        k = t.get("freq_factor")
        if isinstance(k, bool) or not isinstance(k, (int, float)) or not k > 0:
            raise bad(f"{field}.freq_factor", "expected a positive number (0.8 = 80 % NF)")
        files = t.get("files")
        if not isinstance(files, list) or not files:
            raise bad(f"{field}.files", "expected a non-empty list of files (one per repeat)")
        for cond in BASELINES:
            if freq_key(k) not in base_files[cond]:
                raise bad(f"{field}.freq_factor", f"no {cond} baseline at {k:g}")
        if (name, freq_key(k)) in seen:
            raise bad(field, f"{name} at {k:g} appears twice (list its repeats in one trial)")
        seen.add((name, freq_key(k)))
        logs = t.get("bridge_logs")
        if logs is not None and (not isinstance(logs, list) or len(logs) != len(files)):
            raise bad(f"{field}.bridge_logs", "expected one bridge log per file, in its order")
        trials.append(
            Trial(
                name,
                freq_key(k),
                tuple(file_of(f"{field}.files[{j}]", f) for j, f in enumerate(files)),
                None
                if logs is None
                else tuple(file_of(f"{field}.bridge_logs[{j}]", f) for j, f in enumerate(logs)),
            )
        )
    # The published schema is the whole contract; the checks above come first for their
    # clearer words on the common mistakes.
    try:
        validate_against(load_manifest_schema(), doc)
    except BadInputError as exc:
        raise bad(exc.field, exc.message) from None
    baseline_logs = {}
    for cond, entries in (doc.get("baseline_logs") or {}).items():
        baseline_logs[cond] = {
            freq_key(float(k)): file_of(f"baseline_logs.{cond}.{k}", f) for k, f in entries.items()
        }

    simulation = doc.get("simulation")
    if simulation is not None:
        simulation = file_of("simulation", simulation)
    synthetic = doc.get("synthetic", False)
    if not isinstance(synthetic, bool):
        raise bad("synthetic", "expected true or false")
    columns = doc.get("columns")
    if columns is not None and not isinstance(columns, dict):
        raise bad("columns", 'expected {"time": LABEL, "rf": LABEL, "bf": LABEL}')
    subject = doc.get("subject", "")
    return SessionManifest(
        path=path,
        subject=str(subject),
        mvc=mvc_files,
        baselines=base_files,
        trials=tuple(trials),
        simulation=simulation,
        synthetic=synthetic,
        columns=columns,
        baseline_logs=baseline_logs,
    )


@functools.cache
def load_manifest_schema() -> dict:
    """The session manifest's JSON Schema (`jaxswing.session/1`), shipped beside this module."""
    return json.loads(MANIFEST_SCHEMA_PATH.read_text(encoding="utf-8"))


def captures_of(manifest: SessionManifest) -> list[Path]:
    """Every EMG capture the manifest names, in the order a session takes them: the MVCs, the
    baselines (NE, ZA) at the trials' frequencies, then each trial's repeats."""
    needed = {t.freq_factor for t in manifest.trials}
    paths = [manifest.mvc[m] for m in MUSCLES]
    for cond in BASELINES:
        paths += [f for k, f in sorted(manifest.baselines[cond].items()) if k in needed]
    for trial in manifest.trials:
        paths += list(trial.files)
    return paths


def check_captures_exist(manifest: SessionManifest) -> None:
    """Refuse a session whose captures are not all saved yet, naming the first missing one
    (with how many more are missing), before any file is read."""
    missing = [p for p in captures_of(manifest) if not p.is_file()]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise EMGInputError(
            missing[0],
            f"EMG capture not found{more}: save each capture under the name the manifest "
            f"{manifest.path.name} gives it",
        )


# --- a whole session ----------------------------------------------------------------------------
class _RateCheck:
    """Every capture of a session must share the first one's sampling rate."""

    def __init__(self, tolerance: float):
        self.tolerance = tolerance
        self.reference: tuple[str, float] | None = None

    def __call__(self, capture: EMGCapture) -> None:
        if self.reference is None:
            self.reference = (capture.path, capture.sampling_rate_hz)
            return
        ref_path, ref_fs = self.reference
        fs = capture.sampling_rate_hz
        if abs(fs - ref_fs) > self.tolerance * ref_fs:
            raise EMGInputError(
                capture.path,
                f"mismatched sampling rate: {fs:.6g} Hz, but {ref_path} has "
                f"{ref_fs:.6g} Hz (every capture of a session must share one rate)",
            )


def _rel(path: Path, root: Path) -> str:
    try:
        return str(path.relative_to(root))
    except ValueError:
        return str(path)


def analyse_session(manifest: SessionManifest, settings: EMGSettings = EMGSettings()) -> dict:
    """Eq. 5 for every trial of a session: the content of `hardware.json` (fractions).

    **Returns:** a dict with `schema` (`jaxswing.hardware/1`), `subject`, `synthetic`,
    `sampling_rate_hz`, `settings`, `mvc` (muscle → file, value in V), `baselines` (condition →
    frequency → file, per-muscle normalised RMS and combined activity) and `results`: one entry
    per trial, `{"profile", "freq_factor", "vs_no_exo", "vs_unpowered", "repeat_spread",
    "repeats", "combined"}`, where `vs_no_exo`/`vs_unpowered` are eq. 5 on the mean of the
    repeats' combined activity against NE/ZA at the same frequency, `repeat_spread` is
    `{"vs_no_exo", "vs_unpowered"}` = max − min of the per-repeat eq. 5 values, and `repeats`
    lists each repeat's file, RMS and eq. 5 values.

    **Raises:** `EMGInputError` naming the first file that is missing, unreadable, too short,
    lacking a muscle, or at another sampling rate.
    """
    root = manifest.path.parent
    check_rate = _RateCheck(settings.rate_tolerance)

    def load(path, muscles, min_s):
        capture = load_capture(path, muscles, manifest.columns, min_s)
        check_rate(capture)
        return capture

    mvc = {}
    for muscle in MUSCLES:
        capture = load(manifest.mvc[muscle], (muscle,), settings.min_mvc_capture_s)
        env = envelope(capture.signals_v[muscle], capture.sampling_rate_hz, settings, capture.path)
        value = mvc_value(env, capture.sampling_rate_hz, settings.mvc_window_s)
        if not value > 0:
            raise EMGInputError(capture.path, f"{muscle.upper()} MVC envelope is zero")
        mvc[muscle] = {"file": _rel(manifest.mvc[muscle], root), "value_v": value}
    mvc_v = {m: mvc[m]["value_v"] for m in MUSCLES}

    def activity(path):
        rms = normalised_rms(load(path, MUSCLES, settings.min_capture_s), mvc_v, settings)
        for muscle, value in rms.items():
            if not (math.isfinite(value) and value > 0):
                raise EMGInputError(path, f"no {muscle.upper()} activity (the signal is flat)")
        return {
            "file": _rel(path, root),
            "rms_rf": rms["rf"],
            "rms_bf": rms["bf"],
            "combined": combined_activity(rms),
        }

    needed = {t.freq_factor for t in manifest.trials}
    baselines = {
        cond: {k: activity(f) for k, f in sorted(files.items()) if k in needed}
        for cond, files in manifest.baselines.items()
    }

    results = []
    for trial in manifest.trials:
        ne = baselines["NE"][trial.freq_factor]["combined"]
        za = baselines["ZA"][trial.freq_factor]["combined"]
        repeats = []
        for f in trial.files:
            r = activity(f)
            r["vs_no_exo"] = percent_difference(r["combined"], ne)
            r["vs_unpowered"] = percent_difference(r["combined"], za)
            repeats.append(r)
        mean = float(np.mean([r["combined"] for r in repeats]))
        results.append(
            {
                "profile": trial.profile,
                "freq_factor": trial.freq_factor,
                "vs_no_exo": percent_difference(mean, ne),
                "vs_unpowered": percent_difference(mean, za),
                "repeat_spread": {
                    key: float(np.ptp([r[key] for r in repeats]))
                    for key in ("vs_no_exo", "vs_unpowered")
                },
                "combined": mean,
                "repeats": repeats,
            }
        )
    return {
        "schema": HARDWARE_SCHEMA,
        "subject": manifest.subject,
        "synthetic": manifest.synthetic,
        "sampling_rate_hz": check_rate.reference[1],
        "settings": settings.as_dict(),
        "mvc": mvc,
        "baselines": {c: {str(k): v for k, v in b.items()} for c, b in baselines.items()},
        "results": results,
    }


# --- tables ------------------------------------------------------------------------------------
def result_cells(results: Sequence[Mapping], key: str) -> dict[tuple[str, float], float]:
    """(profile, frequency factor) → `key` (`"vs_no_exo"`, `"vs_unpowered"`) from `results`."""
    return {(r["profile"], freq_key(r["freq_factor"])): float(r[key]) for r in results}


def simulation_cells(summary: Mapping | None) -> dict[tuple[str, float], float]:
    """(profile, frequency factor) → simulated `pr` (fraction) from a summary's `profiles`.

    Entries without a number in `pr` are skipped; repeated entries are averaged. No summary
    or no `profiles` gives an empty dict (the Simulation rows then say n/a).
    """
    if not summary or not isinstance(summary.get("profiles"), list):
        return {}
    values: dict[tuple[str, float], list[float]] = {}
    for entry in summary["profiles"]:
        if not isinstance(entry, Mapping):
            continue
        pr, name, k = entry.get("pr"), entry.get("name"), entry.get("freq_factor")
        number = isinstance(pr, (int, float)) and not isinstance(pr, bool) and math.isfinite(pr)
        if number and isinstance(name, str) and isinstance(k, (int, float)):
            values.setdefault((name, freq_key(k)), []).append(float(pr))
    return {cell: float(np.mean(v)) for cell, v in values.items()}


def group_means(cells: Mapping[tuple[str, float], float], groups: Mapping) -> dict[str, dict]:
    """Mean of the cells in each group (Tables 4–6): group → `{"value", "n_cells", "of"}`.

    `value` is None when no cell of the group is present.
    """
    out = {}
    for group, members in groups.items():
        present = [cells[(p, freq_key(k))] for p, k in members if (p, freq_key(k)) in cells]
        out[group] = {
            "value": float(np.mean(present)) if present else None,
            "n_cells": len(present),
            "of": len(members),
        }
    return out
