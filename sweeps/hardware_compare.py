"""Hardware side of the comparison: EMG session → eq. 5 → the paper's Tables 2–6 and figures.

    python sweeps/hardware_compare.py MANIFEST.json --out DIR

The manifest (JSON; paths relative to it) names one session's captures:

    {"subject": "S01",
     "mvc": {"rf": "mvc_rf.csv", "bf": "mvc_bf.csv"},
     "baselines": {"NE": {"0.8": "ne_80.csv", ...}, "ZA": {"0.8": "za_80.csv", ...}},
     "trials": [{"profile": "RMS", "freq_factor": 0.8,
                 "files": ["rms_80_1.csv", "rms_80_2.csv"]}, ...],
     "simulation": "results/summary.json",
     "synthetic": false,
     "columns": {"time": "X[s]", "rf": "Sensor 1", "bf": "Sensor 2"}}

A manifest written by `hardware_bridge session` (`"schema": "jaxswing.session/1"`, the
schema `hardware_analysis/session.schema.json`) also has `bridge_logs` per trial (one per
file) and `baseline_logs` (`{"ZA": {"0.8": LOG}}`); every capture must then exist under the
name it gives, or the run exits 2 naming the first one missing.

The RF MVC comes from the `rf` column of its file, the BF MVC from the `bf` column of its own;
`simulation`, `synthetic` and `columns` (an explicit column mapping for every file) are
optional. The processing (filters, MVC, RMS, eq. 5) is `hardware_analysis.emg`'s.

Writes, in DIR:

- `hardware.json`: `{"schema": "jaxswing.hardware/1", "subject", "synthetic", "results":
  [{"profile", "freq_factor", "vs_no_exo", "vs_unpowered", "repeat_spread", ...}], ...}`, all
  fractions (see `hardware_analysis.emg.analyse_session`), plus `tables` (the group means of Tables 4–6).
- `table2.md/.csv` (vs no exoskeleton, NE) and `table3.md/.csv` (vs unpowered, ZA): rows the six
  profiles, columns 80/90/110/120 % NF, percent, each beside the paper's number.
- `table4.md/.csv` (low = 80 + 90 % vs high = 110 + 120 % NF), `table5` (general vs positive
  work), `table6` (pendulum-derived RMS, PKK and their PW twins vs muscle-derived DISMM,
  DISMM-PW): rows Simulation (the summary's `profiles` entries, `pr`), No Device (NE) and
  Unpowered (ZA), each the mean of its group's cells, beside the paper's numbers. Without a
  simulation summary, or one without `profiles`, the Simulation row says n/a.
- `figures/reduction_by_profile.png` (grouped bars: simulated, vs NE and vs ZA per profile and
  frequency, the repeats' range as error bars) and `figures/sim_vs_measured.png` (scatter of
  measured vs simulated, when a simulation is given).

- with bridge logs: `delivery.md/.csv` and `hardware.json`'s `delivery` (per log:
  `bridge_log.delivery`: on-time rate, torque against the profile along the measured angle,
  FORWARD share of each swing, swing period against the beat) and
  `figures/delivery_<profile>_<pct>.png` (commanded and measured torque vs angle, every
  repeat, over the profile's curve).

A synthetic session (`"synthetic": true`, from `sweeps/synthetic_session.py`) is labelled
SYNTHETIC DATA in every md title, every csv's first line (a `#` comment; every csv starts with
one), the json (`"synthetic": true`) and every figure title.

Exit status: 0 done; 2 bad input (one line naming the file: missing or unreadable capture, not
CSV, mismatched sampling rates, a capture under 20 s, a muscle column missing, a bad manifest
or summary).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hardware_analysis import bridge_log, emg, paper
from hardware_bridge.errors import BadInputError

FREQ_LABELS = {k: f"{round(100 * k)}% NF" for k in paper.FREQUENCY_FACTORS}
SYNTHETIC_LABEL = "SYNTHETIC DATA"
CELL_TABLES = {
    "table2": (
        "vs_no_exo",
        paper.TABLE2,
        "Table 2: percent change of normalised EMG vs free swinging without the exoskeleton (NE)",
    ),
    "table3": (
        "vs_unpowered",
        paper.TABLE3,
        "Table 3: percent change of normalised EMG vs swinging in the unpowered exoskeleton (ZA)",
    ),
}
ROW_KEYS = {"No Device": "vs_no_exo", "Unpowered": "vs_unpowered"}


class BadInput(Exception):
    """A user error: reported in one line, exit status 2."""


def _pct(value, digits=2) -> str:
    return "n/a" if value is None else f"{100 * value:.{digits}f}"


def _title(text: str, synthetic: bool) -> str:
    return f"{SYNTHETIC_LABEL} — {text}" if synthetic else text


def load_summary(path: Path | None) -> dict | None:
    """The simulation summary (`jaxswing.summary/1`) or None; refuse unreadable files."""
    if path is None:
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise emg.EMGInputError(path, "simulation summary not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise emg.EMGInputError(path, f"cannot read the simulation summary: {exc}") from None
    except json.JSONDecodeError as exc:
        raise emg.EMGInputError(path, f"simulation summary is not JSON: {exc.msg}") from None
    if not isinstance(doc, dict):
        raise emg.EMGInputError(path, "simulation summary must be a JSON object")
    return doc


# --- tables ------------------------------------------------------------------------------------
def cell_table(hardware: dict, name: str) -> tuple[list[str], list[list[str]], str, str]:
    """(header, rows, md text, csv text) of Table 2 or 3 for this session."""
    key, published, title = CELL_TABLES[name]
    measured = emg.result_cells(hardware["results"], key)
    spread = {
        (r["profile"], emg.freq_key(r["freq_factor"])): r["repeat_spread"][key]
        for r in hardware["results"]
    }
    synthetic = hardware["synthetic"]
    subject = hardware.get("subject") or "unnamed"

    md_head = ["Profile"]
    for k in paper.FREQUENCY_FACTORS:
        md_head += [FREQ_LABELS[k], "paper"]
    md_rows = []
    csv_head = ["profile"]
    for k in paper.FREQUENCY_FACTORS:
        pct = round(100 * k)
        csv_head += [f"measured_{pct}_pct", f"spread_{pct}_pct", f"paper_{pct}_pct"]
    csv_rows = []
    for p in paper.PROFILES:
        md_row, csv_row = [p], [p]
        for k in paper.FREQUENCY_FACTORS:
            value, sp = measured.get((p, k)), spread.get((p, k))
            cell = _pct(value)
            if value is not None:
                cell += f" (Δ{_pct(sp)})"
            md_row += [cell, _pct(published[p][k])]
            csv_row += [_pct(value, 4), _pct(sp, 4), _pct(published[p][k])]
        md_rows.append(md_row)
        csv_rows.append(csv_row)

    heading = _title(title, synthetic)
    md = [f"# {heading}", ""]
    md.append(
        f"Subject {subject}. Eq. 5, (AP − NA)/NA in percent, on the mean of each profile's "
        "repeats; Δ = spread of the repeats (max − min, percentage points). *paper* = the "
        "published table."
    )
    if synthetic:
        md.append("")
        md.append(
            f"**{SYNTHETIC_LABEL}**: generated by `sweeps/synthetic_session.py`, not measured."
        )
    md += ["", _md_table(md_head, md_rows)]
    csv = _csv(heading + f"; subject {subject}", csv_head, csv_rows)
    return md_head, md_rows, "\n".join(md) + "\n", csv


def group_tables(hardware: dict, summary: dict | None) -> dict:
    """Tables 4–6: `{table: {row: {group: {"value", "n_cells", "of"}}}}` (fractions)."""
    sources = {"Simulation": emg.simulation_cells(summary)}
    for row, key in ROW_KEYS.items():
        sources[row] = emg.result_cells(hardware["results"], key)
    return {
        table: {row: emg.group_means(sources[row], groups) for row in paper.ROWS}
        for table, groups in paper.GROUPS.items()
    }


def group_table_text(hardware: dict, table: str, means: dict) -> tuple[str, str]:
    """(md, csv) of Table 4, 5 or 6."""
    number = table[-1]
    published = paper.GROUP_TABLES[table]
    groups = list(paper.GROUPS[table])
    synthetic = hardware["synthetic"]
    subject = hardware.get("subject") or "unnamed"
    heading = _title(f"Table {number}: {paper.GROUP_TITLES[table]}", synthetic)

    md_head = [""]
    csv_head = ["row"]
    for g in groups:
        md_head += [g, "paper"]
        slug = g.lower().replace(" ", "_")
        csv_head += [f"{slug}_pct", f"paper_{slug}_pct"]
    md_rows, csv_rows, partial = [], [], []
    for row in paper.ROWS:
        md_row, csv_row = [row], [row]
        for g in groups:
            m = means[row][g]
            md_row += [_pct(m["value"]), _pct(published[row][g])]
            csv_row += [_pct(m["value"], 4), _pct(published[row][g])]
            if m["value"] is not None and m["n_cells"] < m["of"]:
                partial.append(f"{row} / {g}: {m['n_cells']} of {m['of']} cells")
        md_rows.append(md_row)
        csv_rows.append(csv_row)

    md = [f"# {heading}", ""]
    md.append(
        f"Subject {subject}. Each number is the mean, in percent, of its group's cells "
        "(profile × frequency) of Table 1 (Simulation: the summary's simulated `pr`), Table 2 "
        "(No Device: vs NE) or Table 3 (Unpowered: vs ZA). *paper* = the published table."
    )
    if partial:
        md += ["", "Partial groups: " + "; ".join(partial) + "."]
    if means["Simulation"][groups[0]]["value"] is None:
        md += ["", "Simulation: n/a (no simulation summary, or it has no `profiles` entries)."]
    if synthetic:
        md += [
            "",
            (
                f"**{SYNTHETIC_LABEL}**: the hardware rows come from a generated session, not "
                "from measurements."
            ),
        ]
    md += ["", _md_table(md_head, md_rows)]
    return "\n".join(md) + "\n", _csv(heading + f"; subject {subject}", csv_head, csv_rows)


def _md_table(head, rows) -> str:
    lines = [
        "| " + " | ".join(head) + " |",
        "| " + " | ".join(["---"] + ["---:"] * (len(head) - 1)) + " |",
    ]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def _csv(comment: str, head, rows) -> str:
    # Cells are numbers, "n/a" or profile names: none needs quoting.
    lines = ["# " + comment.replace("\n", " "), ",".join(head)]
    lines += [",".join(row) for row in rows]
    return "\n".join(lines) + "\n"


# --- figures -----------------------------------------------------------------------------------
def figures(hardware: dict, summary: dict | None, out: Path) -> list[Path]:
    """Simulated vs measured reduction per profile and frequency; returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    synthetic = hardware["synthetic"]
    sim = emg.simulation_cells(summary)
    ne = emg.result_cells(hardware["results"], "vs_no_exo")
    za = emg.result_cells(hardware["results"], "vs_unpowered")
    spread = {
        (r["profile"], emg.freq_key(r["freq_factor"])): r["repeat_spread"]
        for r in hardware["results"]
    }
    freqs = paper.FREQUENCY_FACTORS
    written = []

    fig, axes = plt.subplots(2, 3, figsize=(13, 7), sharey=True)
    x = np.arange(len(freqs))
    width = 0.27
    series = [
        ("simulation (pr)", sim, None, "0.55"),
        ("hardware vs NE", ne, "vs_no_exo", "C0"),
        ("hardware vs ZA", za, "vs_unpowered", "C1"),
    ]
    for ax, p in zip(axes.ravel(), paper.PROFILES, strict=True):
        for i, (label, cells, key, color) in enumerate(series):
            values = [100 * cells[(p, k)] if (p, k) in cells else np.nan for k in freqs]
            err = None
            if key is not None:
                err = [50 * spread[(p, k)][key] if (p, k) in spread else 0.0 for k in freqs]
            ax.bar(
                x + (i - 1) * width, values, width, yerr=err, label=label, color=color, capsize=2
            )
        ax.axhline(0.0, color="0.3", lw=0.8)
        ax.set_xticks(x, [FREQ_LABELS[k] for k in freqs])
        ax.set_title(p)
        ax.grid(axis="y", alpha=0.3)
    for ax in axes[:, 0]:
        ax.set_ylabel("change (%)  — negative = reduction")
    axes[0, 0].legend(fontsize=8)
    subtitle = "" if sim else " (no simulation summary: hardware only)"
    fig.suptitle(
        _title(
            "Reduction per profile and frequency: simulated biological torque vs measured EMG "
            f"(error bars: range of the repeats){subtitle}",
            synthetic,
        ),
        fontsize=10,
    )
    fig.tight_layout()
    path = out / "figures" / "reduction_by_profile.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)

    if sim:
        fig, ax = plt.subplots(figsize=(6, 5.5))
        markers = dict(zip(paper.PROFILES, "osD^vP", strict=True))
        for label, cells, color in (("vs NE", ne, "C0"), ("vs ZA", za, "C1")):
            for p in paper.PROFILES:
                pts = [
                    (100 * sim[(p, k)], 100 * cells[(p, k)])
                    for k in freqs
                    if (p, k) in sim and (p, k) in cells
                ]
                if pts:
                    xs, ys = zip(*pts, strict=True)
                    ax.scatter(xs, ys, color=color, marker=markers[p], s=30, label=f"{p} {label}")
        lims = [min(ax.get_xlim()[0], ax.get_ylim()[0]), max(ax.get_xlim()[1], ax.get_ylim()[1])]
        ax.plot(lims, lims, color="0.5", lw=0.8, ls="--", label="measured = simulated")
        ax.set_xlabel("simulated change of RMS biological torque (%)")
        ax.set_ylabel("measured change of normalised EMG (%)")
        ax.set_title(
            _title("Simulated vs measured, every profile × frequency", synthetic), fontsize=10
        )
        ax.legend(fontsize=6, ncol=2)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        path = out / "figures" / "sim_vs_measured.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


# --- did the rig deliver the design? ------------------------------------------------------------
def delivery_reports(manifest: emg.SessionManifest) -> list[dict]:
    """`bridge_log.delivery` for every bridge log the manifest names (the trials' repeats and
    the ZA baselines), in the manifest's order."""
    root = manifest.path.parent
    reports = []

    def one(path, condition, freq_factor, repeat):
        report = bridge_log.delivery(bridge_log.load_log(path))
        report["log"] = emg._rel(path, root)
        reports.append(
            {"condition": condition, "freq_factor": freq_factor, "repeat": repeat, **report}
        )

    for k, path in sorted(manifest.baseline_logs.get("ZA", {}).items()):
        one(path, "ZA", k, None)
    for trial in manifest.trials:
        for j, path in enumerate(trial.bridge_logs or (), start=1):
            one(path, trial.profile, trial.freq_factor, j)
    return reports


def _fmt(value, spec=".3f", scale=1.0) -> str:
    return "n/a" if value is None else format(scale * value, spec)


def delivery_text(hardware: dict, reports: list[dict]) -> tuple[str, str]:
    """(md, csv) of the delivery report: one row per trial log."""
    synthetic = hardware["synthetic"]
    heading = _title("Delivery: did the rig play the designed torque, to the beat?", synthetic)
    head = [
        "condition",
        "freq_factor",
        "repeat",
        "log",
        "on_time_pct",
        "cmd_match_pct",
        "meas_rms_error_nm",
        "delivered_pct",
        "cmd_max_abs_nm",
        "forward_share_pct",
        "swing_period_s",
        "beat_period_s",
        "period_ratio",
    ]
    rows = []
    for r in reports:
        q, w, m = r["torque"], r["swings"], r["metronome"]
        share = None if w["forward_share"] is None else w["forward_share"]["mean"]
        rows.append(
            [
                r["condition"],
                f"{r['freq_factor']:g}",
                "" if r["repeat"] is None else str(r["repeat"]),
                r["log"],
                _fmt(r["on_time_fraction"], ".2f", 100),
                _fmt(q["cmd_match_fraction"], ".2f", 100),
                _fmt(q["meas_rms_error_nm"]),
                _fmt(q["delivered_fraction"], ".1f", 100),
                _fmt(r["commanded_max_abs_nm"]),
                _fmt(share, ".1f", 100),
                _fmt(w["half_period_s"]),
                _fmt(m["beat_period_s"]),
                _fmt(m["period_ratio"]),
            ]
        )
    md = [f"# {heading}", ""]
    md.append(
        "Per bridge log: on-time = cycles started within half a period of their tick; cmd match "
        "= FORWARD commands equal to the profile at the measured angle (after the start-up "
        "window and ramp); delivered = least-squares gain of the measured torque on the "
        "profile's over FORWARD, 100 % when the design is delivered (n/a where the profile asks "
        "for nothing: ZA); forward share = time in "
        "FORWARD per swing cycle; swing period = measured reversal-to-reversal time against "
        "the metronome's beat period."
    )
    if synthetic:
        md += ["", f"**{SYNTHETIC_LABEL}**: simulated or generated, not measured."]
    md += ["", _md_table(head, rows)]
    return "\n".join(md) + "\n", _csv(heading, head, rows)


def delivery_figures(hardware: dict, manifest: emg.SessionManifest, out: Path) -> list[Path]:
    """Per profile (and frequency): commanded and measured torque in FORWARD against the
    measured angle, every repeat, over the profile's curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    written = []
    for trial in manifest.trials:
        if not trial.bridge_logs:
            continue
        fig, ax = plt.subplots(figsize=(7, 5))
        profile = None
        for j, path in enumerate(trial.bridge_logs, start=1):
            log = bridge_log.load_log(path)
            profile = bridge_log.sidecar_profile(log)
            fwd = log.forward & np.isfinite(log.angle_deg)
            ax.scatter(
                log.angle_deg[fwd], log.torque_cmd_nm[fwd], s=4, label=f"commanded, repeat {j}"
            )
            meas = fwd & np.isfinite(log.torque_meas_nm)
            ax.scatter(
                log.angle_deg[meas],
                log.torque_meas_nm[meas],
                s=4,
                marker="x",
                alpha=0.5,
                label=f"measured, repeat {j}",
            )
        _, clamp, _ = bridge_log._run_settings(log)
        grid = np.linspace(profile.swing_start_deg, profile.swing_end_deg, 300)
        ax.plot(
            grid,
            bridge_log.profile_torque(profile, grid, clamp),
            color="k",
            lw=1.5,
            label=f"profile {profile.name} (clamped; the ramp-in scales the first swings)",
        )
        ax.axhline(0.0, color="0.6", lw=0.8)
        ax.set_xlabel("hip angle (deg, flexion +)")
        ax.set_ylabel("torque (N·m, flexion +)")
        pct = round(100 * trial.freq_factor)
        ax.set_title(
            _title(
                f"{trial.profile} at {pct}% NF: torque in FORWARD vs angle", hardware["synthetic"]
            ),
            fontsize=10,
        )
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        path = out / "figures" / f"delivery_{trial.profile}_{pct}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


# --- main --------------------------------------------------------------------------------------
def run(manifest_path: str, out_dir: str, make_figures: bool = True) -> dict:
    """Do the whole job; return the hardware.json document. Raises `EMGInputError`/`BadInput`."""
    manifest = emg.load_manifest(manifest_path)
    emg.check_captures_exist(manifest)
    summary = load_summary(manifest.simulation)
    hardware = emg.analyse_session(manifest)
    out = Path(out_dir)
    try:
        (out / "figures").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BadInput(f"--out: cannot create {out}: {exc.strerror or exc}") from None

    tables = group_tables(hardware, summary)
    hardware["simulation"] = None if manifest.simulation is None else str(manifest.simulation)
    hardware["tables"] = tables
    hardware["paper"] = {
        "table2": {p: {str(k): v for k, v in row.items()} for p, row in paper.TABLE2.items()},
        "table3": {p: {str(k): v for k, v in row.items()} for p, row in paper.TABLE3.items()},
        **{t: paper.GROUP_TABLES[t] for t in paper.GROUPS},
    }
    for name in CELL_TABLES:
        _, _, md, csv = cell_table(hardware, name)
        (out / f"{name}.md").write_text(md, encoding="utf-8")
        (out / f"{name}.csv").write_text(csv, encoding="utf-8")
    for table, means in tables.items():
        md, csv = group_table_text(hardware, table, means)
        (out / f"{table}.md").write_text(md, encoding="utf-8")
        (out / f"{table}.csv").write_text(csv, encoding="utf-8")
    reports = delivery_reports(manifest)
    if reports:
        hardware["delivery"] = reports
        md, csv = delivery_text(hardware, reports)
        (out / "delivery.md").write_text(md, encoding="utf-8")
        (out / "delivery.csv").write_text(csv, encoding="utf-8")
    if make_figures:
        written = figures(hardware, summary, out) + delivery_figures(hardware, manifest, out)
        hardware["figures"] = [str(p.relative_to(out)) for p in written]
    (out / "hardware.json").write_text(json.dumps(hardware, indent=2) + "\n", encoding="utf-8")
    return hardware


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("manifest", metavar="MANIFEST.json")
    p.add_argument("--out", default="hardware", help="output folder (default: hardware)")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        hardware = run(args.manifest, args.out, not args.no_figures)
    except (emg.EMGInputError, bridge_log.BridgeLogError, BadInputError, BadInput) as exc:
        print(f"hardware_compare: error: {exc}", file=sys.stderr)
        return 2
    label = f" [{SYNTHETIC_LABEL}]" if hardware["synthetic"] else ""
    for r in hardware["results"]:
        freq = f"{round(100 * r['freq_factor'])}% NF"
        print(
            f"{r['profile']:>9} {freq:>7}: {_pct(r['vs_no_exo']):>7} % vs NE, "
            f"{_pct(r['vs_unpowered']):>7} % vs ZA{label}"
        )
    for r in hardware.get("delivery", []):
        share = r["swings"]["forward_share"]
        print(
            f"{r['condition']:>9} {round(100 * r['freq_factor'])}% NF {r['log']}: on time "
            f"{_fmt(r['on_time_fraction'], '.1f', 100)} %, delivered "
            f"{_fmt(r['torque']['delivered_fraction'], '.1f', 100)} %, FORWARD "
            f"{_fmt(None if share is None else share['mean'], '.1f', 100)} % of each swing, "
            f"swing/beat period {_fmt(r['metronome']['period_ratio'])}{label}"
        )
    extra = " and the delivery report" if "delivery" in hardware else ""
    print(f"wrote {Path(args.out) / 'hardware.json'}, tables 2-6{extra}{label}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
