"""Re-optimisation of family profiles on the muscle leg: structured derivatives, convergence,
bounds, and never worse than the fitted start."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxswing.models._leg import DEFAULT_SUBSTEPS
from jaxswing.nlp import _solver as nlp
from jaxswing.problems._calibration import calibrate
from jaxswing.problems._eq3 import DEFAULT_W, eq3_terms
from jaxswing.profiles import _reoptimise as ro
from jaxswing.profiles._families import FamilyBounds, is_feasible, params_from_dict

SUBSTEPS = DEFAULT_SUBSTEPS  # the muscle leg needs 40 RK4 steps per knot (leg.py)
DERIVATIVE_SUBSTEPS = 10  # the derivatives agree on any grid; a short one compiles faster
STARTS = {
    "rms": {"P1": -3.0, "P2": 2.0, "P3": 1.0, "L": -4.0},
    "pkk": {"V1": -2.0, "V2": 1.5, "S": -10.0, "W": 2.0},
    # Near the fits the sweep starts from (from far-off starts DISMM can stall near 1e-5).
    "dismm": {"D1": -2.5, "D2": 1.0, "D3": 2.0, "D4": -0.5, "C1": -12.0, "C2": -5.0},
}


@pytest.fixture(scope="module")
def model():
    models, _ = calibrate([0.9])
    return jax.tree.map(lambda x: x[0], models)


def _problem(model, family, positive_work=False, substeps=SUBSTEPS):
    vec = params_from_dict(family, STARTS[family])
    scale = float(eq3_terms(model, jnp.zeros(20), substeps)[0])
    return ro.FamilyProblem(
        model=model,
        family_onehot=jnp.asarray(ro.onehot(family)),
        w=DEFAULT_W,
        positive_work=float(positive_work),
        scale=scale,
        z0=jnp.asarray(ro.padded_start(family, vec)),
    )


@jax.jit
def _both(z, p):
    a = nlp._BlackBox(lambda z, p: ro._problem(z, p, DERIVATIVE_SUBSTEPS), p)
    b = nlp._Shooting(ro.shooting_problem(DERIVATIVE_SUBSTEPS), p, z)
    va, ja, _, _ = a.derivatives(z, None)
    vb, jb, _, cache = b.derivatives(z, None)  # no path rows
    weights = jnp.concatenate([jnp.ones(1), jnp.linspace(-1.0, 2.0, va.shape[0] - 1)])
    return (va, ja, a.hessian(z, weights, None)), (vb, jb, b.hessian(z, weights, cache))


@pytest.mark.parametrize("family", ["rms", "pkk", "dismm"])
def test_shooting_derivatives_equal_the_black_box(model, family):
    p = _problem(model, family, substeps=DERIVATIVE_SUBSTEPS)
    for x, y in zip(*_both(p.z0, p)):
        x, y = np.asarray(x), np.asarray(y)
        # The swing amplifies round-off (tests/test_assist.py): agreement to ~1e-8 relative.
        assert np.max(np.abs(x - y)) <= 1e-7 * np.max(np.abs(x))


def test_reoptimisation_converges_within_bounds_and_improves_the_start(model):
    families = ["rms", "pkk", "dismm", "rms", "dismm"]
    pws = [False, False, False, True, True]
    starts = [params_from_dict(f, STARTS[f]) for f in families]
    starts[3] = params_from_dict("rms", {"P1": 0.5, "P2": 2.0, "P3": 0.5, "L": -4.0})
    starts[4] = params_from_dict(
        "dismm", {"D1": 0.5, "D2": 1.0, "D3": 2.0, "D4": 0.5, "C1": -12.0, "C2": -5.0}
    )
    scale = float(eq3_terms(model, jnp.zeros(20), SUBSTEPS)[0])
    out = ro.reoptimise(
        [model] * 5, families, starts, pws, DEFAULT_W, [scale] * 5, substeps=SUBSTEPS
    )
    bounds = FamilyBounds()
    for family, pw, start, r in zip(families, pws, starts, out):
        assert r["converged"], (family, pw, r["dual_infeasibility"])
        assert bool(is_feasible(family, jnp.asarray(r["params_vec"]), pw, bounds))
        onehot = jnp.asarray(ro.onehot(family))
        bio, motor, _, _ = ro.family_terms(
            model, onehot, ro._all_params(family, jnp.asarray(start)), SUBSTEPS
        )
        start_cost = (DEFAULT_W * bio + (1 - DEFAULT_W) * motor) / scale
        assert r["eq3_cost"] <= float(start_cost)
        # The exact profile's cost is close to the rounded one the solver minimised.
        assert abs(r["eq3_cost"] / r["eq3_cost_smoothed"] - 1) < 5e-3


def test_start_torques_are_pushed_inside_their_bounds():
    vec = params_from_dict("rms", {"P1": 0.0, "P2": 1e-9, "P3": 25.0, "L": -4.0})
    pw = ro.padded_start("rms", vec, positive_work=True)
    general = ro.padded_start("rms", -vec, positive_work=False)
    push = ro.BOUND_PUSH_NM
    np.testing.assert_allclose(pw[:4], [push, push, 25.0 - push, -4.0])
    np.testing.assert_allclose(general[:4], [0.0, -1e-9, -25.0 + push, 4.0])
    assert np.all(pw[4:] == 0) and pw.shape == (ro.N_PAD,)


def test_a_fit_on_the_positive_work_bound_reaches_the_better_optimum():
    """The RMS-PW fit at 0.8 NF has P1 = P2 = 0 on their bound. Started there, the barrier's
    first steps are degenerate and round-off decided between two KKT points (eq. 3 cost 0.951
    and 0.887); pushed inside the bounds, fits 1e-9 apart both reach the better one."""
    models, _ = calibrate([0.8])
    model = jax.tree.map(lambda x: x[0], models)
    fit = {"P1": 0.0, "P2": 0.0, "P3": 12.412204310229754, "L": -0.546223533547959}
    starts = [
        params_from_dict("rms", fit),
        params_from_dict("rms", {**fit, "P1": 3e-9, "P2": 4e-9, "L": -0.546223528}),
    ]
    scale = float(eq3_terms(model, jnp.zeros(20), SUBSTEPS)[0])
    out = ro.reoptimise([model] * 2, ["rms"] * 2, starts, [True, True], DEFAULT_W, [scale] * 2)
    assert all(r["converged"] for r in out)
    assert abs(out[0]["eq3_cost"] / out[1]["eq3_cost"] - 1) < 1e-9
    assert out[0]["eq3_cost"] < 0.9, out[0]["eq3_cost"]
