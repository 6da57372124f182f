"""Eq. 3: discrete motor-torque optimisation on the muscle-driven leg (DISMM), batched.

    min over τ_m (N knots)   w·∫τ_b² dt + (1 − w)·τ_mᵀτ_m/Δt

exactly as the paper writes it, in SI units (N²m²s and N²m²/s). For equal torques the motor
term is (N/T)² ≈ 1000 times the biological one, so the informative weights lie close to 1:
the default grid is w ∈ {0.9, 0.99, 0.995, 0.999, 0.9995, 0.9999}. The default weight used
downstream is `DEFAULT_W` = 0.995: there the optimal motor torques peak at 3–6 N·m, the scale
of the pendulum optima and well inside the motor's range, and the reductions in RMS τ_b are
of the paper's order (Table 1); above it the optimiser trades ever more motor effort for
biological torque (see the trade-off figure). The solver minimises the same function divided by the unassisted
∫τ_b² dt of the same leg (a positive constant per problem: the optimum and the meaning of w
are unchanged).

The motor torque acts only while the leg moves forward, as on the hardware (torque only in
FORWARD): the applied torque is τ_m·g(ω) with the forward gate of `jaxswing.profiles`.
Positive work τ·ω ≥ 0 is then τ_m ≥ 0 (a bound), since the gate is 0 whenever ω ≤ 0.

The swing must remain a swing: θ(T) ≥ θT − `SWING_MARGIN_DEG` is a constraint of every
problem, and every solution carries its timing and end state.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from .. import nlp, runtime
from .._float64 import require_float64
from .._pytree import pytree_dataclass, stack_trees
from ..models import (
    DEFAULT_SUBSTEPS,
    FIELD_CURVATURE,
    N_KNOTS,
    OMEGA,
    STATE_NAMES,
    MuscleLeg,
    bio_torque,
    bio_torque_of,
    forward_gate,
    initial_state,
    leg_vector_field,
    muscle_leg,
    rollout,
    swing_report,
    trajectory_on_grid,
)

WEIGHTS = (0.9, 0.99, 0.995, 0.999, 0.9995, 0.9999)
DEFAULT_W = 0.995
SWING_MARGIN_DEG = 1.0


def assisted_vector_field(t, state, motor_torque_nm, model: MuscleLeg):
    """The muscle leg with the motor torque applied on the forward swing only."""
    return leg_vector_field(t, state, motor_torque_nm * forward_gate(state[OMEGA]), model)


EQ3_WEIGHTINGS = ("literal", "consistent")


def effort_ratio(w, freq_factor, leg=None, n_knots: int = N_KNOTS):
    """Effective weight of motor effort against ∫τ_b² dt in eq. 3 as printed [1/s²].

    (1 − w)·τ_mᵀτ_m/Δt = (1 − w)/Δt² · ∫τ_m² dt for a zero-order hold, so relative to w·∫τ_b² dt
    the motor effort ∫τ_m² dt weighs (1 − w)/(w·Δt²), Δt = T/N: it grows with frequency
    squared at a fixed w.
    """
    from ..models import LegParams, swing_time

    dt = swing_time(freq_factor, LegParams() if leg is None else leg) / n_knots
    return (1.0 - w) / (w * dt**2)


def consistent_weight(freq_factor, w_ref: float = DEFAULT_W, k_ref: float = 1.0, leg=None):
    """The w at `freq_factor` whose [`effort_ratio`][] equals w_ref's at `k_ref` (100 % NF).

    `consistent` eq. 3 weighting: the same effort weight at every frequency, instead of the
    printed τ_mᵀτ_m/Δt whose weight grows with k² (`literal`).
    """
    target = effort_ratio(w_ref, k_ref, leg)
    ratio_over_w = effort_ratio(0.5, freq_factor, leg)  # (1 − w)/w = 1 at w = 0.5
    c = target / ratio_over_w  # (1 − w)/w that gives the target at freq_factor
    return 1.0 / (1.0 + c)


# Jitted: called eagerly (figures, fits), an un-jitted scan compiles anew at every call.
@functools.partial(jax.jit, static_argnames="substeps")
def assisted_swing(model: MuscleLeg, motor_torque_knots, substeps: int = DEFAULT_SUBSTEPS):
    """One swing from rest at θ0 under ZOH knot motor torques (gated by the forward gate)."""
    T = model.controller.swing_time_s
    return rollout(
        assisted_vector_field, initial_state(model), motor_torque_knots, T, model, substeps
    )


@functools.partial(jax.jit, static_argnames="substeps")
def eq3_terms(model: MuscleLeg, motor_torque_knots, substeps: int = DEFAULT_SUBSTEPS):
    """(∫τ_b² dt [N²m²s], τ_mᵀτ_m/Δt [N²m²/s]) of one assisted swing."""
    traj = assisted_swing(model, motor_torque_knots, substeps)
    tau_b = bio_torque_of(traj, model)
    dt = model.controller.swing_time_s / motor_torque_knots.shape[0]
    return traj.integral(tau_b**2), motor_torque_knots @ motor_torque_knots / dt


def eq3_cost(model: MuscleLeg, w, motor_torque_knots, substeps: int = DEFAULT_SUBSTEPS):
    """Eq. 3 as written: w·∫τ_b² dt + (1 − w)·τ_mᵀτ_m/Δt."""
    bio, motor = eq3_terms(model, motor_torque_knots, substeps)
    return w * bio + (1.0 - w) * motor


@pytree_dataclass
class Eq3Problem:
    """One eq. 3 problem: a calibrated leg, a weight, a work mode and the cost scale."""

    model: MuscleLeg
    w: float
    positive_work: float
    scale: float  # unassisted ∫τ_b² dt


def _problem(z, p: Eq3Problem, substeps):
    return _outputs(z, assisted_swing(p.model, z, substeps), p)


def _outputs(z, traj, p: Eq3Problem):
    tau_b = bio_torque_of(traj, p.model)
    objective = (p.w * traj.integral(tau_b**2) + _motor_term(z, p)) / p.scale
    theta_end = traj.final_state[0]
    swing = theta_end - (p.model.controller.thetaT_rad - math.radians(SWING_MARGIN_DEG))
    inequality = jnp.concatenate([jnp.where(p.positive_work > 0.5, z, 1.0), swing[None]])
    return objective, jnp.zeros(0), inequality


def _motor_term(z, p: Eq3Problem):
    dt = p.model.controller.swing_time_s / z.shape[0]
    return (1 - p.w) * (z @ z) / dt


def shooting_problem(
    substeps: int = DEFAULT_SUBSTEPS, n_knots: int = N_KNOTS
) -> nlp.ShootingProblem:
    """`_problem` with its knot intervals exposed (`nlp.ShootingProblem`): the same function,
    with ∫τ_b² dt split interval by interval for the solver's structured Hessian."""

    def outputs(z, states, p):
        return _outputs(z, trajectory_on_grid(states, z, p.model.controller.swing_time_s), p)

    def stage_objective(states, v, k, p):
        h = p.model.controller.swing_time_s / (n_knots * substeps)
        tau_b = bio_torque(states, p.model)
        return p.w * jnp.sum(0.5 * h * (tau_b[1:] ** 2 + tau_b[:-1] ** 2)) / p.scale

    return nlp.ShootingProblem(
        vector_field=lambda t, x, v, s, p: assisted_vector_field(t, x, v[0], p.model),
        interval_length=lambda p: p.model.controller.swing_time_s / n_knots,
        substeps=substeps,
        initial_state=lambda p: initial_state(p.model),
        interval_inputs=lambda z, p: z[:, None],
        outputs=outputs,
        affine_constraints=True,
        knot_objective=lambda z, p: _motor_term(z, p) / p.scale,
        stage_objective=stage_objective,
        # w = (state, τ): the gate τ·gate(ω) adds the pair (ω, τ); (ω, ω) is the leg's already
        field_curvature=(*FIELD_CURVATURE, (OMEGA, len(STATE_NAMES))),
    )


# 24 problems per device per compiled call, solved by `nlp.solve_batch` each for its own
# iterations (eq. 3 takes 7-17 across weights and work modes). Every batch size runs the same
# compiled program; the padding is not solved.
@runtime.block_program(rows_per_device=24, padding_mask=True)
def batch_solver(
    substeps: int = DEFAULT_SUBSTEPS, n_knots: int = N_KNOTS, options=nlp.SolverOptions()
):
    """The eq. 3 solver's block program: a jitted function of a block `(problems, queued)`,
    `Eq3Problem`s (leading axis) and which of them to solve (`nlp.solve_batch`)."""
    problem = shooting_problem(substeps, n_knots)

    def solver(block):
        p, queued = block
        # strictly inside τ ≥ 0, small enough to keep the swing
        z0 = jnp.full((queued.shape[0], n_knots), 0.5)
        return nlp.solve_batch(problem, z0, p, options, queued=queued)

    return jax.jit(solver)


def precompile(substeps: int = DEFAULT_SUBSTEPS, options=nlp.SolverOptions()):
    """Start compiling `solve_eq3`'s solver in the background (`runtime.precompile`)."""
    example = Eq3Problem(model=stack([muscle_leg()]), w=0.9, positive_work=0.0, scale=1.0)
    example = jax.tree.map(lambda x: np.atleast_1d(np.asarray(x, float)), example)
    return runtime.precompile(batch_solver(substeps, N_KNOTS, options), example)


def unassisted_scale(models: MuscleLeg, substeps: int = DEFAULT_SUBSTEPS) -> np.ndarray:
    """∫τ_b² dt of each unassisted swing of a batch of models (leading axis): eq. 3's scale.

    Like the reports, it runs in the solver's blocks: a smoke run's batches share the default
    run's program, and a later run reads it back."""
    return runtime.run_blocks(_unassisted_scale(substeps, N_KNOTS), models)


@runtime.block_program(rows_per_device=24)
def _unassisted_scale(substeps, n_knots):
    return jax.jit(jax.vmap(lambda m: eq3_terms(m, jnp.zeros(n_knots), substeps)[0]))


@runtime.block_program(rows_per_device=24)
def _diagnostics(substeps):
    """Every solution's report, over a batch of (model, knot torques)."""

    def one(model, u):
        traj = assisted_swing(model, u, substeps)
        tau_b = bio_torque_of(traj, model)
        T = model.controller.swing_time_s
        dt = T / u.shape[0]
        unassisted = swing_report(model, jnp.zeros_like(u), substeps=substeps)
        assisted = _report_with_gate(model, u, substeps)
        return {
            "time_s": traj.t[:, 0],
            "angle_rad": traj.state[:, 0, 0],
            "rms_bio_torque_nm": jnp.sqrt(traj.integral(tau_b**2) / T),
            "rms_bio_torque_unassisted_nm": unassisted.rms_bio_torque_nm,
            "bio_integral": traj.integral(tau_b**2),
            "motor_effort": u @ u / dt,
            "timing_error_s": assisted.timing_error_s,
            "theta_end_deg": jnp.degrees(traj.final_state[0]),
            "omega_end_rad_s": traj.final_state[1],
            "min_power_w": jnp.min(
                traj.torque_nm * forward_gate(traj.state[..., OMEGA]) * traj.state[..., OMEGA]
            ),
        }

    return jax.jit(jax.vmap(lambda solution: one(*solution)))


def _report_with_gate(model, u, substeps):
    """`leg.swing_report` of the assisted swing (the gate is part of the applied torque)."""
    return swing_report(model, u, substeps=substeps, vector_field=assisted_vector_field)


stack = stack_trees  # models or problems of one structure, batched along a leading axis


def solve_eq3(
    models, weights, positive_work, substeps: int = DEFAULT_SUBSTEPS, options=nlp.SolverOptions()
):
    """Solve eq. 3 for lists of (calibrated model, w, positive_work) with one compiled program,
    in [`batch_solver`][]'s blocks.

    **Returns:** a list of dicts (torques, RMS τ_b assisted and unassisted, PR, motor
    effort, timing error, end state, convergence report), in order.
    """
    require_float64("solve_eq3")
    batch_models = stack(models)
    scale = unassisted_scale(batch_models, substeps)
    problems = Eq3Problem(
        model=batch_models,
        w=jnp.asarray(weights, float),
        positive_work=jnp.asarray(positive_work, float),
        scale=scale,
    )
    res = runtime.run_blocks(batch_solver(substeps, N_KNOTS, options), problems)
    diag = runtime.run_blocks(_diagnostics(substeps), (batch_models, res.z))
    out = []
    for i in range(len(models)):
        d = {k: np.asarray(v[i]) for k, v in diag.items()}
        rms, rms0 = float(d["rms_bio_torque_nm"]), float(d["rms_bio_torque_unassisted_nm"])
        out.append(
            {
                "torque_nm": np.asarray(res.z[i]),
                "time_s": d["time_s"],
                "angle_rad": d["angle_rad"],
                "rms_bio_torque_nm": rms,
                "rms_bio_torque_unassisted_nm": rms0,
                "pr": (rms - rms0) / rms0,
                "motor_effort": float(d["motor_effort"]),
                "timing_error_s": float(d["timing_error_s"]),
                "theta_end_deg": float(d["theta_end_deg"]),
                "omega_end_rad_s": float(d["omega_end_rad_s"]),
                "min_power_w": float(d["min_power_w"]),
                "iterations": int(res.iterations[i]),
                "max_violation": float(res.max_violation[i]),
                "converged": bool(res.converged[i]),
            }
        )
    return out
