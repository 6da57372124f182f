"""Tests of the muscle-driven leg (jaxswing.models._leg; docs/models.md).

Tolerances stated where they are used. "Meets the timing" (`leg.FEASIBILITY`): |θ(T) − 30°|
< 1°, |ω(T)| < 0.1 rad/s and |arrival − T| < 3 % of T, arrival being the first time after
T/4 that the leg touches the forward bumper or stops (`leg.SwingReport`).
"""

import dataclasses
import itertools
import math

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

from jaxswing.models import _leg as L
from jaxswing.models import _muscle as M
from jaxswing.models._integrate import Trajectory, rollout
from jaxswing.models._params import FREQUENCY_FACTORS
from jaxswing.problems import _calibration as C
from jaxswing.problems import calibrate

jax.config.update("jax_enable_x64", True)

KS = FREQUENCY_FACTORS
THETA_T = math.radians(30.0)
# A motor profile of the size eq. 3 produces: a flexion push early, a little braking late.
ASSIST_NM = 3.0 * jnp.cos(jnp.linspace(0.0, jnp.pi, 20))


def _index(tree, i):
    return jax.tree.map(lambda x: x[i], tree)


# Compiled once and shared by the tests below (always a batch of 4: one compile).
_swings = jax.jit(jax.vmap(L.simulate_swing))
_swing = jax.jit(L.simulate_swing)


@pytest.fixture(scope="module")
def tracking():
    """Calibrated minimum-jerk-tracking legs at the four frequencies (one vmapped call)."""
    return calibrate(KS)


@pytest.fixture(scope="module")
def setpoint():
    """Calibrated legs with the paper's setpoint controller (same compiled function)."""
    return calibrate(KS, L.muscle_leg(reference_tracking=0.0))


# --------------------------------------------------------------------------------------------
# Model pieces


def test_state_layout_and_initial_state():
    model = L.muscle_leg(0.9)
    x0 = L.initial_state(model)
    assert x0.shape == (len(L.STATE_NAMES),) == (7,)
    assert L.STATE_NAMES[L.THETA] == "theta_rad" and L.STATE_NAMES[L.ERROR_INTEGRAL].startswith(
        "error_integral"
    )
    np.testing.assert_allclose(x0[L.THETA], math.radians(-20.0), rtol=0, atol=1e-15)
    assert x0[L.OMEGA] == 0.0 and x0[L.ERROR_INTEGRAL] == 0.0
    # Pre-stimulation activation (0.01 through the smooth clip: 0.01 + ln2/1000).
    np.testing.assert_allclose(x0[L.ACT_RF : L.ACT_BF + 1], 0.01 + math.log(2) / 1000, atol=1e-6)


@pytest.mark.parametrize("theta0_deg", [-20.0, 0.0, 10.0])
def test_initial_state_is_an_equilibrium_of_the_muscles(theta0_deg):
    # At rest on its reference the controller asks for pre-stimulation only, so activations
    # and fibres are both at rest: ȧ = 0 and l̇_CE = 0 (to 1e-12 m/s; the fibre velocity
    # scale is v_max·l_opt ≈ 1 m/s).
    model = L.muscle_leg(1.0, theta0_rad=math.radians(theta0_deg))
    x0 = L.initial_state(model)
    assert x0[L.THETA] == pytest.approx(math.radians(theta0_deg))
    dx = L.leg_vector_field(0.0, x0, 0.0, model)
    np.testing.assert_allclose(dx[L.ACT_RF : L.ACT_BF + 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(dx[L.LCE_RF : L.LCE_BF + 1], 0.0, atol=1e-12)
    assert dx[L.ERROR_INTEGRAL] == 0.0
    # And the fibres stay put while the leg is held still (only gravity would move it).
    held = dataclasses.replace(model, leg=dataclasses.replace(model.leg, g_m_s2=0.0))
    mus = M.stack_muscles(model.rf, model.bf)
    tau_passive = L.bio_torque(x0, held)
    assert tau_passive == pytest.approx(
        float(jnp.sum(M.hip_torque(mus, M.muscle_force(mus, x0[4:6], M.mtc_length(mus, x0[0])))))
    )


def test_minimum_jerk_reference_endpoints_and_rate():
    c = L.muscle_leg(1.1).controller
    T = c.swing_time_s
    theta, omega = L.minimum_jerk_reference(jnp.array([0.0, T, 1.3 * T]), c)
    np.testing.assert_allclose(theta, [c.theta0_rad, c.thetaT_rad, c.thetaT_rad], atol=1e-15)
    np.testing.assert_allclose(omega, 0.0, atol=1e-15)
    ts = jnp.linspace(0.01, 0.99, 7) * T
    d_angle = jax.vmap(jax.grad(lambda t: L.minimum_jerk_reference(t, c)[0]))(ts)
    np.testing.assert_allclose(L.minimum_jerk_reference(ts, c)[1], d_angle, rtol=1e-12)
    # The setpoint form: constant θT, no reference rate.
    cs = dataclasses.replace(c, reference_tracking=0.0)
    theta_s, omega_s = L.minimum_jerk_reference(ts, cs)
    np.testing.assert_allclose(theta_s, c.thetaT_rad, atol=1e-15)
    np.testing.assert_allclose(omega_s, 0.0, atol=1e-15)


def test_positive_output_stimulates_rf_negative_bf():
    c = L.Controller(kp=1.0, ki=0.0, kd=0.0, reference_tracking=0.0)  # u = e = θT − θ
    x = jnp.zeros((3, 7)).at[:, L.THETA].set(THETA_T - jnp.array([0.0, 0.3, -0.3]))
    s = L.stimulation(0.0, x, c)
    np.testing.assert_allclose(s[0], 0.01, atol=1e-15)  # u = 0: pre-stimulation only
    assert s[1, 0] == pytest.approx(0.01 + 0.3, abs=ln2_over(c)) and s[1, 1] < 0.01
    assert s[2, 1] == pytest.approx(0.01 + 0.3, abs=ln2_over(c)) and s[2, 0] < 0.01


def ln2_over(c):
    return math.log(2) / c.split_sharpness  # the split's largest deviation from max(0, u)


def test_bumpers_push_back_only_beyond_their_angles():
    b = L.Bumpers()
    inside = jnp.radians(jnp.linspace(-20.0, 30.0, 501))
    for omega in (-5.0, 0.0, 5.0):
        assert jnp.all(L.bumper_torque(inside, omega, b) == 0.0)
    behind = jnp.radians(jnp.array([-20.01, -21.0, -25.0]))
    beyond = jnp.radians(jnp.array([30.01, 31.0, 35.0]))
    t_back, t_front = L.bumper_torque(behind, 0.0, b), L.bumper_torque(beyond, 0.0, b)
    assert jnp.all(t_back > 0.0) and jnp.all(jnp.diff(t_back) > 0.0)  # pushes forward, stiffer
    assert jnp.all(t_front < 0.0) and jnp.all(jnp.diff(t_front) < 0.0)  # pushes back
    # Damping resists motion into a stop and never pulls the leg back onto it.
    assert L.bumper_torque(beyond[1], 2.0, b) < t_front[1]
    assert L.bumper_torque(beyond[1], -50.0, b) == 0.0
    assert L.bumper_torque(behind[1], 50.0, b) == 0.0


def test_bumper_stops_an_arriving_leg_within_a_degree():
    # A leg arriving at the forward stop at 3 rad/s (faster than any calibrated swing, which
    # arrives at ≈ 0) stops within 1° (measured 0.83°) and rebounds; RK4 at the default step.
    model = L.muscle_leg(0.8, kp=0.0, ki=0.0, kd=0.0)
    x = L.initial_state(model).at[L.THETA].set(math.radians(29.5)).at[L.OMEGA].set(3.0)
    mus = M.stack_muscles(model.rf, model.bf)
    x = x.at[4:6].set(M.isometric_fiber_length(mus, x[2:4], M.mtc_length(mus, x[L.THETA])))
    tr = rollout(L.leg_vector_field, x, jnp.zeros(4), 0.1, model, L.DEFAULT_SUBSTEPS)
    theta = jnp.degrees(tr.state[..., L.THETA])
    assert 30.0 < float(jnp.max(theta)) < 31.0
    assert float(tr.final_state[L.OMEGA]) < 0.0
    assert bool(jnp.all(jnp.isfinite(tr.state)))


def test_positive_motor_torque_accelerates_flexion():
    model = L.muscle_leg(1.0)
    x = L.initial_state(model).at[L.THETA].set(0.1).at[L.OMEGA].set(0.5)
    d_omega_d_tau = jax.grad(lambda tau: L.leg_vector_field(0.2, x, tau, model)[L.OMEGA])(0.0)
    np.testing.assert_allclose(d_omega_d_tau, 1.0 / model.leg.inertia_kg_m2, rtol=1e-14)
    pushed = _swing(model, jnp.full(20, 5.0)).state[..., L.THETA]
    free = _swing(model, jnp.zeros(20)).state[..., L.THETA]
    assert float(pushed[4, -1]) > float(free[4, -1])


def test_biological_torque_signs():
    # A stretched RF tendon pulls into flexion (τ_b > 0), a stretched BF tendon into
    # extension (τ_b < 0): τ_b = τ_RF − τ_BF.
    model = L.muscle_leg(1.0)
    x0 = L.initial_state(model).at[L.THETA].set(0.0)
    mus = M.stack_muscles(model.rf, model.bf)
    slack = M.mtc_length(mus, 0.0) - mus.l_slack_m  # fibre length with a just-slack tendon
    rf_taut = x0.at[L.LCE_RF].set(slack[0] - 0.01).at[L.LCE_BF].set(slack[1] + 0.01)
    bf_taut = x0.at[L.LCE_RF].set(slack[0] + 0.01).at[L.LCE_BF].set(slack[1] - 0.01)
    assert L.bio_torque(rf_taut, model) > 1.0
    assert L.bio_torque(bf_taut, model) < -1.0


# --------------------------------------------------------------------------------------------
# Calibration


def test_unassisted_calibrated_swings_meet_the_timing(tracking):
    models, report = tracking
    s = report.swing
    assert report.kp.shape == (len(KS),)
    np.testing.assert_allclose(report.swing_time_s, 1 / (np.array(KS) * 1.6486), rtol=1e-3)
    assert np.all(np.abs(np.asarray(s.theta_end_deg) - 30.0) < 1.0)
    assert np.all(np.abs(np.asarray(s.omega_end_rad_s)) < 0.1)
    assert np.all(np.abs(np.asarray(s.timing_error_frac)) < 0.03)
    assert np.all(np.asarray(report.meets_timing))
    # Moderate gains, modest activations: a swing, not a high-gain servo.
    assert np.all(np.asarray(report.kp) < 5.0) and np.all(np.asarray(s.peak_activation) < 0.5)
    assert np.all(np.asarray(s.rms_bio_torque_nm) > 1.0)
    # The returned models reproduce the report (independent unbatched simulation at 0.8).
    tr = _swing(_index(models, 0), jnp.zeros(20))
    assert float(jnp.degrees(tr.final_state[L.THETA])) == pytest.approx(s.theta_end_deg[0])


def test_calibrated_swing_is_monotone_and_never_touches_the_bumper_early(tracking):
    models, _ = tracking
    traj = _swings(models, jnp.zeros((len(KS), 20)))
    theta = traj.state[..., L.THETA].reshape(len(KS), -1)
    assert jnp.all(theta[:, :-1] <= THETA_T + math.radians(0.05))
    omega = traj.state[..., L.OMEGA].reshape(len(KS), -1)
    assert jnp.all(omega[:, 1:-1] > -0.01)


@jax.jit
def _calibration_residuals_and_jacobian(log_gains, model):
    def residuals(z):
        return C._calibration_residuals(z, model, L.DEFAULT_SUBSTEPS)

    return residuals(log_gains), jax.jacfwd(residuals)(log_gains)


def test_calibration_reaches_the_optimum_of_an_independent_solver(tracking):
    # scipy's trust-region-reflective least squares on the same residuals, from the same
    # start, with JAX's Jacobian, at 90 % NF (a smooth optimum: gradient ~1e-10 there).
    _, report = tracking
    i = 1
    model = L.muscle_leg(KS[i])
    ref = scipy.optimize.least_squares(
        lambda z: np.asarray(_calibration_residuals_and_jacobian(z, model)[0]),
        np.log(C.GAIN_START["tracking"]),
        jac=lambda z: np.asarray(_calibration_residuals_and_jacobian(z, model)[1]),
        method="trf",
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
        max_nfev=500,
    )
    assert ref.success
    gains = np.array([report.kp[i], report.ki[i], report.kd[i]])
    np.testing.assert_allclose(gains, np.exp(ref.x), rtol=1e-7)
    assert float(report.cost[i]) == pytest.approx(ref.cost, rel=1e-10)


def test_calibration_reports_cost_and_gradient_of_its_solution(tracking):
    # The solver's cost and gradient must be those of the gains it returns (recomputed here
    # from the gains alone), not of a trial point it rejected.
    _, report = tracking
    for i, k in enumerate(KS):
        z = jnp.log(jnp.array([report.kp[i], report.ki[i], report.kd[i]]))
        r, jac = _calibration_residuals_and_jacobian(z, L.muscle_leg(k))
        assert float(report.cost[i]) == pytest.approx(0.5 * float(r @ r), rel=1e-12)
        grad = float(jnp.max(jnp.abs(jac.T @ r)))
        assert float(report.gradient_max[i]) == pytest.approx(grad, rel=1e-6, abs=1e-8)
    # Converged at 80-110 %. Not asserted at 120 %, where the cost is not smooth near the
    # optimum (the overshoot penalty switches on there) and the 25 iterations stop short of
    # it (docs/least_squares.md).
    assert np.all(np.asarray(report.gradient_max[:3]) < 1e-6)


def test_paper_setpoint_form(setpoint):
    # Finding (module docstring): calibrated by gradients, the paper's setpoint PID meets the
    # timing at all four frequencies, with gains outside the prototype's search box at 80 %
    # and 90 % (ki > 1 or kd > 0.1) ...
    _, report = setpoint
    assert np.all(np.asarray(report.meets_timing))
    assert np.all(np.asarray(report.reference_tracking) == 0.0)
    outside = (np.asarray(report.ki) > 1.0) | (np.asarray(report.kd) > 0.1)
    assert outside[0] and outside[1]
    # ... while no gain on a grid of the prototype's box (Kp 0.12–1, Ki 0–1, Kd 0–0.1) does
    # at 80 %, in agreement with the prototype.
    grid = np.array(
        list(
            itertools.product(
                np.linspace(0.12, 1.0, 6), np.linspace(0.0, 1.0, 6), np.linspace(0.0, 0.1, 6)
            )
        )
    )
    base = L.muscle_leg(0.8, reference_tracking=0.0)
    models = jax.vmap(lambda kp, ki, kd: L.with_gains(base, kp, ki, kd))(*grid.T)
    r = jax.jit(jax.vmap(L.swing_report))(models)
    meets = (
        (np.abs(np.asarray(r.theta_end_deg) - 30.0) < 1.0)
        & (np.abs(np.asarray(r.omega_end_rad_s)) < 0.1)
        & (np.abs(np.asarray(r.timing_error_frac)) < 0.03)
    )
    assert not meets.any()


def test_calibrated_swings_stay_inside_rk4_stability(tracking, setpoint):
    # h·max|λ| < 2.79 (RK4's real-axis limit) with a margin: measured ≤ 2.02.
    stiffness = jax.jit(jax.vmap(L.max_stiffness))
    for models, _ in (tracking, setpoint):
        stiff = stiffness(_swings(models, jnp.zeros((len(KS), 20))), models)
        h = models.controller.swing_time_s / (20 * L.DEFAULT_SUBSTEPS)
        assert np.all(np.asarray(stiff * h) < 2.3)


# --------------------------------------------------------------------------------------------
# Derivatives, batching, solver choice


def _bio_cost(model, knots, simulate=L.simulate_swing):
    tr = simulate(model, knots)
    return tr.integral(L.bio_torque_of(tr, model) ** 2)


def test_grad_of_bio_torque_cost_matches_finite_differences(tracking):
    # ∫τ_b² dt w.r.t. the 20 motor torques: reverse mode vs central differences (step 1e-4
    # N·m); agreement to 1e-6 of the largest component.
    model = _index(tracking[0], 3)
    grad = jax.jit(jax.grad(_bio_cost, argnums=1))(model, ASSIST_NM)
    eps = 1e-4

    def cost(u):
        return float(_bio_cost(model, u, _swing))

    fd = np.array([cost(ASSIST_NM + eps * e) - cost(ASSIST_NM - eps * e) for e in jnp.eye(20)])
    fd = fd / (2 * eps)
    scale = float(jnp.max(jnp.abs(grad)))
    assert scale > 0.1
    np.testing.assert_allclose(grad, fd, rtol=0, atol=1e-6 * scale)


def test_vmap_over_frequencies_equals_a_loop(tracking):
    models, _ = tracking
    knots = jnp.stack([ASSIST_NM * s for s in (0.0, 0.5, 1.0, -1.0)])
    batched = _swings(models, knots).state
    for i in range(len(KS)):
        loop = _swing(_index(models, i), knots[i]).state
        np.testing.assert_allclose(batched[i], loop, rtol=1e-12, atol=1e-14)
    # And over perturbed models (a batch of leg masses) at one frequency.
    base = _index(models, 1)
    masses = jnp.array([11.0, 12.0, 12.88, 14.5])

    def with_mass(mass):
        return dataclasses.replace(base, leg=dataclasses.replace(base.leg, mass_kg=mass))

    batched = _swings(jax.vmap(with_mass)(masses), jnp.stack([ASSIST_NM] * 4)).state
    for i in range(4):
        loop = _swing(with_mass(masses[i]), ASSIST_NM).state
        np.testing.assert_allclose(batched[i], loop, rtol=1e-12, atol=1e-14)


def _adaptive_reference(model, knots, substeps=L.DEFAULT_SUBSTEPS):
    """Dopri8, rtol = atol = 1e-11, over the whole swing, stepping exactly onto the knot
    times (`jump_ts`) and saving on the RK4 grid. Written out instead of via
    `simulate.rollout_diffrax`, whose per-interval save times can miss the interval's end by
    an ulp under `jit` ("saveat.ts must lie between t0 and t1")."""
    T = model.controller.swing_time_s
    n = knots.shape[0]
    knot_times = jnp.linspace(0.0, T, n + 1)
    ts = jnp.linspace(0.0, T, n * substeps + 1)

    def field(t, x, _):
        k = jnp.clip(jnp.searchsorted(knot_times, t, side="right") - 1, 0, n - 1)
        return L.leg_vector_field(t, x, knots[k], model)

    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field),
        diffrax.Dopri8(),
        0.0,
        ts[-1],
        T / (n * substeps),
        L.initial_state(model),
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=1e-11, atol=1e-11, jump_ts=knot_times[1:-1]),
        max_steps=100_000,
    )
    grid = jnp.concatenate(
        [sol.ys[:-1].reshape(n, substeps, -1), sol.ys[substeps::substeps, None]], 1
    )
    t = jnp.concatenate([ts[:-1].reshape(n, substeps), ts[substeps::substeps, None]], 1)
    return Trajectory(t=t, state=grid, torque_nm=jnp.repeat(knots[:, None], substeps + 1, 1))


def test_default_rk4_matches_an_adaptive_reference(tracking, setpoint):
    # RK4 with DEFAULT_SUBSTEPS = 40 against Dopri8 at rtol = atol = 1e-11 (which agrees with
    # Kvaerno5 at 1e-10 to 3e-9°), calibrated swings of both forms at 80 % and 120 %, assisted
    # and not. Tolerance: 1e-4° on θ at every grid point, 1e-5 rad/s on ω(T), 1e-5 relative
    # on ∫τ_b² dt (measured: 2e-6°, 3e-8 rad/s, 3e-7).
    models = jax.tree.map(
        lambda a, b: jnp.concatenate([a[jnp.array([0, 3])], b[jnp.array([0, 3])]]),
        tracking[0],
        setpoint[0],
    )
    knots = jnp.stack([jnp.zeros(20), ASSIST_NM, jnp.zeros(20), ASSIST_NM])
    ref = jax.jit(jax.vmap(_adaptive_reference))(models, knots)
    rk4 = _swings(models, knots)
    np.testing.assert_allclose(rk4.t, ref.t, rtol=0, atol=1e-14)
    d_theta = jnp.degrees(jnp.abs(rk4.state[..., L.THETA] - ref.state[..., L.THETA]))
    assert float(jnp.max(d_theta)) < 1e-4
    d_omega = jnp.abs(rk4.state[:, -1, -1, L.OMEGA] - ref.state[:, -1, -1, L.OMEGA])
    assert float(jnp.max(d_omega)) < 1e-5

    def cost(tr, m):
        return tr.integral(L.bio_torque_of(tr, m) ** 2)

    rel = jax.vmap(cost)(rk4, models) / jax.vmap(cost)(ref, models) - 1.0
    assert float(jnp.max(jnp.abs(rel))) < 1e-5


def test_muscle_states_are_consistent(tracking):
    model = _index(tracking[0], 2)
    tr = _swing(model, ASSIST_NM)
    ms = L.muscle_states(tr, model)
    assert ms.activation.shape == tr.state.shape[:-1] + (2,)
    np.testing.assert_allclose(
        jnp.sum(ms.torque_nm, axis=-1), L.bio_torque_of(tr, model), rtol=1e-13
    )
    assert jnp.all(ms.torque_nm[..., 0] >= 0.0) and jnp.all(ms.torque_nm[..., 1] <= 0.0)
    assert jnp.all((ms.activation > 0.0) & (ms.activation < 1.0))
    assert jnp.all((ms.stimulation >= 0.01 - 1e-12) & (ms.stimulation <= 1.0 + 1e-12))
    np.testing.assert_allclose(ms.fiber_length_norm * jnp.array([0.08, 0.10]), ms.fiber_length_m)


def test_field_curvature_pattern_is_the_fields_own():
    # Second derivatives of every row of the field in w = (state, τ) at states spread over the
    # bumpers, the forward gate and far from the muscles' equilibria: zero off the declared
    # pairs, and each declared pair curved somewhere (the pattern is not just dense).
    from jaxswing.problems._eq3 import assisted_vector_field, shooting_problem

    model = L.muscle_leg(1.0)
    rng = np.random.default_rng(0)
    n = 300
    lo = [-0.6, -6.0, 0.0, 0.0, 0.04, 0.04, -0.5, -10.0]
    hi = [0.8, 6.0, 1.0, 1.0, 0.13, 0.13, 0.5, 10.0]
    w = rng.uniform(lo, hi, size=(n, 8))
    w[::3, L.OMEGA] = rng.uniform(0.0, 0.2, size=w[::3].shape[0])  # the gate's ramp
    t = rng.uniform(0.0, model.controller.swing_time_s, size=n)

    def field(t, w):
        return assisted_vector_field(t, w[:7], w[7], model)

    hess = np.asarray(jax.jit(jax.vmap(jax.hessian(field, argnums=1)))(t, w))  # (n, 7, 8, 8)
    assert np.all(np.isfinite(hess))
    declared = np.zeros((8, 8), bool)
    for i, j in shooting_problem().field_curvature:
        declared[i, j] = declared[j, i] = True
    curved = np.any(hess != 0.0, axis=(0, 1))
    assert np.array_equal(curved, declared), np.argwhere(curved != declared)
