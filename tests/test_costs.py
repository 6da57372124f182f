"""Costs: gradients agree with central finite differences; surrogates track the exact values."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxswing.problems._costs import COSTS, exact_costs, surrogate_costs
from jaxswing.problems._pendulum_ocp import (
    DiscreteConfig,
    _problem,
    pendulum_problem,
    trajectory_of,
)

RNG = np.random.default_rng(0)
U = jnp.asarray(RNG.normal(2.0, 3.0, 20))


def _central_difference(fun, z, eps=1e-6):
    g = np.zeros(z.shape[0])
    for i in range(z.shape[0]):
        e = np.zeros(z.shape[0])
        e[i] = eps
        g[i] = (fun(z + e) - fun(z - e)) / (2 * eps)
    return g


@pytest.mark.parametrize("cost", COSTS)
@pytest.mark.parametrize("positive_work", [False, True])
def test_objective_gradient_matches_finite_differences(cost, positive_work):
    p = pendulum_problem(cost, positive_work, 0.9)
    config = DiscreteConfig()
    z = jnp.concatenate([U, jnp.array([9.0])])
    objective = jax.jit(lambda z: _problem(z, p, config)[0])
    g = jax.grad(objective)(z)
    fd = _central_difference(lambda z: float(objective(z)), np.asarray(z))
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7 * max(1.0, float(jnp.max(jnp.abs(g)))))


def test_constraint_jacobian_matches_finite_differences():
    p = pendulum_problem("rms", True, 1.1)
    config = DiscreteConfig()
    z = jnp.concatenate([U, jnp.array([9.0])])
    fun = jax.jit(lambda z: jnp.concatenate(_problem(z, p, config)[1:]))
    jac = jax.jacfwd(fun)(z)
    for i in (0, 7, 19):
        e = np.zeros(21)
        e[i] = 1e-6
        fd = (np.asarray(fun(z + e)) - np.asarray(fun(z - e))) / 2e-6
        np.testing.assert_allclose(jac[:, i], fd, rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("cost", ["rms", "energy", "impulse"])
def test_surrogates_track_exact_costs(cost):
    """The smooth surrogate, rescaled, is within its stated smoothing of the exact cost."""
    from jaxswing.problems._costs import REGULARISATION, SMOOTHING, reference_scales

    p = pendulum_problem(cost, False, 1.0)
    traj = trajectory_of(U, p)
    exact = exact_costs(U, traj, p.leg, p.task)
    sur = surrogate_costs(U, 0.0, traj, p.leg, p.task)[COSTS.index(cost)]
    tau, om = reference_scales(p.leg, p.task)
    T = p.task.swing_time_s
    reg = REGULARISATION * jnp.mean(U**2) / tau**2
    if cost == "rms":
        assert np.isclose(float(jnp.sqrt(sur) * tau), exact["rms"], rtol=1e-12)
    elif cost == "energy":
        value = (sur - reg) * tau * om * T
        assert 0 <= exact["energy"] - value <= SMOOTHING * tau * om * T
    else:
        value = (sur - reg) * tau * T
        assert 0 <= exact["impulse"] - value <= SMOOTHING * tau * T
