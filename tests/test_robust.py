"""Robust profiles (`profiles._robust`): the CVaR objective, gradients through a batch of
subjects, zero spread giving the nominal design, Adam and the sample-average solve agreeing,
the paired comparison of held-out figures."""

import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxswing.models import DEFAULT_SUBSTEPS
from jaxswing.problems import DEFAULT_W, calibrate
from jaxswing.profiles import _robust as rb
from jaxswing.profiles._families import params_from_dict
from jaxswing.profiles._reoptimise import onehot, reoptimise
from jaxswing.profiles._validate import population_rms_bio_torque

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
    subjects, scales = rb.design_subjects(model, 1.1, 3, seed=11)
    f = "pkk"
    pw = 0.0
    u0 = jnp.asarray(rb._adam_start(f, params_from_dict(f, START), pw))
    t0 = 0.95

    def objective(x, objective):
        u, t = x[:-1], x[-1]
        params = rb._adam_params(u, pw)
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


@pytest.fixture(scope="module")
def nominal(model):
    """The nominal re-optimisation of a PKK profile on the calibrated subject at 1.1 NF."""
    from jaxswing.problems import unassisted_scale

    scale = float(np.asarray(unassisted_scale(jax.tree.map(lambda x: x[None], model)))[0])
    (r,) = reoptimise(
        [model], ["pkk"], [params_from_dict("pkk", START)], [False], DEFAULT_W, [scale]
    )
    assert r["converged"]
    return r


def test_zero_spread_gives_the_nominal_design(model, nominal):
    options = rb.RobustOptions(
        spread_scale=0.0, saa_subjects=3, steps=40, batch=2, restore_subjects=2
    )
    subjects, scales = rb.design_subjects(model, 1.1, 3, seed=3, spread_scale=0.0)
    # Zero spread: every subject is the nominal one (recalibration leaves its gains alone).
    for leaf, ref in zip(jax.tree.leaves(subjects), jax.tree.leaves(model)):
        np.testing.assert_allclose(leaf, np.broadcast_to(ref, leaf.shape), rtol=1e-9, atol=1e-12)
    # The sample-average problem from the same start is the nominal problem: same design.
    start = params_from_dict("pkk", START)
    (saa,) = rb.saa_reoptimise([(subjects, scales)], ["pkk"], [start], [False], DEFAULT_W, options)
    assert saa["converged"]
    np.testing.assert_allclose(saa["params_vec"], nominal["params_vec"], rtol=1e-6, atol=1e-6)
    assert saa["objective"] == pytest.approx(nominal["eq3_cost_smoothed"], rel=1e-9)
    # Adam from the nominal design stays at it (its gradient there is zero up to the swing
    # row's multiplier, which the augmented Lagrangian learns).
    stream = rb.design_subjects(model, 1.1, 80, seed=4, spread_scale=0.0)
    (adam,) = rb.optax_reoptimise(
        [stream], ["pkk"], [nominal["params_vec"]], [False], DEFAULT_W, options
    )
    vec = np.asarray(adam["params_vec"])
    everyone = jax.tree.map(lambda x: x[None], model)
    rms = np.asarray(
        population_rms_bio_torque(
            everyone,
            ["rms", "pkk", "pkk"],
            [np.zeros(4), nominal["params_vec"], vec],
            rows_per_device=1,
        )
    )[0]
    pr_nominal, pr_adam = (rms[1:] - rms[0]) / rms[0]
    assert abs(pr_adam - pr_nominal) < 1e-3
    np.testing.assert_allclose(vec, nominal["params_vec"], atol=0.05)


def test_adam_and_the_sample_average_solve_agree(model, nominal):
    """Both solvers on the same four subjects (Adam's every minibatch is the whole set, so that
    both minimise the same function): the same design, to 0.5 pp of held-out expected PR."""
    n = 4
    options = rb.RobustOptions(saa_subjects=n, steps=150, batch=n, restore_subjects=n)
    fixed, held = rb.design_populations([(model, 1.1, n, 21), (model, 1.1, 60, 22)])
    tiled = jax.tree.map(lambda x: jnp.concatenate([x] * options.steps), fixed)
    families, pw = ["pkk", "rms"], [False, True]
    starts = [nominal["params_vec"], np.array([0.0, 2.0, 0.0, 2.0])]
    saa = rb.saa_reoptimise([fixed] * 2, families, starts, pw, DEFAULT_W, options)
    adam = rb.optax_reoptimise([tiled] * 2, families, starts, pw, DEFAULT_W, options)
    assert all(r["converged"] for r in saa)
    vecs = [r["params_vec"] for r in adam + saa]
    rms = np.asarray(
        population_rms_bio_torque(held[0], ["rms"] + families * 2, [np.zeros(4), *vecs])
    )
    pr = (rms[:, 1:] - rms[:, :1]) / rms[:, :1]
    for i in range(2):
        gap_pp = 100 * (pr[:, i].mean() - pr[:, 2 + i].mean())
        assert abs(gap_pp) <= 0.5, (families[i], gap_pp)
    # The same objective on the fixed set, to the solvers' accuracy.
    for a, s, f, p in zip(adam, saa, families, pw):
        losses_a, _ = rb.subject_losses(
            rb._all_free(f, a["params_vec"]), jnp.asarray(onehot(f)), *fixed, DEFAULT_W
        )
        assert float(jnp.mean(losses_a)) == pytest.approx(s["objective"], rel=2e-3)


def test_adam_moves_a_design_past_the_swing_row_back_onto_it():
    """Adam held still (a vanishing learning rate): a start that ends 0.9° short of the swing
    row (0.8 NF, where the row is active) is moved onto it on the restoration set; one inside
    the row is left alone."""
    from jaxswing.profiles import population_terms

    models, _ = calibrate([0.8])
    m = jax.tree.map(lambda x: x[0], models)
    n = 4
    fixed = rb.design_subjects(m, 0.8, n, seed=23)
    options = rb.RobustOptions(
        steps=2, batch=n, learning_rate=1e-12, warmup_steps=1, restore_subjects=n
    )
    stream = jax.tree.map(lambda x: jnp.concatenate([x] * options.steps), fixed)
    past = params_from_dict("pkk", {"V1": 2.0, "V2": -2.0, "S": 5.0, "W": 2.0})
    inside = params_from_dict("pkk", {"V1": 2.0, "V2": 2.0, "S": 5.0, "W": 2.0})
    adam = rb.optax_reoptimise(
        [stream] * 2, ["pkk"] * 2, [past, inside], [False] * 2, DEFAULT_W, options
    )
    assert math.degrees(adam[0]["swing_margin_average_rad"]) < -0.5
    _, margins = population_terms(*fixed, ["pkk"] * 2, [a["params_vec"] for a in adam], DEFAULT_W)
    assert abs(math.degrees(margins[0])) < 1e-3
    assert float(margins[0]) == pytest.approx(adam[0]["swing_margin_rad"], abs=1e-9)
    assert not np.allclose(adam[0]["params_vec"], past, atol=1e-3)
    assert adam[1]["swing_margin_rad"] == adam[1]["swing_margin_average_rad"] > 0
    np.testing.assert_allclose(adam[1]["params_vec"], inside, atol=1e-8)


def test_acceptance_figures_over_cells():
    from jaxswing.pipeline._robust_stage import acceptance

    def block(mean, half, cvar, subject):
        return {
            "pr_mean": mean,
            "pr_ci95": [mean - half, mean + half],
            "pr_cvar90": cvar,
            "pr_nominal_subject": subject,
        }

    entries = [
        # The worst tenth 2 pp better, the mean within its interval, 1 pp lost on the nominal.
        {
            "name": "RMS",
            "freq_factor": 0.8,
            "nominal": block(-0.30, 0.004, -0.20, -0.31),
            "robust": block(-0.297, 0.004, -0.22, -0.30),
            "converged": True,
        },
        # The mean 1 pp worse, beyond its 0.4 pp interval; the tail unchanged.
        {
            "name": "PKK",
            "freq_factor": 1.2,
            "nominal": block(-0.30, 0.004, -0.20, -0.31),
            "robust": block(-0.29, 0.004, -0.20, -0.28),
            "converged": False,
        },
    ]
    a = acceptance(entries)
    assert a["cvar90_gain_pp"] == pytest.approx(1.0)
    assert a["worse_mean_cells"] == ["PKK 120% NF"]
    assert a["max_nominal_subject_loss_pp"] == pytest.approx(3.0)
    assert a["agreeing_cells"] == 1 and a["cells"] == 2


def test_options_refuse_an_unknown_saa_sampling():
    assert rb.RobustOptions().saa_sampling == "sobol"
    with pytest.raises(ValueError, match="saa_sampling 'lhs'"):
        rb.RobustOptions(saa_sampling="lhs")
