"""Significance of profiles over a perturbed population: no effect from nothing, and a planted one."""

import jax
import numpy as np
import pytest

from jaxswing.problems._calibration import calibrate
from jaxswing.profiles._validate import (
    paired_significance,
    perturbed_subjects,
    population_rms_bio_torque,
    population_summary,
    recalibrated_subjects,
)


@pytest.fixture(scope="module")
def population():
    models, _ = calibrate([1.1])
    model = jax.tree_util.tree_map(lambda x: x[0], models)
    subjects = perturbed_subjects(model, 100, seed=3)
    families = ["rms", "rms", "dismm"]
    params = [
        np.zeros(4),  # the null profile
        np.zeros(4),  # again, as a profile to test
        np.array([1.0, 3.0, 3.0, 0.5, -12.0, 5.0]),  # early flexion help: a planted effect
    ]
    return subjects, population_rms_bio_torque(subjects, families, params)


def test_population_is_perturbed(population):
    subjects, rms = population
    assert rms.shape == (100, 3)
    assert np.std(np.asarray(subjects.leg.mass_kg)) > 0.5
    assert np.std(rms[:, 0]) > 0.01 * np.mean(rms[:, 0])  # subjects really differ


def test_null_profile_has_no_effect(population):
    _, rms = population
    stats = paired_significance(rms[:, 1], rms[:, 0])
    assert stats["pr_mean"] == 0.0 and stats["p_value"] == 1.0
    assert stats["pr_ci95"][0] <= 0.0 <= stats["pr_ci95"][1]


def test_planted_effect_is_found(population):
    _, rms = population
    stats = paired_significance(rms[:, 2], rms[:, 0])
    assert stats["p_value"] < 1e-6
    assert stats["pr_ci95"][1] < 0.0  # a reduction, with its interval below zero


def test_pure_noise_is_not_significant():
    rng = np.random.default_rng(0)
    base = rng.uniform(5, 10, 100)
    noisy = base * (1 + 0.01 * rng.standard_normal(100))
    stats = paired_significance(noisy, base)
    assert stats["p_value"] > 0.05


# --- the population as a population of people on the rig --------------------------------------


@pytest.fixture(scope="module")
def nominal_80():
    models, _ = calibrate([0.8])
    return jax.tree_util.tree_map(lambda x: x[0], models)


def _start_bumper_torque(subjects):
    from jaxswing.models._leg import bumper_torque, initial_state

    x0 = jax.vmap(initial_state)(subjects)
    return np.asarray(jax.vmap(bumper_torque)(x0[:, 0], x0[:, 1], subjects.bumpers))


def test_no_subject_starts_in_the_stop(nominal_80):
    subjects = perturbed_subjects(nominal_80, 200, seed=5)
    offsets = np.asarray(subjects.controller.theta0_rad) - nominal_80.controller.theta0_rad
    assert np.sum(offsets < 0) > 50  # about half start behind the nominal stop
    assert np.all(_start_bumper_torque(subjects) == 0.0)
    # The defect this guards against: the stop left at -20 deg launches half of them.
    old = perturbed_subjects(nominal_80, 200, seed=5, stop_follows_start=False)
    launched = _start_bumper_torque(old) > 1.0
    assert np.array_equal(launched, offsets < -1e-4) and launched.sum() > 50


def test_recalibrated_subjects_hit_the_timing(nominal_80):
    from jaxswing.models import swing_report

    subjects = perturbed_subjects(nominal_80, 20, seed=7)
    perturbed = jax.vmap(swing_report)(subjects)
    calibrated, meets, _ = recalibrated_subjects(subjects, 0.8)
    assert meets.sum() >= 18
    after = jax.vmap(swing_report)(calibrated)
    err = np.abs(np.asarray(after.timing_error_frac))[meets]
    assert np.all(err < 0.03) and np.all(np.abs(np.asarray(after.theta_end_deg) - 30.0)[meets] < 1)
    # The perturbation alone (gains not recalibrated) is what misses: recalibration must matter.
    assert np.max(np.abs(np.asarray(perturbed.timing_error_frac))) > 2 * np.max(err)
    # The body stays perturbed; only the gains change.
    np.testing.assert_array_equal(calibrated.leg.mass_kg, subjects.leg.mass_kg)
    assert not np.allclose(calibrated.controller.kp, subjects.controller.kp)


def test_population_summary_excludes_and_reports():
    rng = np.random.default_rng(1)
    base = rng.uniform(5, 10, 50)
    assisted = base * (1 - rng.uniform(0.05, 0.15, 50))
    included = np.ones(50, bool)
    included[:5] = False
    assisted[:5] = 1e3  # excluded subjects must not enter any statistic
    s = population_summary(assisted, base, included)
    pr = (assisted[5:] - base[5:]) / base[5:]
    assert s["n_subjects"] == 45 and s["n_excluded"] == 5
    assert s["pr_median"] == pytest.approx(np.median(pr))
    assert s["pr_p05"] == pytest.approx(np.percentile(pr, 5))
    assert s["pr_p95"] == pytest.approx(np.percentile(pr, 95))
    assert s["share_improved"] == 1.0
    assert not s["p_informative"]  # unanimous signs: p is the floor for n
    mixed = base * (1 + 0.05 * rng.standard_normal(50))
    m = population_summary(mixed, base)
    assert 0.0 < m["share_improved"] < 1.0 and m["p_informative"]


def test_sobol_subjects_average_closer_and_random_ones_keep_their_stream():
    """A Sobol population has the validation's distribution with sample averages of a smooth
    function far nearer the exact value than independent draws'; the random population is the
    seeded stream, draw for draw; an unknown sampling is refused by name."""
    from jaxswing.models import muscle_leg
    from jaxswing.profiles._validate import SPREADS

    model = muscle_leg()
    n, sigma = 256, SPREADS["mass"]
    exact = np.exp(sigma**2 / 2)  # E[exp(σ Z)]: the mean mass factor
    sobol = perturbed_subjects(model, n, seed=11, sampling="sobol")
    factor = np.asarray(sobol.leg.mass_kg) / model.leg.mass_kg
    assert abs(np.mean(factor) - exact) < 1e-4
    np.testing.assert_allclose(np.std(np.log(factor)), sigma, rtol=0.02)
    again = perturbed_subjects(model, n, seed=11, sampling="sobol")
    np.testing.assert_array_equal(np.asarray(again.rf.f_max_n), np.asarray(sobol.rf.f_max_n))
    errors = []
    for seed in range(8):
        random = perturbed_subjects(model, n, seed=seed)
        f = np.asarray(random.leg.mass_kg) / model.leg.mass_kg
        if seed == 0:
            z = np.random.default_rng(0).standard_normal(n)  # the stream's first n draws
            np.testing.assert_allclose(f, np.exp(sigma * z), rtol=1e-15)
        errors.append(abs(np.mean(f) - exact))
    assert np.median(errors) > 10 * abs(np.mean(factor) - exact)
    with pytest.raises(ValueError, match="sampling 'halton'"):
        perturbed_subjects(model, 4, sampling="halton")
