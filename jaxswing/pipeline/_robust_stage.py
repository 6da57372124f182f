"""The robust stage: re-optimise every family profile for a population of subjects (mean or
CVaR of eq. 3, `jaxswing.profiles` robust design) by Adam and by the sample-average problem,
judge nominal and robust profiles on held-out subjects, export the robust ones, draw the PR
distributions.

It starts from the profiles stage's nominal re-optimised profiles (summary.json →
`profiles`), so that stage must have run on the same frequencies (in this run or an earlier
one into the same folder).
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

from ..models import Subject, natural_frequency
from ..problems import DEFAULT_W, calibrate
from ..profiles import (
    HELD_OUT_SEED,
    SAA_SEED,
    TRAIN_SEED,
    RobustOptions,
    cvar,
    default_limits,
    design_populations,
    design_spreads,
    optax_reoptimise,
    paired_comparison,
    params_from_dict,
    population_losses,
    population_rms_bio_torque,
    pr_figures,
    profile_document,
    saa_reoptimise,
)
from . import _plots as plots
from ._profiles_stage import export_if_deliverable

FULL_OPTIONS = RobustOptions()
# Few subjects and steps, the same code paths.
SMOKE_OPTIONS = dataclasses.replace(FULL_OPTIONS, steps=4, batch=2, warmup_steps=1, saa_subjects=2)
N_HELD_OUT = 1000
N_HELD_OUT_SMOKE = 40
# The two solvers must agree to this on the held-out expected PR (percentage points).
AGREEMENT_PP = 0.5
ORDER = ("RMS", "PKK", "DISMM", "RMS-PW", "PKK-PW", "DISMM-PW")


def _pct(k):
    return f"{round(100 * k)}% NF"


def run(
    freqs,
    out,
    smoke,
    progress,
    summary,
    subject: Subject | None = None,
    options: RobustOptions | None = None,
    n_held_out: int | None = None,
    *,
    objective: str | None = None,
    spread_scale: float | None = None,
):
    """Everything of the stage; returns the summary's `robust` entries and writes the files.

    **Arguments:** `freqs`, `out`, `smoke`, `progress`, `summary`, `subject` as for the other
    stages; `options` (a `RobustOptions`) and `n_held_out` override the run's defaults, and
    `objective`, `spread_scale` those two of its options.

    **Returns:** one entry per profile and frequency: `name`, `freq_factor`, `params`,
    `objective`, the `nominal`, `robust` (Adam's, exported) and `saa` blocks of held-out
    figures (`pr_figures`, and `eq3_mean`, `eq3_cvar90`: the mean and the CVaR at 0.9 of the
    designs' own loss L), `p_value`, `optax_vs_saa_pp`, `converged` (the SAA converged and Adam agrees
    with it within `AGREEMENT_PP`), `file`, and the paired differences, the solvers' report
    and times.
    """
    subject = Subject() if subject is None else subject
    freqs = list(freqs)
    options = options or (SMOKE_OPTIONS if smoke else FULL_OPTIONS)
    changes = {"objective": objective, "spread_scale": spread_scale}
    options = dataclasses.replace(options, **{k: v for k, v in changes.items() if v is not None})
    n_held_out = n_held_out or (N_HELD_OUT_SMOKE if smoke else N_HELD_OUT)
    nominal = {(e["name"], e["freq_factor"]): e for e in summary.get("profiles", [])}
    missing = [f"{n} {_pct(k)}" for k in freqs for n in ORDER if (n, k) not in nominal]
    if missing:
        raise ValueError(
            f"the robust stage needs the profiles stage's results for {', '.join(missing[:3])}"
            f"{' …' if len(missing) > 3 else ''} (run the profiles stage first)"
        )
    motor_max = subject.device.max_torque_nm
    models_batch, _ = calibrate(freqs, subject.muscle_leg())
    models = [jax.tree_util.tree_map(lambda x, i=i: x[i], models_batch) for i in range(len(freqs))]
    cases = [(name, i) for i in range(len(freqs)) for name in ORDER]
    entry = [nominal[(n, freqs[i])] for n, i in cases]
    fam = [e["family"] for e in entry]
    pw = [e["positive_work"] for e in entry]
    start = [np.asarray(params_from_dict(f, e["params"])) for f, e in zip(fam, entry)]

    n_stream = options.steps * options.batch
    progress(
        f"robust: drawing and recalibrating {n_stream} + {options.saa_subjects} + {n_held_out} "
        f"subjects per frequency (spreads ×{options.spread_scale})"
    )
    t0 = time.perf_counter()
    requests = []
    for i, k in enumerate(freqs):
        requests += [
            (models[i], k, n_stream, TRAIN_SEED + i),
            (models[i], k, options.saa_subjects, SAA_SEED + i, options.saa_sampling),
            (models[i], k, n_held_out, HELD_OUT_SEED + i),
        ]
    drawn = design_populations(requests, options.spread_scale)
    stream, saa_set, held = drawn[0::3], drawn[1::3], drawn[2::3]
    draw_s = time.perf_counter() - t0

    progress(
        f"robust: Adam ({options.objective}), {len(cases)} profiles × {options.steps} steps × "
        f"{options.batch} fresh subjects"
    )
    t0 = time.perf_counter()
    adam = optax_reoptimise([stream[i] for _, i in cases], fam, start, pw, DEFAULT_W, options)
    adam_s = time.perf_counter() - t0
    progress(f"robust: Adam done in {adam_s:.1f} s; SAA on {options.saa_subjects} subjects")
    t0 = time.perf_counter()
    saa = saa_reoptimise([saa_set[i] for _, i in cases], fam, start, pw, DEFAULT_W, options)
    saa_s = time.perf_counter() - t0
    progress(f"robust: SAA done in {saa_s:.1f} s; judging on {n_held_out} held-out subjects")

    nf = float(natural_frequency(subject.leg_params()))
    (out / "profiles").mkdir(parents=True, exist_ok=True)
    entries, distributions = [], {}
    t0 = time.perf_counter()
    for i, k in enumerate(freqs):
        here = [j for j, (_, ci) in enumerate(cases) if ci == i]
        # The nominal subject rides along as row 0, the zero profile as column 0.
        everyone = jax.tree_util.tree_map(
            lambda x, xs: jnp.concatenate([jnp.asarray(x, float)[None], xs]), models[i], held[i][0]
        )
        fams = ["rms"] + [fam[j] for j in here] * 3
        vecs = (
            [np.zeros(4)]
            + [start[j] for j in here]
            + [adam[j]["params_vec"] for j in here]
            + [saa[j]["params_vec"] for j in here]
        )
        rms_all = np.asarray(population_rms_bio_torque(everyone, fams, vecs))
        nom_subject, rms = rms_all[0], rms_all[1:]
        pr = (rms - rms[:, :1]) / rms[:, :1]
        pr_nom_subject = (nom_subject - nom_subject[0]) / nom_subject[0]
        losses = population_losses(*held[i], fams[1:], vecs[1:], DEFAULT_W, options.substeps)
        m = len(here)
        for c, j in enumerate(here):
            name = cases[j][0]
            cols = {"nominal": 1 + c, "robust": 1 + m + c, "saa": 1 + 2 * m + c}
            figs = {
                key: pr_figures(rms[:, col], rms[:, 0], pr_nom_subject[col])
                | {
                    "eq3_mean": float(np.mean(losses[col - 1])),
                    "eq3_cvar90": cvar(losses[col - 1]),
                }
                for key, col in cols.items()
            }
            comparison = paired_comparison(pr[:, cols["nominal"]], pr[:, cols["robust"]])
            gap_pp = 100 * (figs["robust"]["pr_mean"] - figs["saa"]["pr_mean"])
            finite = adam[j]["finite"] and saa[j]["finite"]
            converged = bool(saa[j]["converged"] and finite and abs(gap_pp) <= AGREEMENT_PP)
            path, export_error = None, None
            if adam[j]["finite"]:
                limits = default_limits(fam[j], adam[j]["params"], motor_max)
                doc = _document(name, fam[j], pw[j], k, nf, adam[j], limits, figs, options, i)
                path, export_error = export_if_deliverable(out / "profiles", doc, motor_max)
            else:
                export_error = "Adam's iterate is not finite (the start was kept; not exported)"
            if path is None:
                progress(f"  NOT exported: {name}-R {_pct(k)}: {export_error}")
            entries.append(
                {
                    "name": name,
                    "family": fam[j],
                    "positive_work": pw[j],
                    "freq_factor": k,
                    "params": adam[j]["params"],
                    "objective": options.objective,
                    "nominal": figs["nominal"],
                    "robust": figs["robust"],
                    "saa": {
                        **figs["saa"],
                        "params": saa[j]["params"],
                        "subjects": options.saa_subjects,
                        "sampling": options.saa_sampling,
                    },
                    "p_value": comparison["p_value"],
                    "comparison": comparison,
                    "optax_vs_saa_pp": gap_pp,
                    "converged": converged,
                    "saa_converged": saa[j]["converged"],
                    "saa_iterations": saa[j]["iterations"],
                    "finite": finite,
                    "adam_final_loss": float(
                        np.mean(adam[j]["loss_trace"][-max(1, options.steps // 5) :])
                    ),
                    # The swing row's margin (deg) on the stream's last subjects: of Adam's
                    # tail average, and of the design (moved onto the row where the average
                    # ended past it).
                    "adam_swing_margin_deg": {
                        "average": math.degrees(adam[j]["swing_margin_average_rad"]),
                        "design": math.degrees(adam[j]["swing_margin_rad"]),
                    },
                    "n_held_out": n_held_out,
                    "spread_scale": options.spread_scale,
                    "file": None if path is None else str(path.relative_to(out)),
                    "exported": path is not None,
                    "export_error": export_error,
                }
            )
            distributions[(name, k)] = (pr[:, cols["nominal"]], pr[:, cols["robust"]])
    judge_s = time.perf_counter() - t0
    times = {"draw": draw_s, "adam": adam_s, "saa": saa_s, "held_out": judge_s}
    for e in entries:
        e["time_s"] = times
    agreed = sum(e["converged"] for e in entries)
    progress(
        f"robust: {agreed}/{len(entries)} profiles with the SAA converged and Adam within "
        f"{AGREEMENT_PP} pp of it; held-out judged in {judge_s:.1f} s"
    )
    write_report(entries, out / "robust.md")
    plots.draw_later(
        pr_distributions,
        distributions,
        freqs,
        options,
        n_held_out,
        out / "figures" / "robust_pr_distribution.png",
    )
    return entries


def acceptance(entries):
    """The robust designs against the nominal ones over every cell (percentage points):
    `cvar90_gain_pp` (mean over cells of nominal − robust CVaR of PR at 0.9: positive is
    better), `worse_mean_cells` (cells whose robust expected PR is worse than the nominal's by
    more than its 95 % half-width), `max_nominal_subject_loss_pp` (the largest loss of PR on
    the nominal subject), `agreeing_cells` (the SAA converged and within `AGREEMENT_PP`)."""
    gain = [100 * (e["nominal"]["pr_cvar90"] - e["robust"]["pr_cvar90"]) for e in entries]
    worse = [
        f"{e['name']} {_pct(e['freq_factor'])}"
        for e in entries
        if e["robust"]["pr_mean"] - e["nominal"]["pr_mean"]
        > (e["robust"]["pr_ci95"][1] - e["robust"]["pr_ci95"][0]) / 2
    ]
    loss = [
        100 * (e["robust"]["pr_nominal_subject"] - e["nominal"]["pr_nominal_subject"])
        for e in entries
    ]
    return {
        "cells": len(entries),
        "cvar90_gain_pp": float(np.mean(gain)),
        "worse_mean_cells": worse,
        "max_nominal_subject_loss_pp": float(np.max(loss)),
        "agreeing_cells": int(sum(e["converged"] for e in entries)),
    }


def write_report(entries, path):
    """`robust.md`: every cell's held-out figures, nominal against robust, and `acceptance`."""
    a = acceptance(entries)
    e0 = entries[0]
    lines = [
        (
            f"# Robust designs ({e0['objective']} of eq. 3, spreads ×{e0['spread_scale']:g}), "
            f"judged on {e0['n_held_out']} held-out subjects per frequency"
        ),
        "",
        (
            "PR in %: expected (95 % interval), CVaR at 0.9 (the worst tenth's mean), on the "
            "nominal subject; eq3: the mean (and CVaR at 0.9) of the designs' own loss L; gap: "
            "Adam − SAA expected PR (pp)."
        ),
        "",
        (
            "| profile | NF | nominal E PR | robust E PR | nominal CVaR | robust CVaR "
            "| nominal subj. | robust subj. | nominal eq3 | robust eq3 | p | gap | agree |"
        ),
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]

    def _eq3(b):
        tail = f" ({b['eq3_cvar90']:.4f})" if "eq3_cvar90" in b else ""
        return f"{b['eq3_mean']:.4f}{tail}"

    def ci(b):
        lo, hi = b["pr_ci95"]
        return f"{100 * b['pr_mean']:.2f} ({100 * lo:.2f}, {100 * hi:.2f})"

    for e in entries:
        n, r = e["nominal"], e["robust"]
        lines.append(
            f"| {e['name']} | {_pct(e['freq_factor'])} | {ci(n)} | {ci(r)} "
            f"| {100 * n['pr_cvar90']:.2f} | {100 * r['pr_cvar90']:.2f} "
            f"| {100 * n['pr_nominal_subject']:.2f} | {100 * r['pr_nominal_subject']:.2f} "
            f"| {_eq3(n)} | {_eq3(r)} | {e['p_value']:.2g} "
            f"| {e['optax_vs_saa_pp']:+.2f} | {'yes' if e['converged'] else 'no'} |"
        )
    lines += [
        "",
        (
            f"- CVaR of PR at 0.9, nominal − robust, mean over the {a['cells']} cells: "
            f"{a['cvar90_gain_pp']:+.2f} pp (positive: the robust designs' worst tenth is better off)."
        ),
        f"- Cells whose robust expected PR is worse than the nominal's by more than its "
        f"interval: {len(a['worse_mean_cells'])}"
        + (f" ({', '.join(a['worse_mean_cells'])})" if a["worse_mean_cells"] else "")
        + ".",
        f"- Largest loss of PR on the nominal subject: {a['max_nominal_subject_loss_pp']:+.2f} pp.",
        (
            f"- Adam and the SAA agree (SAA converged, within {AGREEMENT_PP} pp): "
            f"{a['agreeing_cells']} of {a['cells']} cells."
        ),
        "",
    ]
    path.write_text("\n".join(lines))


def _document(name, family, positive_work, k, nf, result, limits, figs, options, i):
    """The robust profile's document: the nominal one's schema, its provenance saying how it
    was designed and how it did on the held-out subjects."""
    return profile_document(
        f"{name}-R",
        family,
        positive_work,
        k,
        k * nf,
        result["params"],
        limits=limits,
        provenance={
            "model": "muscle",
            "cost": "eq3",
            "w": DEFAULT_W,
            "pr_sim": figs["robust"]["pr_nominal_subject"],
            "design": (
                f"robust re-optimisation ({options.objective} of eq. 3 over subjects) by Adam "
                f"(optax), {options.steps} steps x {options.batch} fresh subjects, from the "
                f"nominal {name} profile; moved onto the swing row where it ended past it"
            ),
            "objective": options.objective,
            "spread_scale": options.spread_scale,
            "spreads": design_spreads(options.spread_scale),
            "seeds": {
                "train": TRAIN_SEED + i,
                "saa": SAA_SEED + i,
                "held_out": HELD_OUT_SEED + i,
            },
            "saa_sampling": options.saa_sampling,
            "held_out": figs["robust"],
        },
    )


def pr_distributions(distributions, freqs, options, n_held_out, path):
    """Histograms of held-out PR (%), nominal against robust, one panel per profile and
    frequency, the CVaR at 0.9 of each marked."""
    fig = Figure(figsize=(3.2 * len(freqs), 2.2 * len(ORDER)), layout="constrained")
    axes = np.asarray(fig.subplots(len(ORDER), len(freqs), squeeze=False))
    for r, name in enumerate(ORDER):
        for c, k in enumerate(freqs):
            ax = axes[r, c]
            if (name, k) not in distributions:
                ax.set_axis_off()
                continue
            nom, rob = (100 * np.asarray(x) for x in distributions[(name, k)])
            finite = np.concatenate([nom, rob])
            finite = finite[np.isfinite(finite)]
            bins = np.linspace(finite.min(), finite.max(), 31) if finite.size else 31
            for values, label, colour in ((nom, "nominal", "C0"), (rob, "robust", "C3")):
                values = values[np.isfinite(values)]
                ax.hist(values, bins=bins, alpha=0.5, color=colour, label=label)
                if values.size:
                    ax.axvline(cvar(values), color=colour, ls="--", lw=1)
            ax.set_title(f"{name}, {_pct(k)}", fontsize=9)
            ax.tick_params(labelsize=7)
            if r == len(ORDER) - 1:
                ax.set_xlabel("PR (%)", fontsize=8)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(
        f"Held-out PR, {n_held_out} subjects (spreads ×{options.spread_scale}, "
        f"{options.objective}); dashed: CVaR at 0.9",
        fontsize=10,
    )
    plots._write(fig, path)
