"""The interior-point solver's parts: structured shooting derivatives equal the black box's,
chunked batches equal one vmap, and the small dense linear algebra equals numpy's."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxswing.models import RK4_A, RK4_B, rk4_stage_points
from jaxswing.nlp import _derivatives, _linalg
from jaxswing.nlp import _problem as nlp_problem
from jaxswing.nlp import _solver as nlp
from jaxswing.problems._costs import COSTS
from jaxswing.problems._pendulum_ocp import (
    DiscreteConfig,
    _problem,
    active_rows,
    batch_solver,
    initial_guess,
    pendulum_problem,
    shooting_problem,
    stack_problems,
)


def _relative(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(a)), 1e-300))


@functools.partial(jax.jit, static_argnums=(0, 1))
def _both(black_box, shooting, z, params, weights):
    a = _derivatives._BlackBox(black_box, params)
    b = _derivatives._Shooting(shooting, params, z)
    va, ja, _, _ = a.derivatives(z, None)
    vb, jb, path, cache = b.derivatives(z, None)
    # The path rows' factored Jacobian, as the dense rows it stands for.
    jb = jnp.concatenate([jb, nlp_problem._Rows(jb[:0], *path).to_dense()])
    return (va, ja, a.hessian(z, weights, None)), (vb, jb, b.hessian(z, weights, cache))


@pytest.mark.parametrize("interpolation", ["zoh", "linear"])
@pytest.mark.parametrize("positive_work", [False, True])
def test_pendulum_shooting_derivatives_equal_the_black_box(interpolation, positive_work):
    config = DiscreteConfig(substeps=8, interpolation=interpolation)
    black_box = functools.partial(_problem, config=config)
    shooting = shooting_problem(config)
    for cost in COSTS:
        p = pendulum_problem(cost, positive_work, 0.9)
        # Off the start point, so that every term (and every constraint row) is generic.
        z = initial_guess(p, config) + 0.3 * jnp.sin(1.7 * jnp.arange(config.n_knots + 1.0))
        m = 1 + sum(x.shape[0] for x in black_box(z, p)[1:])
        weights = jnp.concatenate([jnp.ones(1), jnp.linspace(-2.0, 3.0, m - 1)])
        (va, ja, ha), (vb, jb, hb) = _both(black_box, shooting, z, p, weights)
        assert _relative(va, vb) < 1e-13, cost
        assert _relative(ja, jb) < 1e-12, cost
        assert _relative(ha, hb) < 1e-11, cost
        np.testing.assert_allclose(hb, hb.T, atol=1e-12 * np.max(np.abs(hb)))


def _two_parameter_chain(vector_field, outputs):
    """Six intervals of 0.1 s (5 RK4 steps each) from (0.5, 0), both entries of z acting on
    every interval."""
    return nlp.ShootingProblem(
        vector_field=vector_field,
        interval_length=lambda p: 0.1,
        substeps=5,
        initial_state=lambda p: jnp.array([0.5, 0.0]),
        interval_inputs=lambda z, p: jnp.broadcast_to(z, (6, 2)),
        outputs=outputs,
    )


def _oscillator_problem():
    """A nonlinear oscillator whose two parameters (stiffness, drive) act on every interval:
    n = 2 unknowns, fewer than an interval's n_x + n_v = 4 inputs."""

    def vector_field(t, x, v, s, p):
        return jnp.stack([x[1], -v[0] * jnp.sin(x[0]) - p * x[1] ** 3 + v[1] * jnp.cos(t + s)])

    def outputs(z, states, p):
        final = states[-1, -1]
        f = jnp.sum(jnp.sin(states[..., 0]) ** 2) + z @ z
        return f, final[:1] - 0.3, jnp.stack([final[1] + 2.0, z[0] - 0.1])

    return _two_parameter_chain(vector_field, outputs)


def test_few_global_parameters_take_the_projected_hessian():
    shooting = _oscillator_problem()
    z, p = jnp.array([1.3, -0.4]), 0.7
    weights = jnp.array([1.0, -0.8, 0.6, 1.9])
    (va, ja, ha), (vb, jb, hb) = _both(shooting, shooting, z, p, weights)
    assert _relative(va, vb) < 1e-13
    assert _relative(ja, jb) < 1e-12
    assert _relative(ha, hb) < 1e-11
    np.testing.assert_array_equal(hb, hb.T)


def _damped_pendulum_ensemble():
    """Three damped, driven pendulums (their damping the member parameters) sharing the
    stiffness and drive z[:2]: the objective is the mean of theirs plus a term of z alone, an
    equality on their mean end angle, a row on their mean end velocity, and one row per member
    z[2] + 0.05 − f_i (a CVaR-like epigraph), affine in the members' outputs as
    `EnsembleProblem` requires."""

    def vector_field(t, x, v, s, p):
        return jnp.stack([x[1], -v[0] * jnp.sin(x[0]) - p * x[1] + v[1] * jnp.cos(t + s)])

    def outputs(z, states, p):
        final = states[-1, -1]
        f = jnp.mean((states[..., 0] - 0.2) ** 2) + 0.01 * z @ z
        return f, final[:1] - 0.3, final[1:] + 1.0

    member = _two_parameter_chain(vector_field, outputs)

    def combine(z, y, params):
        f = jnp.mean(y[:, 0]) + 0.1 * jnp.sum(jnp.sin(z) ** 2)
        h = jnp.concatenate([jnp.mean(y[:, 2:3], axis=0), z[2] + 0.05 - y[:, 0]])
        return f, jnp.mean(y[:, 1:2], axis=0), h

    return nlp_problem.EnsembleProblem(
        member=member,
        members=lambda params: params,
        member_decision=lambda z, params: z[:2],
        combine=combine,
    )


def test_ensemble_derivatives_equal_the_black_box():
    ensemble = _damped_pendulum_ensemble()
    z, p = jnp.array([1.3, -0.4, 0.2]), jnp.array([0.2, 3.0, 8.0])
    m = 1 + sum(x.shape[0] for x in ensemble(z, p)[1:])
    weights = jnp.concatenate([jnp.ones(1), jnp.linspace(-1.5, 2.0, m - 1)])

    @jax.jit
    def both(z, p, weights):
        a = _derivatives._BlackBox(ensemble, p)
        b = _derivatives._Ensemble(ensemble, p, z)
        va, ja, _, _ = a.derivatives(z, None)
        vb, jb, _, cache = b.derivatives(z, b.values(z)[1])
        return (va, ja, a.hessian(z, weights, None)), (vb, jb, b.hessian(z, weights, cache))

    (va, ja, ha), (vb, jb, hb) = both(z, p, weights)
    assert _relative(va, vb) < 1e-13
    assert _relative(ja, jb) < 1e-12
    assert _relative(ha, hb) < 1e-11
    # The members' parameters matter (else the test could not tell the members apart).
    y = np.asarray(ensemble.member_outputs(z, p))
    assert np.ptp(y[:, 0]) > 1e-2 * np.max(np.abs(y[:, 0])), y


def test_kept_states_are_the_solutions_rollout():
    """`keep_states` returns the states of the last iterate's rollout: a shooting problem's,
    every member's of an ensemble, None for a black box or by default."""
    ensemble = _damped_pendulum_ensemble()
    z0, p = jnp.array([1.0, 0.5, 0.0]), jnp.array([0.2, 3.0, 8.0])
    keep = nlp.SolverOptions(keep_states=True)
    solved = jax.jit(lambda z, p: nlp.solve(ensemble, z, p, keep))(z0, p)
    assert bool(solved.converged)
    rollout = jax.vmap(lambda q: ensemble.member.rollout(solved.z[:2], q))(p)
    assert solved.states.shape == rollout.shape == (3, 6, 6, 2)
    np.testing.assert_allclose(solved.states, rollout, rtol=0, atol=1e-14)
    assert jax.jit(lambda z, p: nlp.solve(ensemble, z, p))(z0, p).states is None
    black_box = jax.jit(lambda z, p: nlp.solve(lambda z, p: ensemble(z, p), z, p, keep))(z0, p)
    assert black_box.states is None

    config = DiscreteConfig(substeps=6)
    shooting, q = shooting_problem(config), pendulum_problem("rms", True, 1.1)
    z, active = initial_guess(q, config), active_rows(q, config)
    solved = jax.jit(lambda z: nlp.solve(shooting, z, q, keep, ineq_active=active))(z)
    assert bool(solved.converged) and int(solved.iterations) > 2
    np.testing.assert_allclose(solved.states, shooting.rollout(solved.z, q), rtol=0, atol=1e-14)


def test_rollout_slopes_give_the_points_where_the_field_was_evaluated():
    """`rollout(slopes=True)` gives each RK4 step's four stage derivatives, rolled or
    unrolled, and `rk4_stage_points` the points they were evaluated at: the field there is
    the slope (k_1 at the step's start, y_j = x + a_j·h·k_{j−1}), the slopes make the step,
    and the grid states are the same as without them."""
    import dataclasses

    config = DiscreteConfig(substeps=5, interpolation="linear")
    rolled = shooting_problem(config)
    p = pendulum_problem("rms", False, 0.9)
    z = initial_guess(p, config) + 0.3 * jnp.sin(1.7 * jnp.arange(config.n_knots + 1.0))
    v = rolled.interval_inputs(z, p)
    dt = rolled.interval_length(p)
    h = dt / config.substeps
    n, steps = config.n_knots, config.substeps
    for problem in (rolled, dataclasses.replace(rolled, unroll=True)):
        states, slopes = jax.jit(lambda z, q=problem: q.rollout(z, p, slopes=True))(z)
        np.testing.assert_array_equal(states, rolled.rollout(z, p))
        assert slopes.shape == (n, steps, 4, 2)
        points = lambda x, k_i, k, i: rk4_stage_points(x, k_i, k * dt, dt, steps, i)
        t, y, s = jax.vmap(jax.vmap(points, (0, 0, None, 0)), (0, 0, 0, None))(
            states[:, :-1], slopes, jnp.arange(n), jnp.arange(steps)
        )
        assert t.shape == s.shape == (n, steps, 4) and y.shape == (n, steps, 4, 2)
        vk = jnp.broadcast_to(v[:, None, None, :], (*t.shape, v.shape[1]))
        field = jax.vmap(lambda t, y, vk, s, q=problem: q.vector_field(t, y, vk, s, p))
        k = field(t.ravel(), y.reshape(-1, 2), vk.reshape(-1, v.shape[1]), s.ravel())
        np.testing.assert_allclose(k.reshape(slopes.shape), slopes, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(y[:, :, 0], states[:, :-1])
        for j, a in enumerate(RK4_A[1:], start=1):
            np.testing.assert_allclose(
                y[:, :, j], y[:, :, 0] + a * h * slopes[:, :, j - 1], rtol=0, atol=1e-15
            )
        ends = y[:, :, 0] + h * jnp.einsum("j,kijx->kix", jnp.asarray(RK4_B), slopes)
        np.testing.assert_allclose(ends, states[:, 1:], rtol=0, atol=1e-13)
        grid = (np.arange(n)[:, None] * steps + np.arange(steps)[None, :]) * h
        np.testing.assert_allclose(t[:, :, 0], grid, rtol=0, atol=1e-15)
        np.testing.assert_allclose(t[:, :, 3], grid + h, rtol=0, atol=1e-15)
        starts = np.broadcast_to(np.arange(steps) / steps, s.shape[:2])
        np.testing.assert_allclose(s[:, :, 0], starts, rtol=0, atol=1e-15)


def test_ensemble_solve_equals_black_box_solve():
    ensemble = _damped_pendulum_ensemble()
    z0, p = jnp.array([1.0, 0.5, 0.0]), jnp.array([0.2, 3.0, 8.0])
    a = jax.jit(lambda z, p: nlp.solve(lambda z, p: ensemble(z, p), z, p))(z0, p)
    b = jax.jit(lambda z, p: nlp.solve(ensemble, z, p))(z0, p)
    assert bool(a.converged) and bool(b.converged)
    assert int(a.iterations) == int(b.iterations)
    # One member's epigraph row is active at the solution: the members are not interchangeable.
    assert np.sum(np.asarray(b.ineq_multipliers) > 1e-3) == 1
    np.testing.assert_allclose(b.z, a.z, rtol=1e-9, atol=1e-10)
    with pytest.raises(TypeError, match="ShootingProblem"):
        nlp_problem.EnsembleProblem(ensemble, lambda p: p, lambda z, p: z, lambda z, y, p: y)


def test_shooting_solve_equals_black_box_solve():
    config = DiscreteConfig(substeps=10)
    problems = stack_problems(
        [pendulum_problem(c, pw, k) for c, pw, k in [("rms", True, 0.8), ("peak", False, 1.2)]]
    )
    black_box = functools.partial(_problem, config=config)

    def plain(p):
        return nlp.solve(black_box, initial_guess(p, config), p)

    a = jax.device_get(jax.jit(jax.vmap(plain))(problems))
    b = jax.device_get(batch_solver(config).fn((problems, jnp.ones(2, bool))))
    assert np.all(a.converged) and np.all(b.converged)
    np.testing.assert_allclose(b.z, a.z, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(b.objective, a.objective, rtol=1e-9)


@pytest.mark.parametrize("lanes", [1, 2])
def test_solve_batch_equals_one_vmap(lanes):
    """One problem after another (one lane), or lanes that take the next problem when theirs
    stops, give each problem `solve`'s iterates; padding rows are not solved."""
    config = DiscreteConfig(substeps=6)
    cases = [
        ("rms", False, 0.8),
        ("rms", True, 0.8),
        ("energy", True, 1.2),
        ("peak", False, 1.0),
        ("jerk", True, 0.9),
    ]
    problems = stack_problems([pendulum_problem(c, pw, k) for c, pw, k in cases])
    z0 = jax.vmap(lambda p: initial_guess(p, config))(problems)
    active = jax.vmap(lambda p: active_rows(p, config))(problems)
    problem = shooting_problem(config)
    whole = jax.jit(jax.vmap(lambda z, p, a: nlp.solve(problem, z, p, ineq_active=a)))(
        z0, problems, active
    )
    queued = jnp.asarray([True, True, True, False, True])
    batch = jax.jit(
        lambda z, p, a, q: nlp.solve_batch(problem, z, p, lanes=lanes, queued=q, ineq_active=a)
    )(z0, problems, active, queued)
    whole, batch = jax.device_get((whole, batch))
    assert len(set(whole.iterations.tolist())) >= 3  # problems stop at different passes
    real = np.asarray(queued)
    assert batch.z.shape == whole.z.shape == (5, config.n_knots + 1)
    np.testing.assert_array_equal(batch.iterations[real], whole.iterations[real])
    np.testing.assert_array_equal(batch.converged[real], whole.converged[real])
    np.testing.assert_allclose(batch.z[real], whole.z[real], rtol=0, atol=1e-12)
    np.testing.assert_allclose(batch.objective[real], whole.objective[real], rtol=1e-13)
    assert batch.iterations[3] == 0 and not batch.converged[3]
    np.testing.assert_array_equal(batch.z[3], np.asarray(z0)[3])


def _projection_problem(z, a):
    """min |z − (a, 2a)|² s.t. z₀ + z₁ ≤ 1: no equality rows, one inequality."""
    f = (z[0] - a) ** 2 + (z[1] - 2 * a) ** 2
    return f, jnp.zeros(0), jnp.stack([1.0 - z[0] - z[1]])


@pytest.mark.parametrize("lanes", [1, 2])
def test_solve_batch_without_equality_constraints(lanes):
    a = jnp.asarray([0.1, 0.2, 0.5, 1.0, 2.0])
    z0 = jnp.zeros((5, 2))
    chunks = jax.jit(lambda z, a: nlp.solve_batch(_projection_problem, z, a, lanes=lanes))(z0, a)
    whole = jax.jit(jax.vmap(lambda z, a: nlp.solve(_projection_problem, z, a)))(z0, a)
    chunks, whole = jax.device_get((chunks, whole))
    assert chunks.eq_multipliers.shape == (5, 0)
    assert np.all(chunks.converged)
    np.testing.assert_array_equal(chunks.iterations, whole.iterations)
    np.testing.assert_allclose(chunks.z, whole.z, rtol=0, atol=1e-12)
    # Closed form: the unconstrained optimum where 3a ≤ 1, else its projection on z₀ + z₁ = 1.
    a = np.asarray(a)
    t = np.maximum(0.0, (3 * a - 1) / 2)
    np.testing.assert_allclose(chunks.z, np.stack([a - t, 2 * a - t], axis=1), atol=1e-7)
    np.testing.assert_allclose(chunks.ineq_multipliers[:, 0], 2 * t, atol=1e-6)


def test_absent_rows_are_ignored_and_cost_no_barrier_iterations():
    """`ineq_active=False` removes a row: the unconstrained optimum, a zero multiplier, and
    no iterations spent driving a constant row's multiplier to 0."""
    a = jnp.asarray([0.5, 2.0])  # both would have z₀ + z₁ ≤ 1 active
    z0 = jnp.zeros((2, 2))

    def solve(row_value, active):
        def problem(z, a):
            f, c, h = _projection_problem(z, a)
            return f, c, jnp.full_like(h, row_value) if row_value is not None else h

        act = jnp.full((2, 1), active)
        return jax.device_get(
            jax.jit(jax.vmap(lambda z, a, m: nlp.solve(problem, z, a, ineq_active=m)))(z0, a, act)
        )

    absent = solve(None, False)
    assert np.all(absent.converged)
    np.testing.assert_allclose(absent.z, np.stack([a, 2 * a], axis=1), atol=1e-9)
    np.testing.assert_array_equal(absent.ineq_multipliers, 0.0)
    constant = solve(1.0, True)  # the same optimum through a row that is never active
    np.testing.assert_allclose(constant.z, absent.z, atol=1e-7)
    assert np.all(absent.iterations < constant.iterations)
    present = solve(None, True)
    np.testing.assert_allclose(present.z.sum(axis=1), 1.0, atol=1e-9)


def test_dense_linear_algebra_equals_numpy():
    rng = np.random.default_rng(3)
    for n in (1, 2, 7, 21):
        a = rng.normal(size=(n, n))
        b = rng.normal(size=n)
        np.testing.assert_allclose(
            _linalg._solve(jnp.asarray(a), jnp.asarray(b)),
            np.linalg.solve(a, b),
            rtol=1e-10,
            atol=1e-10,
        )
        sym = a + a.T
        assert abs(
            float(_linalg._lowest_eigenvalue(jnp.asarray(sym))) - np.linalg.eigvalsh(sym)[0]
        ) < 1e-12 * max(1.0, np.abs(sym).max())
        assert bool(_linalg._is_positive_definite(jnp.asarray(sym))) == (
            np.linalg.eigvalsh(sym)[0] > 0
        )
        spd = a @ a.T + 1e-3 * np.eye(n)
        assert bool(_linalg._is_positive_definite(jnp.asarray(spd)))
    jc = rng.normal(size=(2, 9))
    basis = np.asarray(_linalg._null_space(jnp.asarray(jc)))
    assert basis.shape == (9, 7)
    np.testing.assert_allclose(jc @ basis, 0.0, atol=1e-13)
    np.testing.assert_allclose(basis.T @ basis, np.eye(7), atol=1e-13)


def test_inertia_shift_makes_the_reduced_hessian_positive_definite():
    rng = np.random.default_rng(4)
    a = rng.normal(size=(8, 8))
    w = jnp.asarray(a + a.T)
    jc = jnp.asarray(rng.normal(size=(2, 8)))
    delta = float(_linalg._inertia_shift(w, jc, 1e-8))
    basis = np.asarray(_linalg._null_space(jc))
    lowest = np.linalg.eigvalsh(basis.T @ (np.asarray(w) + delta * np.eye(8)) @ basis)[0]
    assert delta > 0 and abs(lowest - 1e-8) < 1e-9
    spd = jnp.asarray(a @ a.T + np.eye(8))
    assert float(_linalg._inertia_shift(spd, jc, 1e-8)) == 0.0


def test_factored_path_rows_act_as_their_dense_rows():
    """`_Rows`' J·dz, Jᵀw, JᵀΣJ and mask equal the dense matrix's."""
    rng = np.random.default_rng(5)
    n, n_dense, shape = 7, 3, (4, 5, 2)  # N intervals, S+1 points, n_p rows per point
    rows = nlp_problem._Rows(
        jnp.asarray(rng.normal(size=(n_dense, n))),
        jnp.asarray(rng.normal(size=(*shape, 3))),
        jnp.asarray(rng.normal(size=(shape[0], 3, n))),
    )
    dense = np.asarray(rows.to_dense())
    m = n_dense + int(np.prod(shape))
    assert dense.shape == (m, n)
    np.testing.assert_allclose(
        dense[n_dense : n_dense + 2], np.asarray(rows.g[0, 0] @ rows.sens[0])
    )
    dz, w, sigma = rng.normal(size=n), rng.normal(size=m), rng.uniform(0.1, 2.0, size=m)
    np.testing.assert_allclose(rows.matvec(jnp.asarray(dz)), dense @ dz, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(rows.rmatvec(jnp.asarray(w)), dense.T @ w, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        rows.gram(jnp.asarray(sigma)), dense.T @ (sigma[:, None] * dense), rtol=1e-12, atol=1e-12
    )
    active = rng.uniform(size=m) > 0.4
    np.testing.assert_array_equal(
        rows.mask(jnp.asarray(active)).to_dense(), np.where(active[:, None], dense, 0.0)
    )


@pytest.mark.parametrize("seed", range(6))
def test_curvature_colouring_recovers_every_entry(seed):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 12))
    pairs = [(i, j) for i in range(m) for j in range(i, m) if rng.random() < 0.3]
    seeds, recovery = _derivatives.curvature_colouring(pairs, m)
    assert seeds.shape[1] <= m and np.all(seeds.sum(axis=1) == 1)
    mask = np.zeros((m, m))
    for i, j in pairs:
        mask[i, j] = mask[j, i] = 1.0
    h = rng.normal(size=(m, m)) * mask
    h = h + h.T
    # One source per nonzero entry, none for the structural zeros.
    np.testing.assert_array_equal(recovery.sum(axis=1), mask.reshape(-1))
    np.testing.assert_array_equal((recovery @ (h @ seeds).reshape(-1)).reshape(m, m), h)


def test_an_arrow_pattern_takes_two_colours_not_one_per_column():
    # One variable coupled to all, the others only to themselves: a diagonal plus one full
    # row and column (as θ in the muscle leg), recovered through symmetry.
    m = 9
    pairs = [(0, j) for j in range(m)] + [(j, j) for j in range(m)]
    assert _derivatives.curvature_colouring(pairs, m)[0].shape[1] == 2


def test_muscle_leg_curvature_takes_three_products():
    from jaxswing.problems._eq3 import shooting_problem

    seeds = _derivatives.curvature_colouring(shooting_problem().field_curvature, 8)[0]
    assert seeds.shape[1] == 3  # instead of one per direction of (state, τ): 8


def _codes(problem, z0, params, **options):
    """`solve`'s result over a batch of start points (one compile)."""
    opts = nlp.SolverOptions(**options)
    run = jax.jit(jax.vmap(lambda z, p: nlp.solve(problem, z, p, opts)))
    return jax.device_get(run(z0, params))


def test_result_code_converged_and_max_iterations():
    a = jnp.asarray([0.1, 2.0])
    done = _codes(_projection_problem, jnp.zeros((2, 2)), a)
    assert np.all(done.converged)
    np.testing.assert_array_equal(done.result, nlp.SolverResult.CONVERGED)
    cut = _codes(_projection_problem, jnp.zeros((2, 2)), a, max_iterations=1)
    assert not np.any(cut.converged)
    np.testing.assert_array_equal(cut.iterations, 1)
    np.testing.assert_array_equal(cut.result, nlp.SolverResult.MAX_ITERATIONS)


def _circle_problem(z, a):
    """min (z₀ − 2)² + (z₁ − a)² + z₀z₁ on the unit circle, with z₀ ≥ 0.1 and z₁ ≥ −0.5."""
    f = (z[0] - 2.0) ** 2 + (z[1] - a) ** 2 + z[0] * z[1]
    return f, jnp.stack([z[0] ** 2 + z[1] ** 2 - 1.0]), jnp.stack([z[0] - 0.1, z[1] + 0.5])


@pytest.mark.parametrize("max_iterations", [1, 2, 100])
def test_the_result_reports_its_own_point(max_iterations):
    """Objective, violation and dual residual are those of the returned z and multipliers,
    whether the solve converged or was cut short."""
    a = jnp.asarray([0.5, -1.0, 3.0])
    r = _codes(
        _circle_problem, jnp.tile(jnp.asarray([0.6, 0.6]), (3, 1)), a, max_iterations=max_iterations
    )
    assert np.all(r.converged) == (max_iterations == 100)
    for i in range(3):
        z, ai = jnp.asarray(r.z[i]), a[i]
        f, c, h = _circle_problem(z, ai)
        grad, jac_c, jac_h = jax.jacobian(_circle_problem)(z, ai)
        residual = grad - jac_c.T @ r.eq_multipliers[i] - jac_h.T @ r.ineq_multipliers[i]
        np.testing.assert_allclose(r.objective[i], f, rtol=1e-14)
        np.testing.assert_allclose(
            r.max_violation[i], max(np.max(np.abs(c)), np.max(-h), 0.0), rtol=1e-12, atol=1e-300
        )
        np.testing.assert_allclose(
            r.dual_infeasibility[i], np.max(np.abs(residual)), rtol=1e-10, atol=1e-15
        )


def test_result_code_non_finite_stops_at_once():
    """log(z₀ − 5) is NaN at the start point: no step from there can be finite."""

    def problem(z, a):
        f = jnp.log(z[0] - a) + z[1] ** 2
        return f, jnp.zeros(0), jnp.stack([1.0 - z[0] - z[1]])

    r = _codes(problem, jnp.zeros((1, 2)), jnp.asarray([5.0]))
    np.testing.assert_array_equal(r.result, nlp.SolverResult.NON_FINITE)
    np.testing.assert_array_equal(r.iterations, 0)
    assert not r.converged[0]


def test_result_code_infeasible_constraint_pair():
    """z₀ ≥ 1 and z₀ ≤ 0 cannot both hold: the multipliers diverge while the rows stay
    violated, and the solve stops well before the limit; the consistent pair converges."""

    def problem(z, upper):
        f = (z[0] - 0.3) ** 2 + z[1] ** 2
        return f, jnp.zeros(0), jnp.stack([z[0] - 1.0, upper - z[0]])

    r = _codes(problem, jnp.zeros((2, 2)), jnp.asarray([0.0, 2.0]), max_iterations=60)
    np.testing.assert_array_equal(
        r.result, [nlp.SolverResult.INFEASIBLE, nlp.SolverResult.CONVERGED]
    )
    assert r.iterations[0] < 60 and np.all(np.isfinite(r.z))
    assert r.max_violation[0] > 0.4 and r.max_violation[1] <= 1e-10


@jax.custom_jvp
def _wrong_square(x):
    return x**2


@_wrong_square.defjvp
def _wrong_square_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    return x**2, -2.0 * x * dx  # the derivative's sign flipped: every step climbs


def test_result_code_line_search_failure():
    def problem(z, a):
        f = _wrong_square(z[0] - a) + _wrong_square(z[1])
        return f, jnp.zeros(0), jnp.stack([10.0 - z[0]])

    r = _codes(problem, jnp.ones((1, 2)), jnp.asarray([0.2]), max_iterations=8)
    np.testing.assert_array_equal(r.result, nlp.SolverResult.LINE_SEARCH_FAILURE)
    np.testing.assert_array_equal(r.iterations, 8)
    # The same problem with its true derivative converges.
    good = _codes(_projection_problem, jnp.ones((1, 2)), jnp.asarray([0.2]))
    np.testing.assert_array_equal(good.result, nlp.SolverResult.CONVERGED)


def test_padding_rows_are_not_solved():
    z0, a = jnp.zeros((3, 2)), jnp.asarray([0.1, 0.2, 2.0])
    queued = jnp.asarray([True, False, True])
    r = jax.device_get(
        jax.jit(lambda z, a, q: nlp.solve_batch(_projection_problem, z, a, queued=q))(z0, a, queued)
    )
    np.testing.assert_array_equal(
        r.result,
        [nlp.SolverResult.CONVERGED, nlp.SolverResult.NOT_SOLVED, nlp.SolverResult.CONVERGED],
    )


def test_padding_rows_are_not_even_evaluated():
    # A one-problem call runs a whole block: its padding rows must cost nothing, not even
    # the start point's values. A padding row whose problem is NaN everywhere shows it: had
    # its start been evaluated, the NaN would reach its slacks and multipliers.
    def problem(z, a):
        f, c, h = _projection_problem(z, a)
        return f, c, h + 0.0 * a  # NaN where a is

    z0, a = jnp.zeros((3, 2)), jnp.asarray([0.1, jnp.nan, 0.2])
    queued = jnp.asarray([True, False, True])
    r = jax.device_get(
        jax.jit(lambda z, a, q: nlp.solve_batch(problem, z, a, queued=q, lanes=1))(z0, a, queued)
    )
    assert r.converged.tolist() == [True, False, True]
    assert r.result[1] == nlp.SolverResult.NOT_SOLVED
    assert np.all(np.isfinite(r.ineq_multipliers[1])) and np.all(np.isfinite(r.objective))


def test_unrolled_rk4_steps_give_the_same_solution():
    # ShootingProblem.unroll writes an interval's RK4 steps as straight-line code: the same
    # operations, so the same optimum to round-off and the same iterations.
    import dataclasses

    config = DiscreteConfig(substeps=5)
    rolled = shooting_problem(config)
    unrolled = dataclasses.replace(rolled, unroll=True)
    p = pendulum_problem("rms", True, 1.1)
    z0, active = initial_guess(p, config), active_rows(p, config)
    a = jax.jit(lambda z: nlp.solve(rolled, z, p, ineq_active=active))(z0)
    b = jax.jit(lambda z: nlp.solve(unrolled, z, p, ineq_active=active))(z0)
    assert bool(a.converged) and bool(b.converged)
    assert int(a.iterations) == int(b.iterations)
    np.testing.assert_allclose(b.z, a.z, rtol=0, atol=1e-10)
