"""The solver's small dense linear algebra: the condensed KKT solve, the inertia correction
(null space, Cholesky test, lowest eigenvalue) and the second-order correction's solve.

Plain JAX: jaxlib 0.10's CPU LAPACK kernels split a batch over XLA's intra-op thread pool and
block on it, which deadlocks when as many of them run at once as the pool has threads (e.g. one
per CPU device under `jax.shard_map`, or inside concurrent loop bodies); these loops over a few
dozen rows vectorise over the batch instead.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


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


def kkt_solve(w, jc, rhs, c):
    """The condensed Newton step (dz, dy) of `[[W, J_cᵀ], [J_c, 0]] (dz, −dy) = (rhs, −c)`.

    The tiny negative (2, 2) block (−1e-14·I) keeps the elimination's pivots defined where the
    equality rows are (nearly) dependent; without equalities the step is W⁻¹·rhs.

    **Arguments:** `w` (n, n), the inertia-corrected Hessian block; `jc` (m_eq, n), the
    equalities' Jacobian; `rhs` (n,); `c` (m_eq,), the equality residuals.

    **Returns:** `(dz, dy)`, shapes (n,) and (m_eq,).
    """
    n, m_eq = w.shape[0], jc.shape[0]
    if not m_eq:
        return _solve(w, rhs), jnp.zeros(0, w.dtype)
    kkt = jnp.block([[w, jc.T], [jc, -1e-14 * jnp.eye(m_eq)]])
    sol = _solve(kkt, jnp.concatenate([rhs, -c]))
    return sol[:n], -sol[n:]


def least_norm_correction(jc, c):
    """The least-norm dz with J_c·dz = c (the second-order correction's pull back onto c = 0):
    J_cᵀ (J_c J_cᵀ)⁻¹ c, regularised by 1e-14·I like `kkt_solve`."""
    m_eq = jc.shape[0]
    return jc.T @ _solve(jc @ jc.T + 1e-14 * jnp.eye(m_eq), c)
