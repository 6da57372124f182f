"""Validation of profiles against the unassisted leg (eq. 4) over a population of subjects.

PR = (RMS τ_b,assisted − RMS τ_b,unassisted) / RMS τ_b,unassisted, per profile and frequency,
on the nominal subject and on a Monte-Carlo population of perturbed subjects.

**The population.** Each subject differs from the nominal one by independent multiplicative
(log-normal) factors on leg mass (σ = 10 %) and the RF and BF maximum forces (σ = 15 %,
independently), and by an additive start angle offset (σ = 1°). A subject starts at rest on
the rig's rear stop, so the stop moves with the start angle: a start inside the stiff stop
(3·10⁴ N·m/rad: 1° in is 520 N·m) would launch the leg by the bumper instead of the muscles.
[`perturbed_subjects`][] also perturbs the three PID gains (σ = 10 %, one factor each), and
[`recalibrated_subjects`][] then replaces them by each subject's own calibration to the
metronome timing (what a person does who keeps the metronome): a subject is a body, and the
gains are what that body needs to make the swing in T. A subject whose unassisted swing still
misses the timing after calibration (`calibration.FEASIBILITY`) is counted and excluded, never
averaged in.

**What is reported** ([`population_summary`][]): the median PR over the included subjects, its
5–95 % range and the share of subjects whose RMS τ_b falls, beside the nominal PR. The model is
deterministic: the spread says how much the effect depends on body mass, strength and start
posture within the model, not how people would respond. The paired Wilcoxon signed-rank test
(scipy.stats.wilcoxon, two-sided) of assisted against unassisted RMS τ_b is kept only where it
is informative: it tests whether the paired differences are centred on zero across the
modelled population, i.e. whether the sign of the effect is consistent under the modelled
inter-subject spread. When every subject has the same sign its p-value is the floor set by n
alone (2·2⁻ⁿ), which adds nothing to "share improved = 0 or 1"; such cells carry
`p_informative = False`. A profile that changes nothing (all paired differences exactly 0)
gets p = 1.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats
import scipy.stats.qmc

from .. import runtime
from .._float64 import require_float64
from ..models import DEFAULT_SUBSTEPS, MuscleLeg
from ..problems import calibrate
from ._reoptimise import _all_params, family_terms, onehot

SPREADS = {"mass": 0.10, "f_max": 0.15, "gains": 0.10, "start_angle_deg": 1.0}
N_SUBJECTS = 100


SAMPLINGS = ("random", "sobol")
# The population's independent standard normals, one per subject each: mass, RF, BF, start
# angle, kp, ki, kd.
_N_NORMALS = 7


def _standard_normals(n: int, seed: int, sampling: str) -> np.ndarray:
    """(7, n) standard normals: pseudo-random (`numpy.random.default_rng(seed)`, drawn row by
    row), or a scrambled Sobol sequence (`scipy.stats.qmc.Sobol`, seed `seed`) mapped through
    the normal quantile, whose sample averages of smooth functions converge faster."""
    if sampling == "random":
        return np.random.default_rng(seed).standard_normal((_N_NORMALS, n))
    if sampling == "sobol":
        sobol = scipy.stats.qmc.Sobol(_N_NORMALS, scramble=True, seed=seed)
        points = sobol.random_base2(max(0, math.ceil(math.log2(max(n, 1)))))[:n]
        return scipy.stats.norm.ppf(points).T
    raise ValueError(f"sampling {sampling!r}: choose from {', '.join(SAMPLINGS)}")


def perturbed_subjects(
    model: MuscleLeg,
    n: int,
    seed: int = 0,
    spreads=SPREADS,
    *,
    stop_follows_start: bool = True,
    sampling: str = "random",
) -> MuscleLeg:
    """A batch of `n` perturbed copies of `model` (leaves with a leading axis of size n).

    **Arguments:**

    - `model`: the nominal [`MuscleLeg`][].
    - `n`, `seed`: population size and random seed.
    - `spreads`: σ of each perturbation (`SPREADS`).
    - `stop_follows_start`: move the rear bumper by each subject's start-angle offset, so
      that every subject starts at rest on the stop, never inside it (module docstring).
      `False` keeps the stop where it is (the old, defective population; for comparison).
    - `sampling`: `"random"` (independent draws) or `"sobol"` (the first n points of a
      scrambled Sobol sequence: the same distribution, spread more evenly over it).

    **Returns:** a batched [`MuscleLeg`][]; the gains are perturbed, not recalibrated (see
    [`recalibrated_subjects`][]).
    """
    mass, rf_f, bf_f, angle, kp, ki, kd = _standard_normals(n, seed, sampling)

    def factor(sigma, normals):
        return np.exp(sigma * normals)

    leg = dataclasses.replace(model.leg, mass_kg=model.leg.mass_kg * factor(spreads["mass"], mass))
    rf = dataclasses.replace(model.rf, f_max_n=model.rf.f_max_n * factor(spreads["f_max"], rf_f))
    bf = dataclasses.replace(model.bf, f_max_n=model.bf.f_max_n * factor(spreads["f_max"], bf_f))
    c = model.controller
    offset = math.radians(spreads["start_angle_deg"]) * angle
    controller = dataclasses.replace(
        c,
        kp=c.kp * factor(spreads["gains"], kp),
        ki=c.ki * factor(spreads["gains"], ki),
        kd=c.kd * factor(spreads["gains"], kd),
        theta0_rad=c.theta0_rad + offset,
    )
    bumpers = model.bumpers
    if stop_follows_start:
        bumpers = dataclasses.replace(bumpers, back_rad=bumpers.back_rad + offset)
    batch = dataclasses.replace(
        model, leg=leg, rf=rf, bf=bf, bumpers=bumpers, controller=controller
    )
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x, float), (n,)), batch)


RECALIBRATION_ITERATIONS = 8
"""Levenberg–Marquardt iterations of a subject's recalibration, warm-started from its perturbed
gains: measured, every subject of the default populations that meets the timing after 25
iterations meets it after 8 (`tests/test_validate.py` checks the timing itself)."""


def recalibrated_subjects(
    subjects: MuscleLeg, freq_factor, *, iterations: int = RECALIBRATION_ITERATIONS
):
    """Each subject's own PID gains for the metronome timing at `freq_factor`.

    The calibration is [`calibrate`][]'s, batched over the subjects (and over frequencies, when
    `freq_factor` is an array of one factor per subject), warm-started from each subject's
    perturbed gains, which it replaces.

    **Arguments:**

    - `subjects`: a batched [`MuscleLeg`][] (e.g. from [`perturbed_subjects`][]).
    - `freq_factor`: k, a scalar or one per subject.
    - `iterations`: Levenberg–Marquardt iterations (static).

    **Returns:** `(calibrated, meets_timing, report)`: the recalibrated subjects, a numpy bool
    array (n,) saying whose unassisted swing meets `calibration.FEASIBILITY` (the others are to
    be excluded), and the `CalibrationReport`.
    """
    n = jax.tree.leaves(subjects)[0].shape[0]
    k = jnp.broadcast_to(jnp.asarray(freq_factor, float), (n,))
    calibrated, report = calibrate(k, subjects, iterations=iterations, warm_start=True)
    return calibrated, np.asarray(report.meets_timing, bool), report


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


def population_summary(assisted, unassisted, included=None):
    """Per-cell population statistics of PR over the included subjects (module docstring).

    **Arguments:**

    - `assisted`, `unassisted`: RMS τ_b per subject (n,), with and without the profile.
    - `included`: bool (n,), the subjects whose unassisted swing meets the timing (default:
      all); the others are counted in `n_excluded` and enter no statistic.

    **Returns:** a dict: `pr_median`, `pr_p05`, `pr_p95` (5–95 % range), `share_improved`
    (fraction of included subjects with lower RMS τ_b), `n_subjects` (included), `n_excluded`,
    and [`paired_significance`][]'s `pr_mean`, `pr_ci95`, `p_value`, with `p_informative`.
    """
    assisted, unassisted = np.asarray(assisted, float), np.asarray(unassisted, float)
    included = np.ones(assisted.shape, bool) if included is None else np.asarray(included, bool)
    a, u = assisted[included], unassisted[included]
    if a.size < 2:
        raise ValueError(
            f"population_summary: {a.size} subject(s) meet the timing, at least 2 are needed"
        )
    pr = (a - u) / u
    out = {
        "pr_median": float(np.median(pr)),
        "pr_p05": float(np.percentile(pr, 5)),
        "pr_p95": float(np.percentile(pr, 95)),
        "share_improved": float(np.mean(a < u)),
        "n_excluded": int(np.sum(~included)),
    }
    out.update(paired_significance(a, u))
    return out


def paired_significance(assisted, unassisted):
    """Mean PR, its 95 % t interval and the Wilcoxon signed-rank p-value over subjects.

    `p_informative` is False when every paired difference has the same sign (or all are zero):
    the p-value is then fixed by n alone (module docstring).
    """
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
    signs = np.sign(diff[diff != 0])
    informative = bool(signs.size and np.any(signs > 0) and np.any(signs < 0))
    return {
        "pr_mean": mean,
        "pr_ci95": [mean - half, mean + half],
        "p_value": p,
        "p_informative": informative,
        "n_subjects": n,
    }
