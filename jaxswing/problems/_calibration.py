"""Calibration of the PID "neural" controller: gains per frequency so that the unassisted swing
reaches the forward bumper at T with near-zero velocity (docs/models.md, "PID calibration")."""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from .. import runtime
from .._float64 import require_float64
from ..models import (
    DEFAULT_SUBSTEPS,
    N_KNOTS,
    OMEGA,
    THETA,
    MuscleLeg,
    SwingReport,
    controller_output,
    muscle_leg,
    simulate_swing,
    stimulation,
    swing_report,
    swing_time,
    with_gains,
)

CALIBRATION_SCALES = {
    "theta_rad": math.radians(0.1),
    "omega_rad_s": 0.02,
    "tracking_rad": math.radians(20.0),
    "stimulation": 0.5,
    "log_gain": 3.0,
}
"""Scales of the calibration residuals (each residual is a quantity divided by its scale).

`theta_rad`, `omega_rad_s`: end-state misfit θ(T) − θT and ω(T) (the arrival requirement,
effectively hard); they also scale the two early-arrival penalties, the mean overshoot past θT
and the mean backward velocity before T. `tracking_rad`: RMS
tracking error (reference mode only; weak). `stimulation`: RMS stimulation above
pre-stimulation (effort; weak). `log_gain`: distance of log gains from `GAIN_PRIOR` (a weak
tie-breaker: the terminal conditions fix two of the three gains).
"""

GAIN_PRIOR = (1.0, 0.3, 0.1)
"""(kp [1/rad], ki [1/(rad·s)], kd [s/rad]) that the calibration is weakly pulled towards."""

GAIN_START = {"tracking": (1.0, 0.3, 0.05), "setpoint": (0.5, 0.3, 0.1)}
"""Start gains of the calibration per controller form (log-blended by `reference_tracking`).

Chosen by a multi-start study (24 starts, kp 0.5–5 × ki 0.3–1 × kd 0.05–0.3, 25 iterations,
per frequency and form): from these every frequency reaches the lowest cost of all 24 starts,
while 5–21 of the other starts stop short of it. The calibration is start-sensitive: an early
version started the tracking form at kd = 0.3 and ended in a high-gain basin (kp ≈ 50) whose
stimulation chattered from knot to knot.
"""

FEASIBILITY = {"theta_deg": 1.0, "omega_rad_s": 0.1, "timing_frac": 0.03}
"""What "meets the timing" means: |θ(T) − θT| < 1°, |ω(T)| < 0.1 rad/s, |arrival − T| < 3 % T."""


def _calibration_residuals(log_gains, model, substeps):
    w = CALIBRATION_SCALES
    m = with_gains(model, *jnp.exp(log_gains))
    c = m.controller
    # Calibrate without the forward bumper (moved out of reach) and penalise passing θT
    # instead: the swing that first touches the bumper at T sits exactly on the bumper's
    # onset, where the cost has a steep one-sided wall that stalls Gauss–Newton. A swing that
    # stays at or below θT never feels the bumper (its force is exactly 0 there), so the
    # calibrated gains behave the same on the real rig model.
    m = dataclasses.replace(m, bumpers=dataclasses.replace(m.bumpers, front_rad=c.thetaT_rad + 1.0))
    T = c.swing_time_s
    tr = simulate_swing(m, jnp.zeros(N_KNOTS), T, substeps)
    x_end = tr.final_state
    theta, omega = tr.state[..., THETA], tr.state[..., OMEGA]
    effort = jnp.sum((stimulation(tr.t, tr.state, c) - c.pre_stimulation) ** 2, axis=-1)
    _, e = controller_output(tr.t, tr.state, c)
    terms = [
        (x_end[THETA] - c.thetaT_rad) / w["theta_rad"],
        x_end[OMEGA] / w["omega_rad_s"],
        # Arrival at T, not before: no passing θT (where the bumper would stop the leg) and no
        # turning back before T. Both vanish on a swing that first reaches θT at T.
        tr.integral(jnp.maximum(theta - c.thetaT_rad, 0.0)) / T / w["theta_rad"],
        tr.integral(jnp.maximum(-omega, 0.0)) / T / w["omega_rad_s"],
        c.reference_tracking * jnp.sqrt(tr.integral(e**2) / T) / w["tracking_rad"],
        jnp.sqrt(tr.integral(effort) / T) / w["stimulation"],
    ]
    prior = (log_gains - jnp.log(jnp.asarray(GAIN_PRIOR))) / w["log_gain"]
    return jnp.concatenate([jnp.stack(terms), prior])


def log_gain_levenberg_marquardt(residuals, start, iterations: int, max_log_step: float = 1.0):
    """Minimise ½‖r(z)‖² over the 3 log PID gains z: Levenberg–Marquardt with the exact Jacobian.

    The Jacobian of the residuals with respect to the 3 log gains is forward-mode AD through
    the rollout (3 tangents: cheaper than reverse mode here). Each iteration evaluates r and
    its Jacobian once, at the trial point, and keeps it only if the cost fell (else it raises
    the damping): one traced rollout in the loop, which keeps the compile short. Fixed
    iteration count (vmap-friendly). The calibration and a trial's adaptation both use it.

    **Arguments:**
    - `residuals`: z ↦ r (a 1-D array of fixed length).
    - `start`: the start log gains (3,).
    - `iterations`: iterations after evaluating the start (static).
    - `max_log_step`: the largest change of any log gain in one step.

    **Returns:** `(log_gains, cost, gradient_max)`.
    """

    def with_aux(z):
        r = residuals(z)
        return r, r

    n_res = jax.eval_shape(residuals, start).shape[0]

    def step(carry, _):
        z, r, jac, damping, trial = carry
        jac_trial, r_trial = jax.jacfwd(with_aux, has_aux=True)(trial)
        better = jnp.sum(r_trial**2) < jnp.sum(r**2)
        z, r, jac = jax.tree.map(
            lambda new, old: jnp.where(better, new, old), (trial, r_trial, jac_trial), (z, r, jac)
        )
        damping = jnp.where(better, damping / 3.0, damping * 4.0)
        hess = jac.T @ jac
        scaled = hess + damping * (jnp.diag(jnp.diag(hess)) + 1e-6 * jnp.eye(3))
        dz = -jnp.linalg.solve(scaled, jac.T @ r)
        dz = dz * jnp.minimum(1.0, max_log_step / jnp.max(jnp.abs(dz)))
        return (z, r, jac, damping, z + dz), None

    # The first iteration evaluates the start point and always keeps it (its "old" cost is ∞).
    init = (start, jnp.full(n_res, jnp.inf), jnp.zeros((n_res, 3)), jnp.asarray(1e-2), start)
    (z, r, jac, _, _), _ = jax.lax.scan(step, init, None, iterations + 1)
    return z, 0.5 * jnp.sum(r**2), jnp.max(jnp.abs(jac.T @ r))


def _levenberg_marquardt(model, substeps, iterations, warm_start=False):
    """The calibration's Levenberg–Marquardt ([`log_gain_levenberg_marquardt`][], at most ×e per
    gain a step) from `GAIN_START`, or with `warm_start` from the model's own gains (a perturbed
    subject near a calibrated nominal one).

    **Returns:** `(log_gains, cost, gradient_max)`.
    """
    w = model.controller.reference_tracking
    start = w * jnp.log(jnp.asarray(GAIN_START["tracking"])) + (1.0 - w) * jnp.log(
        jnp.asarray(GAIN_START["setpoint"])
    )
    if warm_start:
        c = model.controller
        start = jnp.log(jnp.stack([c.kp, c.ki, c.kd]))
    return log_gain_levenberg_marquardt(
        lambda z: _calibration_residuals(z, model, substeps), start, iterations
    )


class CalibrationReport(NamedTuple):
    """Result of [`calibrate`][], one entry per frequency (arrays, leading axis = frequency)."""

    freq_factor: jax.Array
    swing_time_s: jax.Array
    kp: jax.Array
    """[1/rad]"""
    ki: jax.Array
    """[1/(rad·s)]"""
    kd: jax.Array
    """[s/rad]"""
    reference_tracking: jax.Array
    """1 = minimum-jerk tracking, 0 = the paper's setpoint."""
    cost: jax.Array
    """½‖r‖² of the calibration residuals at the solution."""
    gradient_max: jax.Array
    """max |∂cost/∂log gain| at the solution (small: converged)."""
    meets_timing: jax.Array
    """All of `FEASIBILITY` hold."""
    swing: SwingReport
    """Timing, end state and RMS τ_b of the unassisted swing with the calibrated gains."""


# Models per device and block at least: the default four frequencies in one block over two
# devices, and a smoke run's two on the same program. A larger batch (a population of
# subjects) runs as one block per device instead (`calibrate`).
@runtime.block_program(rows_per_device=2)
def _batch_calibrator(substeps, iterations, warm_start=False):
    """What [`calibrate`][] maps over its blocks of models."""

    def one(model):
        z, cost, grad = _levenberg_marquardt(model, substeps, iterations, warm_start)
        calibrated = with_gains(model, *jnp.exp(z))
        return calibrated, cost, grad, swing_report(calibrated, substeps=substeps)

    return jax.jit(jax.vmap(one))


def calibrate(
    freq_factor: ArrayLike,
    model: MuscleLeg | None = None,
    *,
    substeps: int = DEFAULT_SUBSTEPS,
    iterations: int = 25,
    warm_start: bool = False,
) -> tuple[MuscleLeg, CalibrationReport]:
    """Calibrate the PID gains so that the unassisted swing reaches the forward bumper at T.

    Per frequency, minimises by Levenberg–Marquardt on log gains (exact forward-mode Jacobian
    through the RK4 rollout) the residuals scaled by `CALIBRATION_SCALES`: the end-state misfit
    θ(T) − θT and ω(T) (effectively hard), two early-arrival penalties (passing θT before T,
    moving backwards before T), and weak RMS-tracking, effort and gain-prior terms that pick
    one member of the one-parameter family of gains meeting the end state. The residuals are
    computed with the forward bumper out of reach (see `_calibration_residuals`); the report
    is of the swing on the full model. All frequencies (and models) are solved in one block
    per device of one compiled, vmapped program (at least two per device, so that the default
    run's four frequencies and a smoke run's two share it); docs/performance.md, "Where a first
    run's time goes", gives its compile time.

    **Arguments:**

    - `freq_factor`: one frequency factor k or a sequence of them (T = 1/(k·NF)).
    - `model`: the [`MuscleLeg`][] to calibrate (default: [`muscle_leg`][]() in reference
      tracking mode); its controller's `swing_time_s` is replaced per frequency, its
      `reference_tracking` selects the controller form (0.0: the paper's setpoint). It may be
      a batch (leaves with one leading axis, e.g. perturbed subjects), broadcast against
      `freq_factor`.
    - `substeps`: RK4 steps per knot (static).
    - `iterations`: Levenberg–Marquardt iterations (static).
    - `warm_start`: start from `model`'s gains instead of `GAIN_START` (static): for subjects
      perturbed from a calibrated model, which need fewer iterations.

    **Returns:** `(calibrated, report)`: the calibrated [`MuscleLeg`][] (leaves with a leading
    frequency axis when `freq_factor` is a sequence) and a [`CalibrationReport`][] (same
    leading axis, or scalars).
    """
    require_float64("calibrate")
    model = muscle_leg() if model is None else model
    k = jnp.asarray(freq_factor, dtype=float)
    leaves = jax.tree.leaves(model)
    shape = jnp.broadcast_shapes(jnp.shape(jnp.atleast_1d(k)), *(jnp.shape(x) for x in leaves))
    if len(shape) != 1:
        raise ValueError(f"calibrate takes one batch axis at most, got shape {shape}")
    batch = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x, float), shape), model)
    ks = jnp.broadcast_to(k, shape)
    times = swing_time(ks, batch.leg)
    batch = dataclasses.replace(
        batch, controller=dataclasses.replace(batch.controller, swing_time_s=times)
    )
    program = _batch_calibrator(substeps, iterations, warm_start)
    # One block per device however large the batch (a population of subjects, say).
    per_device = max(program.rows_per_device, -(-shape[0] // runtime.batch_mesh().size))
    calibrated, cost, grad, swing = runtime.run_blocks(program, batch, rows_per_device=per_device)
    c = calibrated.controller
    meets = (
        (jnp.abs(swing.theta_end_deg - jnp.degrees(c.thetaT_rad)) < FEASIBILITY["theta_deg"])
        & (jnp.abs(swing.omega_end_rad_s) < FEASIBILITY["omega_rad_s"])
        & (jnp.abs(swing.timing_error_frac) < FEASIBILITY["timing_frac"])
    )
    report = CalibrationReport(
        freq_factor=ks,
        swing_time_s=times,
        kp=c.kp,
        ki=c.ki,
        kd=c.kd,
        reference_tracking=c.reference_tracking,
        cost=cost,
        gradient_max=grad,
        meets_timing=meets,
        swing=swing,
    )
    if k.ndim == 0 and all(jnp.ndim(x) == 0 for x in leaves):
        calibrated, report = jax.tree.map(lambda x: x[0], (calibrated, report))
    return calibrated, report
