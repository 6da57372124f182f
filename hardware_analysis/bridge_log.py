"""Analysis of a `hardware_bridge` cycle log: torque vs angle in FORWARD, state, timing, faults.

    python -m hardware_analysis.bridge_log LOG.csv [--profile PROFILE.json] [--out DIR] [--rate HZ]
        [--clamp NM] [--max-torque-rate NM_S]

writes `DIR/<log name>.summary.json` and `DIR/<log name>.png` and prints the summary. The log is
the CSV `hardware_bridge run … --log LOG.csv` writes (header
`t_s,angle_deg,velocity_deg_s,state,torque_cmd_nm,torque_meas_nm,fault`, then the columns later
bridge versions append, one row per cycle; see `hardware_bridge.log`). Appended columns are read
as numbers into `BridgeLog.extra` (NaN where a cycle leaves one empty), so a log of any bridge
version since the first loads. Exit status 2 with one line naming the file for a missing or
malformed log or profile.

**Timing.** `t_s` is each cycle's start, measured from the loop's start. The loop's ticks are
due every 1/rate s (`--rate`, default: the log's median period, rounded to 0.1 Hz). The summary
replays the loop's own bookkeeping (`hardware_bridge.loop`): a cycle starting more than half a
period after its tick is an *overrun*; when a cycle is a whole period late the missed ticks are
skipped and counted. It also gives the period's median, percentiles and maximum, and the
jitter = standard deviation of the period.

**Torque vs profile.** In FORWARD the bridge commands the profile's torque at the logged angle,
clamped to ±`clamp` (default the profile's `limits.max_torque_nm`; pass `--clamp` when the run
used a lower `--max-torque` or a motor with a smaller range) and rate limited to
`max_torque_rate` (default 250 N·m/s, the bridge's default). Rows where the command moved by
the full rate-limit step are *ramping* and are left out of the command check; the rest must
equal the clamped profile to the log's rounding. The measured torque (the motor's reply) is
compared with the profile too; it lags the command by a cycle or two and is quantised by the
motor's 12-bit torque field, so its error is reported, not required to vanish; the lag that
best aligns measured with commanded torque is reported in cycles.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import itertools
import json
import math
import sys
from pathlib import Path

import numpy as np

from hardware_bridge.errors import BadInputError
from hardware_bridge.log import LEGACY_HEADER
from hardware_bridge.profile import Profile, evaluate_profile, load_profile, validate_profile

STATES = ("FORWARD", "BACKWARD")
DEFAULT_MAX_TORQUE_RATE_NM_S = 250.0
CMD_TOLERANCE_NM = 1e-4  # the log prints the command to 1e-6 N·m and the angle to 1e-6 deg
# The first bridge's columns: every log starts with them, later versions append their own.
BASE_COLUMNS = tuple(LEGACY_HEADER.split(","))


class BridgeLogError(ValueError):
    """A log the analysis refuses; the message is one line starting with the file."""

    def __init__(self, path, message: str):
        self.path = str(path)
        self.message = " ".join(str(message).split())
        super().__init__(f"{self.path}: {self.message}")


@dataclasses.dataclass(frozen=True)
class BridgeLog:
    """A loaded log, one array entry per cycle; missing angle / measured torque are NaN."""

    path: str
    t_s: np.ndarray
    angle_deg: np.ndarray
    velocity_deg_s: np.ndarray
    state: np.ndarray  # "FORWARD" / "BACKWARD"
    torque_cmd_nm: np.ndarray
    torque_meas_nm: np.ndarray
    fault: tuple[str, ...]
    truncated_last_row: bool = False
    extra: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    """The columns appended after the first seven (`temperature_c`, `reply_age_ms`, …)."""
    sidecar: dict | None = None
    """The run's `<log>.json` (`hardware_bridge.run/1`: options, limits, motor config), if any."""

    def assistance(self) -> np.ndarray:
        """The fraction of the profile's torque the bridge asked for in each cycle: zero
        through the start-up checks and in a transparent run, then a linear ramp to one
        (`hardware_bridge.loop.LoopConfig.assistance`). A log without its sidecar (an early
        bridge's) had neither: all ones."""
        if self.sidecar is None:
            return np.ones_like(self.t_s)
        options = self.sidecar.get("options", {})
        if options.get("transparent"):
            return np.zeros_like(self.t_s)
        startup = self.sidecar.get("motor_config", {}).get("content", {}).get("startup", {})
        begin = float(startup.get("check_s", 0.0))
        ramp_s = float(options.get("ramp_s") or 0.0)
        after = np.maximum(self.t_s - begin, 0.0)
        fraction = np.ones_like(self.t_s) if ramp_s <= 0 else np.minimum(1.0, after / ramp_s)
        return np.where(self.t_s < begin, 0.0, fraction)

    @property
    def forward(self) -> np.ndarray:
        return self.state == "FORWARD"


def load_log(path) -> BridgeLog:
    """Read a bridge CSV log. A half-written last row (a crash mid-write) is dropped and noted.

    **Raises:** `BridgeLogError` for a missing file, another header, or a malformed row.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise BridgeLogError(path, "log not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise BridgeLogError(path, f"cannot read the log: {exc}") from None
    lines = text.splitlines()
    header = tuple(lines[0].strip().split(",")) if lines else ()
    if header[: len(BASE_COLUMNS)] != BASE_COLUMNS or len(set(header)) != len(header):
        raise BridgeLogError(
            path, f"not a hardware_bridge log (the first line must start with {LEGACY_HEADER})"
        )
    appended = header[len(BASE_COLUMNS) :]
    rows = list(csv.reader(lines[1:]))
    truncated = False
    columns = {name: [] for name in header}
    for i, row in enumerate(rows):
        try:
            if len(row) != len(header):
                raise ValueError(f"{len(row)} fields, expected {len(header)}")
            values = dict(zip(header, row, strict=True))
            if values["state"] not in STATES:
                raise ValueError(f"unknown state {values['state']!r}")
            parsed = {
                "t_s": float(values["t_s"]),
                "angle_deg": float(values["angle_deg"]) if values["angle_deg"] else math.nan,
                "velocity_deg_s": float(values["velocity_deg_s"]),
                "state": values["state"],
                "torque_cmd_nm": float(values["torque_cmd_nm"]),
                "torque_meas_nm": (
                    float(values["torque_meas_nm"]) if values["torque_meas_nm"] else math.nan
                ),
                "fault": values["fault"],
                **{name: _number(values[name], name) for name in appended},
            }
        except ValueError as exc:
            if i == len(rows) - 1 and i > 0:  # the row being written when the process died
                truncated = True
                break
            raise BridgeLogError(path, f"row {i + 2}: {exc}") from None
        for name, value in parsed.items():
            columns[name].append(value)
    if not columns["t_s"]:
        raise BridgeLogError(path, "the log has no cycles")
    floats = {
        name: np.asarray(columns[name], dtype=float)
        for name in ("t_s", "angle_deg", "velocity_deg_s", "torque_cmd_nm", "torque_meas_nm")
    }
    return BridgeLog(
        path=str(path),
        state=np.asarray(columns["state"]),
        fault=tuple(columns["fault"]),
        truncated_last_row=truncated,
        extra={name: np.asarray(columns[name], dtype=float) for name in appended},
        sidecar=_sidecar(path),
        **floats,
    )


def _sidecar(log_path: Path) -> dict | None:
    path = log_path.with_name(log_path.name + ".json")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise BridgeLogError(path, f"cannot read the run's sidecar: {exc}") from None
    if not isinstance(doc, dict) or not str(doc.get("schema", "")).startswith(
        "hardware_bridge.run/"
    ):
        raise BridgeLogError(
            path, "not a hardware_bridge run sidecar (schema hardware_bridge.run/1)"
        )
    return doc


def _number(field: str, name: str) -> float:
    if not field.strip():
        return math.nan
    try:
        return float(field)
    except ValueError:
        raise ValueError(f"{name}: {field!r} is not a number") from None


def cycle_timing(log: BridgeLog, rate_hz: float | None = None, overrun_fraction: float = 0.5):
    """Cycle timing: nominal rate, period statistics (ms), jitter, overruns, missed ticks.

    **Arguments:** `log`; `rate_hz` the loop's nominal rate (None: from the median period);
    `overrun_fraction` as `hardware_bridge.loop.LoopSettings` (0.5). **Returns:** a dict; the
    period fields are None for a one-row log.
    """
    t = log.t_s
    periods = np.diff(t)
    if rate_hz is None:
        rate_hz = round(1.0 / float(np.median(periods)), 1) if len(periods) else math.nan
    period = 1.0 / rate_hz
    # Replay the loop's bookkeeping (hardware_bridge.loop.run_loop) on the logged start times.
    deadline, overruns, missed = 0.0, 0, 0
    lateness = np.empty(len(t))
    for i, now in enumerate(t):
        late = now - deadline
        if late >= period:
            skipped = int(late // period)
            missed += skipped
            deadline += skipped * period
        overruns += late > overrun_fraction * period
        lateness[i] = late
        deadline += period

    def ms(values, q=None):
        if len(values) == 0:
            return None
        return float(1e3 * (np.percentile(values, q) if q is not None else values))

    return {
        "nominal_rate_hz": rate_hz,
        "nominal_period_ms": 1e3 * period,
        "cycles": len(t),
        "duration_s": float(t[-1] - t[0]) if len(t) > 1 else 0.0,
        "achieved_rate_hz": float(len(periods) / (t[-1] - t[0])) if len(t) > 1 else None,
        "period_ms": {
            "median": ms(periods, 50),
            "p1": ms(periods, 1),
            "p99": ms(periods, 99),
            "min": ms(periods, 0),
            "max": ms(periods, 100),
        },
        "jitter_ms": float(1e3 * np.std(periods)) if len(periods) else None,
        "lateness_ms": {
            "median": ms(lateness, 50),
            "p99": ms(lateness, 99),
            "max": ms(lateness, 100),
        },
        "overruns": int(overruns),
        "missed_ticks": int(missed),
        "on_time_fraction": 1.0 - overruns / len(t),
    }


def fault_summary(log: BridgeLog) -> dict:
    """Faults (rows with a non-empty `fault`, `kind: detail`) and rows without a motor reply."""
    rows = [(i, f) for i, f in enumerate(log.fault) if f]
    kinds: dict[str, int] = {}
    for _, text in rows:
        kind = text.split(":", 1)[0].strip()
        kinds[kind] = kinds.get(kind, 0) + 1
    first = None
    if rows:
        i, text = rows[0]
        kind, _, detail = text.partition(":")
        first = {"t_s": float(log.t_s[i]), "kind": kind.strip(), "detail": detail.strip()}
    return {
        "fault_rows": len(rows),
        "kinds": kinds,
        "first": first,
        "rows_without_angle": int(np.isnan(log.angle_deg).sum()),
        "rows_without_reply": int(np.isnan(log.torque_meas_nm).sum()),
        "truncated_last_row": log.truncated_last_row,
    }


def profile_torque(profile: Profile, angle_deg, clamp_nm: float | None = None):
    """The torque the bridge asks for in FORWARD: the profile clamped to ±`clamp_nm`."""
    clamp = profile.max_torque_nm if clamp_nm is None else clamp_nm
    return np.clip(evaluate_profile(profile, angle_deg), -clamp, clamp)


def forward_torque_check(
    log: BridgeLog,
    profile: Profile,
    rate_hz: float,
    clamp_nm: float | None = None,
    max_torque_rate_nm_s: float = DEFAULT_MAX_TORQUE_RATE_NM_S,
) -> dict:
    """Commanded and measured torque in FORWARD against the profile's curve (N·m), scaled by
    the fraction of it the bridge asked for ([`BridgeLog.assistance`][]: zero in the start-up
    checks, then the ramp-in).

    **Returns:** a dict with the counts of FORWARD rows, ramping (rate-limited) rows and compared
    rows; for the command the fraction of compared rows within 1e-4 N·m and the largest and RMS
    error; for the measured torque the median, 95th-percentile and RMS error, and the lag (cycles)
    that best aligns measured with commanded torque over the whole log.
    """
    fwd = log.forward & np.isfinite(log.angle_deg) & np.array([not f for f in log.fault])
    expected = profile_torque(profile, np.nan_to_num(log.angle_deg), clamp_nm) * log.assistance()
    step = max_torque_rate_nm_s / rate_hz
    previous = np.concatenate(([0.0], log.torque_cmd_nm[:-1]))
    ramping = np.abs(log.torque_cmd_nm - previous) >= step * (1 - 1e-6)
    compared = fwd & ~ramping
    cmd_error = (log.torque_cmd_nm - expected)[compared]
    meas_ok = fwd & np.isfinite(log.torque_meas_nm)
    meas_error = (log.torque_meas_nm - expected)[meas_ok]

    lag, best = None, math.inf
    cmd, meas = log.torque_cmd_nm, log.torque_meas_nm
    for k in range(11):
        a, b = cmd[: len(cmd) - k], meas[k:]
        ok = np.isfinite(b)
        if ok.sum() > 10:
            err = float(np.sqrt(np.mean((b[ok] - a[ok]) ** 2)))
            if err < best:
                lag, best = k, err

    def stat(values, fn):
        return float(fn(values)) if len(values) else None

    return {
        "profile": profile.name,
        "clamp_nm": profile.max_torque_nm if clamp_nm is None else clamp_nm,
        "max_torque_rate_nm_s": max_torque_rate_nm_s,
        "forward_rows": int(fwd.sum()),
        "ramping_rows": int((fwd & ramping).sum()),
        "compared_rows": int(compared.sum()),
        "cmd_match_fraction": stat(cmd_error, lambda e: np.mean(np.abs(e) <= CMD_TOLERANCE_NM)),
        "cmd_max_abs_error_nm": stat(cmd_error, lambda e: np.max(np.abs(e))),
        "cmd_rms_error_nm": stat(cmd_error, lambda e: np.sqrt(np.mean(e**2))),
        "meas_median_abs_error_nm": stat(meas_error, lambda e: np.median(np.abs(e))),
        "meas_p95_abs_error_nm": stat(meas_error, lambda e: np.percentile(np.abs(e), 95)),
        "meas_rms_error_nm": stat(meas_error, lambda e: np.sqrt(np.mean(e**2))),
        "meas_lag_cycles": lag,
    }


def sidecar_profile(log: BridgeLog) -> Profile:
    """The profile the run played, from the text its sidecar keeps (not a file that may have
    changed since). **Raises:** `BridgeLogError` when the log has no sidecar."""
    if log.sidecar is None:
        raise BridgeLogError(
            log.path, "no sidecar (<log>.json): which profile it played is unknown"
        )
    content = log.sidecar.get("profile", {}).get("content")
    try:
        doc = json.loads(content)
    except (TypeError, ValueError):
        raise BridgeLogError(f"{log.path}.json", "the sidecar holds no readable profile") from None
    return validate_profile(doc, source=f"{log.path}.json")


def _run_settings(log: BridgeLog) -> tuple[float | None, float | None, float]:
    """(rate Hz, torque clamp N·m, rate limit N·m/s) the run enforced, from its sidecar."""
    safety = (log.sidecar or {}).get("limits", {}).get("safety", {})
    rate = (log.sidecar or {}).get("options", {}).get("rate")
    return (
        None if rate is None else float(rate),
        safety.get("max_torque_nm"),
        float(safety.get("max_torque_rate_nm_s", DEFAULT_MAX_TORQUE_RATE_NM_S)),
    )


def swing_cycles(log: BridgeLog) -> dict:
    """The swings the state machine saw: each cycle runs from one FORWARD onset to the next.

    **Returns:** `cycles` (complete swing cycles), `forward_share` (time in FORWARD over the
    cycle's length: `mean`, `min`, `max`; a free pendulum at its own rhythm spends half of each
    cycle going forward), `period_s` (median cycle length) and `half_period_s` (half of it: the
    time from one reversal to the next, what the metronome beats).
    """
    forward = log.forward.astype(int)
    onsets = np.flatnonzero(np.diff(forward) == 1) + 1
    if len(onsets) < 2:
        return {"cycles": 0, "forward_share": None, "period_s": None, "half_period_s": None}
    t = log.t_s
    dt = np.diff(t, append=t[-1])
    shares, periods = [], []
    for a, b in itertools.pairwise(onsets):
        length = t[b] - t[a]
        periods.append(length)
        shares.append(float(np.sum(dt[a:b] * forward[a:b]) / length))
    period = float(np.median(periods))
    return {
        "cycles": len(periods),
        "forward_share": {
            "mean": float(np.mean(shares)),
            "min": float(np.min(shares)),
            "max": float(np.max(shares)),
        },
        "period_s": period,
        "half_period_s": period / 2,
    }


def delivery(log: BridgeLog, profile: Profile | None = None) -> dict:
    """Did the rig deliver the design? One trial's log against the profile it played.

    **Returns:** `on_time_fraction` (cycles that started within half a period of their tick),
    `torque` ([`forward_torque_check`][] with the run's clamp and rate limit, plus
    `delivered_fraction`: the least-squares gain of the measured torque on the profile's over
    FORWARD, along the measured angle and scaled by the start-up window and ramp, 1 when the
    design is delivered; None when the profile asks for nothing, as in a transparent run), `commanded_max_abs_nm` (the largest
    command: zero throughout a transparent run), `swings` ([`swing_cycles`][]) and `metronome`
    (`beat_period_s` from the log's `beat` column, or 1/`frequency_hz` for a log without one,
    and `period_ratio` = measured reversal interval / beat period: 1 when the subject swung to
    the beat).
    """
    profile = sidecar_profile(log) if profile is None else profile
    rate, clamp, max_rate = _run_settings(log)
    timing = cycle_timing(log, rate)
    torque = forward_torque_check(log, profile, timing["nominal_rate_hz"], clamp, max_rate)
    fwd = log.forward & np.isfinite(log.angle_deg) & np.isfinite(log.torque_meas_nm)
    expected = profile_torque(profile, np.nan_to_num(log.angle_deg), clamp) * log.assistance()
    # Least-squares gain of measured on designed torque: 1 when the rig delivers the design; a
    # ratio of integrals would be ill-conditioned for a profile that changes sign mid-swing.
    wanted = expected[fwd]
    power = float(np.sum(wanted**2))
    gain = float(np.sum(log.torque_meas_nm[fwd] * wanted)) / power if power > 1e-12 else None
    torque["delivered_fraction"] = gain
    swings = swing_cycles(log)
    beat = log.extra.get("beat")
    beat_period = 1.0 / profile.frequency_hz
    source = "frequency_hz"
    if beat is not None and np.nansum(beat) >= 2:
        beat_period = float(np.median(np.diff(log.t_s[beat == 1])))
        source = "beat column"
    half = swings["half_period_s"]
    return {
        "log": log.path,
        "profile": profile.name,
        "frequency_hz": profile.frequency_hz,
        "transparent": bool((log.sidecar or {}).get("options", {}).get("transparent")),
        "on_time_fraction": timing["on_time_fraction"],
        "cycles": timing["cycles"],
        "faults": fault_summary(log)["kinds"],
        "commanded_max_abs_nm": float(np.max(np.abs(log.torque_cmd_nm))),
        "torque": torque,
        "swings": swings,
        "metronome": {
            "beat_period_s": beat_period,
            "from": source,
            "period_ratio": None if half is None else half / beat_period,
        },
    }


def plot_log(log: BridgeLog, profile: Profile | None, path, clamp_nm: float | None = None):
    """Torque vs angle in FORWARD (commanded, measured, the profile's curve) and, over time,
    the state with the angle, and both torques; faults are marked in red."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(12, 6))
    grid = fig.add_gridspec(2, 2, width_ratios=(1, 1.4))
    ax_curve = fig.add_subplot(grid[:, 0])
    ax_state = fig.add_subplot(grid[0, 1])
    ax_torque = fig.add_subplot(grid[1, 1], sharex=ax_state)

    fwd = log.forward & np.isfinite(log.angle_deg)
    if profile is not None:
        lo = min(profile.swing_start_deg, np.nanmin(log.angle_deg[fwd], initial=np.inf))
        hi = max(profile.swing_end_deg, np.nanmax(log.angle_deg[fwd], initial=-np.inf))
        grid_deg = np.linspace(lo, hi, 400)
        ax_curve.plot(
            grid_deg,
            profile_torque(profile, grid_deg, clamp_nm),
            color="k",
            lw=1.5,
            label=f"profile {profile.name} (clamped)",
        )
    ax_curve.scatter(
        log.angle_deg[fwd], log.torque_cmd_nm[fwd], s=6, color="C0", label="commanded (FORWARD)"
    )
    meas = fwd & np.isfinite(log.torque_meas_nm)
    ax_curve.scatter(
        log.angle_deg[meas],
        log.torque_meas_nm[meas],
        s=6,
        marker="x",
        color="C1",
        alpha=0.6,
        label="measured (FORWARD)",
    )
    ax_curve.axhline(0.0, color="0.6", lw=0.8)
    ax_curve.set_xlabel("hip angle (deg, flexion +)")
    ax_curve.set_ylabel("torque (N·m, flexion +)")
    ax_curve.set_title("torque vs angle in FORWARD")
    ax_curve.legend(fontsize=8)
    ax_curve.grid(alpha=0.3)

    ax_state.step(log.t_s, log.forward.astype(float), where="post", color="C2", lw=1)
    ax_state.set_yticks([0, 1], ["BACKWARD", "FORWARD"])
    ax_state.set_ylim(-0.1, 1.1)
    ax_angle = ax_state.twinx()
    ax_angle.plot(log.t_s, log.angle_deg, color="0.4", lw=0.8)
    ax_angle.set_ylabel("angle (deg)")
    ax_state.set_title("state and angle over time")

    ax_torque.plot(log.t_s, log.torque_cmd_nm, lw=0.9, label="commanded")
    ax_torque.plot(log.t_s, log.torque_meas_nm, lw=0.9, label="measured", alpha=0.8)
    ax_torque.set_xlabel("time (s)")
    ax_torque.set_ylabel("torque (N·m)")
    ax_torque.legend(fontsize=8)
    ax_torque.grid(alpha=0.3)
    for i, text in enumerate(log.fault):
        if text:
            for ax in (ax_state, ax_torque):
                ax.axvline(log.t_s[i], color="red", lw=1)
            ax_torque.annotate(text[:60], (log.t_s[i], 0), color="red", fontsize=7)
    fig.suptitle(f"bridge log {Path(log.path).name}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def analyse(
    log_path,
    profile_path=None,
    out_dir=None,
    rate_hz: float | None = None,
    clamp_nm: float | None = None,
    max_torque_rate_nm_s: float = DEFAULT_MAX_TORQUE_RATE_NM_S,
) -> dict:
    """Load a log (and a profile), summarise it, and with `out_dir` write the summary JSON and the
    figure there. **Returns:** `{"log", "timing", "faults", "torque"}` (`torque` None without a
    profile). **Raises:** `BridgeLogError` or the bridge's `BadInputError` for the profile."""
    log = load_log(log_path)
    profile = None if profile_path is None else load_profile(profile_path)
    timing = cycle_timing(log, rate_hz)
    summary = {
        "log": str(log_path),
        "timing": timing,
        "faults": fault_summary(log),
        "torque": None
        if profile is None
        else forward_torque_check(
            log, profile, timing["nominal_rate_hz"], clamp_nm, max_torque_rate_nm_s
        ),
    }
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        stem = Path(log_path).stem
        (out / f"{stem}.summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        plot_log(log, profile, out / f"{stem}.png", clamp_nm)
        summary["files"] = [f"{stem}.summary.json", f"{stem}.png"]
    return summary


def _describe(summary: dict) -> list[str]:
    t, f, q = summary["timing"], summary["faults"], summary["torque"]
    period = t["period_ms"]
    lines = [
        f"cycles {t['cycles']} over {t['duration_s']:.3f} s at nominal {t['nominal_rate_hz']:g} Hz",
    ]
    if period["median"] is not None:
        lines.append(
            f"period median {period['median']:.3f} ms, p1 {period['p1']:.3f}, p99 "
            f"{period['p99']:.3f}, max {period['max']:.3f}; jitter {t['jitter_ms']:.3f} ms; "
            f"overruns {t['overruns']}, missed ticks {t['missed_ticks']}"
        )
    lines.append(
        "faults: none"
        if f["first"] is None
        else f"faults: {f['fault_rows']} rows, first at {f['first']['t_s']:.3f} s: "
        f"{f['first']['kind']}: {f['first']['detail']}"
    )
    if q is not None and q["compared_rows"]:
        lines.append(
            f"FORWARD torque vs {q['profile']}: command matches on "
            f"{100 * q['cmd_match_fraction']:.1f}% of {q['compared_rows']} rows (max error "
            f"{q['cmd_max_abs_error_nm']:.2e} N*m, {q['ramping_rows']} ramping rows left out); "
            f"measured median error {q['meas_median_abs_error_nm']:.3f} N*m, lag "
            f"{q['meas_lag_cycles']} cycles"
        )
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m hardware_analysis.bridge_log", description=__doc__.splitlines()[0]
    )
    parser.add_argument("log", metavar="LOG.csv")
    parser.add_argument("--profile", metavar="PROFILE.json", help="the profile the run played")
    parser.add_argument("--out", metavar="DIR", help="write the summary JSON and figure here")
    parser.add_argument("--rate", type=float, metavar="HZ", help="the loop's nominal rate")
    parser.add_argument("--clamp", type=float, metavar="NM", help="the run's torque clamp")
    parser.add_argument(
        "--max-torque-rate",
        type=float,
        default=DEFAULT_MAX_TORQUE_RATE_NM_S,
        metavar="NM_S",
        help="the run's torque rate limit (default 250)",
    )
    args = parser.parse_args(argv)
    for name in ("rate", "clamp", "max_torque_rate"):
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and value > 0):
            print(f"bridge_log: error: --{name.replace('_', '-')} must be > 0", file=sys.stderr)
            return 2
    try:
        summary = analyse(
            args.log, args.profile, args.out, args.rate, args.clamp, args.max_torque_rate
        )
    except (BridgeLogError, BadInputError) as exc:
        print(f"bridge_log: error: {exc}", file=sys.stderr)
        return 2
    print("\n".join(_describe(summary)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
