"""Validation of profiles against the unassisted leg (eq. 4), with significance.

PR = (RMS τ_b,assisted − RMS τ_b,unassisted) / RMS τ_b,unassisted, per profile and frequency,
on the nominal subject and on a Monte-Carlo population of perturbed subjects. Each subject
differs from the nominal one by independent multiplicative (log-normal) factors on leg mass
(σ = 10 %), the RF and BF maximum forces (σ = 15 %, independently) and the three PID gains
(σ = 10 %, one factor each), and by an additive start angle offset (σ = 1°); the gains are
not recalibrated, as a real subject does not retune for the exoskeleton. Every subject swings
once unassisted and once with each profile (paired samples); the test is the Wilcoxon
signed-rank test of assisted against unassisted RMS τ_b (scipy.stats.wilcoxon, two-sided; no
normality assumed), and the 95 % interval of the mean PR is Student's t interval over subjects.
A profile that changes nothing (all paired differences exactly 0) gets p = 1.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats

from .. import runtime
from .._float64 import require_float64
from ..models import DEFAULT_SUBSTEPS, MuscleLeg
from ._reoptimise import _all_params, family_terms, onehot

SPREADS = {"mass": 0.10, "f_max": 0.15, "gains": 0.10, "start_angle_deg": 1.0}
N_SUBJECTS = 100


def perturbed_subjects(model: MuscleLeg, n: int, seed: int = 0, spreads=SPREADS) -> MuscleLeg:
    """A batch of `n` perturbed copies of `model` (leaves with a leading axis of size n)."""
    rng = np.random.default_rng(seed)

    def factor(sigma):
        return np.exp(sigma * rng.standard_normal(n))

    leg = dataclasses.replace(model.leg, mass_kg=model.leg.mass_kg * factor(spreads["mass"]))
    rf = dataclasses.replace(model.rf, f_max_n=model.rf.f_max_n * factor(spreads["f_max"]))
    bf = dataclasses.replace(model.bf, f_max_n=model.bf.f_max_n * factor(spreads["f_max"]))
    c = model.controller
    controller = dataclasses.replace(
        c,
        kp=c.kp * factor(spreads["gains"]),
        ki=c.ki * factor(spreads["gains"]),
        kd=c.kd * factor(spreads["gains"]),
        theta0_rad=c.theta0_rad + math.radians(spreads["start_angle_deg"]) * rng.standard_normal(n),
    )
    batch = dataclasses.replace(model, leg=leg, rf=rf, bf=bf, controller=controller)
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x, float), (n,)), batch)


# Subjects per device and block: the nominal subject and the default 100 perturbed ones in one
# block over two devices; a smoke run's 21 run on the same program.
@runtime.block_program(rows_per_device=(N_SUBJECTS + 2) // 2)
def _population_rms(substeps):
    def rms(model, onehot_f, params):
        return family_terms(model, onehot_f, params, substeps)[2]

    inner = jax.vmap(rms, in_axes=(None, 0, 0))  # over profiles
    # Over subjects (the profiles repeated per subject).
    return jax.jit(jax.vmap(lambda rows: inner(*rows)))


def population_rms_bio_torque(
    subjects, families, params_vecs, substeps=DEFAULT_SUBSTEPS, rows_per_device=None
):
    """RMS τ_b of every subject with every profile: array (n_subjects, n_profiles).

    A profile is (family, parameter vector); the zero profile is ("rms", zeros) and gives
    the unassisted swing. `rows_per_device` overrides the block size (subjects per device):
    a block is padded to it, so a one-subject population wants 1, not the default 51.
    """
    require_float64("population_rms_bio_torque")
    onehots = jnp.asarray(np.stack([onehot(f) for f in families]))
    layouts = [_all_params(f, v) for f, v in zip(families, params_vecs)]
    stacked = [jnp.stack([lay[i] for lay in layouts]) for i in range(len(layouts[0]))]
    n = jax.tree.leaves(subjects)[0].shape[0]
    per_subject = jax.tree.map(lambda x: jnp.broadcast_to(x, (n, *x.shape)), (onehots, stacked))
    return runtime.run_blocks(
        _population_rms(substeps), (subjects, *per_subject), rows_per_device=rows_per_device
    )


def paired_significance(assisted, unassisted):
    """Mean PR, its 95 % t interval and the Wilcoxon signed-rank p-value over subjects."""
    assisted, unassisted = np.asarray(assisted), np.asarray(unassisted)
    pr = (assisted - unassisted) / unassisted
    n = pr.shape[0]
    mean = float(np.mean(pr))
    sem = float(np.std(pr, ddof=1) / math.sqrt(n))
    half = float(scipy.stats.t.ppf(0.975, n - 1)) * sem
    diff = assisted - unassisted
    if np.all(diff == 0):
        p = 1.0
    else:
        p = float(scipy.stats.wilcoxon(assisted, unassisted, zero_method="wilcox").pvalue)
    return {"pr_mean": mean, "pr_ci95": [mean - half, mean + half], "p_value": p, "n_subjects": n}
