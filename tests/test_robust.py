"""Robust profiles (`profiles._robust`): the CVaR objective, gradients through a batch of
subjects, the paired comparison of held-out figures. docs/robust.md says what is not yet
shown (Adam and the sample-average solve agreeing; zero spread giving the nominal design)."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxswing.models import DEFAULT_SUBSTEPS
from jaxswing.problems import DEFAULT_W, calibrate
from jaxswing.profiles import _robust as rb
from jaxswing.profiles._families import params_from_dict
from jaxswing.profiles._reoptimise import onehot

ROOT = Path(__file__).resolve().parents[1]
# The nominal solve's grid: on a 10-step grid the stiff bumper contact makes a subject's loss
# jump (by 3 % for a 1e-5 change of a torque parameter, measured), on 40 it is smooth.
SUBSTEPS = DEFAULT_SUBSTEPS
START = {"V1": 2.0, "V2": 0.5, "S": -5.0, "W": 2.0}  # a PKK profile away from any optimum


@pytest.fixture(scope="module")
def model():
    models, _ = calibrate([1.1])
    return jax.tree.map(lambda x: x[0], models)


def test_cvar_objective_is_the_mean_of_the_worst_tail():
    rng = np.random.default_rng(5)
    losses = rng.lognormal(0.0, 0.4, 200)
    worst = np.sort(losses)[-20:]  # the worst tenth of 200
    assert rb.cvar(losses) == pytest.approx(np.mean(worst), rel=1e-14)
    # Rockafellar–Uryasev: the objective is convex piecewise linear in t with kinks at the
    # sample, so its minimum over t is at a sample point, and equals the CVaR there.
    values = np.array([float(rb.risk(jnp.asarray(losses), t, "cvar90")) for t in losses])
    assert values.min() == pytest.approx(np.mean(worst), rel=1e-12)
    assert losses[values.argmin()] == pytest.approx(np.sort(losses)[-21], rel=1e-14)
    # Anywhere else it is larger (an upper bound that the design tightens).
    assert float(rb.risk(jnp.asarray(losses), np.median(losses), "cvar90")) > np.mean(worst)
    assert float(rb.risk(jnp.asarray(losses), 0.0, "mean")) == pytest.approx(np.mean(losses))


def test_gradients_through_the_subject_batch_agree_with_finite_differences(model):
    subjects, scales = rb.design_subjects(model, 3, seed=11)
    f = "pkk"
    pw = 0.0
    u0 = jnp.asarray(np.r_[np.asarray(rb.to_unconstrained(f, params_from_dict(f, START))), 0, 0, 0])
    t0 = 0.95

    def objective(x, objective):
        u, t = x[:-1], x[-1]
        params = rb._unconstrained_params(u, pw)
        losses, _ = rb.subject_losses(
            params, jnp.asarray(onehot(f)), subjects, scales, DEFAULT_W, SUBSTEPS
        )
        return rb.risk(losses, t, objective)

    x0 = jnp.concatenate([u0, jnp.array([t0])])
    for which in ("mean", "cvar90"):
        fn = jax.jit(lambda x, which=which: objective(x, which))
        grad = np.asarray(jax.jit(jax.grad(lambda x, which=which: objective(x, which)))(x0))
        h = 1e-5
        fd = np.array(
            [(fn(x0.at[i].add(h)) - fn(x0.at[i].add(-h))) / (2 * h) for i in (0, 1, 2, 6)]
        )
        np.testing.assert_allclose(grad[[0, 1, 2, 6]], fd, rtol=1e-5, atol=1e-8)
        assert np.all(grad[3:6] == 0)  # padding does not act
        assert np.abs(grad[:3]).max() > 1e-3  # the profile's parameters do act


def test_paired_comparison_finds_a_planted_tail_gain():
    rng = np.random.default_rng(2)
    nominal = -0.2 + 0.05 * rng.standard_normal(1000)
    robust = np.where(nominal > np.quantile(nominal, 0.9), nominal - 0.03, nominal)
    c = rb.paired_comparison(nominal, robust)
    # The gain reorders the tail, so the expected difference comes from sorting both.
    expected = np.mean(np.sort(robust)[-100:]) - np.mean(np.sort(nominal)[-100:])
    assert c["pr_cvar90_diff"] == pytest.approx(expected, rel=1e-12) and expected < -0.01
    assert c["pr_mean_diff"] == pytest.approx(-0.003, rel=1e-12)
    assert c["pr_cvar90_diff_ci95"][1] < 0 and c["p_value"] < 1e-6
    same = rb.paired_comparison(nominal, nominal)
    assert same["p_value"] == 1.0 and same["pr_cvar90_diff"] == 0.0
