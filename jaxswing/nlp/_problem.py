"""The description of a problem the solver exploits: a [`ShootingProblem`][] (a trajectory
that is a chain of knot intervals), an [`EnsembleProblem`][] (several such trajectories that
share the decision vector) and the factored Jacobian of its path rows (`_Rows`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp

from ..models import RK4_A, rk4_steps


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

    Optionally, `unroll` writes an interval's S RK4 steps (4 stages each) as straight-line
    code instead of two nested loops: the same arithmetic, in one kernel instead of 4·S loop
    passes of a few tiny kernels each. The program then holds 4·S copies of the field. Where
    XLA compiles the loops whole anyway (`jaxswing.enable_fast_compile()`) it gains nothing:
    the pendulum ran 1.2× slower with it and compiled 2.5× slower (docs/solver.md).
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
    unroll: bool = False

    def interval(self, x, v_k, k, params, slopes=False):
        """The states (S+1, n_x) of interval k from x under inputs v_k; with `slopes`, also
        its RK4 stage derivatives (`models.rk4_steps`)."""
        dt = self.interval_length(params)
        field = lambda t, y, s: self.vector_field(t, y, v_k, s, params)
        if self.unroll:
            return _rk4_straight(field, x, k * dt, dt, self.substeps, slopes)
        return rk4_steps(field, x, k * dt, dt, self.substeps, slopes)

    def rollout(self, z, params, slopes=False):
        """The states X (N, S+1, n_x) on every interval's grid; with `slopes`, also every RK4
        stage derivative the rollout computed, (N, S, 4, n_x): with the states, they give the
        stage points (`models.rk4_stage_points`) where the derivatives take the field's
        Jacobians (returning the points themselves made a pendulum rollout half as slow
        again; the slopes cost it 2-5 %)."""
        v = self.interval_inputs(z, params)

        def step(x, inputs):
            k, vk = inputs
            out = self.interval(x, vk, k, params, slopes)
            return (out[0] if slopes else out)[-1], out

        _, out = jax.lax.scan(step, self.initial_state(params), (jnp.arange(v.shape[0]), v))
        return out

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


@dataclasses.dataclass(frozen=True)
class EnsembleProblem:
    """A problem over S trajectories that share one decision vector: S members, each the same
    [`ShootingProblem`][] with its own parameters, and their outputs combined.

    With z_m = `member_decision(z, params)` (**linear** in z; e.g. the entries of z the
    trajectories depend on), y_i = (f_i, c_i, h_i) of member i's problem at z_m under
    `members(params)[i]` (a pytree with a leading axis S), stacked as y (S, 1 + m_eq + m_in),
    the problem is `(f, c, h) = combine(z, y, params)`, which must be **affine in y with
    coefficients that do not depend on z**: combine(z, y) = b(z) + A·y (a mean of the members'
    objectives, a mean of their end angles, one row per member u_i − y_i[0]). That is what makes
    the Hessian of the Lagrangian a sum of the members' own Hessians, each weighted by its share
    of the multipliers (Aᵀ weights), plus b's: the solver takes the members' derivatives with
    the shooting machinery of one trajectory, `vmap`ped over the members, instead of a
    black-box Hessian through S rollouts. The members may not have path constraints. Calling the
    instance, `problem(z, params)`, is the black box (test a `combine` against it).

    A sample-average problem (the mean of a cost over a fixed set of subjects) is the example:
    each subject a member, its trajectory its own shooting chain, the profile shared.
    """

    member: ShootingProblem
    members: Callable
    member_decision: Callable
    combine: Callable

    def __post_init__(self):
        if not isinstance(self.member, ShootingProblem):
            raise TypeError("EnsembleProblem.member must be a ShootingProblem")
        if self.member.path_constraints is not None:
            raise ValueError("EnsembleProblem: members with path constraints are not supported")

    def member_outputs(self, z, params):
        """y (S, 1 + m_eq + m_in): every member's (f, c, h) at z."""
        zm = self.member_decision(z, params)

        def one(member_params):
            f, c, h = self.member(zm, member_params)
            return jnp.concatenate([f[None], c, h])

        return jax.vmap(one)(self.members(params))

    def __call__(self, z, params):
        return self.combine(z, self.member_outputs(z, params), params)


def _at_grid_points(fn, states, v):
    """`fn(x, v_k, k, i)` at every grid state X[k][i], (N, S+1, ...)."""
    n, s1 = states.shape[:2]
    per_interval = jax.vmap(fn, in_axes=(0, None, None, 0))
    return jax.vmap(per_interval, in_axes=(0, 0, 0, None))(states, v, jnp.arange(n), jnp.arange(s1))


def _rk4_straight(field, x, t0, dt, substeps, slopes=False):
    """`models.rk4_steps` with its step and stage loops unrolled: the same operations in the
    same order (stage j at t + a_j·h, x + a_j·h·k_{j−1}, s + a_j/S), so the same states."""
    h = dt / substeps
    ds = 1.0 / substeps
    states, steps = [x], []
    for i in range(substeps):
        t, s = t0 + i * h, i / substeps
        k_prev, ks = jnp.zeros_like(x), []
        for a in RK4_A:
            k_prev = field(t + a * h, x + a * h * k_prev, s + a * ds)
            ks.append(k_prev)
        x = x + (dt / substeps) / 6 * (ks[0] + 2 * ks[1] + 2 * ks[2] + ks[3])
        states.append(x)
        steps.append(jnp.stack(ks))
    return (jnp.stack(states), jnp.stack(steps)) if slopes else jnp.stack(states)
