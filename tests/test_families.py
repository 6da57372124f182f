"""Profile families: values, continuity, positive work, gradients, reparametrisation, fitting."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxswing.models._gate import forward_gate
from jaxswing.problems._pendulum_ocp import pendulum_problem, trajectory_of
from jaxswing.profiles._families import (
    DEFAULT_PKK_WIDTH_DEG,
    FAMILIES,
    FamilyBounds,
    family_torque,
    forward_swing_torque,
    free_param_names,
    from_unconstrained,
    is_feasible,
    n_free,
    param_names,
    params_from_dict,
    params_to_dict,
    to_unconstrained,
)
from jaxswing.profiles._fit import fit_family, fit_trajectory

START, END = -20.0, 30.0
BOUNDS = FamilyBounds()
N_POINTS = 20 * 21  # points of a default pendulum trajectory grid (knots × (substeps + 1))

# Hand-picked parameters with clear kinks (so the locations are identifiable).
KNOWN = {
    "rms": {"P1": 4.0, "P2": 7.5, "P3": -3.0, "L": 5.0},
    "pkk": {"V1": 6.0, "V2": -4.0, "S": 3.0, "W": DEFAULT_PKK_WIDTH_DEG},
    "dismm": {"D1": 1.0, "D2": 5.0, "D3": 2.5, "D4": -2.0, "C1": -8.0, "C2": 12.0},
}
KNOWN_PW = {
    "rms": {"P1": 1.5, "P2": 9.0, "P3": 3.0, "L": -4.0},
    "pkk": {"V1": 0.5, "V2": 8.0, "S": 10.0, "W": DEFAULT_PKK_WIDTH_DEG},
    "dismm": {"D1": 0.5, "D2": 6.0, "D3": 6.5, "D4": 1.0, "C1": -10.0, "C2": 18.0},
}


def random_params(family, n, positive_work, seed=0, scale=3.0):
    """n feasible parameter vectors from Gaussian z through the reparametrisation."""
    z = np.random.default_rng(seed).normal(scale=scale, size=(n, n_free(family)))
    to_params = jax.vmap(lambda zi: from_unconstrained(family, zi, positive_work, BOUNDS))
    return np.asarray(to_params(jnp.asarray(z)))


def knots_of(family, p):
    """Angles where the profile has a kink (or the PKK switch)."""
    if family == "rms":
        return [START, p[3], END]
    if family == "dismm":
        return [START, p[4], p[5], END]
    return [p[2]]


def test_names_and_dict_round_trip():
    for family in FAMILIES:
        vec = params_from_dict(family, KNOWN[family])
        assert params_to_dict(family, vec) == KNOWN[family]
        assert tuple(KNOWN[family]) == param_names(family)
    assert "W" not in free_param_names("pkk")
    # A missing PKK width takes the default; unknown or missing names are errors.
    assert params_from_dict("pkk", {"V1": 1, "V2": 2, "S": 0})[3] == DEFAULT_PKK_WIDTH_DEG
    with pytest.raises(ValueError, match="unknown"):
        params_from_dict("rms", {**KNOWN["rms"], "Q": 1.0})
    with pytest.raises(ValueError, match="missing"):
        params_from_dict("rms", {"P1": 1.0})
    with pytest.raises(ValueError, match="unknown profile family"):
        family_torque("spline", jnp.zeros(3), 0.0)


def test_values_at_the_anchors():
    rms = params_from_dict("rms", KNOWN["rms"])
    np.testing.assert_allclose(
        family_torque("rms", rms, jnp.array([START, 5.0, END])), [4, 7.5, -3]
    )
    dismm = params_from_dict("dismm", KNOWN["dismm"])
    np.testing.assert_allclose(
        family_torque("dismm", dismm, jnp.array([START, -8.0, 12.0, END])), [1, 5, 2.5, -2]
    )
    pkk = params_from_dict("pkk", KNOWN["pkk"])
    # At the switch: the mean; 20 widths away: the plateaus (tanh(10) = 1 − 4e-9).
    np.testing.assert_allclose(family_torque("pkk", pkk, 3.0), 1.0, rtol=0, atol=1e-14)
    np.testing.assert_allclose(
        family_torque("pkk", pkk, jnp.array([3.0 - 20, 3.0 + 20])), [6, -4], rtol=0, atol=1e-7
    )
    # Midway between anchors: the mean of the two (linear).
    np.testing.assert_allclose(family_torque("rms", rms, (START + 5.0) / 2), (4 + 7.5) / 2)


@pytest.mark.parametrize("family", FAMILIES)
def test_clipped_to_the_swing(family):
    p = params_from_dict(family, KNOWN[family])
    below = family_torque(family, p, jnp.array([-25.0, -90.0]))
    above = family_torque(family, p, jnp.array([35.0, 90.0]))
    np.testing.assert_array_equal(below, family_torque(family, p, START))
    np.testing.assert_array_equal(above, family_torque(family, p, END))


@pytest.mark.parametrize("family", FAMILIES)
def test_continuous(family):
    """No jumps: across every knot the value changes by at most |slope|·2δ."""
    params = jnp.asarray(random_params(family, 300, positive_work=False, seed=1))
    # Steepest possible slope: 2M over the minimum gap (piecewise linear) or M/W (the step).
    max_slope = 2 * BOUNDS.max_torque_nm / min(BOUNDS.min_gap_deg, DEFAULT_PKK_WIDTH_DEG)
    delta = 1e-7
    grid = jnp.linspace(START, END, 20001)

    @jax.jit
    @jax.vmap
    def jumps(p):
        knots = jnp.asarray(knots_of(family, p))
        across = family_torque(family, p, knots + delta) - family_torque(family, p, knots - delta)
        between = jnp.diff(family_torque(family, p, grid))
        return jnp.max(jnp.abs(across)), jnp.max(jnp.abs(between))

    across, between = jumps(params)
    assert float(jnp.max(across)) <= max_slope * 2 * delta + 1e-12
    # Over a dense grid the largest step between neighbours is bounded by slope × spacing.
    assert float(jnp.max(between)) <= max_slope * (END - START) / 20000 * (1 + 1e-9)


@pytest.mark.parametrize("family", FAMILIES)
def test_positive_work_twins_never_negative(family):
    """Dense random z (wide spread, so many torques sit near 0 and near M)."""
    params = random_params(family, 3000, positive_work=True, seed=2, scale=6.0)
    grid = jnp.linspace(-25.0, 35.0, 601)
    tau = jax.vmap(lambda p: family_torque(family, p, grid))(jnp.asarray(params))
    assert float(jnp.min(tau)) >= 0.0
    assert float(jnp.max(tau)) <= BOUNDS.max_torque_nm + 1e-12  # round-off of slope·(θ − x₀)
    general = random_params(family, 3000, positive_work=False, seed=3, scale=6.0)
    tau = jax.vmap(lambda p: family_torque(family, p, grid))(jnp.asarray(general))
    assert float(jnp.min(tau)) < 0.0  # the general family does go negative
    assert float(jnp.max(jnp.abs(tau))) <= BOUNDS.max_torque_nm + 1e-12


@pytest.mark.parametrize("positive_work", [False, True])
@pytest.mark.parametrize("family", FAMILIES)
def test_reparametrisation_is_feasible_and_invertible(family, positive_work):
    # Extreme z included: the map must stay feasible, not just for moderate values.
    z = np.random.default_rng(4).normal(scale=20.0, size=(2000, n_free(family)))
    params = np.asarray(
        jax.vmap(lambda zi: from_unconstrained(family, zi, positive_work, BOUNDS))(jnp.asarray(z))
    )
    k = {"rms": 1, "pkk": 1, "dismm": 2}[family]
    n_torque = n_free(family) - k
    for p in params:
        assert is_feasible(family, p, positive_work, BOUNDS)
        locations = p[n_torque : n_torque + k]
        gaps = np.diff(np.concatenate([[START], locations, [END]]))
        assert np.all(gaps >= BOUNDS.min_gap_deg - 1e-9)
    if family == "pkk":
        np.testing.assert_array_equal(params[:, 3], DEFAULT_PKK_WIDTH_DEG)
    # Round trip for moderate z (far from saturation).
    z = np.random.default_rng(5).normal(scale=1.5, size=(200, n_free(family)))
    for zi in z:
        p = from_unconstrained(family, zi, positive_work, BOUNDS)
        np.testing.assert_allclose(
            to_unconstrained(family, p, positive_work, BOUNDS), zi, atol=1e-8
        )


def test_infeasible_params_are_flagged():
    assert not is_feasible("rms", [1.0, 1.0, 1.0, 29.5])  # within 1 deg of the end
    assert not is_feasible("dismm", [1, 1, 1, 1, 10.0, 5.0])  # out of order
    assert not is_feasible("rms", [-1.0, 1.0, 1.0, 0.0], positive_work=True)
    assert not is_feasible("pkk", [30.0, 1.0, 0.0, 2.0])  # above 25 N·m
    assert is_feasible("pkk", [10.0, 1.0, 0.0, 2.0], positive_work=True)


def special_angles(family, p):
    """Knots exactly, the swing ends, outside the swing, and a generic point."""
    return jnp.asarray([*knots_of(family, p), START, END, -24.0, 34.0, 0.123])


@pytest.mark.parametrize("family", FAMILIES)
def test_gradients_finite_everywhere(family):
    """jax.grad w.r.t. params, angle, and z of the reparametrisation, exactly at the knots."""
    params = jnp.asarray(
        np.vstack([params_from_dict(family, KNOWN[family]), random_params(family, 20, False, 6)])
    )

    def grads(p):
        angles = special_angles(family, p)
        d_params = jax.vmap(jax.grad(family_torque, argnums=1), (None, None, 0))(family, p, angles)
        d_angle = jax.vmap(jax.grad(family_torque, argnums=2), (None, None, 0))(family, p, angles)
        return d_params, d_angle

    d_params, d_angle = jax.jit(jax.vmap(grads))(params)
    assert np.all(np.isfinite(d_params)) and np.all(np.isfinite(d_angle))
    assert np.any(d_params != 0) and np.any(d_angle != 0)

    # Through the reparametrisation, both work modes, including saturated z.
    def grads_z(z, pw):
        def tau(z, a):
            return family_torque(family, from_unconstrained(family, z, pw, BOUNDS), a)

        angles = special_angles(family, from_unconstrained(family, z, pw, BOUNDS))
        return jax.vmap(jax.grad(tau), (None, 0))(z, angles)

    zs = jnp.asarray(np.vstack([np.zeros(n_free(family)), np.full(n_free(family), 40.0)]))
    for pw in (0.0, 1.0):
        assert np.all(np.isfinite(jax.jit(jax.vmap(grads_z, (0, None)))(zs, pw)))

    # Forward-swing gate: finite at rest (ω = 0) and at the knots.
    p = params_from_dict(family, KNOWN[family])
    g = jax.grad(lambda th, om: forward_swing_torque(family, p, th, om), argnums=(0, 1))
    th = jnp.radians(special_angles(family, p))
    om = jnp.asarray([0.0, 1e-3, -2.0, 2.0])
    d_th, d_om = jax.jit(jax.vmap(jax.vmap(g, (None, 0)), (0, None)))(th, om)
    assert np.all(np.isfinite(d_th)) and np.all(np.isfinite(d_om))


@pytest.mark.parametrize("family", FAMILIES)
def test_gradient_matches_central_differences(family):
    """Away from the kinks (≥ 0.05 deg, so the stencil and the moved knot stay in one segment)."""
    rng = np.random.default_rng(7)
    params = jnp.asarray(random_params(family, 40, False, seed=8, scale=1.5))
    angles = jnp.asarray(rng.uniform(START, END, size=(40, 8)))
    h = 1e-6
    eye = jnp.eye(params.shape[1])

    def check(p, a):
        tau = lambda p, a: family_torque(family, p, a)
        grad_p, grad_a = jax.grad(tau, argnums=(0, 1))(p, a)
        fd_p = jax.vmap(lambda e: (tau(p + h * e, a) - tau(p - h * e, a)) / (2 * h))(eye)
        fd_a = (tau(p, a + h) - tau(p, a - h)) / (2 * h)
        return grad_p, fd_p, grad_a, fd_a

    grad_p, fd_p, grad_a, fd_a = jax.jit(jax.vmap(jax.vmap(check, (None, 0)), (0, 0)))(
        params, angles
    )
    knots = np.stack([np.asarray(knots_of(family, p)) for p in np.asarray(params)])
    distance = np.min(np.abs(np.asarray(angles)[:, :, None] - knots[:, None, :]), axis=2)
    far = distance > 0.05 if family != "pkk" else np.ones(distance.shape, bool)
    assert far.sum() > 200
    np.testing.assert_allclose(grad_p[far], fd_p[far], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(grad_a[far], fd_a[far], rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("family", ["rms", "dismm"])
def test_smoothed_profile_is_close_and_has_continuous_curvature(family):
    """The optimiser's rounded kinks (and clip to the swing): within w·ln2·|Δslope| of the
    exact profile, equal to it away from the kinks, and with a second derivative in angle
    that no longer jumps."""
    w = 0.5
    p = jnp.asarray(params_from_dict(family, KNOWN[family]))
    theta = jnp.linspace(START - 10.0, END + 10.0, 7001)
    exact = np.asarray(family_torque(family, p, theta))
    smooth = np.asarray(family_torque(family, p, theta, smoothing_deg=w))
    anchors = np.asarray(knots_of(family, np.asarray(p)))  # the swing's ends are kinks too
    values = np.asarray(family_torque(family, p, jnp.asarray(anchors)))
    slopes = np.concatenate([[0.0], np.diff(values) / np.diff(anchors), [0.0]])
    kink = np.max(np.abs(np.diff(slopes)))
    assert np.max(np.abs(smooth - exact)) <= 1.01 * w * np.log(2.0) * kink
    far = np.min(np.abs(np.asarray(theta)[:, None] - anchors[None, :]), axis=1) > 20 * w
    np.testing.assert_allclose(smooth[far], exact[far], atol=1e-6 * np.max(np.abs(exact)))
    curvature = jax.vmap(
        jax.grad(jax.grad(lambda a: family_torque(family, p, a, smoothing_deg=w)))
    )(theta)
    step = np.max(np.abs(np.diff(np.asarray(curvature))))
    # A kink would be a jump of |Δslope| between neighbours; the rounded one changes by at
    # most |Δslope|·Δθ/(4w²) per grid step (the logistic's steepest slope is 1/4).
    dtheta = float(theta[1] - theta[0])
    assert step <= 1.01 * kink * dtheta / (4 * w**2)


@pytest.mark.parametrize("family", FAMILIES)
def test_smoothed_clip_keeps_the_end_values(family):
    """Beyond the swing the rounded profile holds the end values, as the exact one does."""
    p = jnp.asarray(params_from_dict(family, KNOWN[family]))
    outside = jnp.asarray([START - 30.0, END + 30.0])
    np.testing.assert_allclose(
        family_torque(family, p, outside, smoothing_deg=0.5),
        family_torque(family, p, outside),
        atol=1e-9,
    )


def test_forward_gate():
    assert float(forward_gate(0.0)) == 0.0 and float(forward_gate(-0.3)) == 0.0
    assert float(forward_gate(0.175)) == 1.0 and float(forward_gate(0.3)) == 1.0
    omega = np.linspace(-1, 1, 2001)
    assert np.all(np.diff(np.asarray(forward_gate(omega))) >= 0)
    # C¹: the slope vanishes at both ends of the ramp.
    slope = jax.vmap(jax.grad(forward_gate))(jnp.array([0.0, 1e-9, 0.175 - 1e-9, 0.175]))
    np.testing.assert_allclose(slope, [0.0, 0.0, 0.0, 0.0], atol=1e-6)
    p = params_from_dict("rms", KNOWN["rms"])
    th = np.radians(5.0)
    np.testing.assert_allclose(forward_swing_torque("rms", p, th, 2.0), 7.5, rtol=1e-6)
    assert abs(float(forward_swing_torque("rms", p, th, -2.0))) < 1e-6


# ------------------------------------------------------------------------------ fitting


@pytest.mark.parametrize("positive_work", [False, True])
@pytest.mark.parametrize("family", FAMILIES)
def test_fit_recovers_known_parameters(family, positive_work):
    truth = (KNOWN_PW if positive_work else KNOWN)[family]
    p = params_from_dict(family, truth)
    # Unevenly spaced angles, as along a real swing (slow near the ends); 420 points, the size
    # of a 20 × 21 trajectory grid, so every fit in this file reuses one compiled fitter.
    angle = START + (END - START) * 0.5 * (1 - np.cos(np.linspace(0, np.pi, N_POINTS)))
    torque = np.asarray(family_torque(family, p, angle))
    fit = fit_family(family, angle, torque, positive_work)
    assert fit.rmse_nm < 1e-9
    for name, value in truth.items():
        assert fit.params[name] == pytest.approx(value, abs=1e-7), name
    assert is_feasible(family, fit.params_vec, positive_work)


def test_fit_respects_positive_work():
    """Data that asks for negative torque: the PW twin stays ≥ 0 and still fits the rest."""
    p = params_from_dict("rms", KNOWN["rms"])  # P3 = −3 N·m
    angle = np.linspace(START, END, N_POINTS)
    torque = np.asarray(family_torque("rms", p, angle))
    fit = fit_family("rms", angle, torque, positive_work=True)
    assert min(fit.params[n] for n in ("P1", "P2", "P3")) >= 0.0
    assert fit.params["P3"] < 1e-3  # pinned at the bound
    assert 0.1 < fit.rmse_nm < 2.0


@pytest.mark.parametrize("positive_work", [False, True])
def test_fit_of_pendulum_rms_optimum(rms_solutions, positive_work):
    """The RMS family through the discrete rms optimum at 110 % NF: a close but inexact fit.

    Measured: RMSE 0.52 N·m (general) and 0.45 N·m (PW), about a tenth of the optimum's RMS
    torque (4.96 and 5.22 N·m).
    """
    k = 1.1
    solution = rms_solutions[(positive_work, k)]
    trajectory = trajectory_of(solution["torque_nm"], pendulum_problem("rms", positive_work, k))
    fit = fit_trajectory("rms", trajectory, positive_work)
    rms_torque = solution["costs"]["rms"]
    print(f"PW={positive_work}: fit RMSE {fit.rmse_nm:.3f} N*m, RMS torque {rms_torque:.3f} N*m")
    assert np.isfinite(fit.rmse_nm)
    assert fit.rmse_nm < 0.15 * rms_torque
    # much better than the best constant torque
    u = np.asarray(trajectory.torque_nm)
    assert fit.rmse_nm < 0.3 * np.std(u)
    assert is_feasible("rms", fit.params_vec, positive_work)


def test_fit_reaches_the_optimum_of_an_independent_solver(rms_solutions):
    """scipy's least squares on the same residuals from the same starts (best kept) finds the
    fit of the RMS family to the 110 % rms optimum that `fit_trajectory` reports."""
    import scipy.optimize

    from jaxswing.profiles import _fit as F

    trajectory = trajectory_of(
        rms_solutions[(False, 1.1)]["torque_nm"], pendulum_problem("rms", False, 1.1)
    )
    fit = fit_trajectory("rms", trajectory, False)
    angle, torque, weights = (jnp.asarray(x) for x in F.trajectory_fit_data(trajectory))
    bounds = F.FitOptions().bounds

    @jax.jit
    def residual_and_jacobian(z):
        def residual(z):
            params = from_unconstrained("rms", z, 0.0, bounds)
            torque_fit = family_torque("rms", params, angle, bounds.swing_deg)
            return jnp.sqrt(weights) * (torque_fit - torque)

        return residual(z), jax.jacfwd(residual)(z)

    best = None
    for fractions in F._location_starts(1, F.FitOptions().n_starts):
        z0 = F._initial_params("rms", jnp.asarray(fractions), angle, torque, weights, 0.0, bounds)
        ref = scipy.optimize.least_squares(
            lambda z: np.asarray(residual_and_jacobian(z)[0]),
            np.asarray(z0),
            jac=lambda z: np.asarray(residual_and_jacobian(z)[1]),
            xtol=1e-15,
            ftol=1e-15,
            gtol=1e-15,
        )
        if best is None or ref.cost < best.cost:
            best = ref
    rmse = np.sqrt(2.0 * best.cost / float(jnp.sum(weights)))
    assert fit.rmse_nm == pytest.approx(rmse, rel=1e-9)
    params = np.asarray(from_unconstrained("rms", jnp.asarray(best.x), 0.0, bounds))
    np.testing.assert_allclose(fit.params_vec, params, rtol=1e-6, atol=1e-8)
