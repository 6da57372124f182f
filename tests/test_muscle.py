"""Tests of the Hill-type muscle–tendon unit (jaxswing.models._muscle; docs/models.md)."""

import dataclasses
import math
from functools import partial

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxswing.models import _muscle as m

# Before any array exists (the imports above create none).
jax.config.update("jax_enable_x64", True)

RF = m.RECTUS_FEMORIS
BF = m.BICEPS_FEMORIS
MUSCLES = pytest.mark.parametrize("params", [RF, BF], ids=["RF", "BF"])
THETAS_DEG = (-20.0, 0.0, 30.0)
ACTIVATIONS = (0.01, 0.2, 1.0)


def _equilibrium(params, activation, theta_deg):
    l_mtc = m.mtc_length(params, math.radians(theta_deg))
    return m.isometric_fiber_length(params, activation, l_mtc), l_mtc


# --------------------------------------------------------------------------------------------
# Curve identities


@MUSCLES
def test_force_length_peak_and_width(params):
    w = params.fl_width
    assert m.force_length(params, 1.0) == 1.0
    np.testing.assert_allclose(m.force_length(params, [1.0 - w, 1.0 + w]), 0.05, rtol=1e-12)
    assert jax.grad(m.force_length, argnums=1)(params, 1.0) == 0.0


@MUSCLES
def test_force_length_needs_no_smoothing(params):
    # f_l is used as published: u²·|u| is the exact |u|³, and it is C² so its gradient is finite
    # and continuous through l̃ = 1.
    l_norm = jnp.linspace(0.1, 1.9, 1001)
    exact = jnp.exp(math.log(0.05) * jnp.abs((l_norm - 1.0) / params.fl_width) ** 3)
    np.testing.assert_allclose(m.force_length(params, l_norm), exact, rtol=1e-13)
    d2 = jax.vmap(jax.grad(jax.grad(m.force_length, argnums=1), argnums=1), (None, 0))
    curvature = d2(params, jnp.array([1.0 - 1e-6, 1.0, 1.0 + 1e-6]))
    assert np.all(np.isfinite(curvature)) and np.max(np.abs(curvature)) < 1e-3


@MUSCLES
def test_force_velocity_identities(params):
    assert m.force_velocity(params, 0.0) == 1.0
    np.testing.assert_allclose(m.force_velocity(params, -1.0), 0.0, atol=1e-15)
    np.testing.assert_allclose(m.force_velocity(params, 1.0), params.fv_n, rtol=1e-15)
    # Continuous at the branch join; increasing on both branches.
    np.testing.assert_allclose(m.force_velocity(params, [-1e-9, 1e-9]), 1.0, atol=1e-7)
    v = jnp.linspace(-1.0, 3.0, 2001)
    assert np.all(np.diff(np.asarray(m.force_velocity(params, v))) > 0.0)


@MUSCLES
def test_exact_inverse_force_velocity_round_trips(params):
    v_norm = jnp.linspace(-1.0, 1.0, 401)  # both branches, up to the cap at ṽ = 1
    fv = m.force_velocity(params, v_norm)
    v_back = m.inverse_force_velocity(params, fv, smooth=False)
    np.testing.assert_allclose(v_back, v_norm, atol=1e-12)


@MUSCLES
def test_smooth_inverse_force_velocity_round_trips(params):
    # Away from the branch join (|f_v − 1| ≫ fv_join_width) and the cap the smoothed inverse is
    # the exact one; at ṽ = 0 it is exact by construction. Nearer the cap (ṽ > 0.3) the cap's
    # softplus shifts ṽ (1e-4 at ṽ = 0.5, 0.1 at ṽ = 1) while f_v moves < 0.14 %.
    v_norm = jnp.concatenate(
        [jnp.linspace(-1.0, -0.05, 96), jnp.zeros(1), jnp.linspace(0.01, 0.3, 30)]
    )
    fv = m.force_velocity(params, v_norm)
    np.testing.assert_allclose(m.inverse_force_velocity(params, fv), v_norm, atol=1e-6)


# --------------------------------------------------------------------------------------------
# Each smoothing changes forces by < 1 %


@MUSCLES
def test_series_elastic_smoothing_below_one_percent(params):
    strain = jnp.linspace(-0.05, 0.1, 20001)  # up to 6 F_max
    smooth = m.series_elastic_force(params, strain)
    exact = m.series_elastic_force(params, strain, smooth=False)
    change = np.max(np.abs(smooth - exact)) / params.f_max_n
    assert 0.0 < change < 0.01


@MUSCLES
@pytest.mark.parametrize("curve", [m.parallel_elastic_force, m.buffer_force])
def test_fibre_elastic_smoothing_below_one_percent(params, curve):
    l_norm = jnp.linspace(0.1, 1.8, 20001)
    change = np.max(np.abs(curve(params, l_norm) - curve(params, l_norm, smooth=False)))
    assert 0.0 < change / params.f_max_n < 0.01


@MUSCLES
def test_force_velocity_join_and_cap_smoothing_below_one_percent(params):
    # The smoothed inverse, fed back through the exact f_v, must reproduce the (hard-capped)
    # f_v it was given: the active force a·f_l·f_v·F_max then changes by < 1 % of itself.
    fv = jnp.linspace(0.0, 3.0, 60001)
    reproduced = m.force_velocity(params, m.inverse_force_velocity(params, fv))
    target = jnp.minimum(fv, params.fv_n)
    change = np.max(np.abs(reproduced - target) / jnp.maximum(target, 1.0))
    assert 0.0 < change < 0.01
    # The join: both branches vanish at f_v = 1, so rest stays exactly at rest.
    assert m.inverse_force_velocity(params, 1.0) == 0.0


@MUSCLES
def test_activation_floor_below_one_percent(params):
    a = jnp.linspace(-0.5, 1.0, 30001)
    smooth = m._effective_activation(params, a, True)
    exact = m._effective_activation(params, a, False)
    # At most 1e-4 of full activation: < 0.01 % of F_max in active force.
    assert 0.0 < np.max(np.abs(smooth - exact)) < 1e-4
    # Invisible at and above the pre-stimulation.
    a_phys = jnp.linspace(params.stim_min, 1.0, 101)
    np.testing.assert_allclose(m._effective_activation(params, a_phys, True), a_phys, atol=1e-15)


@MUSCLES
def test_stimulation_clip_smoothing_below_one_percent(params):
    stim = jnp.linspace(-1.0, 2.0, 30001)
    smooth = m.clip_stimulation(params, stim)
    exact = m.clip_stimulation(params, stim, smooth=False)
    assert 0.0 < np.max(np.abs(smooth - exact)) < 0.01
    assert np.all(smooth >= params.stim_min - 1e-12)
    assert np.all(smooth <= params.stim_max + 1e-12)
    # A muscle the controller switches off (S = 0) sits at the pre-stimulation.
    np.testing.assert_allclose(m.clip_stimulation(params, 0.0), params.stim_min, atol=1e-7)


@MUSCLES
@pytest.mark.parametrize("activation", ACTIVATIONS)
def test_all_smoothings_together_change_isometric_force_below_one_percent(params, activation):
    theta = jnp.radians(jnp.linspace(-25.0, 35.0, 13))
    l_mtc = m.mtc_length(params, theta)
    forces = []
    for smooth in (True, False):
        l_ce = m.isometric_fiber_length(params, activation, l_mtc, smooth=smooth)
        forces.append(m.muscle_force(params, l_ce, l_mtc, smooth=smooth))
    assert np.max(np.abs(forces[0] - forces[1])) < 0.01 * params.f_max_n


# --------------------------------------------------------------------------------------------
# Passive elements: sign and onset


@MUSCLES
def test_parallel_elastic_onset_at_optimal_length(params):
    below = jnp.linspace(0.1, 1.0, 101)
    above = jnp.linspace(1.0 + 1e-3, 1.8, 101)
    assert np.all(m.parallel_elastic_force(params, below, smooth=False) == 0.0)
    assert np.all(m.parallel_elastic_force(params, above, smooth=False) > 0.0)
    # Smooth: ≥ 0 everywhere, negligible a little below l_opt, increasing.
    smooth = m.parallel_elastic_force(params, jnp.concatenate([below, above]))
    assert np.all(smooth >= 0.0) and np.all(np.diff(np.asarray(smooth)) >= 0.0)
    assert m.parallel_elastic_force(params, 0.95) < 1e-6 * params.f_max_n
    np.testing.assert_allclose(
        m.parallel_elastic_force(params, 1.0 + params.fl_width), params.f_max_n, rtol=1e-12
    )


@MUSCLES
def test_series_elastic_zero_for_slack_tendon(params):
    slack = jnp.linspace(-0.1, 0.0, 101)
    taut = jnp.linspace(1e-4, 0.1, 101)
    assert np.all(m.series_elastic_force(params, slack, smooth=False) == 0.0)
    assert np.all(m.series_elastic_force(params, taut, smooth=False) > 0.0)
    assert m.series_elastic_force(params, -0.005) < 1e-6 * params.f_max_n
    np.testing.assert_allclose(
        m.series_elastic_force(params, params.se_ref_strain), params.f_max_n, rtol=1e-12
    )
    # muscle_force is the tendon force of l_SE = l_MTC − l_CE.
    l_mtc = params.l_slack_m + params.l_opt_m
    assert m.muscle_force(params, params.l_opt_m + 1e-3, l_mtc, smooth=False) == 0.0
    assert m.muscle_force(params, params.l_opt_m - 1e-3, l_mtc, smooth=False) > 0.0


@MUSCLES
def test_buffer_only_below_one_minus_w(params):
    onset = 1.0 - params.fl_width
    assert np.all(m.buffer_force(params, jnp.linspace(onset, 1.8, 101), smooth=False) == 0.0)
    assert np.all(m.buffer_force(params, jnp.linspace(0.1, onset - 1e-3, 101), smooth=False) > 0)
    assert m.buffer_force(params, onset + 0.05) < 1e-6 * params.f_max_n
    assert np.all(m.buffer_force(params, jnp.linspace(0.1, 1.8, 101)) >= 0.0)


# --------------------------------------------------------------------------------------------
# Geometry and torque signs


def test_torque_signs_match_flexion_and_extension():
    force = jnp.array([0.0, 10.0, 500.0])
    assert np.all(m.hip_torque(RF, force[1:]) > 0.0)  # flexor
    assert np.all(m.hip_torque(BF, force[1:]) < 0.0)  # extensor
    np.testing.assert_allclose(m.hip_torque(RF, 100.0), 100.0 * RF.moment_arm_m)
    np.testing.assert_allclose(m.hip_torque(BF, 100.0), -100.0 * BF.moment_arm_m)


def test_mtc_length_shortens_for_flexor_lengthens_for_extensor():
    theta = jnp.radians(jnp.linspace(-30.0, 40.0, 71))
    assert np.all(np.diff(np.asarray(m.mtc_length(RF, theta))) < 0.0)
    assert np.all(np.diff(np.asarray(m.mtc_length(BF, theta))) > 0.0)
    for params in (RF, BF):
        # At φ = φ_ref (θ = π − φ_ref) the MTC is at l_slack + l_opt; the slope is ∓ρ·r.
        theta_ref = math.pi - params.phi_ref_rad
        np.testing.assert_allclose(
            m.mtc_length(params, theta_ref), params.l_slack_m + params.l_opt_m, rtol=1e-14
        )
        slope = jax.grad(m.mtc_length, argnums=1)(params, 0.0)
        np.testing.assert_allclose(slope, -params.flexion_sign * params.rho * params.moment_arm_m)


@pytest.mark.parametrize("theta_deg", THETAS_DEG)
def test_passive_torques_are_small_and_signed(theta_deg):
    # At the pre-stimulation the muscles hold a few N·m at most, each in its own direction.
    torques = []
    for params in (RF, BF):
        l_ce, l_mtc = _equilibrium(params, params.stim_min, theta_deg)
        torques.append(m.hip_torque(params, m.muscle_force(params, l_ce, l_mtc)))
    assert 0.0 < torques[0] < 6.0
    assert -6.0 < torques[1] < 0.0


# --------------------------------------------------------------------------------------------
# Isometric equilibrium and the fibre ODE


@MUSCLES
@pytest.mark.parametrize("activation", ACTIVATIONS)
@pytest.mark.parametrize("smooth", [True, False], ids=["smooth", "exact"])
def test_isometric_equilibrium_is_at_rest(params, activation, smooth):
    theta = jnp.radians(jnp.linspace(-25.0, 35.0, 13))
    l_mtc = m.mtc_length(params, theta)
    l_ce = m.isometric_fiber_length(params, activation, l_mtc, smooth=smooth)
    forces = m.element_forces(params, activation, l_ce, l_mtc, smooth=smooth)
    np.testing.assert_allclose(forces.force_velocity, 1.0, atol=1e-10)
    active = activation * m.force_length(params, l_ce / params.l_opt_m) * params.f_max_n
    np.testing.assert_allclose(
        forces.series_elastic_n + forces.buffer_n,
        active + forces.parallel_elastic_n,
        atol=1e-9 * params.f_max_n,
    )
    np.testing.assert_allclose(forces.contractile_n, active, atol=1e-9 * params.f_max_n)

    def velocity(l_ce_m):
        return m.fiber_velocity(params, activation, l_ce_m, l_mtc, smooth=smooth)

    assert np.max(np.abs(velocity(l_ce))) < 1e-10
    # A fibre a little longer shortens (slack tendon), a little shorter lengthens: stable.
    assert np.all(velocity(l_ce + 1e-4) < 0.0)
    assert np.all(velocity(l_ce - 1e-4) > 0.0)


@jax.jit
@partial(jax.vmap, in_axes=(None, None, 0, 0))
def _integrate_fibre(params, activation, l_mtc, l_ce0):
    term = diffrax.ODETerm(lambda t, l_ce, args: m.fiber_velocity(params, activation, l_ce, l_mtc))
    solution = diffrax.diffeqsolve(
        term,
        diffrax.Tsit5(),
        t0=0.0,
        t1=1.0,
        dt0=1e-4,
        y0=l_ce0,
        saveat=diffrax.SaveAt(ts=jnp.linspace(0.0, 1.0, 101)),
        stepsize_controller=diffrax.PIDController(rtol=1e-10, atol=1e-13),
        max_steps=100_000,
    )
    return solution.ys


@MUSCLES
@pytest.mark.parametrize("activation", ACTIVATIONS)
def test_fibre_ode_stays_at_isometric_equilibrium(params, activation):
    # Constant activation, fixed l_MTC (θ = −20°, 0°, 30°): from the equilibrium the fibre stays
    # put; from 3 mm too long or too short it returns within 1 s (the equilibrium is stable;
    # the slowest case, full activation and lengthening, relaxes at about 10/s).
    theta = jnp.radians(jnp.repeat(jnp.array(THETAS_DEG), 3))
    offset = jnp.tile(jnp.array([0.0, 3e-3, -3e-3]), 3)
    l_mtc = m.mtc_length(params, theta)
    l_eq = m.isometric_fiber_length(params, activation, l_mtc)
    paths = _integrate_fibre(params, jnp.asarray(activation), l_mtc, l_eq + offset)
    distance = np.abs(np.asarray(paths) - np.asarray(l_eq)[:, None])
    at_rest = np.asarray(offset) == 0.0
    assert np.max(distance[at_rest]) < 1e-10
    assert np.all(distance[~at_rest, -1] < 1e-3 * 3e-3)
    assert np.all(np.diff(distance[~at_rest], axis=1) <= 1e-10)  # solver noise


# --------------------------------------------------------------------------------------------
# Gradients and batching

STATES = [  # (activation, fibre offset from equilibrium [m], θ [deg])
    (0.01, 0.0, -20.0),  # at rest: the f_v branch join
    (0.05, 2e-3, 0.0),  # shortening
    (0.3, -1e-3, 30.0),  # lengthening
    (0.8, 5e-3, 10.0),  # fast shortening
    (0.02, -2e-3, -20.0),  # lengthening against the cap
]


def _central_difference(f, x, h):
    return (f(x + h) - f(x - h)) / (2.0 * h)


@MUSCLES
@pytest.mark.parametrize("activation, offset, theta_deg", STATES)
def test_fiber_velocity_gradients_match_finite_differences(params, activation, offset, theta_deg):
    l_eq, l_mtc = _equilibrium(params, activation, theta_deg)
    l_ce = l_eq + offset
    grad_l, grad_a = jax.grad(lambda l, a: m.fiber_velocity(params, a, l, l_mtc), argnums=(0, 1))(
        l_ce, activation
    )
    fd_l = _central_difference(lambda l: m.fiber_velocity(params, activation, l, l_mtc), l_ce, 1e-8)
    fd_a = _central_difference(lambda a: m.fiber_velocity(params, a, l_ce, l_mtc), activation, 1e-7)
    assert np.isfinite(grad_l) and np.isfinite(grad_a)
    np.testing.assert_allclose(grad_l, fd_l, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(grad_a, fd_a, rtol=1e-5, atol=1e-9)


@MUSCLES
@pytest.mark.parametrize("activation", ACTIVATIONS)
def test_isometric_fiber_length_gradient_matches_finite_differences(params, activation):
    l_mtc = m.mtc_length(params, math.radians(-10.0))

    def solve(a, lm, f_max):
        return m.isometric_fiber_length(dataclasses.replace(params, f_max_n=f_max), a, lm)

    grads = jax.grad(solve, argnums=(0, 1, 2))(activation, l_mtc, params.f_max_n)
    fds = (
        _central_difference(lambda a: solve(a, l_mtc, params.f_max_n), activation, 1e-6),
        _central_difference(lambda lm: solve(activation, lm, params.f_max_n), l_mtc, 1e-7),
        _central_difference(lambda f: solve(activation, l_mtc, f), params.f_max_n, 1e-3),
    )
    for grad, fd in zip(grads, fds):
        assert np.isfinite(grad)
        np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-12)


@MUSCLES
def test_gradients_finite_at_extreme_states(params):
    # Zero activation, a collapsed fibre, a very stretched or slack tendon: finite gradients.
    l_mtc = params.l_slack_m + params.l_opt_m
    activation = jnp.array([0.0, 0.0, 1.0, 0.0, 1e-6])
    l_ce = params.l_opt_m * jnp.array([0.3, 0.1, 1.9, 1.0, 1.6])

    def velocity(a, l):
        return m.fiber_velocity(params, a, l, l_mtc)

    grads = jax.vmap(jax.grad(velocity, argnums=(0, 1)))(activation, l_ce)
    assert all(np.all(np.isfinite(g)) for g in grads)


def test_vmap_over_muscle_params_equals_loop():
    batch_list = [
        RF,
        BF,
        dataclasses.replace(RF, f_max_n=900.0, rho=0.25),
        dataclasses.replace(BF, l_opt_m=0.09, elastic_sharpness=80.0),
    ]
    batch = m.stack_muscles(*batch_list)
    theta = jnp.radians(jnp.array([-20.0, 0.0, 15.0, 30.0]))
    activation = jnp.array([0.01, 0.3, 0.6, 1.0])
    offset = jnp.array([1e-3, -2e-3, 0.0, 3e-3])

    def evaluate(params, theta, activation, offset):
        l_mtc = m.mtc_length(params, theta)
        l_eq = m.isometric_fiber_length(params, activation, l_mtc)
        l_ce = l_eq + offset
        force = m.muscle_force(params, l_ce, l_mtc)
        return jnp.stack(
            [
                l_mtc,
                l_eq,
                m.fiber_velocity(params, activation, l_ce, l_mtc),
                force,
                m.hip_torque(params, force),
                m.activation_rate(params, activation, 0.5),
            ]
        )

    batched = jax.jit(jax.vmap(evaluate))(batch, theta, activation, offset)
    looped = jnp.stack(
        [evaluate(p, theta[i], activation[i], offset[i]) for i, p in enumerate(batch_list)]
    )
    np.testing.assert_allclose(batched, looped, rtol=1e-12, atol=1e-15)


# --------------------------------------------------------------------------------------------
# Activation dynamics


@MUSCLES
def test_activation_dynamics(params):
    # At rest when a equals the (in-range) stimulation; first order with time constant τ.
    np.testing.assert_allclose(m.activation_rate(params, 0.4, 0.4), 0.0, atol=1e-12)
    np.testing.assert_allclose(
        m.activation_rate(params, 0.2, 0.7, smooth=False), 0.5 / params.tau_act_s
    )
    # Stimulation beyond the bounds acts as the bound.
    np.testing.assert_allclose(
        m.activation_rate(params, 0.5, 5.0), (params.stim_max - 0.5) / params.tau_act_s, rtol=1e-3
    )
    np.testing.assert_allclose(
        m.activation_rate(params, 0.5, -5.0), (params.stim_min - 0.5) / params.tau_act_s, rtol=1e-3
    )
    assert m.activation_rate(params, 0.5, -5.0, smooth=False) == pytest.approx(
        (params.stim_min - 0.5) / params.tau_act_s
    )
