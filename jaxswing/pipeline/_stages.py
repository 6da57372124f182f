"""The sweep's stages: each computes one part of `summary.json` and its figures."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .._version import __version__
from ..models import Subject, natural_frequency, swing_task
from ..nlp import SolverOptions
from ..problems import REGULARISATION, SMOOTHING, DiscreteConfig, pendulum_problem, solve_pendulum
from . import _plots as plots

FULL_CONFIG = DiscreteConfig()
# The smoke run solves fewer problems on the same discretisation, so that it runs the default
# run's compiled programs (same block shapes, runtime.run_blocks) from the cache.
SMOKE_CONFIG = FULL_CONFIG


def _pct(k):
    return f"{round(100 * k)}% NF"


def _curve_label(entry):
    """A figure legend entry that never passes off an unconverged problem as an optimum."""
    return _pct(entry["freq_factor"]) + ("" if entry["converged"] else " (not converged)")


def _say_convergence(stage, entries, describe, progress):
    bad = [e for e in entries if not e["converged"]]
    progress(f"{stage}: {len(entries) - len(bad)}/{len(entries)} converged")
    for e in bad:
        work = "PW" if e["positive_work"] else "general"
        progress(f"  NOT converged: {describe(e)} {work} {_pct(e['freq_factor'])}")


def header(freqs, smoke, subject: Subject | None = None):
    import jax

    subject = Subject() if subject is None else subject
    leg = subject.leg_params()
    config = SMOKE_CONFIG if smoke else FULL_CONFIG
    task = swing_task(1.0, leg)
    return {
        "schema": "jaxswing.summary/1",
        "version": __version__,
        "natural_frequency_hz": float(natural_frequency(leg)),
        "config": {
            "smoke": smoke,
            # The batches are sharded over these (jaxswing.sharding); timings depend on them.
            "devices": {"platform": jax.devices()[0].platform, "count": jax.device_count()},
            "freq_factors": list(freqs),
            "leg": {k: float(v) for k, v in dataclasses.asdict(leg).items()},
            "subject": subject.describe(),
            "theta0_deg": math.degrees(task.theta0_rad),
            "thetaT_deg": math.degrees(task.thetaT_rad),
            "discretisation": dataclasses.asdict(config),
            "solver": dataclasses.asdict(SolverOptions()),
            "cost_smoothing": SMOOTHING,
            "cost_regularisation": REGULARISATION,
        },
    }


def pendulum_stage(freqs, costs, out, smoke, progress, subject: Subject | None = None):
    """Every (cost, work mode, frequency) pendulum optimum with one compiled solver."""
    config = SMOKE_CONFIG if smoke else FULL_CONFIG
    leg = (Subject() if subject is None else subject).leg_params()
    cases = [(c, pw, k) for c in costs for pw in (False, True) for k in freqs]
    progress(f"pendulum: solving {len(cases)} problems (compile included)")
    results = solve_pendulum([pendulum_problem(c, pw, k, leg) for c, pw, k in cases], config)
    nf = float(natural_frequency(leg))
    entries = []
    for (cost, pw, k), r in zip(cases, results):
        task = swing_task(k, leg)
        entries.append(
            {
                "cost": cost,
                "positive_work": pw,
                "freq_factor": k,
                "freq_hz": k * nf,
                "swing_time_s": float(task.swing_time_s),
                "time_s": r["time_s"].tolist(),
                "torque_nm": r["torque_nm"].tolist(),
                "angle_deg": np.degrees(r["theta_rad"]).tolist(),
                "rms_torque_nm": r["costs"]["rms"],
                "peak_torque_nm": r["costs"]["peak"],
                "cost_value": r["costs"][cost],
                "costs_exact": r["costs"],
                "terminal_angle_error_deg": math.degrees(r["terminal_angle_error_rad"]),
                "terminal_velocity_deg_s": math.degrees(r["terminal_velocity_rad_s"]),
                "min_power_w": r["min_power_w"],
                "max_violation": r["max_violation"],
                "converged": r["converged"],
                "iterations": r["iterations"],
            }
        )
    _say_convergence("pendulum", entries, lambda e: e["cost"], progress)
    for cost in costs:
        for pw in (False, True):
            curves = [
                (
                    _curve_label(e),
                    e["angle_deg"],
                    e["torque_nm"],
                )
                for e in entries
                if e["cost"] == cost and e["positive_work"] == pw
            ]
            name = f"pendulum_{cost}{'_pw' if pw else ''}.png"
            title = f"Pendulum optimum, cost {cost}, {'positive work' if pw else 'general work'}"
            plots.draw_later(plots.torque_vs_angle, curves, title, out / "figures" / name)
    return entries


SMOKE_WEIGHTS = (0.99, 0.995)


def calibration_stage(freqs, progress, subject: Subject | None = None):
    """Calibrated PID gains per frequency: (models batched over freqs, summary entries)."""
    from ..problems import calibrate

    subject = Subject() if subject is None else subject
    progress(f"calibration: PID gains for {len(freqs)} frequencies (compile included)")
    models, rep = calibrate(list(freqs), subject.muscle_leg())
    entries = []
    for i, k in enumerate(freqs):
        entries.append(
            {
                "freq_factor": k,
                "swing_time_s": float(rep.swing_time_s[i]),
                "controller": "reference-tracking"
                if rep.reference_tracking[i] > 0.5
                else "setpoint",
                "kp": float(rep.kp[i]),
                "ki": float(rep.ki[i]),
                "kd": float(rep.kd[i]),
                "arrival_time_s": float(rep.swing.arrival_time_s[i]),
                "timing_error_s": float(rep.swing.timing_error_s[i]),
                "timing_error_pct": 100.0 * float(rep.swing.timing_error_frac[i]),
                "theta_end_deg": float(rep.swing.theta_end_deg[i]),
                "end_velocity_rad_s": float(rep.swing.omega_end_rad_s[i]),
                "rms_bio_torque_unassisted_nm": float(rep.swing.rms_bio_torque_nm[i]),
                "meets_timing": bool(rep.meets_timing[i]),
            }
        )
    bad = [e["freq_factor"] for e in entries if not e["meets_timing"]]
    if bad:
        progress(f"  calibration does NOT meet the timing at {bad}")
    return models, entries


def muscle_stage(freqs, out, smoke, progress, subject: Subject | None = None):
    """Calibration, then eq. 3 over weights × work modes × frequencies in one call."""
    import jax

    from ..models import muscle_states
    from ..problems import DEFAULT_W, WEIGHTS, assisted_swing, solve_eq3

    models, calibration = calibration_stage(freqs, progress, subject)
    weights = sorted(set(SMOKE_WEIGHTS if smoke else WEIGHTS) | {DEFAULT_W})
    cases = [(w, pw, i) for w in weights for pw in (False, True) for i in range(len(freqs))]
    per = [jax.tree_util.tree_map(lambda x, i=i: x[i], models) for _, _, i in cases]
    progress(f"muscle: solving {len(cases)} eq. 3 problems (compile included)")
    results = solve_eq3(per, [w for w, _, _ in cases], [pw for _, pw, _ in cases])
    entries = []
    for (w, pw, i), r in zip(cases, results):
        entries.append(
            {
                "w": w,
                "positive_work": pw,
                "freq_factor": freqs[i],
                "time_s": r["time_s"].tolist(),
                "torque_nm": r["torque_nm"].tolist(),
                "angle_deg": np.degrees(r["angle_rad"]).tolist(),
                "rms_bio_torque_nm": r["rms_bio_torque_nm"],
                "rms_bio_torque_unassisted_nm": r["rms_bio_torque_unassisted_nm"],
                "pr": r["pr"],
                "motor_effort": r["motor_effort"],
                "timing_error_s": r["timing_error_s"],
                "theta_end_deg": r["theta_end_deg"],
                "end_velocity_rad_s": r["omega_end_rad_s"],
                "min_power_w": r["min_power_w"],
                "converged": r["converged"],
                "iterations": r["iterations"],
            }
        )
    _say_convergence("muscle", entries, lambda e: f"w={e['w']}", progress)
    figures = out / "figures"
    for pw in (False, True):
        curves = [
            (
                _curve_label(e),
                e["angle_deg"],
                e["torque_nm"],
            )
            for e in entries
            if e["w"] == DEFAULT_W and e["positive_work"] == pw
        ]
        plots.draw_later(
            plots.torque_vs_angle,
            curves,
            f"DISMM: eq. 3 optimum, w = {DEFAULT_W}, {'positive work' if pw else 'general work'}",
            figures / f"dismm_discrete{'_pw' if pw else ''}.png",
        )
    series = []
    for i, k in enumerate(freqs):
        for pw in (False, True):
            sel = [e for e in entries if e["freq_factor"] == k and e["positive_work"] == pw]
            series.append(
                (
                    f"{_pct(k)}{' PW' if pw else ''}",
                    [e["motor_effort"] for e in sel],
                    [e["rms_bio_torque_nm"] for e in sel],
                    [e["w"] for e in sel],
                )
            )
    plots.draw_later(plots.tradeoff, series, figures / "eq3_tradeoff.png")
    # One assisted and one unassisted swing, muscle by muscle (first frequency, default w).
    e = next(e for e in entries if e["w"] == DEFAULT_W and not e["positive_work"])
    model = per[entries.index(e)]
    curves = {"activation": [], "fibre length (l/l_opt)": [], "tendon force (N)": [], "θ (deg)": []}
    t = None
    for label, u in (("unassisted", np.zeros(20)), ("assisted", np.asarray(e["torque_nm"]))):
        traj = assisted_swing(model, jax.numpy.asarray(u))
        ms = muscle_states(traj, model)
        t = np.asarray(traj.t).ravel()
        for j, name in enumerate(("RF", "BF")):
            curves["activation"].append(
                (f"{name} {label}", np.asarray(ms.activation[..., j]).ravel())
            )
            curves["fibre length (l/l_opt)"].append(
                (f"{name} {label}", np.asarray(ms.fiber_length_norm[..., j]).ravel())
            )
            curves["tendon force (N)"].append(
                (f"{name} {label}", np.asarray(ms.force_n[..., j]).ravel())
            )
        curves["θ (deg)"].append((label, np.degrees(np.asarray(traj.state[..., 0])).ravel()))
    plots.draw_later(
        plots.muscle_swing,
        t,
        curves,
        f"Muscle states, {_pct(e['freq_factor'])}, w = {DEFAULT_W}",
        figures / "muscle_states.png",
    )
    return calibration, entries
