"""Exact first and second derivatives of a problem: plain AD of a black box (`_BlackBox`), or
the structured shooting derivatives of a [`ShootingProblem`][] (`_Shooting`): the interval
Jacobians chained through the RK4 stages, the discrete first- and second-order adjoint, and
the curvature colouring of the vector field (`curvature_colouring`); and those of an
[`EnsembleProblem`][] (`_Ensemble`): its members' shooting derivatives, `vmap`ped."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..models import RK4_A, RK4_B, rk4_stage_points
from ._problem import EnsembleProblem, ShootingProblem, _at_grid_points


# Inside the sequential chains (scans over intervals and steps) the matrices are a few rows
# wide: as products and sums XLA fuses them with the rest of the pass, where a dot is a call
# of its own per pass (measured on the pendulum: 5-15 % of a CPU solve, docs/solver.md).
def _small_matmul(a, b):
    """a @ b over the last two axes, for matrices a few rows wide."""
    return jnp.sum(a[..., :, :, None] * b[..., None, :, :], axis=-2)


def _small_vecmat(x, a):
    """x @ a over the last axis of x and the second-last of a, for a few rows."""
    return jnp.sum(x[..., :, None] * a, axis=-2)


class _BlackBox:
    """Derivatives of `problem(z, params)` by plain forward and forward-over-reverse AD."""

    def __init__(self, problem, params):
        self.problem, self.params = problem, params

    def fch(self, z):
        f, c, h = self.problem(z, self.params)
        return jnp.concatenate([f[None], c, h])

    def values(self, z):
        return self.fch(z), ()

    @staticmethod
    def states(payload):
        return None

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
        """The problem's values at z and what its derivatives there reuse (`derivatives`'s
        `rollout`): the states and the RK4 stage derivatives."""
        rollout = self.p.rollout(z, self.params, slopes=True)
        return self._values(z, rollout[0]), rollout

    @staticmethod
    def states(rollout):
        """The states of `values`'s rollout."""
        return rollout[0]

    @staticmethod
    def _state_sensitivities(jac_int, sens):
        return jnp.einsum("kiab,kbn->nkia", jac_int, sens)  # (n, N, S+1, n_x)

    def derivatives(self, z, rollout):
        """Values and first derivatives at z from its `rollout` (`values`'s, or None to
        compute it), and the cache `hessian` reuses."""
        if rollout is None:
            rollout = self.p.rollout(z, self.params, slopes=True)
        states, slopes = rollout
        n = z.shape[0]
        v = self.p.interval_inputs(z, self.params)
        nx = states.shape[-1]
        ks = jnp.arange(states.shape[0])
        jac_int, nodes = self._interval_jacobians(states, slopes, v)  # (N, S+1, n_x, n_x + n_v)

        def chain(dx, inputs):
            jk, vzk = inputs
            sk = jnp.concatenate([dx, vzk], axis=0)
            return _small_matmul(jk[-1], sk), sk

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
        """∂f/∂(y, v_k) at a stage point, (n_x, n_x + n_v).

        In reverse mode: with forward mode's basis of tangents, XLA fused the field's shared
        factors (the pendulum's cos θ) into every column of the result and recomputed them
        there: 3–4 times as many cosines per solve (docs/solver.md)."""
        jy, jv = jax.jacrev(self._field_at, argnums=(1, 0))(v_k, y, t, s)
        return jnp.concatenate([jy, jv], axis=1)

    def _interval_jacobians(self, states, slopes, v):
        """J_k[i] = ∂X[k][i]/∂ξ_k (N, S+1, n_x, n_x + n_v), stage by stage.

        Every RK4 stage point (t, y, s) of the rollout is rebuilt at once from the grid states
        and the rollout's stage derivatives (no field evaluation: recomputing them took 2–4 %
        of a pendulum solve, docs/solver.md), the field's Jacobian F = ∂f/∂(y, v_k) taken
        there at once, and the sensitivities chained through the steps by the RK4 recurrence
        (small products). The stage points, the field's Jacobians there and the points'
        sensitivities ∂y/∂ξ_k are what the Hessian needs (`nodes`)."""
        n_int, steps, _, nx = slopes.shape
        nv = v.shape[1]
        m = nx + nv
        dt = self.p.interval_length(self.params)
        h = dt / steps
        points = lambda x, k_i, k, i: rk4_stage_points(x, k_i, k * dt, dt, steps, i)
        t, y, s = jax.vmap(jax.vmap(points, (0, 0, None, 0)), (0, 0, 0, None))(
            states[:, :-1], slopes, jnp.arange(n_int), jnp.arange(steps)
        )  # (N, S, 4), (N, S, 4, n_x), (N, S, 4)
        jac_f = _at_nodes(self._field_jacobian, (v,), y, t, s)  # (N, S, 4, n_x, m)
        inputs = jnp.broadcast_to(jnp.eye(nv, m, nx, dtype=y.dtype), (n_int, nv, m))

        def chain(x_sens, jac_i):  # x_sens (N, n_x, m): ∂x_i/∂ξ; jac_i (N, 4, n_x, m)
            def stage(j, y_sens):
                return _small_matmul(jac_i[:, j], jnp.concatenate([y_sens, inputs], 1))

            y_sens, slopes = [x_sens], [stage(0, x_sens)]
            for j in range(1, 4):
                y_sens.append(x_sens + RK4_A[j] * h * slopes[-1])
                slopes.append(stage(j, y_sens[-1]))
            x_next = x_sens + h * sum(b * k for b, k in zip(RK4_B, slopes))
            return x_next, (x_next, jnp.stack(y_sens, 1))

        first = jnp.broadcast_to(jnp.eye(nx, m, dtype=y.dtype), (n_int, nx, m))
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
            return jnp.sum(jk[..., :nx] * at[..., None], axis=(0, 1)), at

        _, a_tilde = jax.lax.scan(back, jnp.zeros(nx, z.dtype), (jac_int, a), reverse=True)

        # Within each interval, backward through its steps: the adjoint μ of every stage slope.
        t, y, s, jac_f, y_sens = nodes
        h = self.p.interval_length(self.params) / self.p.substeps

        def back_steps(lam, inputs):  # lam = λ_{i+1}, the adjoint of the step's end state
            jac_i, a_i = inputs
            fy = jac_i[..., :nx]
            mu = [None, None, None, h * RK4_B[3] * lam]
            for j in (2, 1, 0):
                mu[j] = h * RK4_B[j] * lam + RK4_A[j + 1] * h * _small_vecmat(
                    mu[j + 1], fy[:, j + 1]
                )
            lam_i = a_i + lam + sum(_small_vecmat(mu[j], fy[:, j]) for j in range(4))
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
            seeds, recovery = curvature_colouring(self.p.field_curvature, nx + nv)
            # Colour by colour only where that is fewer products than the directions.
            if seeds.shape[1] < (n if project else nx + nv):
                colouring = jnp.asarray(seeds, z.dtype), jnp.asarray(recovery, z.dtype)

        def node_curvature(v_k, sens_k, y, t, s, mu, y_sens):
            tangents = jnp.concatenate([y_sens, inputs])  # ∂(y, v_k)/∂ξ_k
            if project:
                tangents = tangents @ sens_k
            grad = jax.grad(lambda w: mu @ self._field_at(w[nx:], w[:nx], t, s))
            w = jnp.concatenate([y, v_k])
            hvp = jax.vmap(lambda d: jax.jvp(grad, (w,), (d,))[1], in_axes=1, out_axes=1)
            if colouring is None:
                return tangents.T @ hvp(tangents)
            seeds, recovery = colouring
            m = w.shape[0]
            h_w = (recovery @ hvp(seeds).reshape(-1)).reshape(m, m)  # ∇²_w(μ·f)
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


class _Ensemble:
    """Exact derivatives of an `EnsembleProblem` from its members' `_Shooting` derivatives.

    With y_i(z_m) the members' outputs, z_m = P z and fch = b(z) + A y: the Jacobian is
    ∂b/∂z + Σ_i A_i (∂y_i/∂z_m) P, and for Lagrangian weights w the Hessian is
    ∇²(w·b) + Pᵀ [Σ_i ∇²(a_i · y_i)] P with a = Aᵀw, each member's term the
    shooting Hessian of one trajectory (`_Shooting.hessian`)."""

    def __init__(self, problem: EnsembleProblem, params, z0):
        self.p, self.params = problem, params
        self.member_params = problem.members(params)
        self.zm0 = problem.member_decision(z0, params)
        # member_decision is linear: its Jacobian P (n_m, n) is a constant.
        self.pz = jax.jacfwd(lambda z: problem.member_decision(z, params))(z0)

    def _member(self, member_params):
        return _Shooting(self.p.member, member_params, self.zm0)

    def _zm(self, z):
        return self.p.member_decision(z, self.params)

    def _combine(self, z, y):
        f, c, h = self.p.combine(z, y, self.params)
        return jnp.concatenate([f[None], c, h])

    def values(self, z):
        zm = self._zm(z)
        y, rollouts = jax.vmap(lambda mp: self._member(mp).values(zm))(self.member_params)
        return self._combine(z, y), rollouts

    @staticmethod
    def states(rollouts):
        """Every member's states, (S, N, S+1, n_x)."""
        return rollouts[0]

    def derivatives(self, z, rollouts):
        zm = self._zm(z)
        if rollouts is None:
            rollouts = jax.vmap(lambda mp: self.p.member.rollout(zm, mp, slopes=True))(
                self.member_params
            )

        def one(mp, rollout):
            values, jac, _, cache = self._member(mp).derivatives(zm, rollout)
            return values, jac, cache

        y, jac_y, caches = jax.vmap(one)(self.member_params, rollouts)  # jac_y (S, m_y, n_m)
        values, lin = jax.linearize(self._combine, z, y)
        n = z.shape[0]
        y_z = jnp.einsum("sma,an->nsm", jac_y, self.pz)
        jac = jax.vmap(lin)(jnp.eye(n, dtype=z.dtype), y_z).T
        return values, jac, (), (y, caches)

    def hessian(self, z, weights, cache):
        y, caches = cache
        _, combine_vjp = jax.vjp(lambda y: self._combine(z, y), y)
        (a,) = combine_vjp(weights)  # each member's share of the multipliers, (S, m_y)
        h_b = jax.hessian(lambda z: weights @ self._combine(z, y))(z)
        zm = self._zm(z)
        h_members = jax.vmap(lambda mp, a_i, c: self._member(mp).hessian(zm, a_i, c))(
            self.member_params, a, caches
        )
        return h_b + self.pz.T @ jnp.sum(h_members, axis=0) @ self.pz


def curvature_colouring(pairs, m):
    """Seeds and recovery of a symmetric (m, m) matrix H with the nonzero `pairs` from H·D.

    Columns that share a colour are summed into one seed column of D (m, c); entry H[i, j] is
    then read off (H·D)[i, colour(j)] where no other column of j's colour has a nonzero in row
    i, or else, by symmetry, off (H·D)[j, colour(i)]. A greedy colouring, most-connected
    columns first, under exactly that condition (a symmetric "star"-like colouring, as in
    Gebremedhin, Manne & Pothen, SIAM Review 2005).

    **Returns:** `(seeds, recovery)` as numpy arrays: D (m, c) and the 0/1 matrix R (m², m·c)
    with vec(H) = R · vec(H·D), row-major. H is recovered by this product rather than by
    indexing H·D: XLA fuses a gather's operand into it, and so recomputes the field's second
    derivatives (its sines) once per entry read; a dot's operands stay computed once.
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
    c = seeds.shape[1]
    recovery = np.zeros((m * m, m * c))
    for i, j in zip(*np.nonzero(pattern)):
        row, col = source(i, j)
        recovery[i * m + j, row * c + col] = 1.0
    return seeds, recovery


def _at_nodes(fn, per_interval, *nodes):
    """`fn(*per_interval_k, *node)` at every RK4 stage point (N, S, 4, ...) of the intervals;
    `per_interval` is a tuple of arrays with a leading axis N."""
    axes = (None,) * len(per_interval) + (0,) * len(nodes)
    per_step = jax.vmap(jax.vmap(fn, in_axes=axes), in_axes=axes)
    return jax.vmap(per_step)(*per_interval, *nodes)
