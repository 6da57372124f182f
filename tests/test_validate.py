"""Significance of profiles over a perturbed population: no effect from nothing, and a planted one."""

import jax
import numpy as np
import pytest

from jaxswing.problems._calibration import calibrate
from jaxswing.profiles._validate import (
    paired_significance,
    perturbed_subjects,
    population_rms_bio_torque,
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
