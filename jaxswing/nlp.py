"""A small dense primal-dual interior-point method with exact second derivatives, in JAX.

Solves  min f(z)  s.t.  c(z) = 0,  h(z) ≥ 0  for a few dozen unknowns z, where f, c and h
are JAX functions of `(z, params)`. It is written to be `vmap`ped over `params` (and the
start point): every array has a fixed shape, the only control flow is one `lax.while_loop`,
and the line search tries all its step lengths at once instead of backtracking in a loop.

The method (after Wächter & Biegler's IPOPT, much simplified):
- slacks s > 0 turn h(z) ≥ 0 into h(z) − s = 0; the barrier −μ Σ log s keeps them positive;
- each iteration takes a Newton step on the perturbed KKT conditions with the exact
  Hessian of the Lagrangian (JAX forward-over-reverse), condensed to an (n + m_eq) system;
- inertia correction: the Hessian block is shifted by δI so that its projection on the
  null space of ∇c is positive definite (computed exactly from the eigenvalues);
- fraction-to-the-boundary rule for s and the inequality multipliers λ;
- an ℓ1 exact-penalty merit function with Armijo acceptance over a fixed ladder of step
  lengths, plus a second-order correction of the equality constraints for the full step
  (it avoids the Maratos effect, which otherwise stalls at curved terminal constraints);
- monotone barrier update μ ← max(μ_min, min(0.2μ, μ^1.5)) once the barrier problem is
  solved to 10μ.

Converged means: constraint violation ≤ `tol_constraint`, scaled dual infeasibility ≤
`tol_dual` and complementarity ≤ `tol_complementarity`, at the smallest barrier. A problem
that hits `max_iterations` first is reported with `converged=False`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp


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


def solve(problem: Callable, z0, params, options: SolverOptions = SolverOptions()) -> NLPResult:
    """Minimise f(z) s.t. c(z) = 0 and h(z) ≥ 0, where `(f, c, h) = problem(z, params)`.

    **Arguments:**
    - `problem`: a JAX function of `(z, params)` returning the scalar objective, the (m_eq,)
      equality residuals and the (m_in,) inequality values (m_in may be 0). One function,
      so that one forward pass (one trajectory rollout) serves all three.
    - `z0`: start point, (n,). It need not be feasible.
    - `params`: any pytree; `vmap` over it (and `z0`) to solve a batch.
    - `options`: tolerances and limits.

    **Returns:** an `NLPResult`.
    """
    o = options
    n = z0.shape[0]
    _, c0, h0 = problem(z0, params)
    m_eq, m_in = c0.shape[0], h0.shape[0]

    def fch(z):
        f, c, h = problem(z, params)
        return jnp.concatenate([f[None], c, h])

    def split(v):
        return v[0], v[1 : 1 + m_eq], v[1 + m_eq :]

    def derivatives(z):
        """Values and first derivatives of f, c, h from one forward-mode pass."""
        values, jac = fch(z), jax.jacfwd(fch)(z)
        (f, c, h), (grad, jc, jh) = split(values), split(jac)
        return f, c, h, grad, jc, jh

    def hess_lagrangian(z, y, lam):
        weights = jnp.concatenate([jnp.ones(1), -y, -lam])
        return jax.hessian(lambda z: weights @ fch(z))(z)

    def merit_terms(z):
        f, c, h = split(fch(z))
        return f, c, h

    def merit(f, c, h, s, mu, nu):
        return f - mu * jnp.sum(jnp.log(s)) + nu * (jnp.sum(jnp.abs(c)) + jnp.sum(jnp.abs(h - s)))

    def errors(grad, jc, jh, c, h, s, y, lam, mu):
        r_dual = grad - jc.T @ y - jh.T @ lam
        # IPOPT's scaled optimality error: large multipliers inflate the dual residual.
        scale = (
            jnp.maximum(100.0, (jnp.sum(jnp.abs(y)) + jnp.sum(jnp.abs(lam))) / max(m_eq + m_in, 1))
            / 100.0
        )
        e_dual = jnp.max(jnp.abs(r_dual)) / scale
        e_primal = jnp.maximum(_amax(c), _amax(h - s))
        e_comp = _amax(s * lam - mu) / scale
        return e_dual, e_primal, e_comp

    def step_to_boundary(v, dv, tau):
        ratio = jnp.where(dv < 0, -tau * v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
        return jnp.minimum(1.0, jnp.min(ratio, initial=jnp.inf))

    def body(state):
        z, s, y, lam, mu, nu, it, _, d = state
        f, c, h, grad, jc, jh = d
        # Newton step on the perturbed KKT conditions, condensed to (dz, dy).
        sigma = lam / s
        w = hess_lagrangian(z, y, lam) + jh.T @ (sigma[:, None] * jh)
        w = w + _inertia_shift(w, jc, o.inertia_floor) * jnp.eye(n)
        rhs = -grad + jc.T @ y + jh.T @ (mu / s - sigma * (h - s))
        if m_eq:
            kkt = jnp.block([[w, jc.T], [jc, -1e-14 * jnp.eye(m_eq)]])
            sol = jnp.linalg.solve(kkt, jnp.concatenate([rhs, -c]))
            dz, dy = sol[:n], -sol[n:]
        else:
            dz, dy = jnp.linalg.solve(w, rhs), jnp.zeros(0, z.dtype)
        ds = jh @ dz + (h - s)
        dlam = mu / s - lam - sigma * ds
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

        def trial(z_t, s_newton):
            f_t, c_t, h_t = merit_terms(z_t)
            # Slack reset: a slack may rise to meet h(z) (never below the Newton slack), so a
            # curved inequality does not count as violated where it is satisfied.
            s_t = jnp.maximum(s_newton, h_t) if m_in else s_newton
            return merit(f_t, c_t, h_t, s_t, mu, nu), s_t, c_t

        alphas = a_primal * 0.5 ** jnp.arange(o.line_search_steps)
        phis, s_trials, c_trials = jax.vmap(lambda a: trial(z + a * dz, s + a * ds))(alphas)
        ok = (phis <= phi0 + 1e-4 * alphas * slope + roundoff) & jnp.isfinite(phis)
        # Second-order correction of the full step: pull the equalities back onto c = 0
        # (avoids the Maratos effect at the curved terminal constraints).
        z_soc = z + a_primal * dz
        if m_eq:
            z_soc = z_soc - jc.T @ jnp.linalg.solve(jc @ jc.T + 1e-14 * jnp.eye(m_eq), c_trials[0])
        phi_soc, s_soc, _ = trial(z_soc, s + a_primal * ds)
        soc_ok = (
            (phi_soc <= phi0 + 1e-4 * a_primal * slope + roundoff) & jnp.isfinite(phi_soc) & ~ok[0]
        )

        pick = jnp.where(jnp.any(ok), jnp.argmax(ok), o.line_search_steps - 1)
        alpha = alphas[pick]
        z_new = jnp.where(soc_ok, z_soc, z + alpha * dz)
        s_new = jnp.where(soc_ok, s_soc, s_trials[pick])
        y_new = y + jnp.where(soc_ok, a_primal, alpha) * dy
        # Keep λ within a factor of μ/s (IPOPT's κ_Σ safeguard), so Σ stays sane.
        lam_new = jnp.clip(lam + a_dual * dlam, mu / (1e10 * s_new), 1e10 * mu / s_new)

        d_new = derivatives(z_new)
        _, c2, h2, grad2, jc2, jh2 = d_new
        e_mu = errors(grad2, jc2, jh2, c2, h2, s_new, y_new, lam_new, mu)
        barrier_done = jnp.max(jnp.stack(e_mu)) <= 10.0 * mu
        mu_new = jnp.where(
            barrier_done,
            jnp.maximum(o.tol_complementarity / 10.0, jnp.minimum(0.2 * mu, mu**1.5)),
            mu,
        )
        e_dual, e_primal, e_comp = errors(grad2, jc2, jh2, c2, h2, s_new, y_new, lam_new, 0.0)
        done = (
            (e_dual <= o.tol_dual)
            & (e_primal <= o.tol_constraint)
            & (e_comp <= o.tol_complementarity)
        )
        if o.debug:
            jax.debug.print(
                "it {} mu {:.1e} alpha {:.2e} soc {} dual {:.2e} primal {:.2e} comp {:.2e} f {:.9e}",
                it,
                mu,
                alpha,
                soc_ok,
                e_dual,
                e_primal,
                e_comp,
                d_new[0],
            )
        return z_new, s_new, y_new, lam_new, mu_new, nu, it + 1, done, d_new

    def cond(state):
        return (state[6] < o.max_iterations) & ~state[7]

    d0 = derivatives(z0)
    s0 = jnp.maximum(d0[2], 1e-2)
    dtype = z0.dtype
    state = (
        z0,
        s0,
        jnp.zeros(m_eq, dtype),
        o.mu_initial / s0,
        jnp.asarray(o.mu_initial, dtype),
        jnp.asarray(1.0, dtype),
        jnp.asarray(0),
        jnp.asarray(False),
        d0,
    )
    z, _, y, lam, _, _, it, done, d = jax.lax.while_loop(cond, body, state)
    f, c, h, grad, jc, jh = d
    return NLPResult(
        z=z,
        objective=f,
        eq_multipliers=y,
        ineq_multipliers=lam,
        iterations=it,
        max_violation=jnp.maximum(_amax(c), jnp.max(-h, initial=0.0)),
        dual_infeasibility=jnp.max(jnp.abs(grad - jc.T @ y - jh.T @ lam)),
        converged=done,
    )


def _amax(x):
    return jnp.max(jnp.abs(x), initial=0.0)


def _inertia_shift(w, jc, floor):
    """Smallest δ ≥ 0 making w + δI positive definite on the null space of `jc`."""
    n = w.shape[0]
    m = jc.shape[0]
    q, _ = jnp.linalg.qr(jc.T, mode="complete")
    basis = q[:, m:] if m else jnp.eye(n)
    reduced = basis.T @ w @ basis
    lowest = jnp.linalg.eigvalsh(0.5 * (reduced + reduced.T))[0]
    # An absolute floor: scaling it by the largest diagonal entry would let one active bound
    # (Σ = λ/s → ∞) shift every other direction and turn Newton into gradient descent.
    return jnp.maximum(0.0, floor - lowest)
