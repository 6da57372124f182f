"""The profiles stage: fit the families to the optima, re-optimise them on the muscle leg,
validate them (eq. 4, Monte Carlo), export them as profile JSON and tabulate them (Table 1).

Which optimum each family is fitted to (paper §3.1): RMS ← the pendulum's rms-cost optimum,
PKK ← the pendulum's peak-cost optimum, DISMM ← the muscle leg's eq. 3 optimum at the default
weight; each in general and positive work, at every frequency.
"""

from __future__ import annotations

import csv

import jax
import jax.numpy as jnp
import numpy as np

from hardware_analysis import paper
from hardware_bridge.errors import BadInputError

from ..models import Subject, natural_frequency
from ..problems import (
    DEFAULT_W,
    assisted_swing,
    calibrate,
    pendulum_problem,
    solve_eq3,
    solve_pendulum,
    trajectory_of,
    unassisted_scale,
)
from ..profiles import (
    N_SUBJECTS,
    SMOOTHING_DEG,
    default_limits,
    export_profile,
    family_torque,
    fit_trajectories,
    perturbed_subjects,
    population_rms_bio_torque,
    population_summary,
    profile_document,
    profile_name,
    recalibrated_subjects,
    reoptimise,
)
from . import _plots as plots

SOURCES = {"rms": ("pendulum", "rms"), "pkk": ("pendulum", "peak"), "dismm": ("muscle", "eq3")}
FAMILY_OF = {"RMS": "rms", "PKK": "pkk", "DISMM": "dismm"}


def run(freqs, out, smoke, progress, summary=None, subject: Subject | None = None):
    """Everything of the stage; returns the summary's `profiles` entries and writes the files.

    A profile the subject's device cannot deliver (the bridge's validator refuses it, e.g. a
    torque beyond the motor's cap) is reported (`exported: false`, `export_error`) and not
    written; the other profiles go on.
    """
    summary = summary or {}
    subject = Subject() if subject is None else subject
    leg = subject.leg_params()
    motor_max = subject.device.max_torque_nm
    freqs = list(freqs)
    models_batch, _ = calibrate(freqs, subject.muscle_leg())
    models = [jax.tree_util.tree_map(lambda x, i=i: x[i], models_batch) for i in range(len(freqs))]

    progress("profiles: discrete optima to fit (pendulum rms/peak, muscle eq. 3)")
    pend = _pendulum_optima(freqs, summary, leg)
    musc = _muscle_optima(freqs, models, summary)

    cases = [
        (fam, pw, i)
        for fam in ("rms", "pkk", "dismm")
        for pw in (False, True)
        for i in range(len(freqs))
    ]
    trajectories = {}
    for fam, pw, i in cases:
        k = freqs[i]
        if fam == "dismm":
            u = jnp.asarray(musc[(pw, k)])
            trajectories[(fam, pw, i)] = assisted_swing(models[i], u)
        else:
            cost = SOURCES[fam][1]
            u = jnp.asarray(pend[(cost, pw, k)])
            trajectories[(fam, pw, i)] = trajectory_of(u, pendulum_problem(cost, pw, k, leg))

    progress(f"profiles: fitting {len(cases)} family profiles")
    fits = {}
    for fam in ("rms", "pkk", "dismm"):
        sel = [c for c in cases if c[0] == fam]
        results = fit_trajectories(fam, [trajectories[c] for c in sel], [c[1] for c in sel])
        fits.update(zip(sel, results))

    progress(
        f"profiles: re-optimising {len(cases)} profiles on the muscle leg (eq. 3, w = {DEFAULT_W})"
    )
    scales = unassisted_scale(models_batch).tolist()
    reopt = reoptimise(
        [models[i] for _, _, i in cases],
        [f for f, _, _ in cases],
        [fits[c].params_vec for c in cases],
        [pw for _, pw, _ in cases],
        DEFAULT_W,
        [scales[i] for _, _, i in cases],
    )
    reopt = dict(zip(cases, reopt))

    _fit_figures(trajectories, fits, reopt, freqs, out)  # drawn while the validation runs

    n_subjects = 20 if smoke else N_SUBJECTS
    progress(
        f"profiles: recalibrating {n_subjects} perturbed subjects per frequency to the metronome"
    )
    populations = [
        perturbed_subjects(models[i], n_subjects, seed=1000 + i) for i in range(len(freqs))
    ]
    # Every frequency's subjects in one batched calibration (one compiled program).
    everyone_all = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *populations)
    calibrated_all, meets_all, _ = recalibrated_subjects(
        everyone_all, np.repeat(np.asarray(freqs, float), n_subjects)
    )
    progress(f"profiles: validating on {n_subjects} perturbed subjects per frequency")
    entries = []
    nf = float(natural_frequency(leg))
    (out / "profiles").mkdir(parents=True, exist_ok=True)
    for i, k in enumerate(freqs):
        rows = slice(i * n_subjects, (i + 1) * n_subjects)
        subjects = jax.tree_util.tree_map(lambda x, rows=rows: x[rows], calibrated_all)
        included = meets_all[rows]
        here = [c for c in cases if c[2] == i]
        fams = ["rms"] + [c[0] for c in here]
        vecs = [np.zeros(4)] + [reopt[c]["params_vec"] for c in here]
        # The nominal subject rides along as row 0: one compiled program for both.
        everyone = jax.tree_util.tree_map(
            lambda x, xs: jnp.concatenate([jnp.asarray(x, float)[None], xs]), models[i], subjects
        )
        rms_all = population_rms_bio_torque(everyone, fams, vecs)
        nominal, rms = rms_all[0], rms_all[1:]
        for j, (fam, pw, _) in enumerate(here, start=1):
            r = reopt[(fam, pw, i)]
            stats = population_summary(rms[:, j], rms[:, 0], included)
            name = profile_name(fam, pw)
            pr = float((nominal[j] - nominal[0]) / nominal[0])
            doc = profile_document(
                name,
                fam,
                pw,
                k,
                k * nf,
                r["params"],
                limits=default_limits(fam, r["params"], motor_max),
                provenance={
                    "model": "muscle",
                    "cost": "eq3",
                    "w": DEFAULT_W,
                    "pr_sim": pr,
                    "fitted_to": "-".join(SOURCES[fam]),
                },
            )
            path, export_error = export_if_deliverable(out / "profiles", doc, motor_max)
            if path is None:
                progress(f"  NOT exported: {name} {_pct(k)}: {export_error}")
            entries.append(
                {
                    "name": name,
                    "family": fam,
                    "positive_work": pw,
                    "freq_factor": k,
                    "params": r["params"],
                    "fit_params": fits[(fam, pw, i)].params,
                    "fit_rmse_nm": fits[(fam, pw, i)].rmse_nm,
                    "fitted_to": "-".join(SOURCES[fam]),
                    "pr": pr,
                    "pr_median": stats["pr_median"],
                    "pr_p05": stats["pr_p05"],
                    "pr_p95": stats["pr_p95"],
                    "share_improved": stats["share_improved"],
                    "pr_mean": stats["pr_mean"],
                    "pr_ci95": stats["pr_ci95"],
                    "p_value": stats["p_value"],
                    "p_informative": stats["p_informative"],
                    "n_subjects": stats["n_subjects"],
                    "n_excluded": stats["n_excluded"],
                    "rms_bio_torque_nm": float(nominal[j]),
                    "rms_bio_torque_unassisted_nm": float(nominal[0]),
                    "motor_effort": r["motor_effort"],
                    "theta_end_deg": r["theta_end_deg"],
                    "converged": r["converged"],
                    "iterations": r["iterations"],
                    "dual_infeasibility": r["dual_infeasibility"],
                    "eq3_cost": r["eq3_cost"],
                    "eq3_cost_smoothed": r["eq3_cost_smoothed"],
                    "file": None if path is None else str(path.relative_to(out)),
                    "exported": path is not None,
                    "export_error": export_error,
                }
            )
    bad = [e for e in entries if not e["converged"]]
    progress(f"profiles: {len(entries) - len(bad)}/{len(entries)} re-optimisations converged")
    _table1_figure(entries, freqs, out)
    write_table1(entries, freqs, out)
    return entries


def export_if_deliverable(directory, doc, motor_max_torque_nm):
    """Export `doc` if the device can deliver it: `(path, None)`, else `(None, why)`.

    The bridge's validator decides (torque parameters beyond the motor's cap, say); a refused
    profile leaves no file, and the caller reports it and goes on with the others.
    """
    try:
        return export_profile(directory, doc, motor_max_torque_nm=motor_max_torque_nm), None
    except BadInputError as exc:
        return None, f"the device cannot deliver it: {exc}"


def _pendulum_optima(freqs, summary, leg=None):
    have = {
        (e["cost"], e["positive_work"], e["freq_factor"]): e["torque_nm"]
        for e in summary.get("pendulum", [])
    }
    need = [(c, pw, k) for c in ("rms", "peak") for pw in (False, True) for k in freqs]
    missing = [n for n in need if n not in have]
    if missing:
        results = solve_pendulum([pendulum_problem(*n, leg) for n in missing])
        have.update({n: r["torque_nm"] for n, r in zip(missing, results)})
    return have


def _muscle_optima(freqs, models, summary):
    have = {
        (e["positive_work"], e["freq_factor"]): e["torque_nm"]
        for e in summary.get("muscle_discrete", [])
        if e["w"] == DEFAULT_W
    }
    need = [(pw, i) for pw in (False, True) for i in range(len(freqs))]
    missing = [(pw, i) for pw, i in need if (pw, freqs[i]) not in have]
    if missing:
        results = solve_eq3(
            [models[i] for _, i in missing], [DEFAULT_W] * len(missing), [pw for pw, _ in missing]
        )
        have.update({(pw, freqs[i]): r["torque_nm"] for (pw, i), r in zip(missing, results)})
    return have


def _pct(k):
    return f"{round(100 * k)}% NF"


def _fit_figures(trajectories, fits, reopt, freqs, out):
    """Figs. 5, 7, 9 analogues, queued for the figure thread (`plots.draw_later`)."""
    angle = np.linspace(-20, 30, 201)
    for fam, fig_no in (("rms", 5), ("pkk", 7), ("dismm", 9)):
        panels = []
        for pw in (False, True):
            curves = []
            for i, k in enumerate(freqs):
                traj = trajectories[(fam, pw, i)]
                fit, reoptimised = fits[(fam, pw, i)], reopt[(fam, pw, i)]["params_vec"]
                optimum = (
                    np.degrees(np.asarray(traj.state[..., 0])).ravel(),
                    np.asarray(traj.torque_nm).ravel(),
                )
                curves.append(
                    (
                        _pct(k),
                        optimum,
                        f"fit (RMSE {fit.rmse_nm:.2f} N·m)",
                        angle,
                        np.asarray(family_torque(fam, jnp.asarray(fit.params_vec), angle)),
                        np.asarray(family_torque(fam, jnp.asarray(reoptimised), angle)),
                    )
                )
            work = "positive" if pw else "general"
            panels.append((f"{profile_name(fam, pw)} ({work} work)", curves))
        title = f"Fig. {fig_no} analogue: {fam.upper()} parameterisation over the discrete optima"
        plots.draw_later(plots.family_fits, panels, title, out / "figures" / f"fit_{fam}.png")


def _table1_figure(entries, freqs, out):
    names = list(paper.TABLE1)
    grid = np.full((len(names), len(freqs)), np.nan)
    for e in entries:
        grid[names.index(e["name"]), freqs.index(e["freq_factor"])] = 100 * e["pr"]
    theirs = [[100 * paper.TABLE1[n].get(k, np.nan) for k in freqs] for n in names]
    plots.draw_later(
        plots.table1_heatmap,
        grid,
        theirs,
        names,
        [f"{round(100 * k)}%" for k in freqs],
        out / "figures" / "table1_heatmap.png",
        "frequency (% of NF)",
    )


def write_table1(entries, freqs, out):
    """Table 1 (ours beside the paper's) and the simulation rows of Tables 4–6."""
    by = {(e["name"], e["freq_factor"]): e for e in entries}
    lines = [
        "# Table 1: percent change in RMS biological torque (eq. 4)",
        "",
        "Ours beside the paper's. Each cell: the nominal subject's PR; over the Monte-Carlo",
        "population (each subject recalibrated to the metronome, those that miss the timing",
        "unassisted excluded), the median PR [5–95 % range] and the share of subjects improved;",
        "p = Wilcoxon signed-rank p-value, shown only where subjects disagree on the sign (it",
        "tests whether the effect's sign is consistent under the modelled spread of mass,",
        "strength and start posture; with unanimous signs it is fixed by n alone).",
        "",
        "| profile | " + " | ".join(_pct(k) for k in freqs) + " |",
        "| --- |" + " --- |" * len(freqs),
    ]
    rows = [
        [
            "profile",
            "freq_factor",
            "pr",
            "pr_median",
            "pr_p05",
            "pr_p95",
            "share_improved",
            "n_subjects",
            "n_excluded",
            "p_value",
            "p_informative",
            "paper_pr",
        ]
    ]
    for name in paper.TABLE1:
        cells = []
        for k in freqs:
            e = by.get((name, k))
            ref = paper.TABLE1[name].get(k)
            ref_s = f"{100 * ref:.2f}%" if ref is not None else "n/a"
            if e is None:
                cells.append(f"n/a (paper {ref_s})")
                continue
            p_s = f", p={e['p_value']:.1g}" if e["p_informative"] else ""
            cells.append(
                f"{100 * e['pr']:.2f}% ({100 * e['pr_median']:.1f} "
                f"[{100 * e['pr_p05']:.1f}, {100 * e['pr_p95']:.1f}], "
                f"{100 * e['share_improved']:.0f}% improved{p_s}); paper {ref_s}"
            )
            rows.append(
                [
                    name,
                    k,
                    e["pr"],
                    e["pr_median"],
                    e["pr_p05"],
                    e["pr_p95"],
                    e["share_improved"],
                    e["n_subjects"],
                    e["n_excluded"],
                    e["p_value"],
                    e["p_informative"],
                    ref,
                ]
            )
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "# Simulation rows of Tables 4–6 (mean PR of the cells in each group)",
        "",
        "| table | group | ours | paper |",
        "| --- | --- | --- | --- |",
    ]
    for table, groups in paper.GROUPS.items():
        for group, cells in groups.items():
            values = [by[(p, k)]["pr"] for p, k in cells if (p, k) in by]
            ours = (
                f"{100 * np.mean(values):.2f}%" if values and len(values) == len(cells) else "n/a"
            )
            ref = getattr(paper, table.upper())["Simulation"][group]
            lines.append(f"| {table} | {group} | {ours} | {100 * ref:.2f}% |")
    (out / "table1.md").write_text("\n".join(lines) + "\n")
    with open(out / "table1.csv", "w", newline="") as f:
        csv.writer(f).writerows(rows)


def write_report(summary, out):
    """`report.md`: what reproduces the paper and what does not, from this run's numbers."""
    entries = summary.get("profiles", [])
    cal = summary.get("calibration", [])
    lines = ["# Reproduction report", ""]
    if summary.get("config", {}).get("smoke"):
        lines += ["**Smoke run**: reduced frequencies, weights and Monte-Carlo population.", ""]
    if entries:
        prs = np.array([e["pr"] for e in entries])
        # A reduction is robust when every included subject gets it and the population's
        # 95th percentile lies below −0.5 % (a profile that collapsed to ~0 torque can improve
        # every subject by 1e-10).
        robust = sum(e["share_improved"] == 1.0 and e["pr_p95"] < -0.005 for e in entries)
        excluded = sorted({(e["freq_factor"], e["n_excluded"]) for e in entries})
        conv = sum(e["converged"] for e in entries)
        ref = [
            paper.TABLE1[e["name"]][e["freq_factor"]]
            for e in entries
            if e["freq_factor"] in paper.TABLE1[e["name"]]
        ]
        lines += [
            (
                f"- Profiles validated: {len(entries)}; mean PR {100 * prs.mean():.1f} % "
                f"(paper, same cells: {100 * np.mean(ref):.1f} %)."
            ),
            (
                f"- Reductions robust over the modelled population "
                f"({entries[0]['n_subjects'] + entries[0]['n_excluded']} "
                "perturbed subjects per frequency, each recalibrated to the metronome; every one "
                f"improved, 95th percentile of PR below −0.5 %): {robust} of {len(entries)} "
                "(the paper reports p < 0.05 for all). The model is deterministic: this says the "
                "effect survives the modelled spread of mass, strength and start posture, not that "
                "people would respond alike."
            ),
            (
                "- Subjects excluded because their unassisted swing misses the timing after "
                "recalibration: " + ", ".join(f"{_pct(k)} {n}" for k, n in excluded) + "."
            ),
            (
                f"- Re-optimisations converged to tolerance: {conv} of {len(entries)}"
                + (
                    "; the others are the iterate after the stage's Newton budget (largest "
                    "remaining gradient of the Lagrangian "
                    f"{max([e['dual_infeasibility'] for e in entries]):.1e} on an O(1) objective), "
                    "marked `converged: false` in summary.json and still validated and exported"
                    if conv < len(entries)
                    else ""
                )
                + ". The solver sees the profiles with their kinks and the clip to the swing "
                f"rounded over {SMOOTHING_DEG}° (exact kinks make the discretised cost's "
                "curvature jump and stall Newton's method); the exported profiles are exact, "
                "and eq. 3 of the exact profile differs from the rounded one's by at most "
                f"{100 * max(abs(e['eq3_cost'] / e['eq3_cost_smoothed'] - 1) for e in entries):.2f} %."
            ),
        ]
        low = [e["pr"] for e in entries if e["freq_factor"] < 1]
        high = [e["pr"] for e in entries if e["freq_factor"] > 1]
        if low and high:
            lines.append(
                f"- Low vs high frequency: {100 * np.mean(low):.1f} % vs {100 * np.mean(high):.1f} % "
                "(paper: simulation favours low frequency, −28.8 % vs −13.1 %)."
            )
        gen = [e["pr"] for e in entries if not e["positive_work"]]
        pos = [e["pr"] for e in entries if e["positive_work"]]
        lines.append(
            f"- General vs positive work: {100 * np.mean(gen):.1f} % vs {100 * np.mean(pos):.1f} % "
            "(paper: −22.2 % vs −19.7 %)."
        )
    lines += [
        "",
        "## Why numbers differ from the paper",
        "",
        (
            "- The paper does not give its muscle parameters, PID gains, bumpers or eq. 3 weight; "
            "we use Geyer–Herr curves with Song–Geyer RF/BF parameters, one hip degree of freedom "
            "with the knee frozen, and a PID tracking a minimum-jerk reference (calibrated by "
            "gradients per frequency), so absolute reductions are not expected to match."
        ),
        (
            f"- Families are re-optimised with eq. 3 at w = {DEFAULT_W} in SI units; a larger w buys "
            "larger reductions with more motor effort (figures/eq3_tradeoff.png)."
        ),
        (
            "- Reductions come from a swing that still swings: every optimum keeps θ(T) ≥ 29° "
            "(see `theta_end_deg` in summary.json)."
        ),
    ]
    if cal:
        lines.append(
            "- Unassisted timing error after calibration: "
            + ", ".join(f"{_pct(c['freq_factor'])} {c['timing_error_pct']:+.2f} %" for c in cal)
            + "."
        )
    (out / "report.md").write_text("\n".join(lines) + "\n")
