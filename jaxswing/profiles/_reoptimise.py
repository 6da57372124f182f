"""Angle-based profile families on the muscle leg: simulation and eq. 3 re-optimisation.

A family profile τ(θ) acts on the forward swing only: the applied torque is
τ(θ)·g(ω) with the forward gate g of `jaxswing.profiles` (exactly 0 for ω ≤ 0), the same
function the bridge plays in FORWARD. Eq. 3's motor term for a continuous profile is
∫τ² dt / Δt², which equals τ_mᵀτ_m/Δt for a zero-order-hold profile on N knots of Δt = T/N,
so families and discrete optima are scored on the same scale.

All three families share one compiled problem: the decision vector holds the parameters
themselves (torques in N·m, then locations in degrees), padded to the largest family (DISMM,
6 free parameters); a one-hot family selector picks the torque, and unused entries are pinned
to 0 by a z² term. The bounds are inequality constraints of the interior-point method:
|τ| ≤ the motor limit (0 ≤ τ for PW twins), locations inside the swing, in order and at least
`BOUNDS.min_gap_deg` apart. (An earlier version optimised in sigmoid/softmax coordinates; there
a torque at its bound sits on a flat tail and Newton stalls.)
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from .. import nlp, runtime
from .._float64 import require_float64
from .._pytree import pytree_dataclass
from ..models import (
    DEFAULT_SUBSTEPS,
    N_KNOTS,
    OMEGA,
    THETA,
    MuscleLeg,
    bio_torque,
    bio_torque_of,
    forward_gate,
    initial_state,
    leg_vector_field,
    muscle_leg,
    rollout,
    trajectory_on_grid,
)
from ._families import (
    FAMILIES,
    LOCATION_NAMES,
    TORQUE_NAMES,
    FamilyBounds,
    family_torque_rad,
    n_free,
    params_to_dict,
)

N_PAD = max(n_free(f) for f in FAMILIES)
BOUNDS = FamilyBounds()


def _params(z):
    """Full parameter vectors of all families from one padded z (only the selected one acts)."""
    out = []
    for f in FAMILIES:
        vec = z[: n_free(f)]
        if f == "pkk":
            vec = jnp.concatenate([vec, jnp.full(1, BOUNDS.pkk_width_deg)])
        out.append(vec)
    return out


def _bound_rows(family, z, positive_work):
    """Inequality rows (≥ 0) of one family's bounds, in a fixed layout: 8 torque + 3 gap rows."""
    n_t, n_l = len(TORQUE_NAMES[family]), len(LOCATION_NAMES[family])
    m, gap = BOUNDS.max_torque_nm, BOUNDS.min_gap_deg
    start, end = BOUNDS.swing_deg
    tau = z[:n_t]
    lower = jnp.where(positive_work > 0.5, tau, tau + m)
    torque_rows = jnp.concatenate([m - tau, lower, jnp.ones(2 * (4 - n_t))])
    anchors = jnp.concatenate([jnp.array([start]), z[n_t : n_t + n_l], jnp.array([end])])
    gap_rows = jnp.diff(anchors) - gap
    return jnp.concatenate([torque_rows, gap_rows, jnp.ones(3 - gap_rows.shape[0])])


# The solve rounds the piecewise-linear kinks over this angle (families._piecewise_linear_smoothed):
# with exact kinks the discretised cost's curvature jumps whenever a kink crosses one of the
# 3200 RK4 stage points, and Newton stalls at a dual infeasibility of ~1e-5. The exported
# profile is the exact one; its cost is re-evaluated exactly after the solve.
SMOOTHING_DEG = 0.5


def _applied_torque(family_onehot, params, theta, omega, smoothing_deg=0.0):
    tau = sum(
        family_onehot[i] * family_torque_rad(f, params[i], theta, smoothing_deg=smoothing_deg)
        for i, f in enumerate(FAMILIES)
    )
    return tau * forward_gate(omega)


def _field(t, state, _unused, args, smoothing_deg=0.0):
    model, onehot, params = args
    tau = _applied_torque(onehot, params, state[THETA], state[OMEGA], smoothing_deg)
    return leg_vector_field(t, state, tau, model)


def family_swing(
    model: MuscleLeg,
    family_onehot,
    params,
    substeps: int = DEFAULT_SUBSTEPS,
    smoothing_deg: float = 0.0,
):
    """One swing with a family profile: its `Trajectory`.

    `params` is a list of full parameter vectors, one per family in `FAMILIES` order (only
    the one selected by `family_onehot` acts). `smoothing_deg` > 0 rounds the kinks of the
    piecewise-linear families (for optimisation only).
    """
    T = model.controller.swing_time_s
    args = (model, family_onehot, params)
    field = functools.partial(_field, smoothing_deg=smoothing_deg)
    return rollout(field, initial_state(model), jnp.zeros(N_KNOTS), T, args, substeps)


def family_terms(
    model, family_onehot, params, substeps: int = DEFAULT_SUBSTEPS, smoothing_deg: float = 0.0
):
    """(∫τ_b² dt, ∫τ² dt/Δt², RMS τ_b, θ(T)) of a swing with a family profile."""
    traj = family_swing(model, family_onehot, params, substeps, smoothing_deg)
    return _terms_of(traj, model, family_onehot, params, smoothing_deg)


def _terms_of(traj, model, family_onehot, params, smoothing_deg):
    """`family_terms` of a computed swing (the shooting problem has its states already)."""
    torque = _applied_torque(
        family_onehot, params, traj.state[..., THETA], traj.state[..., OMEGA], smoothing_deg
    )
    T = model.controller.swing_time_s
    dt = T / N_KNOTS
    bio = traj.integral(bio_torque_of(traj, model) ** 2)
    return bio, traj.integral(torque**2) / dt**2, jnp.sqrt(bio / T), traj.final_state[THETA]


@pytree_dataclass
class FamilyProblem:
    """Eq. 3 over a family's parameters on one calibrated leg."""

    model: MuscleLeg
    family_onehot: jax.Array
    w: float
    positive_work: float
    scale: float
    z0: jax.Array


def _problem(z, p: FamilyProblem, substeps):
    traj = family_swing(p.model, p.family_onehot, _params(z), substeps, SMOOTHING_DEG)
    return _outputs(z, traj, p)


def _unused(z, p: FamilyProblem):
    """The padding entries of z, pinned to 0 by a z² term."""
    n_used = jnp.sum(p.family_onehot * jnp.array([n_free(f) for f in FAMILIES]))
    return jnp.where(jnp.arange(N_PAD) < n_used, 0.0, z)


def _outputs(z, traj, p: FamilyProblem):
    from ..problems import SWING_MARGIN_DEG

    bio, motor, _, theta_end = _terms_of(traj, p.model, p.family_onehot, _params(z), SMOOTHING_DEG)
    objective = (p.w * bio + (1 - p.w) * motor) / p.scale + jnp.sum(_unused(z, p) ** 2)
    swing = theta_end - (p.model.controller.thetaT_rad - math.radians(SWING_MARGIN_DEG))
    bounds = sum(
        p.family_onehot[i] * _bound_rows(f, z, p.positive_work) for i, f in enumerate(FAMILIES)
    )
    return objective, jnp.zeros(0), jnp.concatenate([swing[None], bounds])


def shooting_problem(substeps: int = DEFAULT_SUBSTEPS) -> nlp.ShootingProblem:
    """`_problem` with its knot intervals exposed (`nlp.ShootingProblem`; every interval
    takes the whole parameter vector as its input), the cost split interval by interval."""

    def vector_field(t, x, v, s, p):
        args = (p.model, p.family_onehot, _params(v))
        return _field(t, x, 0.0, args, smoothing_deg=SMOOTHING_DEG)

    def outputs(z, states, p):
        traj = trajectory_on_grid(states, jnp.zeros(N_KNOTS), p.model.controller.swing_time_s)
        return _outputs(z, traj, p)

    def stage_objective(states, v, k, p):
        T = p.model.controller.swing_time_s
        h, dt = T / (N_KNOTS * substeps), T / N_KNOTS
        tau_b = bio_torque(states, p.model)
        tau = _applied_torque(
            p.family_onehot, _params(v), states[:, THETA], states[:, OMEGA], SMOOTHING_DEG
        )

        def integral(y):
            return jnp.sum(0.5 * h * (y[1:] + y[:-1]))

        return (p.w * integral(tau_b**2) + (1 - p.w) * integral(tau**2) / dt**2) / p.scale

    return nlp.ShootingProblem(
        vector_field=vector_field,
        interval_length=lambda p: p.model.controller.swing_time_s / N_KNOTS,
        substeps=substeps,
        initial_state=lambda p: initial_state(p.model),
        interval_inputs=lambda z, p: jnp.broadcast_to(z, (N_KNOTS, z.shape[0])),
        outputs=outputs,
        affine_constraints=True,
        knot_objective=lambda z, p: jnp.sum(_unused(z, p) ** 2),
        stage_objective=stage_objective,
    )


# A bound on the stage's time; a problem that has not met the tolerances by then is reported
# as not converged.
REOPT_OPTIONS = nlp.SolverOptions(max_iterations=80)


# 12 problems per device per compiled call, solved by `nlp.solve_batch` each for its own
# iterations (7-20 across families). The padding is not solved.
@runtime.block_program(rows_per_device=12, padding_mask=True)
def batch_solver(substeps: int = DEFAULT_SUBSTEPS, options=REOPT_OPTIONS):
    """The re-optimisation's block program: a jitted function of a block `(problems,
    queued)` of `FamilyProblem`s."""
    problem = shooting_problem(substeps)

    def solver(block):
        p, queued = block
        return nlp.solve_batch(problem, p.z0, p, options, queued=queued)

    return jax.jit(solver)


def precompile(substeps: int = DEFAULT_SUBSTEPS):
    """Start compiling `reoptimise`'s solver in the background (`runtime.precompile`)."""
    from ..problems import stack

    example = FamilyProblem(
        model=stack([muscle_leg()]),
        family_onehot=np.asarray(onehot("rms"))[None],
        w=np.ones(1),
        positive_work=np.zeros(1),
        scale=np.ones(1),
        z0=np.zeros((1, N_PAD)),
    )
    return runtime.precompile(batch_solver(substeps), example)


# Torques start at least this far inside their bounds (IPOPT's bound_push). A start on a bound
# (a positive-work fit's torques clipped at 0) is degenerate for the barrier: which local optimum
# the solve then reaches turns on round-off (RMS-PW at 0.8 NF: eq. 3 cost 0.951 or, pushed,
# 0.887, from either of two fits 2e-9 apart).
BOUND_PUSH_NM = 0.01


def padded_start(family, params_vec, positive_work=False):
    """Start point (padded to `N_PAD`): the free parameters of a fitted vector, the torques
    pushed `BOUND_PUSH_NM` inside their bounds."""
    z = np.asarray(params_vec, dtype=float)[: n_free(family)].copy()
    n_t, m = len(TORQUE_NAMES[family]), BOUNDS.max_torque_nm
    lower = 0.0 if positive_work else -m
    z[:n_t] = np.clip(z[:n_t], lower + BOUND_PUSH_NM, m - BOUND_PUSH_NM)
    return np.concatenate([z, np.zeros(N_PAD - z.shape[0])])


def onehot(family):
    return np.eye(len(FAMILIES))[FAMILIES.index(family)]


def reoptimise(models, families, start_params, positive_work, w, scales, substeps=DEFAULT_SUBSTEPS):
    """Re-optimise fitted family profiles on the muscle leg with eq. 3, with one compiled
    program, in [`batch_solver`][]'s blocks.

    **Arguments:**
    - `models`: one calibrated `MuscleLeg` per problem.
    - `families`, `start_params`, `positive_work`: the family, its fitted parameter vector
      and the work mode of each problem.
    - `w`: the eq. 3 weight (one, or one per problem); `scales`: the unassisted ∫τ_b² dt of each model.

    **Returns:** a list of dicts: `params` (JSON names), `params_vec`, `converged`,
    `iterations`, `dual_infeasibility`, `eq3_cost` (the exact profile's) and
    `eq3_cost_smoothed` (the solved, rounded one's), `rms_bio_torque_nm`, `motor_effort`,
    `theta_end_deg`.
    """
    require_float64("reoptimise")
    from ..problems import stack

    problems = FamilyProblem(
        model=stack(models),
        family_onehot=jnp.asarray(np.stack([onehot(f) for f in families])),
        w=jnp.broadcast_to(jnp.asarray(w, dtype=float), (len(models),)),
        positive_work=jnp.asarray(positive_work, float),
        scale=jnp.asarray(scales, float),
        z0=jnp.asarray(
            np.stack(
                [padded_start(f, p, pw) for f, p, pw in zip(families, start_params, positive_work)]
            )
        ),
    )
    res = jax.device_get(runtime.run_blocks(batch_solver(substeps), problems))
    out = []
    for i, family in enumerate(families):
        vec = np.asarray(_params(jnp.asarray(res.z[i]))[FAMILIES.index(family)])
        bio, motor, rms, theta_end = jax.device_get(
            _terms_jit(substeps)(models[i], jnp.asarray(onehot(family)), _all_params(family, vec))
        )
        wi = float(np.broadcast_to(np.asarray(w, float), (len(models),))[i])
        exact = (wi * bio + (1 - wi) * motor) / float(scales[i])
        out.append(
            {
                "params": params_to_dict(family, vec),
                "params_vec": vec,
                "converged": bool(res.converged[i]),
                "iterations": int(res.iterations[i]),
                "dual_infeasibility": float(res.dual_infeasibility[i]),
                # Eq. 3 (÷ unassisted ∫τ_b² dt) of the exact profile, and of the rounded one
                # the solver minimised.
                "eq3_cost": float(exact),
                "eq3_cost_smoothed": float(res.objective[i]),
                "rms_bio_torque_nm": float(rms),
                "motor_effort": float(motor),
                "theta_end_deg": math.degrees(float(theta_end)),
            }
        )
    return out


def _all_params(family, vec):
    """The list-of-families parameter layout with `vec` in `family`'s place (zeros elsewhere)."""
    sizes = {f: n_free(f) + (1 if f == "pkk" else 0) for f in FAMILIES}
    return [jnp.asarray(vec) if f == family else jnp.zeros(sizes[f]) for f in FAMILIES]


@functools.cache
def _terms_jit(substeps):
    return jax.jit(functools.partial(family_terms, substeps=substeps))
