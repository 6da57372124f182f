"""The integrator: scan RK4 == diffrax RK4, convergence against a 16× finer grid."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxswing.models._integrate import rollout, rollout_diffrax
from jaxswing.models._params import LegParams, swing_task
from jaxswing.models._pendulum import pendulum_vector_field

LEG = LegParams()
X0 = jnp.array([np.radians(-20.0), 0.0])
U = jnp.linspace(6.0, -4.0, 20)


def field(t, x, u, leg):
    return pendulum_vector_field(t, x, u, leg)


@pytest.mark.parametrize("interpolation", ["zoh", "linear"])
def test_scan_rk4_equals_diffrax_rk4(interpolation):
    T = swing_task(0.9).swing_time_s
    a = rollout(field, X0, U, T, LEG, 20, interpolation)
    b = rollout_diffrax(field, X0, U, T, LEG, 20, interpolation)
    np.testing.assert_allclose(a.state, b.state, rtol=0, atol=1e-13)
    np.testing.assert_allclose(a.t, b.t, rtol=0, atol=1e-15)


@pytest.mark.parametrize("k", [0.8, 1.2])
@pytest.mark.parametrize("interpolation", ["zoh", "linear"])
def test_end_state_converged_against_16x_finer_grid(k, interpolation):
    T = swing_task(k).swing_time_s
    coarse = rollout(field, X0, U, T, LEG, 20, interpolation).final_state
    fine = rollout(field, X0, U, T, LEG, 320, interpolation).final_state
    assert float(jnp.max(jnp.abs(coarse - fine))) < 1e-8


def test_grid_lands_on_knot_times():
    T = 0.6
    traj = rollout(field, X0, U, T, LEG, 20)
    np.testing.assert_allclose(traj.t[:, 0], np.arange(20) * T / 20, atol=1e-15)
    np.testing.assert_allclose(traj.state[:-1, -1], traj.state[1:, 0], atol=0)
    # Zero-order hold: each interval carries its own knot torque, including its right end.
    np.testing.assert_array_equal(traj.torque_nm, np.repeat(np.asarray(U)[:, None], 21, axis=1))


def _dopri8(u, T, substeps, tol):
    """An adaptive Dopri8 reference solve, saved on `rollout`'s grid."""
    return rollout_diffrax(
        field,
        X0,
        u,
        T,
        LEG,
        substeps,
        solver=diffrax.Dopri8(),
        stepsize_controller=diffrax.PIDController(rtol=tol, atol=tol),
    )


def test_adaptive_reference_agrees():
    T = swing_task(1.1).swing_time_s
    ref = _dopri8(U, T, 20, tol=1e-12)
    fixed = rollout(field, X0, U, T, LEG, 20)
    assert float(jnp.max(jnp.abs(ref.state - fixed.state))) < 1e-8


def test_vmap_equals_loop():
    T = jnp.array([swing_task(k).swing_time_s for k in (0.8, 0.9, 1.1, 1.2)])
    us = jnp.stack([U * s for s in (1.0, 0.5, -0.3, 2.0)])
    batched = jax.vmap(lambda u, t: rollout(field, X0, u, t, LEG).final_state)(us, T)
    looped = jnp.stack([rollout(field, X0, u, t, LEG).final_state for u, t in zip(us, T)])
    np.testing.assert_allclose(batched, looped, rtol=0, atol=1e-14)


def test_adaptive_reference_under_jit_with_many_saves():
    """Save times computed as t0 + frac·Δt must not fall outside the solve's interval."""
    T = 0.505
    fn = jax.jit(lambda u: _dopri8(u, T, 40, tol=1e-10).final_state)
    ref = rollout(field, X0, U, T, LEG, 40).final_state
    assert float(jnp.max(jnp.abs(fn(U) - ref))) < 1e-8
