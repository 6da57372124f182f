"""The sweep's stages: each computes one part of `summary.json` and its figures."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import __version__
from .costs import REGULARISATION, SMOOTHING
from .nlp import SolverOptions
from .params import LegParams, natural_frequency, swing_task
from .plots import torque_vs_angle
from .solve import DiscreteConfig, pendulum_problem, solve_pendulum

SMOKE_CONFIG = DiscreteConfig(substeps=10)
FULL_CONFIG = DiscreteConfig()


def _pct(k):
    return f"{round(100 * k)}% NF"


def header(freqs, smoke):
    leg = LegParams()
    config = SMOKE_CONFIG if smoke else FULL_CONFIG
    task = swing_task(1.0, leg)
    return {
        "schema": "jaxswing.summary/1",
        "version": __version__,
        "natural_frequency_hz": float(natural_frequency(leg)),
        "config": {
            "smoke": smoke,
            "freq_factors": list(freqs),
            "leg": {k: float(v) for k, v in dataclasses.asdict(leg).items()},
            "theta0_deg": math.degrees(task.theta0_rad),
            "thetaT_deg": math.degrees(task.thetaT_rad),
            "discretisation": dataclasses.asdict(config),
            "solver": dataclasses.asdict(SolverOptions()),
            "cost_smoothing": SMOOTHING,
            "cost_regularisation": REGULARISATION,
        },
    }


def pendulum_stage(freqs, costs, out, smoke, progress):
    """Every (cost, work mode, frequency) pendulum optimum in one compiled call."""
    config = SMOKE_CONFIG if smoke else FULL_CONFIG
    cases = [(c, pw, k) for c in costs for pw in (False, True) for k in freqs]
    progress(f"pendulum: solving {len(cases)} problems in one batch (compile included)")
    results = solve_pendulum([pendulum_problem(c, pw, k) for c, pw, k in cases], config)
    nf = float(natural_frequency())
    entries = []
    for (cost, pw, k), r in zip(cases, results):
        task = swing_task(k)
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
    bad = [e for e in entries if not e["converged"]]
    progress(f"pendulum: {len(entries) - len(bad)}/{len(entries)} converged")
    for e in bad:
        progress(
            f"  NOT converged: {e['cost']} {'PW' if e['positive_work'] else 'general'} {_pct(e['freq_factor'])}"
        )
    for cost in costs:
        for pw in (False, True):
            curves = [
                (
                    _pct(e["freq_factor"]) + ("" if e["converged"] else " (not converged)"),
                    e["angle_deg"],
                    e["torque_nm"],
                )
                for e in entries
                if e["cost"] == cost and e["positive_work"] == pw
            ]
            name = f"pendulum_{cost}{'_pw' if pw else ''}.png"
            title = f"Pendulum optimum, cost {cost}, {'positive work' if pw else 'general work'}"
            torque_vs_angle(curves, title, out / "figures" / name)
    return entries
