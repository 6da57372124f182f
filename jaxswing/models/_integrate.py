"""Integration of a leg under a knot torque profile on a grid that lands on the knot times.

Two integrators of the same arithmetic:

- `rollout`: classic RK4 in a `lax.scan`, `substeps` steps per knot interval. This is the
  optimiser's inner loop: it supports reverse-over-forward differentiation (exact Hessians)
  and is about 6× faster under `vmap` than stepping a diffrax solver (docs/models.md,
  "Discretisation").
- `rollout_diffrax`: the same problem through `diffrax.diffeqsolve`, with diffrax's RK4
  tableau on the same grid by default, or any diffrax solver and step-size controller
  (adaptive high-order reference solves in the tests and validation).

The two agree to round-off on the same grid (tests/test_simulate.py).

A vector field has the signature `vector_field(t, state, torque_nm, args) -> dstate`.
Knot torques act by zero-order hold over equal intervals of [0, T] (`"zoh"`), or by linear
interpolation between the knot start times, the last value held over the last interval
(`"linear"`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

INTERPOLATIONS = ("zoh", "linear")


class RK4(diffrax.AbstractERK):
    """The classic fourth-order Runge–Kutta method as a diffrax solver."""

    tableau = diffrax.ButcherTableau(
        c=np.array([0.5, 0.5, 1.0]),
        b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
        b_error=np.zeros(4),
        a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
    )
    interpolation_cls = diffrax.ThirdOrderHermitePolynomialInterpolation.from_k


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """States on the integration grid.

    `state[k, i]` is the state at `t[k, i] = (k + i/S)·Δt`, for knot interval k and
    substep i = 0..S (so `state[k, S] == state[k + 1, 0]`); `torque_nm[k, i]` is the torque
    acting there. Shapes: `t`, `torque_nm` (N, S+1); `state` (N, S+1, n_state).
    """

    t: jax.Array
    state: jax.Array
    torque_nm: jax.Array

    @property
    def final_state(self):
        return self.state[-1, -1]

    def integral(self, values):
        """∫ values dt over the swing by the trapezoid rule on the grid (values: (N, S+1))."""
        dt = self.t[0, 1] - self.t[0, 0]
        return jnp.sum(0.5 * dt * (values[:, 1:] + values[:, :-1]))


jax.tree_util.register_dataclass(
    Trajectory, data_fields=["t", "state", "torque_nm"], meta_fields=[]
)


def _interval_torque(torque_knots, interpolation):
    """(u at interval start, u at interval end) per knot interval."""
    if interpolation == "zoh":
        return torque_knots, torque_knots
    if interpolation == "linear":
        return torque_knots, jnp.concatenate([torque_knots[1:], torque_knots[-1:]])
    raise ValueError(f"interpolation must be one of {INTERPOLATIONS}, got {interpolation!r}")


def rollout(
    vector_field: Callable,
    initial_state,
    torque_knots,
    swing_time_s,
    args,
    substeps: int = 20,
    interpolation: str = "zoh",
) -> Trajectory:
    """Integrate `vector_field` from `initial_state` over one swing with fixed-step RK4.

    **Arguments:**
    - `vector_field`: `f(t, state, torque_nm, args)`.
    - `initial_state`: state at t = 0.
    - `torque_knots`: (N,) knot torques in N·m.
    - `swing_time_s`: swing duration T; knot interval Δt = T/N, step h = Δt/substeps.
    - `args`: passed to the vector field (e.g. `LegParams`).
    - `substeps`: RK4 steps per knot interval.
    - `interpolation`: `"zoh"` or `"linear"`.

    **Returns:** a `Trajectory`.
    """
    n = torque_knots.shape[0]
    dt = swing_time_s / n
    u_start, u_end = _interval_torque(torque_knots, interpolation)

    def interval(state, inputs):
        k, u0, u1 = inputs
        states = rk4_interval(vector_field, state, k * dt, dt, u0, u1, substeps, args)
        return states[-1], states

    _, states = jax.lax.scan(interval, initial_state, (jnp.arange(n), u_start, u_end))
    return trajectory_on_grid(states, torque_knots, swing_time_s, interpolation)


def rk4_interval(vector_field, state, t0, dt, u0, u1, substeps, args):
    """The states (substeps + 1, n_state) of one knot interval [t0, t0 + dt] by classic RK4,
    the torque going linearly from u0 to u1 across it (u0 = u1: zero-order hold)."""

    def field(t, x, s):  # s: fraction of the interval
        return vector_field(t, x, u0 + (u1 - u0) * s, args)

    return rk4_steps(field, state, t0, dt, substeps)


def rk4_steps(field, state, t0, dt, substeps, slopes=False):
    """`substeps` classic RK4 steps over [t0, t0 + dt] of dx/dt = field(t, x, s), s ∈ [0, 1]
    the fraction of the interval: the states (substeps + 1, n_state). The stage points are
    those of [`rk4_stages`][]; with `slopes`, also each step's four stage derivatives
    (substeps, 4, n_state), from which [`rk4_stage_points`][] gives those points."""

    def step(x, i):
        ks = rk4_stages(field, x, t0, dt, substeps, i)
        x_next = x + (dt / substeps) / 6 * (ks[0] + 2 * ks[1] + 2 * ks[2] + ks[3])
        return x_next, (x_next, ks) if slopes else x_next

    _, out = jax.lax.scan(step, state, jnp.arange(substeps))
    xs, ks = out if slopes else (out, None)
    states = jnp.concatenate([state[None], xs], axis=0)
    return (states, ks) if slopes else states


# Classic RK4: stage j is evaluated at x + RK4_A[j]·h·k_{j-1}, time t + RK4_A[j]·h; the step
# is x + h·Σ RK4_B[j]·k_j. (`nlp` differentiates the steps stage by stage with these.)
RK4_A = (0.0, 0.5, 0.5, 1.0)
RK4_B = (1 / 6, 2 / 6, 2 / 6, 1 / 6)


def _stage_point(x, k_prev, a, t0, dt, substeps, i):
    """Stage point (t, y, s) of RK4 step i with coefficient a, after the stage slope k_prev."""
    h = dt / substeps
    return t0 + i * h + a * h, x + a * h * k_prev, i / substeps + a * (1.0 / substeps)


def rk4_stages(field, x, t0, dt, substeps, i):
    """The four stage derivatives k_1..k_4 (4, n_state) of RK4 step i of an interval.

    The stages are a loop (`lax.scan`), so that a program holds one copy of the field per
    rollout, not four: the muscle field is most of a program's size, and of its compile."""

    def stage(k_prev, a):
        k = field(*_stage_point(x, k_prev, a, t0, dt, substeps, i))
        return k, k

    _, ks = jax.lax.scan(stage, jnp.zeros_like(x), jnp.asarray(RK4_A, jnp.result_type(x, float)))
    return ks


def rk4_stage_points(x, ks, t0, dt, substeps, i):
    """The points (t, y, s), shapes (4,), (4, n_state), (4,), at which [`rk4_stages`][]
    evaluated the stage derivatives `ks` of step i from x: the same arithmetic, without the
    field, so the same points."""
    a = jnp.asarray(RK4_A, jnp.result_type(x, float))
    k_prev = jnp.concatenate([jnp.zeros_like(x)[None], ks[:-1]])
    return jax.vmap(lambda a, k: _stage_point(x, k, a, t0, dt, substeps, i))(a, k_prev)


def interval_torques(torque_knots, interpolation: str = "zoh"):
    """The inputs of each knot interval, (N, 1) for `"zoh"` and (N, 2) (start, end) for
    `"linear"`: what `rk4_interval` needs, and linear in the knots."""
    u_start, u_end = _interval_torque(torque_knots, interpolation)
    if interpolation == "zoh":
        return u_start[:, None]
    return jnp.stack([u_start, u_end], axis=1)


def trajectory_on_grid(states, torque_knots, swing_time_s, interpolation: str = "zoh"):
    """The `Trajectory` of states (N, S+1, n_state) computed on `rollout`'s grid."""
    n, s1 = states.shape[:2]
    frac = jnp.arange(s1) / (s1 - 1)
    dt = swing_time_s / n
    u_start, u_end = _interval_torque(torque_knots, interpolation)
    t = jnp.arange(n)[:, None] * dt + frac[None, :] * dt
    torque = u_start[:, None] + (u_end - u_start)[:, None] * frac[None, :]
    return Trajectory(t=t, state=states, torque_nm=torque)


def rollout_diffrax(
    vector_field: Callable,
    initial_state,
    torque_knots,
    swing_time_s,
    args,
    substeps: int = 20,
    interpolation: str = "zoh",
    solver: diffrax.AbstractSolver | None = None,
    stepsize_controller: diffrax.AbstractStepSizeController | None = None,
    max_steps: int = 4096,
) -> Trajectory:
    """`rollout` through `diffrax.diffeqsolve`, one solve per knot interval.

    Integrating interval by interval keeps every step inside one torque segment, so the
    zero-order hold never straddles a knot. With the defaults (diffrax `RK4`, `substeps`
    constant steps) it reproduces `rollout`; pass an adaptive solver and a
    `diffrax.PIDController` for a reference solve (states are still saved on the grid).
    """
    n = torque_knots.shape[0]
    dt = swing_time_s / n
    u_start, u_end = _interval_torque(torque_knots, interpolation)
    solver = RK4() if solver is None else solver
    frac = jnp.arange(substeps + 1) / substeps

    def field(t, x, seg):
        t0, u0, u1 = seg
        return vector_field(t, x, u0 + (u1 - u0) * (t - t0) / dt, args)

    def interval(state, inputs):
        k, u0, u1 = inputs
        t0 = k * dt
        ts = t0 + frac * dt
        controller = stepsize_controller
        dt0 = None
        if controller is None:
            controller = diffrax.StepTo(ts=ts)
        else:
            dt0 = dt / substeps
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(field),
            solver,
            t0,
            ts[-1],
            dt0,
            state,
            args=(t0, u0, u1),
            # Interior save times only, plus t0 and t1: computed end points can miss the
            # solve's interval by a rounding unit under jit, which diffrax rejects.
            saveat=diffrax.SaveAt(t0=True, ts=ts[1:-1], t1=True),
            stepsize_controller=controller,
            max_steps=max_steps,
        )
        return sol.ys[-1], (ts, sol.ys, u0 + (u1 - u0) * frac)

    _, (t, states, torque) = jax.lax.scan(interval, initial_state, (jnp.arange(n), u_start, u_end))
    return Trajectory(t=t, state=states, torque_nm=torque)
