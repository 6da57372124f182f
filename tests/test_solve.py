"""The constrained optimiser: analytic limit, independent solver, constraints, batching."""

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from casadi_reference import solve_min_rms

from jaxswing import runtime
from jaxswing.models._params import FREQUENCY_FACTORS as DEFAULT_FREQS
from jaxswing.models._params import LegParams, swing_task
from jaxswing.nlp._solver import SolverOptions
from jaxswing.problems._pendulum_ocp import (
    _SMALL_BLOCK,
    DiscreteConfig,
    Rows,
    _problem,
    active_rows,
    initial_guess,
    pendulum_problem,
    rows_of,
    shooting_problem,
    solve_pendulum,
    stack_problems,
    trajectory_of,
)


def closed_form_min_effort(k, n=20, leg=LegParams()):
    """Minimum Σu² steering the linearised pendulum, exact ZOH discretisation.

    x_{j+1} = Φ x_j + Γ u_j, so x_N = Φ^N x_0 + G u with G = [Φ^{N-1}Γ … Γ]; the minimum-norm
    u reaching x_T is Gᵀ W⁻¹ (x_T − Φ^N x_0), W = G Gᵀ the discrete controllability Gramian.
    """
    task = swing_task(k, leg)
    dt = float(task.swing_time_s) / n
    a = np.array([[0.0, 1.0], [-leg.g_m_s2 / leg.length_m, 0.0]])
    b = np.array([[0.0], [1.0 / leg.inertia_kg_m2]])
    m = scipy.linalg.expm(np.block([[a, b], [np.zeros((1, 3))]]) * dt)
    phi, gamma = m[:2, :2], m[:2, 2:]
    g = np.hstack([np.linalg.matrix_power(phi, n - 1 - j) @ gamma for j in range(n)])
    x0 = np.array([task.theta0_rad, 0.0])
    xt = np.array([task.thetaT_rad, 0.0])
    gramian = g @ g.T
    return g.T @ np.linalg.solve(gramian, xt - np.linalg.matrix_power(phi, n) @ x0)


def test_small_angle_limit_matches_gramian_closed_form():
    freqs = (0.8, 1.0, 1.2)
    config = DiscreteConfig(linearised=True)
    results = solve_pendulum([pendulum_problem("rms", False, k) for k in freqs], config)
    for k, r in zip(freqs, results):
        assert r["converged"]
        u_star = closed_form_min_effort(k)
        np.testing.assert_allclose(
            r["torque_nm"], u_star, rtol=0, atol=1e-6 * np.max(np.abs(u_star))
        )


@pytest.mark.parametrize("positive_work", [False, True])
@pytest.mark.parametrize("k", DEFAULT_FREQS)
def test_agrees_with_casadi_ipopt(rms_solutions, k, positive_work):
    ours = rms_solutions[(positive_work, k)]
    ref = solve_min_rms(k, positive_work)
    assert ref["success"] and ours["converged"]
    assert abs(ours["costs"]["rms"] / ref["rms_torque_nm"] - 1) < 1e-3
    # Much tighter in practice; this documents how far the two actually are.
    assert abs(ours["costs"]["rms"] / ref["rms_torque_nm"] - 1) < 1e-7


@pytest.mark.parametrize("positive_work", [False, True])
@pytest.mark.parametrize("k", DEFAULT_FREQS)
def test_constraints_met(rms_solutions, k, positive_work):
    r = rms_solutions[(positive_work, k)]
    assert abs(r["terminal_angle_error_rad"]) < 1e-6
    assert abs(r["terminal_velocity_rad_s"]) < 1e-5
    assert r["max_violation"] < 1e-6
    if positive_work:
        assert r["min_power_w"] >= -1e-9
        assert np.all(r["torque_nm"] >= -1e-9)


def test_positive_work_changes_the_answer(rms_solutions):
    """The general optimum brakes (negative power); the PW optimum costs more."""
    for k in DEFAULT_FREQS:
        general, pw = rms_solutions[(False, k)], rms_solutions[(True, k)]
        assert general["min_power_w"] < -0.1
        assert pw["costs"]["rms"] > general["costs"]["rms"]


def test_batch_equals_one_by_one():
    problems = [pendulum_problem("peak", True, 0.9), pendulum_problem("jerk", False, 1.1)]
    batch = solve_pendulum(problems)
    for p, b in zip(problems, batch):
        (alone,) = solve_pendulum([p])
        np.testing.assert_allclose(b["torque_nm"], alone["torque_nm"], rtol=0, atol=1e-9)
        assert b["iterations"] == alone["iterations"]


def test_problems_without_inequality_rows_are_solved_as_by_the_program_with_every_row():
    """`solve_pendulum` solves the problems without inequality rows (general, not peak) by a
    program without them, and the others by the program with every row: each result is the
    all-rows program's, in the problems' order, with the diagnostics of its own solution."""
    import jax

    from jaxswing.problems._pendulum_ocp import batch_solver

    cases = [("rms", False, 0.8), ("peak", True, 0.9), ("jerk", False, 1.1), ("peak", False, 1.2)]
    problems = [pendulum_problem(c, pw, k) for c, pw, k in cases]
    out = solve_pendulum(problems)
    full = jax.device_get(runtime.run_blocks(batch_solver(), stack_problems(problems)))
    for i, (r, p) in enumerate(zip(out, problems)):
        assert r["converged"] and bool(full.converged[i])
        assert r["iterations"] == int(full.iterations[i])
        np.testing.assert_allclose(r["torque_nm"], full.z[i, :-1], rtol=0, atol=1e-9)
        traj = trajectory_of(jnp.asarray(r["torque_nm"]), p)
        np.testing.assert_allclose(r["theta_rad"], traj.state[:, 0, 0], rtol=0, atol=1e-12)


@pytest.mark.parametrize("rows", [Rows(False, False), Rows(True, False), Rows(False, True)])
def test_a_program_without_a_family_of_rows_has_the_others(rows):
    """`shooting_problem(config, rows)` is the problem with every row less the families `rows`
    leaves out, which a problem of those families does not have (constant rows)."""
    config = DiscreteConfig(substeps=6)
    p = pendulum_problem("peak" if rows.peak else "rms", rows.positive_work, 0.9)
    assert rows_of(stack_problems([p])) == [rows]
    z = initial_guess(p, config) + 7.0  # far from every row's constant
    f, c, h = shooting_problem(config)(z, p)
    f_part, c_part, h_part = shooting_problem(config, rows)(z, p)
    n, grid = config.n_knots, config.n_knots * (config.substeps + 1)
    family = np.concatenate([np.full(n, True), np.full(2 * n, False), np.full(grid, True)])
    kept = np.where(family, rows.positive_work, rows.peak)
    assert f_part == f
    np.testing.assert_array_equal(c_part, c)
    np.testing.assert_array_equal(h_part, np.asarray(h)[kept])
    np.testing.assert_array_equal(np.asarray(h)[~kept], 1.0)
    part_active = active_rows(p, config, rows)
    np.testing.assert_array_equal(part_active, np.asarray(active_rows(p, config))[kept])
    assert h_part.shape[0] == (0 if rows == Rows(False, False) else int(np.sum(kept)))


def test_small_and_large_calls_report_the_same_diagnostics():
    # A call that fits in the small diagnostics blocks runs them instead of the 64-row ones.
    problems = [pendulum_problem("rms", pw, k) for pw, k in ((False, 0.8), (True, 1.2))]
    large = solve_pendulum(problems * (_SMALL_BLOCK * runtime.batch_mesh().size))
    for p, big in zip(problems, large):
        (small,) = solve_pendulum([p])
        for key in ("time_s", "theta_rad", "torque_nm"):
            np.testing.assert_allclose(small[key], big[key], rtol=0, atol=1e-12)
        assert small["costs"].keys() == big["costs"].keys()
        for name, value in big["costs"].items():
            assert small["costs"][name] == pytest.approx(value, rel=1e-12)
        for key in ("terminal_angle_error_rad", "terminal_velocity_rad_s", "min_power_w"):
            assert small[key] == pytest.approx(big[key], rel=1e-9, abs=1e-12)


def test_unconverged_problem_is_flagged():
    (r,) = solve_pendulum(
        [pendulum_problem("rms", True, 0.8)], options=SolverOptions(max_iterations=3)
    )
    assert not r["converged"]
    assert r["iterations"] == 3


def test_absent_rows_are_the_masked_ones_and_leave_the_optimum():
    """`active_rows` marks exactly the rows `_outputs` replaces by a constant, and solving
    without them (what `solve_pendulum` does) gives the optimum of the constant-row problem."""
    import functools

    import jax

    from jaxswing.nlp import _solver as nlp

    config = DiscreteConfig(substeps=10)
    black_box = functools.partial(_problem, config=config)
    for cost, pw in [("rms", False), ("peak", False), ("rms", True), ("peak", True)]:
        p = pendulum_problem(cost, pw, 0.9)
        z = initial_guess(p, config) + 7.0  # far from every row's constant
        _, _, h = black_box(z, p)
        active = np.asarray(active_rows(p, config))
        assert active.shape == h.shape
        np.testing.assert_array_equal(np.asarray(h)[~active], 1.0)
        assert np.all(np.asarray(h)[active] != 1.0)
        masked, constant = (
            jax.device_get(nlp.solve(black_box, initial_guess(p, config), p, ineq_active=m))
            for m in (jnp.asarray(active), None)
        )
        assert masked.converged and constant.converged
        np.testing.assert_allclose(masked.z, constant.z, rtol=0, atol=1e-6)
        assert masked.iterations <= constant.iterations


def test_every_cost_converges_across_the_frequency_range():
    """All six costs in both work modes over 0.7-1.3 NF (an epigraph bound started far
    from its optimum once cost energy, PW, 150 iterations without converging at 0.9 NF)."""
    from jaxswing.problems._costs import COSTS

    cases = [(c, pw, k) for c in COSTS for pw in (False, True) for k in np.linspace(0.7, 1.3, 7)]
    results = solve_pendulum([pendulum_problem(c, pw, k) for c, pw, k in cases])
    bad = [case for case, r in zip(cases, results) if not r["converged"]]
    assert not bad
    assert max(r["iterations"] for r in results) <= 80
