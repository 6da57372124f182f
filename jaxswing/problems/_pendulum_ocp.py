"""Constrained discrete-torque optimisation of the pendulum swing, batched.

Unknowns z = (u_1..u_N, t): N knot torques and the epigraph bound t of the peak cost
(t is pinned to 0 by a t² term for the other costs, so every problem has the same shape and
a batch may mix costs). Constraints: the swing ends at rest at θT (x(0) is fixed by the
rollout); for positive work, u_k ≥ 0 and ω ≥ 0 at every integrator step except t = 0 and
t = T (where ω = 0), which together give τ·ω ≥ 0 along the whole trajectory; for the peak
cost, −t ≤ u_k ≤ t. The rows are laid out for every problem alike (u rows, peak rows, then
ω at every grid point, N·(S+1) of them: the solver keeps those factored as path
constraints); a row a problem does not have holds the constant 1, and `active_rows` marks
it absent to the solver. A program may also leave out whole families of rows (`Rows`): the
problems that have no inequality rows are solved by a program without any (`solve_pendulum`).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import nlp, runtime
from .._float64 import require_float64
from .._pytree import stack_trees
from ..models import (
    N_KNOTS,
    LegParams,
    SwingTask,
    interval_torques,
    pendulum_vector_field,
    rollout,
    swing_task,
    trajectory_on_grid,
)
from ._costs import COSTS, exact_costs, knot_costs, stage_costs, surrogate_costs


@dataclasses.dataclass(frozen=True)
class PendulumProblem:
    """One pendulum problem: leg, task, cost weights over `COSTS`, positive-work flag."""

    leg: LegParams
    task: SwingTask
    cost_weights: jax.Array
    positive_work: jax.Array


jax.tree_util.register_dataclass(
    PendulumProblem, data_fields=["leg", "task", "cost_weights", "positive_work"], meta_fields=[]
)


class Rows(NamedTuple):
    """Which families of inequality rows a program lays out: u ≥ 0 and ω ≥ 0 (positive work),
    t ∓ u ≥ 0 (peak). A problem solved by a program must lack the families it leaves out
    (`rows_of`)."""

    positive_work: bool = True
    peak: bool = True


ALL_ROWS = Rows()
NO_ROWS = Rows(positive_work=False, peak=False)


def _families(p: PendulumProblem):
    """Whether a problem (or each of a batch, numpy or traced) has the positive-work rows and
    the peak rows."""
    return p.positive_work > 0.5, p.cost_weights[..., COSTS.index("peak")] > 0.5


def rows_of(batch: PendulumProblem) -> list[Rows]:
    """The row families of each problem of a host batch (leading axis on every leaf)."""
    pw, peak = (np.asarray(f) for f in _families(batch))
    return [Rows(bool(a), bool(b)) for a, b in zip(pw, peak)]


def _program_rows(rows: Rows) -> Rows:
    """The rows of the program that solves problems with `rows`: none for the problems without
    inequality rows, every row for the others. Without the rows they lack, general
    minimum-RMS problems took 0.84 of the time, and their program compiles faster. Peak
    problems took 0.82 without the positive-work rows and positive-work ones 0.97 without the
    peak rows: not worth a compile of their own (docs/solver.md, "Levers measured")."""
    return NO_ROWS if rows == NO_ROWS else ALL_ROWS


@dataclasses.dataclass(frozen=True)
class DiscreteConfig:
    """Discretisation: knots, RK4 substeps per knot, interpolation, linearised gravity."""

    n_knots: int = N_KNOTS
    substeps: int = 20
    interpolation: str = "zoh"
    linearised: bool = False


def pendulum_problem(cost="rms", positive_work=False, freq_factor=1.0, leg=None, task=None):
    """A `PendulumProblem` for a named cost at a frequency factor of NF."""
    if cost not in COSTS:
        raise ValueError(f"unknown cost {cost!r}; choose from {', '.join(COSTS)}")
    leg = LegParams() if leg is None else leg
    task = swing_task(freq_factor, leg) if task is None else task
    weights = jnp.asarray(np.eye(len(COSTS))[COSTS.index(cost)])
    return PendulumProblem(leg, task, weights, jnp.asarray(float(positive_work)))


@functools.partial(jax.jit, static_argnames="config")  # one compile for every eager call
def trajectory_of(u, problem: PendulumProblem, config: DiscreteConfig = DiscreteConfig()):
    """The swing produced by knot torques `u` from rest at θ0."""
    field = functools.partial(_field, linearised=config.linearised)
    x0 = jnp.stack([jnp.asarray(problem.task.theta0_rad, float), jnp.zeros(())])
    return rollout(
        field, x0, u, problem.task.swing_time_s, problem.leg, config.substeps, config.interpolation
    )


def _field(t, x, u, leg, linearised):
    return pendulum_vector_field(t, x, u, leg, linearised)


def _problem(z, p, config):
    """(objective, terminal residuals, inequalities) of one pendulum problem, one rollout."""
    return _outputs(z, trajectory_of(z[:-1], p, config), p)


def _outputs(z, traj, p):
    objective, terminal, knot_rows = _knot_outputs(z, traj, p)
    _, path_active = _row_masks(p, *traj.state.shape[:2])
    omega_rows = jnp.where(path_active, traj.state[..., 1], 1.0).reshape(-1)
    return objective, terminal, jnp.concatenate([knot_rows, omega_rows])


def _knot_outputs(z, traj, p, rows: Rows = ALL_ROWS):
    """The objective, the terminal residuals and the rows on z of the families in `rows`:
    u ≥ 0 (positive work) and t ∓ u ≥ 0 (peak), the constant 1 where a problem lacks them."""
    u, t = z[:-1], z[-1]
    peak_weight = p.cost_weights[COSTS.index("peak")]
    objective = (
        p.cost_weights @ surrogate_costs(u, t, traj, p.leg, p.task) + (1 - peak_weight) * t**2
    )
    target = jnp.stack([jnp.asarray(p.task.thetaT_rad, float), jnp.zeros(())])
    knot_active, _ = _row_masks(p, u.shape[0], traj.state.shape[1], rows)
    values = jnp.concatenate([u[:0]] + [u] * rows.positive_work + [t - u, t + u] * rows.peak)
    knot_rows = jnp.where(knot_active, values, 1.0)
    return objective, traj.final_state - target, knot_rows


def _row_masks(p, n_knots, points_per_interval, rows: Rows = ALL_ROWS):
    """Which rows a problem has, of the families in `rows`: (N,) for u ≥ 0 (positive work)
    and (2N,) for t ∓ u ≥ 0 (peak), concatenated, and (N, S+1) for ω ≥ 0 (positive work) at
    the grid points that carry it: not t = 0, where ω = 0 is fixed, not an interval's first
    point, which is the previous one's last, and not t = T, where ω = 0 is the terminal
    constraint."""
    pw, peak = _families(p)
    knot = jnp.concatenate(
        [jnp.zeros(0, bool)]
        + [jnp.full(n_knots, pw)] * rows.positive_work
        + [jnp.full(2 * n_knots, peak)] * rows.peak
    )
    k = jnp.arange(n_knots)[:, None]
    i = jnp.arange(points_per_interval)[None, :]
    points = (i > 0) & ~((k == n_knots - 1) & (i == points_per_interval - 1))
    return knot, points & pw


def shooting_problem(
    config: DiscreteConfig = DiscreteConfig(), rows: Rows = ALL_ROWS
) -> nlp.ShootingProblem:
    """`_problem` with its knot-interval structure exposed, for the solver's structured
    derivatives (`nlp.ShootingProblem`): the same function, far cheaper Hessians; with
    `rows`, only those families' rows (the same rows as `_problem`'s of those families)."""

    def vector_field(t, x, v, s, p):
        return _field(t, x, v[0] + (v[-1] - v[0]) * s, p.leg, config.linearised)

    def initial_state(p):
        return jnp.stack([jnp.asarray(p.task.theta0_rad, float), jnp.zeros(())])

    def outputs(z, states, p):
        traj = trajectory_on_grid(states, z[:-1], p.task.swing_time_s, config.interpolation)
        return _knot_outputs(z, traj, p, rows)  # the ω rows are path_constraints

    def path_constraints(x, v, k, i, p):
        _, path_active = _row_masks(p, config.n_knots, config.substeps + 1)
        return jnp.where(path_active[k, i], x[1:2], 1.0)

    def knot_objective(z, p):
        peak_weight = p.cost_weights[COSTS.index("peak")]
        costs = knot_costs(z[:-1], z[-1], p.leg, p.task)
        return p.cost_weights @ costs + (1 - peak_weight) * z[-1] ** 2

    def stage_objective(states, v, k, p):
        frac = jnp.arange(config.substeps + 1) / config.substeps
        torque = v[0] + (v[-1] - v[0]) * frac
        h = p.task.swing_time_s / (config.n_knots * config.substeps)
        return p.cost_weights @ stage_costs(torque, states[:, 1], h, p.leg, p.task)

    # The solver traces these under several transformations (values, derivatives, Hessian,
    # shape queries); jitted, each is traced once and its jaxpr reused, which takes about a
    # seventh off tracing the solver's program (docs/solver.md, "Where the compile goes").
    vector_field, outputs, path_constraints, knot_objective, stage_objective = map(
        jax.jit, (vector_field, outputs, path_constraints, knot_objective, stage_objective)
    )
    return nlp.ShootingProblem(
        vector_field=vector_field,
        interval_length=lambda p: p.task.swing_time_s / config.n_knots,
        substeps=config.substeps,
        initial_state=initial_state,
        interval_inputs=lambda z, p: interval_torques(z[:-1], config.interpolation),
        outputs=outputs,
        affine_constraints=True,
        knot_objective=knot_objective,
        stage_objective=stage_objective,
        path_constraints=path_constraints if rows.positive_work else None,
        # w = (θ, ω, v): only gravity's sin θ is curved, and nothing in the small-angle model
        field_curvature=() if config.linearised else ((0, 0),),
        # unroll=True (straight-line RK4 steps) is not on: 1.2x slower to run and 2.5x slower
        # to compile, measured quiet (docs/solver.md, "Levers measured").
    )


def initial_guess(problem: PendulumProblem, config: DiscreteConfig = DiscreteConfig()):
    """Start point: torque that moves a free inertia along a smooth ramp, plus gravity."""
    n = config.n_knots
    T = problem.task.swing_time_s
    th0, thT = problem.task.theta0_rad, problem.task.thetaT_rad
    s = (jnp.arange(n) + 0.5) / n
    theta = th0 + (thT - th0) * (0.5 - 0.5 * jnp.cos(jnp.pi * s))
    accel = (thT - th0) * 0.5 * (jnp.pi / T) ** 2 * jnp.cos(jnp.pi * s)
    leg = problem.leg
    u = leg.inertia_kg_m2 * accel + leg.mass_kg * leg.g_m_s2 * leg.length_m * jnp.sin(theta)
    pw, peak = _families(problem)
    u = jnp.where(pw, jnp.maximum(u, 0.0) + 0.5, u)
    # The epigraph bound starts strictly above |u| for the peak cost; for the others only
    # its t² term acts, so it starts at that term's minimum (a large start would make
    # Newton's first step on it hit the step cap, which shortens the whole step).
    t = jnp.where(peak, jnp.max(jnp.abs(u)) * 1.2 + 1.0, 0.0)
    return jnp.concatenate([u, t[None]])


# 64 problems per device per compiled call, solved by `nlp.solve_batch` each for its own
# iterations (general problems take 2-3, positive-work ones up to 43). Every batch size runs
# the same compiled program; the padding is not solved.
@runtime.block_program(rows_per_device=64, padding_mask=True)
def batch_solver(
    config: DiscreteConfig = DiscreteConfig(),
    options: nlp.SolverOptions = nlp.SolverOptions(),
    rows: Rows = ALL_ROWS,
):
    """The pendulum solver's block program: a jitted function of a block `(problems, queued)`,
    `PendulumProblem`s (leading axis on every leaf) and which of them to solve
    (`nlp.solve_batch`), with the inequality rows of the families in `rows`."""
    problem = shooting_problem(config, rows)
    # `solve_pendulum`'s diagnostics take the solutions' states from the solver: rolling every
    # solution out again took 6 % of a general problem's time.
    options = dataclasses.replace(options, keep_states=True)

    def solver(block):
        p, queued = block
        z0 = jax.vmap(lambda p: initial_guess(p, config))(p)
        active = None
        if rows != NO_ROWS:
            active = jax.vmap(lambda p: active_rows(p, config, rows))(p)
        return nlp.solve_batch(problem, z0, p, options, queued=queued, ineq_active=active)

    return jax.jit(solver)


def active_rows(p: PendulumProblem, config: DiscreteConfig = DiscreteConfig(), rows=ALL_ROWS):
    """Which inequality rows of `_outputs` a problem has (of the families in `rows`): the
    positive-work rows for positive work, the peak epigraph rows for the peak cost. The others
    are absent to the solver, so a general problem needs no barrier iterations for rows that
    are not there (a constant row would be, and its multiplier would have to be driven to 0
    through the whole barrier schedule: 7-9 iterations instead of 2-3 for the general
    minimum-RMS problems)."""
    knot, path = _row_masks(p, config.n_knots, config.substeps + 1, rows)
    return jnp.concatenate([knot, path.reshape(-1)] if rows.positive_work else [knot])


def stack_problems(problems):
    """Stack a list of problems into one batched problem."""
    return stack_trees(problems)


def solve_pendulum(
    problems, config: DiscreteConfig = DiscreteConfig(), options=nlp.SolverOptions()
):
    """Solve a list of problems in [`batch_solver`][]'s blocks: the problems without inequality
    rows by a program without any, the others by the program with every row (`Rows`); when a
    call needs both, the second compiles in the background while the first runs.

    **Returns:** a list of dicts with the knot torques, exact costs, end-state errors and the
    convergence report, one per problem, in order.
    """
    require_float64("solve_pendulum")
    batch = stack_trees(problems, on_host=True)
    groups: dict[Rows, list[int]] = {}
    for i, rows in enumerate(rows_of(batch)):
        groups.setdefault(_program_rows(rows), []).append(i)
    programs = {rows: batch_solver(config, options, rows) for rows in groups}
    parts = {
        rows: jax.tree.map(lambda x, i=np.asarray(i): x[i], batch) for rows, i in groups.items()
    }
    for rows in list(groups)[1:]:
        runtime.precompile(programs[rows], parts[rows])
    solved = {rows: runtime.run_blocks(programs[rows], parts[rows]) for rows in groups}
    # The results in the problems' order (the fields every program's results share: the
    # multipliers have each program's own rows).
    order = np.argsort(np.concatenate(list(groups.values())), kind="stable")
    res = {
        field: np.concatenate([getattr(r, field) for r in solved.values()])[order]
        for field in ("z", "states", "iterations", "max_violation", "converged")
    }
    small = len(problems) <= _SMALL_BLOCK * runtime.batch_mesh().size
    diag = runtime.run_blocks(
        _diagnostics(config),
        (res["z"][:, :-1], res["states"], batch),
        rows_per_device=_SMALL_BLOCK if small else None,
    )
    out = []
    for i in range(len(problems)):
        d = jax.tree_util.tree_map(lambda x, i=i: x[i], diag)
        out.append(
            {
                "torque_nm": np.asarray(res["z"][i, :-1]),
                "time_s": d["time_s"],
                "theta_rad": d["theta_rad"],
                "costs": {k: float(v) for k, v in d["costs"].items()},
                "terminal_angle_error_rad": float(d["terminal_error"][0]),
                "terminal_velocity_rad_s": float(d["terminal_error"][1]),
                "min_power_w": float(d["min_power_w"]),
                "iterations": int(res["iterations"][i]),
                "max_violation": float(res["max_violation"][i]),
                "converged": bool(res["converged"][i]),
            }
        )
    return out


_SMALL_BLOCK = 8


# In the solver's blocks too: a smoke run shares the program, and it is kept. Unlike the
# solver, it computes every row of a block, padding included, so a call that fits in
# `_SMALL_BLOCK` rows per device runs blocks of that size instead (one more compile, the first
# time): through a 64-row block, a one-problem call spent a third of its time on padding.
@runtime.block_program(rows_per_device=64)
def _diagnostics(config: DiscreteConfig):
    def one(u, states, p):
        traj = trajectory_on_grid(states, u, p.task.swing_time_s, config.interpolation)
        target = jnp.stack([jnp.asarray(p.task.thetaT_rad, float), jnp.zeros(())])
        return {
            "time_s": traj.t[:, 0],
            "theta_rad": traj.state[:, 0, 0],
            "costs": exact_costs(u, traj, p.leg, p.task),
            "terminal_error": traj.final_state - target,
            "min_power_w": jnp.min(traj.torque_nm * traj.state[..., 1]),
        }

    return jax.jit(jax.vmap(lambda solution: one(*solution)))
