"""A small dense primal-dual interior-point method with exact second derivatives, in JAX: the
iteration (its named state, the Newton step, the line search, the stopping test and the
result code), [`solve`][] and the batched [`solve_batch`][].

Solves  min f(z)  s.t.  c(z) = 0,  h(z) ≥ 0  for a few dozen unknowns z, where f, c and h
are JAX functions of `(z, params)`. It is written to be `vmap`ped over `params` (and the
start point): every array has a fixed shape and the control flow is `lax.while_loop`s.

The method (after Wächter & Biegler's IPOPT, much simplified):
- slacks s > 0 turn h(z) ≥ 0 into h(z) − s = 0; the barrier −μ Σ log s keeps them positive;
- each iteration takes a Newton step on the perturbed KKT conditions with the exact
  Hessian of the Lagrangian, condensed to an (n + m_eq) system (`_linalg.kkt_solve`);
- inertia correction: the Hessian block is shifted by δI so that its projection on the
  null space of ∇c is positive definite (δ exactly from the lowest eigenvalue);
- fraction-to-the-boundary rule for s and the inequality multipliers λ;
- an ℓ1 exact-penalty merit function with Armijo acceptance over a fixed ladder of step
  lengths, plus a second-order correction of the equality constraints for the full step
  (it avoids the Maratos effect, which otherwise stalls at curved terminal constraints);
- monotone barrier update μ ← max(μ_min, min(0.2μ, μ^1.5)) once the barrier problem is
  solved to 10μ.

Converged means: constraint violation ≤ `tol_constraint`, scaled dual infeasibility ≤
`tol_dual` and complementarity ≤ `tol_complementarity`, at the smallest barrier. A problem
stops otherwise only at `max_iterations`, or at once where its values or first derivatives at
the current point are not finite (no step from there can be finite), or where the
multipliers diverge while the constraints stay violated (inconsistent constraints).
`NLPResult.result` ([`SolverResult`][]) says which, and for a problem stopped by the
iteration limit whether its last line searches accepted no trial (`LINE_SEARCH_FAILURE`).
None of this moves an iterate of a problem that converges.

**Derivatives** (`_derivatives`). A problem is either a black box `problem(z, params) -> (f,
c, h)` (first derivatives by `jax.jacfwd`, the Hessian of the Lagrangian by `jax.hessian`,
i.e. forward over reverse, each with n tangents through the whole trajectory rollout), or a
[`ShootingProblem`][] (`_problem`) that exposes the rollout's interval structure. For the
latter the derivatives are the same numbers (to round-off) at a fraction of the cost: the
vector field's Jacobian and λ-weighted curvature at every RK4 stage point at once, with respect
to the interval's own (n_x + n_v) inputs (along the n directions dξ_k/dz instead, where z has
fewer entries: a few parameters acting on every interval), chained through the RK4 steps and
the intervals by small products (the discrete-time first- and second-order adjoint). A
program then holds one copy of the field's derivatives, not copies inside a differentiated
loop of steps: the muscle solvers compile 1.5–1.6× faster. Path constraints on the
grid states (`ShootingProblem.path_constraints`) keep their Jacobian factored through the
intervals (`_Rows`), and rows a problem does not have are marked absent (`ineq_active`)
instead of costing barrier iterations.

**Speed without changing the iterates.** Compile time is what a user waits for, so a solver
program holds one copy of each costly piece: each pass of the loop takes the derivatives at
its point, tests convergence and only then steps (one derivatives site, not one before the
loop and one after the step), and the line search tries its candidates (the full step, the
second-order correction where there are equalities, then the shorter steps) one at a time in
one loop around one trial rollout, while any member of a `vmap`ped batch still searches; the
accepted step is the one the full ladder would pick. The lowest eigenvalue for the inertia
correction is computed only when a Cholesky factorisation shows that the shift may be
needed (for a whole batch: if any member needs it). The small dense linear algebra
(`_linalg`: LU with partial pivoting, Householder null space, Cholesky test, Sturm bisection)
is plain JAX: jaxlib 0.10's batched CPU LAPACK kernels can deadlock XLA's thread pool when
several run at once (one per device under sharding). [`solve_batch`][] runs a batch a few
problems at a time (on a CPU one), each lane taking the next problem as soon as its own has
stopped.
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .._float64 import require_float64
from ._derivatives import _BlackBox, _Ensemble, _Shooting
from ._linalg import _inertia_shift, kkt_solve, least_norm_correction
from ._problem import EnsembleProblem, ShootingProblem, _Rows


@dataclasses.dataclass(frozen=True)
class SolverOptions:
    """Tolerances and limits of [`solve`][] (hashable: a static argument of a compiled solver).

    **Fields:**
    - `max_iterations`: passes of the loop that take a step; a problem not converged by then
      stops with `converged=False`.
    - `tol_constraint`: the largest constraint violation max(|c|, |h − s|) of a converged
      point.
    - `tol_dual`: the largest scaled dual infeasibility |∇f − J_cᵀy − J_hᵀλ| / s_d of a
      converged point (s_d ≥ 1 grows with the mean multiplier, as IPOPT's).
    - `tol_complementarity`: the largest scaled |s·λ| of a converged point; the barrier
      parameter stops at a tenth of it.
    - `mu_initial`: the first barrier parameter μ (and the inequality multipliers start at
      μ/s).
    - `line_search_steps`: how many step lengths the line search tries after the full step
      (and its second-order correction): α, α/2, …, the last one taken whatever its merit.
    - `inertia_floor`: the lowest eigenvalue the Hessian block must have on the null space
      of J_c (an absolute floor; also the floor of the damping's scale).
    - `max_step`: the largest entry of a step dz; longer steps are scaled down as a whole.
    - `debug`: print each pass's errors and each step's length (`jax.debug.print`).
    - `damping_after`: a step cut to 2^-damping_after of the boundary step or shorter damps
      the next Hessian (Levenberg-style, ×10 per such step, undone by full steps).
    - `damping_min`: the first damping, relative to the Hessian's largest diagonal entry.
    - `failed_searches`: how many line searches in a row, at the last iterations, that
      accepted no trial make a problem stopped by `max_iterations` a
      `LINE_SEARCH_FAILURE` (a label only: it stops nothing).
    - `multiplier_limit`: multipliers beyond it, while the constraints are violated by more
      than `tol_constraint`, stop the problem as `INFEASIBLE`.
    - `keep_states`: return the states of the last iterate's rollout (`NLPResult.states`),
      for a caller that would roll the solution out again.
    """

    max_iterations: int = 150
    tol_constraint: float = 1e-10
    tol_dual: float = 1e-7
    tol_complementarity: float = 1e-9
    mu_initial: float = 1e-1
    line_search_steps: int = 12
    inertia_floor: float = 1e-8
    max_step: float = 10.0
    debug: bool = False
    damping_after: int = 4
    damping_min: float = 1e-6
    failed_searches: int = 3
    multiplier_limit: float = 1e20
    keep_states: bool = False


class SolverResult(enum.IntEnum):
    """Why a problem stopped: the code in `NLPResult.result`.

    - `CONVERGED`: the convergence test passed (`NLPResult.converged`).
    - `MAX_ITERATIONS`: `max_iterations` passes without convergence, and neither of the next
      two describes the last point.
    - `LINE_SEARCH_FAILURE`: stopped at `max_iterations` after `SolverOptions.failed_searches`
      line searches in a row accepted no trial (the step directions do not decrease the merit
      function: wrong derivatives, a kink, or round-off).
    - `INFEASIBLE`: the constraints are violated by more than `tol_constraint` while the
      multipliers have grown past `SolverOptions.multiplier_limit`; stopped there, at once. No
      bounded multipliers satisfy the KKT conditions: this is how (locally) inconsistent
      constraints show in a method without a feasibility restoration phase (degenerate
      constraints, whose multipliers are unbounded, can show so too).
    - `NON_FINITE`: the values or first derivatives at the current point are NaN or ±inf;
      stopped there, at once.
    - `NOT_SOLVED`: a padding row of [`solve_batch`][] (`queued=False`), never iterated.
    """

    CONVERGED = 0
    MAX_ITERATIONS = 1
    LINE_SEARCH_FAILURE = 2
    INFEASIBLE = 3
    NON_FINITE = 4
    NOT_SOLVED = 5


@dataclasses.dataclass(frozen=True)
class NLPResult:
    """Solution and convergence report of one problem (each field with a leading batch axis
    when vmapped or from [`solve_batch`][]).

    **Fields:**
    - `z`: the last iterate, (n,).
    - `objective`: f(z).
    - `eq_multipliers`: y, (m_eq,), with ∇f = J_cᵀy + J_hᵀλ at a solution.
    - `ineq_multipliers`: λ ≥ 0, (m_in,); 0 on absent rows (`ineq_active`).
    - `iterations`: how many steps were taken.
    - `max_violation`: max(|c(z)|, max(−h(z), 0)), unscaled.
    - `dual_infeasibility`: max |∇f − J_cᵀy − J_hᵀλ|, unscaled.
    - `converged`: whether the convergence test passed.
    - `result`: why it stopped, a [`SolverResult`][] code (int32; compare with
      `SolverResult.CONVERGED` etc.).
    - `states`: with `SolverOptions.keep_states`, the states of z's rollout: a
      [`ShootingProblem`][]'s (N, S+1, n_x), an [`EnsembleProblem`][]'s for each member
      (S, N, S+1, n_x); otherwise, and for a black box, None. Not meaningful for a padding
      row.
    """

    z: jax.Array
    objective: jax.Array
    eq_multipliers: jax.Array
    ineq_multipliers: jax.Array
    iterations: jax.Array
    max_violation: jax.Array
    dual_infeasibility: jax.Array
    converged: jax.Array
    result: jax.Array
    states: Any = None


jax.tree_util.register_dataclass(
    NLPResult,
    data_fields=[f.name for f in dataclasses.fields(NLPResult)],
    meta_fields=[],
)


class _State(NamedTuple):
    """The loop's state for one problem (a pytree; batched leaf by leaf under `vmap`)."""

    z: jax.Array  # the iterate, (n,)
    s: jax.Array  # the inequality slacks, (m_in,)
    y: jax.Array  # the equality multipliers, (m_eq,)
    lam: jax.Array  # the inequality multipliers, (m_in,)
    mu: jax.Array  # the barrier parameter
    nu: jax.Array  # the ℓ1 merit's penalty parameter (non-decreasing)
    iteration: jax.Array  # the steps taken so far
    converged: jax.Array  # the convergence test passed at z
    stopped: jax.Array  # the problem iterates no further
    report: Any  # (f, max violation, max dual residual) at z (zeros before the first pass)
    payload: Any  # what the accepted trial computed for z (states, RK4 stage derivatives) or ()
    damping: jax.Array  # the Levenberg damping ρ of the next Hessian
    result: jax.Array  # a `SolverResult` code, final once `stopped`
    failed_searches: jax.Array  # line searches in a row that accepted no trial


def solve(
    problem: Callable, z0, params, options: SolverOptions = SolverOptions(), ineq_active=None
) -> NLPResult:
    """Minimise f(z) s.t. c(z) = 0 and h(z) ≥ 0, where `(f, c, h) = problem(z, params)`.

    **Arguments:**
    - `problem`: a JAX function of `(z, params)` returning the scalar objective, the (m_eq,)
      equality residuals and the (m_in,) inequality values (m_in may be 0). One function,
      so that one forward pass (one trajectory rollout) serves all three. A
      [`ShootingProblem`][] gets structured (much cheaper, equal) derivatives, and so does an
      [`EnsembleProblem`][] (its members', `vmap`ped).
    - `z0`: start point, (n,). It need not be feasible.
    - `params`: any pytree; `vmap` over it (and `z0`) to solve a batch.
    - `options`: tolerances and limits.
    - `ineq_active`: optional (m_in,) booleans (vmappable, fixed for the solve): rows marked
      False are absent, whatever their values; their multipliers are 0. A batch that mixes
      problems with different constraint sets can mask rows this way instead of replacing
      them by a constant, whose barrier multiplier would otherwise have to be driven to 0
      (several extra iterations for a problem whose real rows are all absent).

    **Returns:** an `NLPResult`.
    """
    require_float64("solve")
    return _solve_from(problem, z0, params, options, ineq_active)


def _solve_from(problem, z0, params, options, ineq_active, stopped=False):
    """`solve`, or for `stopped` the start point's result without iterating."""
    init, body, result = _machine(problem, params, z0, options, ineq_active)
    return result(jax.lax.while_loop(lambda st: ~st.stopped, body, init(z0, stopped)))


def _machine(problem, params, z0, options, ineq_active):
    """`solve`'s pieces for one problem: `init(z0, stopped=False)` (the state at a start
    point; a stopped one never iterates), `body` (one pass of the loop) and `result(state)`
    (its `NLPResult`). Here `z0` only gives z's shape."""
    o = options
    n = z0.shape[0]
    if isinstance(problem, ShootingProblem):
        ev = _Shooting(problem, params, z0)
    elif isinstance(problem, EnsembleProblem):
        ev = _Ensemble(problem, params, z0)
    else:
        ev = _BlackBox(problem, params)
    _, c0, h0 = jax.eval_shape(lambda z: problem(z, params), z0)
    m_eq, m_in = c0.shape[0], h0.shape[0]
    active = jnp.ones(m_in, bool) if ineq_active is None else jnp.asarray(ineq_active, bool)

    def mask_h(h):
        return jnp.where(active, h, 1.0) if ineq_active is not None else h

    def split(v):
        return v[0], v[1 : 1 + m_eq], v[1 + m_eq :]

    def derivatives(z, cache):
        """Values and first derivatives of f, c, h (and the cache the Hessian reuses)."""
        values, jac, path, cache = ev.derivatives(z, cache)
        (f, c, h), (grad, jc, jh) = split(values), split(jac)
        jh = _Rows(jh, *path)
        if ineq_active is not None:
            h, jh = mask_h(h), jh.mask(active)
        return (f, c, h, grad, jc, jh), cache

    def merit(f, c, h, s, mu, nu):
        return f - mu * jnp.sum(jnp.log(s)) + nu * (jnp.sum(jnp.abs(c)) + jnp.sum(jnp.abs(h - s)))

    def dual_residual(grad, jc, jh, y, lam):
        return grad - jc.T @ y - jh.rmatvec(lam)

    def errors(grad, jc, jh, c, h, s, y, lam, mu):
        r_dual = dual_residual(grad, jc, jh, y, lam)
        # IPOPT's scaled optimality error: large multipliers inflate the dual residual.
        scale = (
            jnp.maximum(100.0, (jnp.sum(jnp.abs(y)) + jnp.sum(jnp.abs(lam))) / max(m_eq + m_in, 1))
            / 100.0
        )
        e_dual = jnp.max(jnp.abs(r_dual)) / scale
        e_primal = jnp.maximum(_amax(c), _amax(h - s))
        e_comp = _amax(jnp.where(active, s * lam - mu, 0.0)) / scale
        return e_dual, e_primal, e_comp

    def step_to_boundary(v, dv, tau):
        ratio = jnp.where(dv < 0, -tau * v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
        return jnp.minimum(1.0, jnp.min(ratio, initial=jnp.inf))

    def step(z, s, y, lam, mu, nu, rho, d, cache, payload):
        """One Newton step with its line search, from the point whose derivatives are `d`."""
        f, c, h, grad, jc, jh = d
        # Newton step on the perturbed KKT conditions, condensed to (dz, dy).
        sigma = lam / s
        weights = jnp.concatenate([jnp.ones(1, z.dtype), -y, -lam])
        hl = ev.hessian(z, weights, cache)
        # Levenberg-style damping after short steps (`rho`, below), relative to the Lagrangian's
        # curvature (not the barrier's, which is huge along active bounds).
        damping = rho * jnp.maximum(jnp.max(jnp.abs(jnp.diagonal(hl))), o.inertia_floor)
        w = hl + jh.gram(sigma) + damping * jnp.eye(n)
        w = w + _inertia_shift(w, jc, o.inertia_floor) * jnp.eye(n)
        rhs = -grad + jc.T @ y + jh.rmatvec(mu / s - sigma * (h - s))
        dz, dy = kkt_solve(w, jc, rhs, c)
        ds = jh.matvec(dz) + (h - s)
        dlam = mu / s - lam - sigma * ds
        if ineq_active is not None:
            dlam = jnp.where(active, dlam, 0.0)
        # A step cap: far from the solution a nearly flat cost can ask for huge steps.
        cap = jnp.minimum(1.0, o.max_step / jnp.maximum(jnp.max(jnp.abs(dz)), 1e-300))
        dz, ds, dy, dlam = cap * dz, cap * ds, cap * dy, cap * dlam

        tau = jnp.maximum(0.99, 1.0 - mu)
        a_primal = step_to_boundary(s, ds, tau)
        a_dual = step_to_boundary(lam, dlam, tau)
        nu = jnp.maximum(
            nu, 1.1 * jnp.max(jnp.abs(jnp.concatenate([y + dy, lam + dlam, jnp.zeros(1)]))) + 1e-3
        )
        phi0 = merit(f, c, h, s, mu, nu)
        slope = (
            grad @ dz - mu * jnp.sum(ds / s) - nu * (jnp.sum(jnp.abs(c)) + jnp.sum(jnp.abs(h - s)))
        )
        # Near the optimum the merit's decrease drowns in round-off: allow for it.
        roundoff = 1e-12 * jnp.maximum(1.0, jnp.abs(phi0))

        # The line search tries, one at a time, the full step; with equalities its second-order
        # correction (it pulls them back onto c = 0: avoids the Maratos effect at the curved
        # terminal constraints); then the shorter steps a_primal·2^-j. It takes the first
        # acceptable one, else the last one tried (the shortest step). One trial rollout in the
        # program; one or two per iteration near the optimum (for a vmapped batch: while any
        # member searches).
        ladder = 2 if m_eq else 1  # index of the first shorter step
        last = ladder + o.line_search_steps - 2

        def candidate(j, c_full):
            alpha = a_primal * 0.5 ** jnp.maximum(j - ladder + 1, 0)
            z_t = z + alpha * dz
            if m_eq:
                soc = least_norm_correction(jc, c_full)
                z_t = jnp.where(j == 1, z_t - soc, z_t)
            return alpha, z_t

        def search(carry):
            j, _, _, c_full, _ = carry
            alpha, z_t = candidate(j, c_full)
            values, payload = ev.values(z_t)
            f_t, c_t, h_t = split(values)
            h_t = mask_h(h_t)
            # Slack reset: a slack may rise to meet h(z) (never below the Newton slack), so a
            # curved inequality does not count as violated where it is satisfied.
            s_t = jnp.maximum(s + alpha * ds, h_t) if m_in else s + alpha * ds
            phi = merit(f_t, c_t, h_t, s_t, mu, nu)
            ok = (phi <= phi0 + 1e-4 * alpha * slope + roundoff) & jnp.isfinite(phi)
            c_full = jnp.where(j == 0, c_t, c_full)
            return j + 1, ok | (j >= last), ok, c_full, (alpha, z_t, s_t, payload)

        start = (
            jnp.asarray(0),
            jnp.asarray(False),
            jnp.asarray(False),
            jnp.zeros(m_eq, z.dtype),
            (a_primal, z, s, payload),  # any value of the right shapes
        )
        j, _, ok, _, (alpha, z_new, s_new, pay_new) = jax.lax.while_loop(
            lambda carry: ~carry[1], search, start
        )
        taken = j - 1
        y_new = y + alpha * dy
        # Keep λ within a factor of μ/s (IPOPT's κ_Σ safeguard), so Σ stays sane.
        lam_new = jnp.clip(lam + a_dual * dlam, mu / (1e10 * s_new), 1e10 * mu / s_new)
        if ineq_active is not None:
            lam_new = jnp.where(active, lam_new, 0.0)
        if o.debug:
            jax.debug.print("mu {:.1e} alpha {:.2e} candidate {} f {:.9e}", mu, alpha, taken, f)
        # A step the line search cut to α ≤ 2^-4 of the boundary step means the quadratic model
        # is far off along dz: damp the next Hessian, ×10 for each such step, and undamp once
        # full steps are accepted again. Newton's endgame is unchanged.
        full = ok & (taken < ladder)
        short = ~full & (taken - ladder + 1 >= o.damping_after)
        rho_new = jnp.where(
            short,
            jnp.clip(10.0 * rho, o.damping_min, 1e6),
            jnp.where(full, jnp.where(rho > o.damping_min, 0.1 * rho, 0.0), rho),
        )
        return z_new, s_new, y_new, lam_new, nu, pay_new, rho_new, ok

    def finite(d):
        return jnp.all(jnp.stack([jnp.all(jnp.isfinite(a)) for a in jax.tree.leaves(d)]))

    def body(state):
        """The derivatives at the current point, its convergence test and barrier update, then
        (unless it stops there) one step: a program holds one copy of the derivatives."""
        z, s, y, lam, mu, nu, it = state[:7]
        d, cache = derivatives(z, state.payload)
        _, c, h, grad, jc, jh = d
        at_z = report(d, y, lam)
        first = it == 0
        e_mu = errors(grad, jc, jh, c, h, s, y, lam, mu)
        barrier_done = jnp.max(jnp.stack(e_mu)) <= 10.0 * mu
        mu = jnp.where(
            barrier_done & ~first,
            jnp.maximum(o.tol_complementarity / 10.0, jnp.minimum(0.2 * mu, mu**1.5)),
            mu,
        )
        e_dual, e_primal, e_comp = errors(grad, jc, jh, c, h, s, y, lam, 0.0)
        done = (
            ~first
            & (e_dual <= o.tol_dual)
            & (e_primal <= o.tol_constraint)
            & (e_comp <= o.tol_complementarity)
        )
        if o.debug:
            jax.debug.print(
                "it {} mu {:.1e} dual {:.2e} primal {:.2e} comp {:.2e} f {:.9e}",
                it,
                mu,
                e_dual,
                e_primal,
                e_comp,
                d[0],
            )
        # Non-finite values or first derivatives admit no finite step: stop there. (A
        # non-finite trial is never accepted by the line search, but its last trial is
        # taken whatever its merit.)
        broken = ~finite(d)
        # Without a feasibility restoration phase, locally inconsistent constraints show as
        # multipliers that grow without bound while the violation stays; the iterates end in
        # overflow if continued.
        diverged = (jnp.maximum(_amax(y), _amax(lam)) > o.multiplier_limit) & (
            e_primal > o.tol_constraint
        )
        limit = it >= o.max_iterations
        stop = done | broken | diverged | limit
        code = jnp.select(
            [done, broken, diverged, state.failed_searches >= o.failed_searches],
            [
                SolverResult.CONVERGED,
                SolverResult.NON_FINITE,
                SolverResult.INFEASIBLE,
                SolverResult.LINE_SEARCH_FAILURE,
            ],
            SolverResult.MAX_ITERATIONS,
        ).astype(jnp.int32)

        # A step only while one is needed (for a vmapped batch: while any member needs one).
        def stepped(carry):
            z, s, y, lam, nu, pay, rho, _ = carry[0]
            return step(z, s, y, lam, mu, nu, rho, d, cache, pay), jnp.asarray(True)

        carry = (z, s, y, lam, nu, state.payload, state.damping, jnp.asarray(True))
        (z, s, y, lam, nu, pay, rho, ok), _ = jax.lax.while_loop(
            lambda carry: ~carry[1], stepped, (carry, stop)
        )
        return _State(
            z=z,
            s=s,
            y=y,
            lam=lam,
            mu=mu,
            nu=nu,
            iteration=it + jnp.where(stop, 0, 1),
            converged=done,
            stopped=stop,
            report=at_z,
            payload=pay,
            damping=rho,
            result=jnp.where(stop, code, state.result),
            failed_searches=jnp.where(ok, 0, state.failed_searches + 1),
        )

    def init(z0, stopped=False):
        if stopped is False:
            values0, pay0 = ev.values(z0)
        else:
            # A stopped start (a block's padding) never iterates, so its rollout is skipped:
            # it was most of the solver's time in a one-problem call through a 64-row block.
            values0, pay0 = jax.lax.cond(
                stopped,
                lambda z: _zeros_shaped(jax.eval_shape(ev.values, z)),
                ev.values,
                z0,
            )
        s0 = jnp.maximum(mask_h(split(values0)[2]), 1e-2)
        dtype = z0.dtype
        lam0 = o.mu_initial / s0
        return _State(
            z=z0,
            s=s0,
            y=jnp.zeros(m_eq, dtype),
            lam=jnp.where(active, lam0, 0.0) if ineq_active is not None else lam0,
            mu=jnp.asarray(o.mu_initial, dtype),
            nu=jnp.asarray(1.0, dtype),
            iteration=jnp.asarray(0),
            converged=jnp.asarray(False),
            stopped=jnp.asarray(stopped),
            report=tuple(jnp.zeros((), dtype) for _ in range(3)),
            payload=pay0,
            damping=jnp.asarray(0.0, dtype),
            result=jnp.asarray(
                jnp.where(stopped, SolverResult.NOT_SOLVED, SolverResult.MAX_ITERATIONS),
                jnp.int32,
            ),
            failed_searches=jnp.asarray(0),
        )

    def report(d, y, lam):
        """What the result reports of a point, from its pass's derivatives: carried instead of
        the derivatives themselves, whose shapes would take a trace of their own to state."""
        f, c, h, grad, jc, jh = d
        return (
            f,
            jnp.maximum(_amax(c), jnp.max(-h, initial=0.0)),
            jnp.max(jnp.abs(dual_residual(grad, jc, jh, y, lam))),
        )

    def result(state):
        objective, max_violation, dual_infeasibility = state.report
        return NLPResult(
            z=state.z,
            objective=objective,
            eq_multipliers=state.y,
            ineq_multipliers=state.lam,
            iterations=state.iteration,
            max_violation=max_violation,
            dual_infeasibility=dual_infeasibility,
            converged=state.converged,
            result=state.result,
            states=ev.states(state.payload) if o.keep_states else None,
        )

    return init, body, result


def _zeros_shaped(shapes):
    """Zeros shaped like a tree of `jax.ShapeDtypeStruct`s (from `jax.eval_shape`)."""
    return jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), shapes)


def _amax(x):
    return jnp.max(jnp.abs(x), initial=0.0)


def default_lanes() -> int:
    """How many problems [`solve_batch`][] iterates at once by default on this backend.

    On a CPU, one: a `vmap`ped pass costs each lane about as much as a lone problem's (its
    loops run to the slowest lane's count, its conditionals take both branches), so lanes
    only add idling. Measured on one core (2026-12-18), 64 pendulum problems took 0.53 s at
    1 lane, 0.83 s at 4, 1.6 s at 16 and 5.8 s at 64; 24 eq. 3 problems 5.7 s at 1, 6.7 s at 4.
    An accelerator needs width to be busy: 32 there (a width not yet measured on one).
    """
    return 1 if jax.default_backend() == "cpu" else 32


def solve_batch(
    problem: Callable,
    z0,
    params,
    options: SolverOptions = SolverOptions(),
    lanes: int | None = None,
    queued=None,
    ineq_active=None,
) -> NLPResult:
    """`solve` over the leading axis of `z0`, `params` (and `ineq_active`), `lanes`
    problems at a time: as soon as a lane's problem stops, the lane takes the next one.

    A `vmap`ped `solve` iterates until its slowest member has converged, the others idle
    meanwhile; eq. 3's 7-17 iterations in blocks of 4 made a sweep compute 624
    problem-iterations for 531. Here only the queue's tail idles. Each problem's iterates
    are those of `solve`: a lane runs that problem's own loop pass by pass, and a stopped
    problem's state is left as it stopped. Use it under `jax.jit` (one program for the
    batch's length).

    **Arguments:** as for `solve`, with a leading axis of length q, and
    - `lanes`: how many problems iterate at once (a `vmap` of that width; None:
      [`default_lanes`][]). With one, the problems are solved one after another;
    - `queued`: optional (q,) booleans; rows marked False (a block's padding) are not solved
      (nor evaluated): their result is the start point with `iterations=0`,
      `converged=False` and `SolverResult.NOT_SOLVED`, its other fields not meaningful.

    **Returns:** an `NLPResult` with the leading axis q, in the rows' order.
    """
    require_float64("solve_batch")
    q = z0.shape[0]
    lanes = max(1, min(default_lanes() if lanes is None else lanes, q))
    masked = ineq_active is not None
    acts = jnp.asarray(ineq_active, bool) if masked else jnp.ones((q, 0), bool)
    queued = jnp.ones(q, bool) if queued is None else jnp.asarray(queued, bool)

    def machine(p, act, z):
        return _machine(problem, p, z, options, act if masked else None)

    if lanes == 1:

        def one(row):
            z, p, act, wanted = row
            return _solve_from(problem, z, p, options, act if masked else None, ~wanted)

        return jax.lax.map(one, (z0, params, acts, queued))

    states = jax.vmap(lambda z, p, a, w: machine(p, a, z)[0](z, ~w))(z0, params, acts, queued)

    def rows(tree, index):
        return jax.tree.map(lambda x: x[index], tree)

    def advance(carry):
        states, lane_rows, next_row = carry
        current = rows(states, lane_rows)
        passed = jax.vmap(lambda st, p, a: machine(p, a, st.z)[1](st))(
            current, rows(params, lane_rows), acts[lane_rows]
        )
        idle = current.stopped  # a lane whose problem had stopped (the queue's tail)

        def keep(new, old):
            return jnp.where(idle.reshape(idle.shape + (1,) * (new.ndim - 1)), old, new)

        passed = jax.tree.map(keep, passed, current)
        states = jax.tree.map(lambda x, v: x.at[lane_rows].set(v), states, passed)
        free = passed.stopped
        row = next_row + jnp.cumsum(free) - 1
        refill = free & (row < q)
        return states, jnp.where(refill, row, lane_rows), next_row + jnp.sum(refill)

    start = (states, jnp.arange(lanes), jnp.asarray(lanes))
    states, _, _ = jax.lax.while_loop(lambda c: ~jnp.all(c[0].stopped), advance, start)
    return jax.vmap(lambda st, p, a: machine(p, a, st.z)[2](st))(states, params, acts)
