"""Eq. 3 on the muscle leg: gradients, batching, the weight limits, the work constraint."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxswing.nlp import _solver as nlp
from jaxswing.problems._calibration import calibrate
from jaxswing.problems._eq3 import (
    Eq3Problem,
    _problem,
    eq3_cost,
    eq3_terms,
    shooting_problem,
    solve_eq3,
)

WEIGHTS = (0.0, 0.99, 0.995, 0.999)


@pytest.fixture(scope="module")
def calibrated():
    models, report = calibrate([0.9, 1.1])
    assert bool(np.all(report.meets_timing))
    return [jax.tree_util.tree_map(lambda x, i=i: x[i], models) for i in range(2)]


@pytest.fixture(scope="module")
def weight_sweep(calibrated):
    """General and PW optima at 90 % NF across the weights, one compiled call."""
    model = calibrated[0]
    cases = [(w, pw) for w in WEIGHTS for pw in (False, True)]
    results = solve_eq3([model] * len(cases), [w for w, _ in cases], [pw for _, pw in cases])
    return dict(zip(cases, results))


def test_gradient_matches_finite_differences(calibrated):
    model = calibrated[1]
    u = jnp.asarray(np.random.default_rng(1).normal(1.0, 2.0, 20))
    cost = jax.jit(lambda u: eq3_cost(model, 0.995, u))
    g = jax.grad(cost)(u)
    for i in (0, 5, 13, 19):
        e = jnp.zeros(20).at[i].set(1e-5)
        fd = (cost(u + e) - cost(u - e)) / 2e-5
        assert abs(float(g[i]) - float(fd)) <= 1e-5 * float(jnp.max(jnp.abs(g)))


def test_shooting_derivatives_equal_the_black_box(calibrated):
    """The structured derivatives the solver uses (per-interval Jacobians and Hessians, the
    ∫τ_b² split interval by interval) equal plain AD through the whole swing."""
    substeps = 10
    model = calibrated[0]
    scale = eq3_terms(model, jnp.zeros(20), substeps)[0]
    # The swing amplifies round-off: at some torques two evaluation orders of the same rollout
    # already differ by 1e-8 in the cost, so derivatives can agree only to about that (a
    # wrong chain rule is wrong by O(1)).
    z = 2.0 * jnp.cos(jnp.arange(20.0) / 6.0)
    weights = jnp.concatenate([jnp.ones(1), jnp.linspace(-1.0, 2.0, 21)])

    @jax.jit
    def both(z, p):
        a = nlp._BlackBox(lambda z, p: _problem(z, p, substeps), p)
        b = nlp._Shooting(shooting_problem(substeps), p, z)
        va, ja, _, _ = a.derivatives(z, None)
        vb, jb, _, cache = b.derivatives(z, None)  # no path rows
        return (va, ja, a.hessian(z, weights, None)), (vb, jb, b.hessian(z, weights, cache))

    for pw in (0.0, 1.0):
        p = Eq3Problem(model=model, w=0.995, positive_work=pw, scale=scale)
        for x, y in zip(*both(z, p)):
            x, y = np.asarray(x), np.asarray(y)
            assert np.max(np.abs(x - y)) <= 1e-7 * np.max(np.abs(x))


def test_vmap_equals_loop(calibrated):
    us = jnp.asarray(np.random.default_rng(2).normal(0.0, 3.0, (2, 20)))
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *calibrated)
    vmapped = jax.vmap(lambda m, u: jnp.stack(eq3_terms(m, u)))(batch, us)
    looped = jnp.stack([jnp.stack(eq3_terms(m, u)) for m, u in zip(calibrated, us)])
    np.testing.assert_allclose(vmapped, looped, rtol=1e-12)


def test_every_problem_converges_and_still_swings(weight_sweep):
    for (w, pw), r in weight_sweep.items():
        assert r["converged"], (w, pw)
        assert r["theta_end_deg"] >= 29.0 - 1e-6
        assert abs(r["timing_error_s"]) < 0.1


def test_zero_weight_gives_zero_motor_torque(weight_sweep):
    for pw in (False, True):
        r = weight_sweep[(0.0, pw)]
        # An interior-point solution keeps bound-constrained torques a barrier-sized distance
        # (~1e-5 N·m here) inside τ ≥ 0: zero to well below the AK70-10's 0.012 N·m resolution.
        assert np.max(np.abs(r["torque_nm"])) < 1e-3
        assert abs(r["pr"]) < 1e-4


@pytest.mark.parametrize("pw", [False, True])
def test_larger_weight_trades_effort_for_bio_torque(weight_sweep, pw):
    rms = [weight_sweep[(w, pw)]["rms_bio_torque_nm"] for w in WEIGHTS]
    effort = [weight_sweep[(w, pw)]["motor_effort"] for w in WEIGHTS]
    assert all(b <= a + 1e-6 for a, b in itertools.pairwise(rms))
    assert all(b >= a - 1e-6 for a, b in itertools.pairwise(effort))
    assert rms[-1] < 0.9 * rms[0]


def test_positive_work_holds_and_costs_reduction(weight_sweep):
    for w in WEIGHTS[1:]:
        pw, general = weight_sweep[(w, True)], weight_sweep[(w, False)]
        assert np.all(pw["torque_nm"] >= -1e-9)
        assert pw["min_power_w"] >= -1e-9
        assert general["min_power_w"] < 0  # the general optimum brakes
        assert pw["pr"] >= general["pr"] - 1e-6
