"""A small dense primal-dual interior-point method with exact second derivatives, in JAX.

Solves  min f(z)  s.t.  c(z) = 0,  h(z) ≥ 0  for a few dozen unknowns z, where f, c and h
are JAX functions of `(z, params)`. It is written to be `vmap`ped over `params` (and the
start point): every array has a fixed shape and the control flow is `lax.while_loop`s.

The method (after Wächter & Biegler's IPOPT, much simplified):
- slacks s > 0 turn h(z) ≥ 0 into h(z) − s = 0; the barrier −μ Σ log s keeps them positive;
- each iteration takes a Newton step on the perturbed KKT conditions with the exact
  Hessian of the Lagrangian, condensed to an (n + m_eq) system;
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
that hits `max_iterations` first is reported with `converged=False`.

**Derivatives.** A problem is either a black box `problem(z, params) -> (f, c, h)` (first
derivatives by `jax.jacfwd`, the Hessian of the Lagrangian by `jax.hessian`, i.e. forward
over reverse, each with n tangents through the whole trajectory rollout), or a
[`ShootingProblem`][] that exposes the rollout's interval structure. For the latter the
derivatives are the same numbers (to round-off) at a fraction of the cost: the vector
field's Jacobian and λ-weighted curvature at every RK4 stage point at once, with respect to
the interval's own (n_x + n_v) inputs (along the n directions dξ_k/dz instead, where z has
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
needed (for a whole batch: if any member needs it). The small dense linear algebra (LU
with partial pivoting, Householder null space, Cholesky test, Sturm bisection) is plain
JAX: jaxlib 0.10's batched CPU LAPACK kernels can deadlock XLA's thread pool when several
run at once (one per device under sharding). [`solve_batch`][] runs a batch a few problems at a
time (on a CPU one), each lane taking the next problem as soon as its own has stopped.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .._float64 import require_float64
from ..models import RK4_A, RK4_B, rk4_stages, rk4_steps


@dataclasses.dataclass(frozen=True)
class SolverOptions:
    max_iterations: int = 150
    tol_constraint: float = 1e-10
    tol_dual: float = 1e-7
    tol_complementarity: float = 1e-9
    mu_initial: float = 1e-1
    line_search_steps: int = 12
    inertia_floor: float = 1e-8
    max_step: float = 10.0
    debug: bool = False
    damping_after: int = 4  # a step cut to 2^-damping_after or shorter damps the next Hessian
    damping_min: float = 1e-6  # the first damping, relative to the Hessian's largest diagonal


@dataclasses.dataclass(frozen=True)
class NLPResult:
    """Solution and convergence report of one problem (a batch when vmapped)."""

    z: jax.Array
    objective: jax.Array
    eq_multipliers: jax.Array
    ineq_multipliers: jax.Array
    iterations: jax.Array
    max_violation: jax.Array
    dual_infeasibility: jax.Array
    converged: jax.Array


jax.tree_util.register_dataclass(
    NLPResult,
    data_fields=[f.name for f in dataclasses.fields(NLPResult)],
    meta_fields=[],
)


@dataclasses.dataclass(frozen=True)
class _Rows:
    """The inequalities' Jacobian (m_in, n): `dense` rows, then (optionally) a
    `ShootingProblem`'s path rows, row (k, i, p) = g[k, i, p] @ sens[k], kept in that factored
    form. The solver needs only J·dz, Jᵀw and JᵀΣJ; for the path rows these cost
    N·(n_x + n_v)·n instead of N·(S+1)·n_p·n, and JᵀΣJ is N small blocks
    Σ_k S_kᵀ (Σ_{i,p} σ g gᵀ) S_k instead of a product over all N·(S+1)·n_p rows."""

    dense: jax.Array  # (m_dense, n)
    g: jax.Array | None = None  # (N, S+1, n_p, n_x + n_v)
    sens: jax.Array | None = None  # (N, n_x + n_v, n)

    def _split(self, w):
        m = self.dense.shape[0]
        return w[:m], (None if self.g is None else w[m:].reshape(self.g.shape[:3]))

    def matvec(self, dz):
        out = self.dense @ dz
        if self.g is None:
            return out
        path = jnp.einsum("kipb,kb->kip", self.g, self.sens @ dz)
        return jnp.concatenate([out, path.reshape(-1)])

    def rmatvec(self, w):
        w_dense, w_path = self._split(w)
        out = self.dense.T @ w_dense
        if self.g is None:
            return out
        return out + jnp.einsum("kbn,kb->n", self.sens, jnp.einsum("kipb,kip->kb", self.g, w_path))

    def gram(self, sigma):
        """Jᵀ diag(σ) J."""
        s_dense, s_path = self._split(sigma)
        out = self.dense.T @ (s_dense[:, None] * self.dense)
        if self.g is None:
            return out
        blocks = jnp.einsum("kipa,kip,kipb->kab", self.g, s_path, self.g)
        return out + jnp.einsum("kan,kab,kbm->nm", self.sens, blocks, self.sens)

    def mask(self, active):
        """The rows where `active` is False set to 0."""
        a_dense, a_path = self._split(active)
        dense = jnp.where(a_dense[:, None], self.dense, 0.0)
        g = None if self.g is None else jnp.where(a_path[..., None], self.g, 0.0)
        return _Rows(dense, g, self.sens)

    def to_dense(self):
        if self.g is None:
            return self.dense
        path = jnp.einsum("kipb,kbn->kipn", self.g, self.sens)
        return jnp.concatenate([self.dense, path.reshape(-1, self.dense.shape[1])])


jax.tree_util.register_dataclass(_Rows, data_fields=["dense", "g", "sens"], meta_fields=[])


@dataclasses.dataclass(frozen=True)
class ShootingProblem:
    """A single-shooting problem whose trajectory is a chain of knot intervals.

    With v = `interval_inputs(z, params)` of shape (N, n_v), which must be **linear** in z
    (e.g. the knot torques that act on each interval), and x_0 = `initial_state(params)`
    (independent of z), the trajectory is

        X[k] = interval(x_k, v[k], k, params)   (shape (S+1, n_x), X[k][0] = x_k),
        x_{k+1} = X[k][-1],

    an interval being `substeps` classic RK4 steps (`simulate.rk4_steps`) of
    dx/dt = vector_field(t, x, v[k], s, params) over [k·Δt, (k+1)·Δt], with Δt =
    `interval_length(params)` and s ∈ [0, 1] the fraction of the interval (for inputs
    interpolated across it); the problem is `(f, c, h) = outputs(z, X, params)` with X of
    shape (N, S+1, n_x), exactly as a black-box problem returns them. The solver
    differentiates the RK4 steps stage by stage (`_Shooting`), so that its programs hold one
    copy of the field's derivatives. Calling the instance, `problem(z, params)`,
    is that black box. Set `affine_constraints` when c and h are affine in (z, X) jointly
    (terminal states, path bounds on states or controls): the Hessian then skips their
    (zero) curvature through the outputs; the dynamics' curvature is always included.

    Optionally, the objective's split into a part of z alone and a sum of interval terms,

        f(z, X) = knot_objective(z, params) + Σ_k stage_objective(X[k], v[k], k, params),

    lets the Hessian take the objective's curvature interval by interval too (with the
    intervals' own n_x + n_v directions instead of n directions through the whole grid).
    `outputs` still gives the values and first derivatives; the split is used for the
    Hessian only, so it must be exact (test it against the black box).

    Optionally, `path_constraints(x, v_k, k, i, params) -> (n_p,)` are inequality rows (≥ 0)
    at every grid state x = X[k][i], **affine** in (x, v_k): they follow the
    outputs' h rows, in (k, i, p) order, N·(S+1)·n_p of them (mark the ones a problem does
    not have, e.g. duplicated interval end points, with `solve`'s `ineq_active`). The solver
    keeps their Jacobian factored through the intervals (`_Rows`), which for a few hundred
    path rows is much cheaper than the dense rows the same constraints would be in `outputs`.

    Optionally, `field_curvature` lists the pairs (i, j) of w = (x, v_k) in which the field
    can have second derivatives (∂²f/∂w_i∂w_j ≠ 0 for some row of f; either order, the
    diagonal included): a structural pattern, which must hold everywhere (test it against
    `jax.hessian` of the field). The Hessian then takes the curvature of μ·f at every stage
    point from one Hessian-vector product per colour of the pattern (`curvature_colouring`)
    instead of one per direction of w; for a muscle leg, 3 instead of 8.
    """

    vector_field: Callable
    interval_length: Callable
    substeps: int
    initial_state: Callable
    interval_inputs: Callable
    outputs: Callable
    affine_constraints: bool = False
    knot_objective: Callable | None = None
    stage_objective: Callable | None = None
    path_constraints: Callable | None = None
    field_curvature: tuple[tuple[int, int], ...] | None = None

    def interval(self, x, v_k, k, params):
        """The states (S+1, n_x) of interval k from x under inputs v_k."""
        dt = self.interval_length(params)
        field = lambda t, y, s: self.vector_field(t, y, v_k, s, params)
        return rk4_steps(field, x, k * dt, dt, self.substeps)

    def rollout(self, z, params):
        """The states X (N, S+1, n_x) on every interval's grid."""
        v = self.interval_inputs(z, params)

        def step(x, inputs):
            k, vk = inputs
            states = self.interval(x, vk, k, params)
            return states[-1], states

        _, states = jax.lax.scan(step, self.initial_state(params), (jnp.arange(v.shape[0]), v))
        return states

    def problem_on(self, z, states, params):
        """`(f, c, h)` of computed states: the outputs, the path rows after the outputs' h."""
        f, c, h = self.outputs(z, states, params)
        if self.path_constraints is None:
            return f, c, h
        point = lambda x, vk, k, i: self.path_constraints(x, vk, k, i, params)
        rows = _at_grid_points(point, states, self.interval_inputs(z, params))
        return f, c, jnp.concatenate([h, rows.reshape(-1)])

    def __call__(self, z, params):
        return self.problem_on(z, self.rollout(z, params), params)


def solve(
    problem: Callable, z0, params, options: SolverOptions = SolverOptions(), ineq_active=None
) -> NLPResult:
    """Minimise f(z) s.t. c(z) = 0 and h(z) ≥ 0, where `(f, c, h) = problem(z, params)`.

    **Arguments:**
    - `problem`: a JAX function of `(z, params)` returning the scalar objective, the (m_eq,)
      equality residuals and the (m_in,) inequality values (m_in may be 0). One function,
      so that one forward pass (one trajectory rollout) serves all three. A
      [`ShootingProblem`][] gets structured (much cheaper, equal) derivatives.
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
    return result(jax.lax.while_loop(lambda st: ~st[_STOP], body, init(z0, stopped)))


_STOP = 8  # where a solver state holds "this problem has stopped"


def _machine(problem, params, z0, options, ineq_active):
    """`solve`'s pieces for one problem: `init(z0, stopped=False)` (the state at a start
    point; a stopped one never iterates), `body` (one pass of the loop) and `result(state)`
    (its `NLPResult`). Here `z0` only gives z's shape."""
    o = options
    n = z0.shape[0]
    ev = (
        _Shooting(problem, params, z0)
        if isinstance(problem, ShootingProblem)
        else _BlackBox(problem, params)
    )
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

    def errors(grad, jc, jh, c, h, s, y, lam, mu):
        r_dual = grad - jc.T @ y - jh.rmatvec(lam)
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
        if m_eq:
            kkt = jnp.block([[w, jc.T], [jc, -1e-14 * jnp.eye(m_eq)]])
            sol = _solve(kkt, jnp.concatenate([rhs, -c]))
            dz, dy = sol[:n], -sol[n:]
        else:
            dz, dy = _solve(w, rhs), jnp.zeros(0, z.dtype)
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
                soc = jc.T @ _solve(jc @ jc.T + 1e-14 * jnp.eye(m_eq), c_full)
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
        return z_new, s_new, y_new, lam_new, nu, pay_new, rho_new

    def body(state):
        """The derivatives at the current point, its convergence test and barrier update, then
        (unless it stops there) one step: a program holds one copy of the derivatives."""
        z, s, y, lam, mu, nu, it, _, _, _, pay, rho = state
        d, cache = derivatives(z, pay)
        _, c, h, grad, jc, jh = d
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
        stop = done | (it >= o.max_iterations)

        # A step only while one is needed (for a vmapped batch: while any member needs one).
        def stepped(carry):
            z, s, y, lam, nu, pay, rho = carry[0]
            return step(z, s, y, lam, mu, nu, rho, d, cache, pay), jnp.asarray(True)

        (z, s, y, lam, nu, pay, rho), _ = jax.lax.while_loop(
            lambda carry: ~carry[1], stepped, ((z, s, y, lam, nu, pay, rho), stop)
        )
        return z, s, y, lam, mu, nu, it + jnp.where(stop, 0, 1), done, stop, d, pay, rho

    def init(z0, stopped=False):
        values0, pay0 = ev.values(z0)
        s0 = jnp.maximum(mask_h(split(values0)[2]), 1e-2)
        dtype = z0.dtype
        # The derivatives' slot holds those of the last point (the result's); zeros before
        # the first.
        d0 = jax.tree.map(
            lambda a: jnp.zeros(a.shape, a.dtype), jax.eval_shape(lambda: derivatives(z0, pay0)[0])
        )
        lam0 = o.mu_initial / s0
        return (
            z0,
            s0,
            jnp.zeros(m_eq, dtype),
            jnp.where(active, lam0, 0.0) if ineq_active is not None else lam0,
            jnp.asarray(o.mu_initial, dtype),
            jnp.asarray(1.0, dtype),
            jnp.asarray(0),
            jnp.asarray(False),
            jnp.asarray(stopped),
            d0,
            pay0,
            jnp.asarray(0.0, dtype),
        )

    def result(state):
        z, _, y, lam, _, _, it, done, _, d, _, _ = state
        f, c, h, grad, jc, jh = d
        return NLPResult(
            z=z,
            objective=f,
            eq_multipliers=y,
            ineq_multipliers=lam,
            iterations=it,
            max_violation=jnp.maximum(_amax(c), jnp.max(-h, initial=0.0)),
            dual_infeasibility=jnp.max(jnp.abs(grad - jc.T @ y - jh.rmatvec(lam))),
            converged=done,
        )

    return init, body, result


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
    - `queued`: optional (q,) booleans; rows marked False (a block's padding) are not solved:
      their result is the start point with `iterations=0` and `converged=False`.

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
        passed = jax.vmap(lambda st, p, a: machine(p, a, st[0])[1](st))(
            current, rows(params, lane_rows), acts[lane_rows]
        )
        idle = current[_STOP]  # a lane whose problem had stopped (the queue's tail)

        def keep(new, old):
            return jnp.where(idle.reshape(idle.shape + (1,) * (new.ndim - 1)), old, new)

        passed = jax.tree.map(keep, passed, current)
        states = jax.tree.map(lambda x, v: x.at[lane_rows].set(v), states, passed)
        free = passed[_STOP]
        row = next_row + jnp.cumsum(free) - 1
        refill = free & (row < q)
        return states, jnp.where(refill, row, lane_rows), next_row + jnp.sum(refill)

    start = (states, jnp.arange(lanes), jnp.asarray(lanes))
    states, _, _ = jax.lax.while_loop(lambda c: ~jnp.all(c[0][_STOP]), advance, start)
    return jax.vmap(lambda st, p, a: machine(p, a, st[0])[2](st))(states, params, acts)


class _BlackBox:
    """Derivatives of `problem(z, params)` by plain forward and forward-over-reverse AD."""

    def __init__(self, problem, params):
        self.problem, self.params = problem, params

    def fch(self, z):
        f, c, h = self.problem(z, self.params)
        return jnp.concatenate([f[None], c, h])

    def values(self, z):
        return self.fch(z), ()

    def derivatives(self, z, cache):
        return self.fch(z), jax.jacfwd(self.fch)(z), (), ()

    def hessian(self, z, weights, cache):
        return jax.hessian(lambda z: weights @ self.fch(z))(z)


class _Shooting:
    """Exact derivatives of a `ShootingProblem` from its knot intervals (module docstring).

    Notation: ξ_k = (x_k, v_k) are interval k's inputs, Ψ_k(ξ) its states (S+1, n_x),
    J_k = ∂Ψ_k/∂ξ, and S_k = dξ_k/dz (n_x + n_v, n) the sensitivities, chained by
    S_{k+1}[:n_x] = J_k[-1] S_k. The states' sensitivities are X_z[k, i] = J_k[i] S_k.

    For a Lagrangian G(z, X(z)) with a = ∂G/∂X, the backward adjoint β_k = Σ_i J_k[i, :, :n_x]ᵀ ã_k[i],
    ã_k = a_k plus β_{k+1} on the interval's last point, gives

        ∇²G = Vᵀ ∇²_{(z,X)}G V + Σ_k S_kᵀ ∇²_ξ(ã_k · Ψ_k)(ξ_k) S_k,    V = (I; X_z),

    where the first term is the curvature of the outputs (no rollout inside; only the
    objective's when the constraints are affine in (z, X)) and the second that of the
    dynamics: RK4 is linear in its slopes, so ∇²_ξ(ã_k · Ψ_k) is the sum over its stage
    points of Wᵀ ∇²(μ · f) W, with μ the adjoint of the stage's slope and W = ∂(y, v_k)/∂ξ_k
    the point's sensitivity (`_interval_jacobians`), all stage points at once. The
    objective's gradient is one reverse pass through the outputs; the constraints' Jacobian
    is forward mode through the outputs along V.
    """

    def __init__(self, problem: ShootingProblem, params, z0):
        self.p, self.params = problem, params
        # interval_inputs is linear: its Jacobian (N, n_v, n) is a constant.
        self.vz = jax.jacfwd(lambda z: problem.interval_inputs(z, params))(z0)
        # Whether the outputs themselves have curvature along X that the Hessian must take
        # through the states' sensitivities (all but a split objective with affine constraints).
        self.curved_outputs = problem.stage_objective is None or not problem.affine_constraints

    def _out(self, z, states):
        f, c, h = self.p.outputs(z, states, self.params)
        return jnp.concatenate([f[None], c, h])

    def _values(self, z, states):
        f, c, h = self.p.problem_on(z, states, self.params)
        return jnp.concatenate([f[None], c, h])

    def _objective(self, z, states):
        return self.p.outputs(z, states, self.params)[0]

    def _constraints(self, z, states):
        _, c, h = self.p.outputs(z, states, self.params)
        return jnp.concatenate([c, h])

    def values(self, z):
        states = self.p.rollout(z, self.params)
        return self._values(z, states), states

    @staticmethod
    def _state_sensitivities(jac_int, sens):
        return jnp.einsum("kiab,kbn->nkia", jac_int, sens)  # (n, N, S+1, n_x)

    def derivatives(self, z, states):
        if states is None:
            states = self.p.rollout(z, self.params)
        n = z.shape[0]
        v = self.p.interval_inputs(z, self.params)
        nx = states.shape[-1]
        ks = jnp.arange(states.shape[0])
        jac_int, nodes = self._interval_jacobians(states, v)  # (N, S+1, n_x, n_x + n_v)

        def chain(dx, inputs):
            jk, vzk = inputs
            sk = jnp.concatenate([dx, vzk], axis=0)
            return jk[-1] @ sk, sk

        _, sens = jax.lax.scan(chain, jnp.zeros((nx, n), z.dtype), (jac_int, self.vz))
        xz = self._state_sensitivities(jac_int, sens)
        if self.p.stage_objective is not None:
            # The split objective's gradient: the knot part's, plus each interval's chained
            # back through its inputs (no pass through the whole grid).
            f = self._objective(z, states)
            stage = lambda x, v, k: self.p.stage_objective(x, v, k, self.params)
            gx, gv = jax.vmap(jax.grad(stage, argnums=(0, 1)))(states, v, ks)
            g_xi = jnp.einsum("kiab,kia->kb", jac_int, gx) + jnp.pad(gv, ((0, 0), (nx, 0)))
            grad = jax.grad(lambda z: self.p.knot_objective(z, self.params))(z) + jnp.einsum(
                "kb,kbn->n", g_xi, sens
            )
        else:
            f, f_vjp = jax.vjp(self._objective, z, states)
            gz, gx = f_vjp(jnp.ones_like(f))
            grad = gz + jnp.einsum("kia,nkia->n", gx, xz)
        ch, lin = jax.linearize(self._constraints, z, states)
        jac_ch = jax.vmap(lin)(jnp.eye(n, dtype=z.dtype), xz)  # (n, m_eq + m_out)
        values = jnp.concatenate([f[None], ch])
        jac = jnp.concatenate([grad[None], jac_ch.T])
        path = ()
        if self.p.path_constraints is not None:
            # Row (k, i, p) of the path constraints is g[k, i, p] @ S_k, with
            # g = ∂path/∂x J_k[i] + ∂path/∂v (constant factors of an affine constraint).
            point = lambda x, vk, k, i: self.p.path_constraints(x, vk, k, i, self.params)
            rows, (dx, dv) = _at_grid_points(
                lambda *a: (point(*a), jax.jacfwd(point, argnums=(0, 1))(*a)), states, v
            )  # (N, S+1, n_p); (N, S+1, n_p, n_x), (N, S+1, n_p, n_v)
            values = jnp.concatenate([values, rows.reshape(-1)])
            g = jnp.einsum("kipa,kiab->kipb", dx, jac_int) + jnp.pad(
                dv, ((0, 0), (0, 0), (0, 0), (nx, 0))
            )
            path = (g, sens)
        # Not carrying the states' sensitivities through the solver's loop when the Hessian does
        # not need them saves n·N·(S+1)·n_x per problem.
        cache = (states, v, jac_int, sens, xz if self.curved_outputs else None, nodes)
        return values, jac, path, cache

    def _field_at(self, v_k, y, t, s):
        """The vector field at a stage point."""
        return self.p.vector_field(t, y, v_k, s, self.params)

    def _field_jacobian(self, v_k, y, t, s):
        """∂f/∂(y, v_k) at a stage point, (n_x, n_x + n_v)."""
        jy, jv = jax.jacfwd(self._field_at, argnums=(1, 0))(v_k, y, t, s)
        return jnp.concatenate([jy, jv], axis=1)

    def _interval_jacobians(self, states, v):
        """J_k[i] = ∂X[k][i]/∂ξ_k (N, S+1, n_x, n_x + n_v), stage by stage.

        Every RK4 stage point (t, y, s) of every step is recomputed from the grid states at
        once, the field's Jacobian F = ∂f/∂(y, v_k) taken there at once, and the
        sensitivities chained through the steps by the RK4 recurrence (small products). The
        stage points, the field's Jacobians there and the points' sensitivities ∂y/∂ξ_k are
        what the Hessian needs (`nodes`)."""
        n_int, s1, nx = states.shape
        nv = v.shape[1]
        m = nx + nv
        steps = s1 - 1
        dt = self.p.interval_length(self.params)
        h = dt / steps

        def stage_points(x, v_k, k, i):
            field = lambda t, y, s: self.p.vector_field(t, y, v_k, s, self.params)
            return rk4_stages(field, x, k * dt, dt, steps, i, points=True)[1]

        ks, iis = jnp.arange(n_int), jnp.arange(steps)
        t, y, s = jax.vmap(jax.vmap(stage_points, (0, None, None, 0)), (0, 0, 0, None))(
            states[:, :-1], v, ks, iis
        )  # (N, S, 4), (N, S, 4, n_x), (N, S, 4)
        jac_f = _at_nodes(self._field_jacobian, (v,), y, t, s)  # (N, S, 4, n_x, m)
        inputs = jnp.broadcast_to(jnp.eye(nv, m, nx, dtype=states.dtype), (n_int, nv, m))

        def chain(x_sens, jac_i):  # x_sens (N, n_x, m): ∂x_i/∂ξ; jac_i (N, 4, n_x, m)
            def stage(j, y_sens):
                return jnp.einsum("kab,kbc->kac", jac_i[:, j], jnp.concatenate([y_sens, inputs], 1))

            y_sens, slopes = [x_sens], [stage(0, x_sens)]
            for j in range(1, 4):
                y_sens.append(x_sens + RK4_A[j] * h * slopes[-1])
                slopes.append(stage(j, y_sens[-1]))
            x_next = x_sens + h * sum(b * k for b, k in zip(RK4_B, slopes))
            return x_next, (x_next, jnp.stack(y_sens, 1))

        first = jnp.broadcast_to(jnp.eye(nx, m, dtype=states.dtype), (n_int, nx, m))
        _, (x_sens, y_sens) = jax.lax.scan(chain, first, jac_f.swapaxes(0, 1))
        jac_int = jnp.concatenate([first[:, None], x_sens.swapaxes(0, 1)], axis=1)
        return jac_int, (t, y, s, jac_f, y_sens.swapaxes(0, 1))  # y_sens (N, S, 4, n_x, m)

    def hessian(self, z, weights, cache):
        states, v, jac_int, sens, xz, nodes = cache
        nx = states.shape[-1]
        ks = jnp.arange(states.shape[0])
        n = z.shape[0]

        # a = ∂G/∂X for the whole Lagrangian (the constraints' multipliers weight the curvature
        # of the dynamics even where the constraints are affine in the states).
        _, values_vjp = jax.vjp(self._values, z, states)
        _, a = values_vjp(weights)
        # The path rows are affine in (x, v): beyond a, they add no curvature of their own.
        weights = weights[: jax.eval_shape(self._out, z, states).shape[0]]

        split = self.p.stage_objective is not None
        # Curvature of the outputs along V = (I; X_z): the objective's only, if the constraints
        # are affine in (z, X); with a split objective, only what the knot part and the
        # (non-affine) constraints have.
        if split:
            h_out = weights[0] * jax.hessian(lambda z: self.p.knot_objective(z, self.params))(z)
            lagrangian = (
                None
                if self.p.affine_constraints
                else (lambda z, x: weights[1:] @ self._constraints(z, x))
            )
        elif self.p.affine_constraints:
            h_out, lagrangian = 0.0, lambda z, x: weights[0] * self._objective(z, x)
        else:
            h_out, lagrangian = 0.0, lambda z, x: weights @ self._out(z, x)
        assert (lagrangian is not None) == self.curved_outputs
        if lagrangian is not None:
            _, hvp = jax.linearize(jax.grad(lagrangian, argnums=(0, 1)), z, states)
            kz, kx = jax.vmap(hvp)(jnp.eye(n, dtype=z.dtype), xz)
            h_out = h_out + kz + jnp.einsum("jkia,nkia->jn", kx, xz)

        # Backward adjoint over the intervals, then each interval's weighted curvature.
        def back(beta, inputs):
            jk, ak = inputs
            at = ak.at[-1].add(beta)
            return jnp.einsum("iab,ia->b", jk[..., :nx], at), at

        _, a_tilde = jax.lax.scan(back, jnp.zeros(nx, z.dtype), (jac_int, a), reverse=True)

        # Within each interval, backward through its steps: the adjoint μ of every stage slope.
        t, y, s, jac_f, y_sens = nodes
        h = self.p.interval_length(self.params) / self.p.substeps

        def back_steps(lam, inputs):  # lam = λ_{i+1}, the adjoint of the step's end state
            jac_i, a_i = inputs
            fy = jac_i[..., :nx]
            mu = [None, None, None, h * RK4_B[3] * lam]
            for j in (2, 1, 0):
                mu[j] = h * RK4_B[j] * lam + RK4_A[j + 1] * h * jnp.einsum(
                    "kab,ka->kb", fy[:, j + 1], mu[j + 1]
                )
            lam_i = a_i + lam + sum(jnp.einsum("kab,ka->kb", fy[:, j], mu[j]) for j in range(4))
            return lam_i, jnp.stack(mu, 1)

        _, mu = jax.lax.scan(
            back_steps,
            a_tilde[:, -1],
            (jac_f.swapaxes(0, 1), a_tilde[:, :-1].swapaxes(0, 1)),
            reverse=True,
        )
        mu = mu.swapaxes(0, 1)  # (N, S, 4, n_x)

        # The curvature is that of μ·f at every stage point along the point's sensitivities
        # (second-order adjoint: RK4 is linear in its slopes), in the interval's n_x + n_v
        # directions, or along S_k's n where z has fewer entries (a few parameters acting on
        # every interval).
        nv = v.shape[1]
        project = n < nx + nv
        inputs = jnp.eye(nv, nx + nv, nx, dtype=z.dtype)  # ∂v_k/∂ξ_k

        colouring = None
        if self.p.field_curvature is not None:
            seeds, rows, cols, mask = curvature_colouring(self.p.field_curvature, nx + nv)
            # Colour by colour only where that is fewer products than the directions.
            if seeds.shape[1] < (n if project else nx + nv):
                colouring = jnp.asarray(seeds, z.dtype), rows, cols, jnp.asarray(mask, z.dtype)

        def node_curvature(v_k, sens_k, y, t, s, mu, y_sens):
            tangents = jnp.concatenate([y_sens, inputs])  # ∂(y, v_k)/∂ξ_k
            if project:
                tangents = tangents @ sens_k
            grad = jax.grad(lambda w: mu @ self._field_at(w[nx:], w[:nx], t, s))
            w = jnp.concatenate([y, v_k])
            hvp = jax.vmap(lambda d: jax.jvp(grad, (w,), (d,))[1], in_axes=1, out_axes=1)
            if colouring is None:
                return tangents.T @ hvp(tangents)
            seeds, rows, cols, mask = colouring
            h_w = hvp(seeds)[rows, cols] * mask  # ∇²_w(μ·f), (n_x + n_v)²
            return tangents.T @ h_w @ tangents

        per_node = _at_nodes(node_curvature, (v, sens), y, t, s, mu, y_sens)
        curvature = jnp.sum(per_node, axis=(1, 2))
        if split:
            stage = lambda x, v, k: self.p.stage_objective(x, v, k, self.params)
            # ã carries the stage terms' first derivatives (they are part of a); their own
            # curvature along the interval's state and input sensitivities adds to it.
            tx, tv = jac_int, jnp.broadcast_to(inputs, (ks.shape[0], *inputs.shape))
            if project:
                tx = jnp.einsum("kiab,kbn->kian", tx, sens)
                tv = jnp.einsum("kab,kbn->kan", tv, sens)

            def stage_curvature(x, v_k, k, tx, tv):
                grad = jax.grad(lambda x, v_k: stage(x, v_k, k), argnums=(0, 1))
                hx, hv = jax.vmap(
                    lambda dx, dv: jax.jvp(grad, (x, v_k), (dx, dv))[1],
                    in_axes=(2, 1),
                    out_axes=(2, 1),
                )(tx, tv)
                return jnp.einsum("iac,iad->cd", tx, hx) + tv.T @ hv

            curvature = curvature + weights[0] * jax.vmap(stage_curvature)(states, v, ks, tx, tv)
        if project:
            h_dyn = jnp.sum(curvature, axis=0)
        else:
            h_dyn = jnp.einsum("kbn,kbc,kcm->nm", sens, curvature, sens)
        return h_out + 0.5 * (h_dyn + h_dyn.T)


def curvature_colouring(pairs, m):
    """Seeds and recovery of a symmetric (m, m) matrix H with the nonzero `pairs` from H·D.

    Columns that share a colour are summed into one seed column of D (m, c); entry H[i, j] is
    then read off (H·D)[i, colour(j)] where no other column of j's colour has a nonzero in row
    i, or else, by symmetry, off (H·D)[j, colour(i)]. A greedy colouring, most-connected
    columns first, under exactly that condition (a symmetric "star"-like colouring, as in
    Gebremedhin, Manne & Pothen, SIAM Review 2005).

    **Returns:** `(seeds, rows, cols, mask)` as numpy arrays: H = (H·D)[rows, cols] · mask.
    """
    pattern = np.zeros((m, m), bool)
    for i, j in pairs:
        pattern[i, j] = pattern[j, i] = True
    colour = np.full(m, -1)

    def source(i, j):  # where H[i, j] is read, if anywhere
        for row, col in ((i, j), (j, i)):
            mates = (colour == colour[col]) & (np.arange(m) != col)
            if not np.any(pattern[row] & mates):
                return row, colour[col]
        return None

    def recoverable():
        done = colour >= 0
        return all(
            source(i, j) is not None for i, j in zip(*np.nonzero(pattern)) if done[i] and done[j]
        )

    for j in sorted(range(m), key=lambda j: -pattern[j].sum()):
        colour[j] = 0
        while not recoverable():
            colour[j] += 1
    seeds = np.zeros((m, colour.max() + 1))
    seeds[np.arange(m), colour] = 1.0
    rows, cols = np.zeros((m, m), int), np.zeros((m, m), int)
    for i, j in zip(*np.nonzero(pattern)):
        rows[i, j], cols[i, j] = source(i, j)
    return seeds, rows, cols, pattern.astype(float)


def _at_nodes(fn, per_interval, *nodes):
    """`fn(*per_interval_k, *node)` at every RK4 stage point (N, S, 4, ...) of the intervals;
    `per_interval` is a tuple of arrays with a leading axis N."""
    axes = (None,) * len(per_interval) + (0,) * len(nodes)
    per_step = jax.vmap(jax.vmap(fn, in_axes=axes), in_axes=axes)
    return jax.vmap(per_step)(*per_interval, *nodes)


def _at_grid_points(fn, states, v):
    """`fn(x, v_k, k, i)` at every grid state X[k][i], (N, S+1, ...)."""
    n, s1 = states.shape[:2]
    per_interval = jax.vmap(fn, in_axes=(0, None, None, 0))
    return jax.vmap(per_interval, in_axes=(0, 0, 0, None))(states, v, jnp.arange(n), jnp.arange(s1))


def _amax(x):
    return jnp.max(jnp.abs(x), initial=0.0)


def _inertia_shift(w, jc, floor):
    """Smallest δ ≥ 0 making w + δI positive definite on the null space of `jc`."""
    n = w.shape[0]
    m = jc.shape[0]
    basis = _null_space(jc) if m else jnp.eye(n, dtype=w.dtype)
    reduced = basis.T @ w @ basis
    sym = 0.5 * (reduced + reduced.T)
    # A Cholesky factorisation of sym − floor·I succeeds iff the lowest eigenvalue exceeds the
    # floor, where the shift is 0; only otherwise (for a whole vmapped batch: if any member
    # needs it) compute the lowest eigenvalue.
    positive = _is_positive_definite(sym - floor * jnp.eye(sym.shape[0], dtype=w.dtype))
    lowest, _ = jax.lax.while_loop(
        lambda carry: ~carry[1],
        lambda carry: (_lowest_eigenvalue(sym), jnp.asarray(True)),
        (jnp.asarray(floor, w.dtype), positive),
    )
    # An absolute floor: scaling it by the largest diagonal entry would let one active bound
    # (Σ = λ/s → ∞) shift every other direction and turn Newton into gradient descent.
    return jnp.maximum(0.0, floor - lowest)


# Small dense linear algebra in plain JAX. jaxlib 0.10's CPU LAPACK kernels split a batch over
# XLA's intra-op thread pool and block on it, which deadlocks when as many of them run at once
# as the pool has threads (e.g. one per CPU device under `jax.shard_map`, or inside concurrent
# loop bodies); these loops over a few dozen rows vectorise over the batch instead.


def _solve(a, b):
    """x with a x = b: Gaussian elimination with partial pivoting."""
    n = a.shape[0]
    idx = jnp.arange(n)
    ab = jnp.concatenate([a, b[:, None]], axis=1)

    def eliminate(k, ab):
        p = jnp.argmax(jnp.where(idx >= k, jnp.abs(ab[:, k]), -1.0))
        row_k, row_p = ab[k], ab[p]
        ab = ab.at[p].set(row_k).at[k].set(row_p)
        factors = jnp.where(idx > k, ab[:, k] / ab[k, k], 0.0)
        return ab - factors[:, None] * ab[k][None, :]

    ab = jax.lax.fori_loop(0, n, eliminate, ab)

    def substitute(i, x):
        k = n - 1 - i
        return x.at[k].set((ab[k, n] - ab[k, :n] @ x) / ab[k, k])

    return jax.lax.fori_loop(0, n, substitute, jnp.zeros(n, ab.dtype))


def _null_space(jc):
    """An orthonormal basis (n, n − m) of the null space of jc (m, n), by Householder QR."""
    m, n = jc.shape
    idx = jnp.arange(n)
    q, r = jnp.eye(n, dtype=jc.dtype), jc.T
    for j in range(m):
        x = jnp.where(idx >= j, r[:, j], 0.0)
        alpha = -jnp.where(x[j] >= 0, 1.0, -1.0) * jnp.sqrt(x @ x)
        v = x.at[j].add(-alpha)
        vv = v @ v
        beta = jnp.where(vv > 0, 2.0 / jnp.where(vv > 0, vv, 1.0), 0.0)
        r = r - beta * jnp.outer(v, v @ r)
        q = q - beta * jnp.outer(q @ v, v)
    return q[:, m:]


def _is_positive_definite(a):
    """Whether a Cholesky factorisation of the symmetric `a` succeeds."""
    n = a.shape[0]
    idx = jnp.arange(n)

    def step(k, carry):
        a, ok = carry
        d = a[k, k]
        ok = ok & (d > 0)
        col = jnp.where(idx > k, a[:, k], 0.0) / jnp.sqrt(jnp.where(d > 0, d, 1.0))
        return a - jnp.outer(col, col), ok

    # Rolled: unrolled, its n steps were about a tenth of eq. 3's kernels (compile time) and
    # saved no measurable run time.
    _, ok = jax.lax.fori_loop(0, n, step, (a, jnp.asarray(True)))
    return ok


def _lowest_eigenvalue(a, shifts: int = 15, rounds: int = 16):
    """The smallest eigenvalue of the symmetric `a`: Householder tridiagonalisation, then
    Sturm-sequence multisection (`shifts` trial points per round, 16^`rounds` ≫ 2^52)."""
    n = a.shape[0]
    if n == 1:
        return a[0, 0]
    idx = jnp.arange(n)

    def tridiagonalise(k, a):
        x = jnp.where(idx > k, a[:, k], 0.0)
        alpha = -jnp.where(x[k + 1] >= 0, 1.0, -1.0) * jnp.sqrt(x @ x)
        v = x.at[k + 1].add(-alpha)
        vv = v @ v
        beta = jnp.where(vv > 0, 2.0 / jnp.where(vv > 0, vv, 1.0), 0.0)
        p = beta * (a @ v)
        w = p - 0.5 * beta * (p @ v) * v
        return a - jnp.outer(v, w) - jnp.outer(w, v)

    t = jax.lax.fori_loop(0, n - 2, tridiagonalise, a)
    d = jnp.diagonal(t)
    e = jnp.diagonal(t, 1)
    e2 = e * e
    radius = jnp.concatenate([jnp.abs(e), jnp.zeros(1, a.dtype)]) + jnp.concatenate(
        [jnp.zeros(1, a.dtype), jnp.abs(e)]
    )
    lo, hi = jnp.min(d - radius), jnp.max(d + radius)
    scale = jnp.maximum(jnp.maximum(jnp.abs(lo), jnp.abs(hi)), jnp.finfo(a.dtype).tiny)
    pivmin = jnp.finfo(a.dtype).tiny * jnp.maximum(1.0, jnp.max(e2, initial=0.0))

    def count_below(sigma):  # eigenvalues < σ, for each σ of a vector (Sturm count)
        def step(i, carry):
            q, count = carry
            q = d[i] - sigma - jnp.where(i > 0, e2[jnp.maximum(i - 1, 0)] / q, 0.0)
            q = jnp.where(jnp.abs(q) < pivmin, -pivmin, q)
            return q, count + (q < 0)

        init = (jnp.ones_like(sigma), jnp.zeros(sigma.shape, jnp.int32))
        return jax.lax.fori_loop(0, n, step, init)[1]

    def bisect(_, bracket):
        lo, hi = bracket
        sigma = lo + (hi - lo) * jnp.arange(1, shifts + 1, dtype=a.dtype) / (shifts + 1)
        below = count_below(sigma) >= 1
        first = jnp.argmax(below)
        any_below = jnp.any(below)
        new_lo = jnp.where(any_below, jnp.where(first > 0, sigma[first - 1], lo), sigma[-1])
        new_hi = jnp.where(any_below, sigma[first], hi)
        return new_lo, new_hi

    lo, hi = jax.lax.fori_loop(0, rounds, bisect, (lo - 1e-15 * scale, hi + 1e-15 * scale))
    return 0.5 * (lo + hi)
