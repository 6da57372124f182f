"""Human-in-the-loop optimisation (jaxswing.hilo, sweeps/hilo.py, sweeps/hilo_benchmark.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from jaxswing import hilo

REPO = Path(__file__).resolve().parents[1]


def _quadratic(u, centre):
    return 0.5 * np.sum(((u - centre) / 0.4) ** 2, axis=-1) - 0.3


def test_gp_posterior_recovers_planted_quadratic_optimum():
    rng = np.random.default_rng(1)
    centre = np.array([0.3, 0.7])
    X = rng.uniform(size=(30, 2))
    y = _quadratic(X, centre) + 0.01 * rng.standard_normal(30)
    fit = hilo.fit_gp(X, y, use_prior=False)
    grid = hilo.design(2, 1024, seed=3)
    mean, _ = hilo.posterior(fit, X, y, None, grid, None)
    best = grid[np.argmin(mean)]
    assert np.linalg.norm(best - centre) < 0.08
    assert abs(mean.min() - (-0.3)) < 0.03
    assert fit.noise < 0.05
    # Noisy EI is largest near the optimum, not at the far corner.
    ei = hilo.noisy_expected_improvement(fit, X, y, None, grid, None)
    assert np.all(ei >= 0)
    assert np.linalg.norm(grid[np.argmax(ei)] - centre) < 0.25


def test_rho_zero_ignores_the_prior():
    rng = np.random.default_rng(2)
    X = rng.uniform(size=(12, 3))
    y = _quadratic(X, np.full(3, 0.5)) + 0.02 * rng.standard_normal(12)
    grid = hilo.design(3, 256, seed=0)
    s_a, s_b = rng.standard_normal(12), 10 * rng.standard_normal(12)
    sc_a, sc_b = rng.standard_normal(256), rng.standard_normal(256)
    fit_a = hilo.fit_gp(X, y, s_a, use_prior=False)
    fit_b = hilo.fit_gp(X, y, s_b, use_prior=False)
    assert fit_a.rho == 0.0 and fit_a == fit_b
    ma, sa = hilo.posterior(fit_a, X, y, s_a, grid, sc_a)
    mb, sb = hilo.posterior(fit_b, X, y, s_b, grid, sc_b)
    np.testing.assert_allclose(ma, mb, atol=1e-12)
    np.testing.assert_allclose(sa, sb, atol=1e-12)
    # The same fit with the prior switched on does move the mean: the test can fail.
    fit_c = hilo.fit_gp(X, y, s_b, use_prior=True)
    fit_c = type(fit_c)(**{**fit_c.__dict__, "rho": 1.0})
    mc, _ = hilo.posterior(fit_c, X, y, s_b, grid, sc_b)
    assert np.max(np.abs(mc - ma)) > 0.1


def test_a_helpful_prior_is_learned_and_a_misleading_one_is_not_followed():
    rng = np.random.default_rng(4)
    X = rng.uniform(size=(20, 2))
    truth = _quadratic(X, np.array([0.6, 0.4]))
    y = truth + 0.02 * rng.standard_normal(20)
    helpful = hilo.fit_gp(X, y, truth, use_prior=True)
    misleading = hilo.fit_gp(X, y, -truth, use_prior=True)
    assert helpful.rho > 0.7
    assert misleading.rho < 0.1


@pytest.mark.parametrize("family", ["rms", "pkk", "dismm"])
@pytest.mark.parametrize("positive_work", [False, True])
def test_every_cube_point_is_a_feasible_profile(family, positive_work):
    from jaxswing.profiles._families import is_feasible

    u = np.vstack(
        [
            hilo.design(hilo.n_dims(family), 256, 0),
            np.zeros(hilo.n_dims(family)),
            np.ones(hilo.n_dims(family)),
        ]
    )
    params = hilo.to_params(family, u, positive_work)
    assert all(is_feasible(family, p, positive_work, hilo.HILO_BOUNDS) for p in params)
    if positive_work:
        assert np.all(params[:, : {"rms": 3, "pkk": 2, "dismm": 4}[family]] >= 0)


def _synthetic_prior(family, n):
    u = hilo.design(hilo.n_dims(family), n, seed=0)
    return u, _quadratic(u, np.full(u.shape[1], 0.35))


@pytest.mark.parametrize("strategy", hilo.STRATEGIES)
def test_state_survives_stop_and_resume(tmp_path, strategy):
    family, n = "pkk", 256
    _, prior = _synthetic_prior(family, n)
    rng = np.random.default_rng(0)
    state = hilo.new_state(strategy, family, False, 1.2, 7, n, 0, prior)
    straight = hilo.optimiser_of(state)
    proposals = []
    for _ in range(7):
        i = straight.ask()
        cost = float(prior[i] + 0.05 * rng.standard_normal())
        straight.tell(i, cost)
        hilo.record_trial(state, i, cost)
        hilo.save_state(tmp_path / "state.json", state)  # stop here …
        state = hilo.load_state(tmp_path / "state.json")  # … and resume
        proposals.append(i)
    resumed = hilo.optimiser_of(state)
    assert resumed.ask() == straight.ask()
    assert [t["index"] for t in state["trials"]] == proposals
    assert resumed.recommend() == straight.recommend()


def test_corrupt_state_is_refused(tmp_path):
    path = tmp_path / "state.json"
    path.write_text("{not json")
    with pytest.raises(hilo.StateError):
        hilo.load_state(path)
    path.write_text(json.dumps({"schema": hilo.SCHEMA, "strategy": "bo", "family": "xyz"}))
    with pytest.raises(hilo.StateError):
        hilo.load_state(path)


def test_bo_prior_finds_the_optimum_of_a_person_its_prior_describes():
    family, n = "rms", 512
    u, prior = _synthetic_prior(family, n)
    rng = np.random.default_rng(3)
    opt = hilo.Optimiser("bo-prior", u, prior, seed=0)
    for _ in range(8):
        i = opt.ask()
        opt.tell(i, prior[i] + 0.05 * rng.standard_normal())
    assert prior[opt.recommend()] - prior.min() < 0.02


def test_a_proposal_takes_under_a_second():
    import time

    u, prior = _synthetic_prior("dismm", 1024)
    opt = hilo.Optimiser("bo-prior", u, prior, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(25):
        i = int(rng.integers(len(u)))
        opt.tell(i, prior[i] + 0.05 * rng.standard_normal())
    opt.ask()  # compile
    opt.tell(3, prior[3])
    t = time.perf_counter()
    opt.ask()
    assert time.perf_counter() - t < 1.0
