"""The trials stage: each exported profile simulated as a session plays it (`profiles._trial`),
the EMG metric of eq. 5 predicted for NE, ZA and AP, and predicted Tables 2–3 compared with the
paper's under the variants pre-registered in `docs/fidelity.md` (`fidelity.md`, summary
`trials` and `fidelity`).

The main pipeline's defaults stay as they are (eq. 3 as printed, point-mass leg): the
headline's switches apply here only.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats

from hardware_analysis import paper

from .. import runtime
from ..models import Subject
from ..problems import DEFAULT_W, calibrate, consistent_weight, unassisted_scale
from ..profiles import (
    TrialDevice,
    batch_trial,
    params_to_dict,
    profile_document,
    profile_table,
    reoptimise,
    rig_law,
    ticks_for,
    worn_device,
)
from . import _plots as plots

SWITCHES = ("segment", "weighting", "metric", "device", "adaptation", "continuous")
HEADLINE = {
    "segment": "winter",
    "weighting": "consistent",
    "metric": "activation",
    "device": "on",
    "adaptation": "on",
    "continuous": "on",
}
"""The pre-registered headline variant (docs/fidelity.md): every mechanism on."""
OFF = {
    "segment": "point-mass",
    "weighting": "literal",
    "metric": "tau_b",
    "device": "off",
    "adaptation": "off",
    "continuous": "off",
}
PAPER_SIMULATION = "paper simulation (Table 1)"


def variants():
    """The headline and each single mechanism switched off."""
    return [dict(HEADLINE)] + [dict(HEADLINE, **{k: OFF[k]}) for k in SWITCHES]


def _label(v):
    if v == HEADLINE:
        return "headline (all on)"
    off = [k for k in SWITCHES if v[k] != HEADLINE[k]]
    return f"{off[0]} off ({v[off[0]]})"


def _table_doc(entry, params, nf):
    return profile_document(
        entry["name"],
        entry["family"],
        entry["positive_work"],
        entry["freq_factor"],
        entry["freq_factor"] * nf,
        params,
        provenance={"model": "muscle", "cost": "eq3"},
    )


def run(freqs, out, smoke, progress, summary, subject: Subject | None = None):
    """Everything of the stage; returns `(trials, fidelity)` for the summary."""
    from ..models import natural_frequency

    subject = Subject() if subject is None else subject
    entries = [e for e in summary.get("profiles", []) if e.get("exported", True)]
    entries = [e for e in entries if e["freq_factor"] in freqs]
    if not entries:
        raise ValueError("the trials stage needs the profiles stage's results (run it first)")
    ks = sorted({e["freq_factor"] for e in entries})
    nf = float(natural_frequency(subject.leg_params()))
    law = rig_law(subject.device)

    # The profiles under each eq. 3 weighting: `literal` are the exported ones; `consistent`
    # re-optimised from them with the weight that holds the effort ratio at its 100 % NF value.
    design, _ = calibrate(ks, subject.muscle_leg())
    design = [jax.tree_util.tree_map(lambda x, i=i: x[i], design) for i in range(len(ks))]
    scales = unassisted_scale(jax.tree_util.tree_map(lambda *x: jnp.stack(x), *design)).tolist()
    params = {"literal": [e["params"] for e in entries]}
    progress(f"trials: re-optimising {len(entries)} profiles with consistent eq. 3 weighting")
    from ..profiles import params_from_dict

    w = [float(consistent_weight(e["freq_factor"], DEFAULT_W)) for e in entries]
    reopt = reoptimise(
        [design[ks.index(e["freq_factor"])] for e in entries],
        [e["family"] for e in entries],
        [params_from_dict(e["family"], e["params"]) for e in entries],
        [e["positive_work"] for e in entries],
        np.asarray(w),
        [scales[ks.index(e["freq_factor"])] for e in entries],
    )
    params["consistent"] = [
        params_to_dict(e["family"], r["params_vec"]) for e, r in zip(entries, reopt)
    ]
    tables = {
        wt: [profile_table(_table_doc(e, p, nf)) for e, p in zip(entries, ps)]
        for wt, ps in params.items()
    }

    # The human's gains before adaptation: calibrated unassisted on a single swing of the
    # trial's own leg (so that the segment switch is not confounded with a mistuned PID).
    base = {}
    for seg in ("point-mass", "winter"):
        leg_subject = dataclasses.replace(subject, segment_model=seg)
        models, _ = calibrate(ks, leg_subject.muscle_leg())
        base[seg] = [jax.tree_util.tree_map(lambda x, i=i: x[i], models) for i in range(len(ks))]

    n_ticks = ticks_for([m.controller.swing_time_s for m in base["point-mass"]], law.rate_hz)
    zero = np.zeros_like(tables["literal"][0])
    dev = subject.device
    simulated = {}
    results = {}
    # A smoke run checks the machinery on the headline alone (each variant is a minute of CPU).
    for v in variants()[:1] if smoke else variants():
        key = tuple(v[k] for k in SWITCHES if k != "metric")
        if key not in simulated:
            progress(f"trials: simulating {_label(v)}")
            # Device off: worn (ZA and AP as conditions) but without inertia or friction.
            unpowered = worn_device(dev) if v["device"] == "on" else TrialDevice(worn=1.0)
            assisted = dataclasses.replace(unpowered, assistance=1.0)
            rows, index = [], []
            cont = 1.0 if v["continuous"] == "on" else 0.0
            for i, k in enumerate(ks):
                m = base[v["segment"]][i]
                rows.append((m, TrialDevice(), zero, law, cont))
                index.append(("NE", k, None))
                rows.append((m, unpowered, zero, law, cont))
                index.append(("ZA", k, None))
                for j, e in enumerate(entries):
                    if e["freq_factor"] == k:
                        table = tables[v["weighting"]][j]
                        rows.append((m, assisted, table, law, cont))
                        index.append(("AP", k, j))
            batch = jax.tree_util.tree_map(
                lambda *xs: jnp.stack([jnp.asarray(x, float) for x in xs]), *rows
            )
            adapt = v["adaptation"] == "on"
            out_rows = runtime.run_blocks(batch_trial(n_ticks, adapt), batch)
            simulated[key] = (index, jax.device_get(out_rows))
        index, (res, kp, ki, kd, cost) = simulated[key]
        metric = res["emg_metric"] if v["metric"] == "activation" else res["rms_bio_torque_nm"]
        at = {(c, k, j): r for r, (c, k, j) in enumerate(index)}
        cells = []
        for j, e in enumerate(entries):
            k = e["freq_factor"]
            ne, za, ap = (at[("NE", k, None)], at[("ZA", k, None)], at[("AP", k, j)])
            cells.append(
                {
                    "name": e["name"],
                    "freq_factor": k,
                    "predicted_vs_no_exo": float((metric[ap] - metric[ne]) / metric[ne]),
                    "predicted_vs_unpowered": float((metric[ap] - metric[za]) / metric[za]),
                    "variant": dict(v),
                    "headline": v == HEADLINE,
                    "beat_error_deg": {
                        c: float(res["beat_error_deg"][r])
                        for c, r in (("NE", ne), ("ZA", za), ("AP", ap))
                    },
                    "rms_motor_torque_nm": float(res["rms_motor_torque_nm"][ap]),
                    "theta_range_deg": [
                        float(res["theta_min_deg"][ap]),
                        float(res["theta_max_deg"][ap]),
                    ],
                    "gains_ap": [float(kp[ap]), float(ki[ap]), float(kd[ap])],
                    "adaptation_cost_ap": float(cost[ap]),
                }
            )
        results[_label(v)] = cells
    trials = [c for cells in results.values() for c in cells]
    fidelity = fidelity_from_trials(trials)
    write_fidelity(fidelity, trials, subject, law, out)
    _figure(trials, out)
    return trials, fidelity


def compare(predicted: dict, table: dict):
    """Spearman, Pearson and MAE [pp] of {(name, k): fraction} against a paper table."""
    cells = [c for c in predicted if c[1] in table.get(c[0], {})]
    x = np.array([predicted[c] for c in cells])
    y = np.array([table[c[0]][c[1]] for c in cells])
    return {
        "spearman": float(scipy.stats.spearmanr(x, y).statistic),
        "pearson": float(scipy.stats.pearsonr(x, y).statistic),
        "mae_pp": float(100 * np.mean(np.abs(x - y))),
        "n_cells": len(cells),
    }


def fidelity_from_trials(trials):
    """Per variant: the switches, whether headline, and the comparisons with Tables 2–3."""
    out = []
    seen = []
    for c in trials:
        if c["variant"] not in seen:
            seen.append(c["variant"])
    for v in seen:
        cells = [c for c in trials if c["variant"] == v]
        t2 = compare(
            {(c["name"], c["freq_factor"]): c["predicted_vs_no_exo"] for c in cells}, paper.TABLE2
        )
        t3 = compare(
            {(c["name"], c["freq_factor"]): c["predicted_vs_unpowered"] for c in cells},
            paper.TABLE3,
        )
        out.append(
            {
                "variant": v,
                "label": _label(v),
                "headline": v == HEADLINE,
                "spearman_table2": t2["spearman"],
                "pearson_table2": t2["pearson"],
                "mae_table2_pp": t2["mae_pp"],
                "spearman_table3": t3["spearman"],
                "pearson_table3": t3["pearson"],
                "mae_table3_pp": t3["mae_pp"],
                "n_cells": t2["n_cells"],
            }
        )
    return out


def _paper_row(trials):
    cells = {(c["name"], c["freq_factor"]) for c in trials}
    sim = {c: paper.TABLE1[c[0]][c[1]] for c in cells if c[1] in paper.TABLE1.get(c[0], {})}
    return compare(sim, paper.TABLE2), compare(sim, paper.TABLE3)


def write_fidelity(fidelity, trials, subject, law, out):
    """`fidelity.md`: the ablation table and the predicted Tables 2–3 beside the paper's."""
    t2, t3 = _paper_row(trials)
    lines = [
        "# Fidelity: predicted hardware Tables 2–3 against the paper's",
        "",
        (
            "Variants as pre-registered in docs/fidelity.md (headline: every mechanism on). "
            "Correlations over the cells present in both; MAE in percentage points. Nothing is "
            "fitted to Tables 2–3."
        ),
        "",
        (
            f"Subject: {subject.source}; device inertia "
            f"{subject.device.added_inertia_kg_m2:g} kg·m², viscous "
            f"{subject.device.viscous_nms_rad:g} N·m·s/rad, Coulomb "
            f"{subject.device.coulomb_nm:g} N·m; bridge law {law.rate_hz:g} Hz, clamp "
            f"{law.max_torque_nm:g} N·m, rate {law.max_torque_rate_nm_s:g} N·m/s, deadband "
            f"{law.deadband_deg_s:g} deg/s, dwell {law.min_dwell_s:g} s."
        ),
        "",
        "| variant | Spearman T2 | Pearson T2 | MAE T2 [pp] | Spearman T3 | Pearson T3 | MAE T3 [pp] |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for f in fidelity:
        lines.append(
            f"| {f['label']} | {f['spearman_table2']:.2f} | {f['pearson_table2']:.2f} | "
            f"{f['mae_table2_pp']:.1f} | {f['spearman_table3']:.2f} | {f['pearson_table3']:.2f} | "
            f"{f['mae_table3_pp']:.1f} |"
        )
    lines.append(
        f"| {PAPER_SIMULATION} | {t2['spearman']:.2f} | {t2['pearson']:.2f} | {t2['mae_pp']:.1f} | "
        f"{t3['spearman']:.2f} | {t3['pearson']:.2f} | {t3['mae_pp']:.1f} |"
    )
    head = [c for c in trials if c["headline"]]
    ks = sorted({c["freq_factor"] for c in head})
    by = {(c["name"], c["freq_factor"]): c for c in head}
    for title, field, table in (
        ("Table 2 (vs no exoskeleton, NE)", "predicted_vs_no_exo", paper.TABLE2),
        ("Table 3 (vs unpowered, ZA)", "predicted_vs_unpowered", paper.TABLE3),
    ):
        lines += [
            "",
            f"## Predicted {title}, headline variant: ours / paper",
            "",
            "| profile | " + " | ".join(f"{round(100 * k)}% NF" for k in ks) + " |",
            "| --- |" + " --- |" * len(ks),
        ]
        for name in paper.PROFILES:
            cells = []
            for k in ks:
                c = by.get((name, k))
                ref = table[name].get(k)
                ours = "n/a" if c is None else f"{100 * c[field]:.1f}%"
                theirs = "n/a" if ref is None else f"{100 * ref:.1f}%"
                cells.append(f"{ours} / {theirs}")
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Beat error: RMS over the beats of θ at each beat's end against its target (the "
        "metronome kept or not), headline AP trials: "
        + ", ".join(
            f"{round(100 * k)}% {np.median([c['beat_error_deg']['AP'] for c in head if c['freq_factor'] == k]):.2f}°"
            for k in ks
        )
        + " (median over profiles).",
    ]
    (out / "fidelity.md").write_text("\n".join(lines) + "\n")


def _figure(trials, out):
    head = [c for c in trials if c["headline"]]
    pairs = []
    for field, table in (
        ("predicted_vs_no_exo", paper.TABLE2),
        ("predicted_vs_unpowered", paper.TABLE3),
    ):
        pairs.append(
            [
                (100 * table[c["name"]][c["freq_factor"]], 100 * c[field], c["freq_factor"])
                for c in head
                if c["freq_factor"] in table[c["name"]]
            ]
        )
    plots.draw_later(
        _predicted_vs_measured, pairs, out / "figures" / "fidelity_predicted_vs_measured.png"
    )


def _predicted_vs_measured(pairs, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5))
    for ax, cells, title in zip(axes, pairs, ("Table 2 (vs NE)", "Table 3 (vs ZA)")):
        if cells:
            x, y, k = (np.array(v) for v in zip(*cells))
            sc = ax.scatter(x, y, c=k, cmap="viridis")
            fig.colorbar(sc, ax=ax, label="frequency factor")
        ax.axhline(0, color="grey", lw=0.5)
        ax.axvline(0, color="grey", lw=0.5)
        ax.set_xlabel("measured, paper [%]")
        ax.set_ylabel("predicted, headline [%]")
        ax.set_title(title)
    fig.suptitle("Predicted against measured per cell (headline variant)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
