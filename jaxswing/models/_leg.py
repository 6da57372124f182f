"""The leg with muscles: pendulum + RF/BF Hill-type muscles + a PID "human" + bumpers.

The hip is a pendulum driven by the biological torque τ_b of two antagonistic muscles (rectus
femoris RF, flexor; biceps femoris BF, extensor), the exoskeleton's motor torque τ_m and the
rig's two bumpers:

    θ̇ = ω,    m·L²·ω̇ = −m·g·L·sin θ + τ_b + τ_m + τ_bumper,    τ_b = τ_RF − τ_BF.

The "human" is a PID controller whose output u (a stimulation, dimensionless) drives the RF
when positive and the BF when negative, on top of the 0.01 pre-stimulation; activation and
fibre dynamics are `jaxswing.models._muscle`'s. docs/models.md gives the model's assumptions.

**State** (one array, shape (7,); `STATE_NAMES` and the index constants name its entries):
`(θ [rad], ω [rad/s], a_RF, a_BF, l_CE,RF [m], l_CE,BF [m], ∫e dt [rad·s])`.

**Controller.** Two forms, selected by the float `Controller.reference_tracking` (a pytree
leaf, so a batch may mix them):

- `1.0` (default): track a minimum-jerk θ_ref(t) from θ0 to θT over T (held at θT after T);
  e = θ_ref − θ, derivative term on ė = θ̇_ref − ω (analytic, no numerical differentiation).
- `0.0`: the paper's setpoint, e = θT − θ (the desired angle is the maximum forward
  position), derivative term on ė = −ω.

Gains are calibrated per frequency by `jaxswing.problems.calibrate`; the calibrated gains and
swings of both forms, and why tracking is the default, are in docs/models.md, "PID
calibration, and why reference tracking is the default".

**Smoothings of this module** (the muscle's own are in `jaxswing.models._muscle`):

| what | exact | here | parameter |
| --- | --- | --- | --- |
| RF/BF split of u | max(0, ±u) | (softplus(±β·u) − ln 2)/β | `split_sharpness` β = 100 |
| bumper spring | k·max(0, p) | k·p²/(2w) for p < w, k·(p − w/2) beyond | `width_rad` w = 0.25° |
| bumper damper | c·ṗ in contact | c·ṗ·smoothstep(p/w); force clamped ≥ 0 | `width_rad` |

The split is within ln2/β = 0.0069 of max(0, u) (0.7 % of full stimulation) and exactly 0 at
u = 0, so a leg at rest on its reference stays at pre-stimulation; stimulation is then clipped
to [0.01, 1] by `muscle.clip_stimulation`. The bumper force is exactly 0 at and before its
angle and C¹ in θ; the clamp (a damper must not pull the leg back onto the stop as it
rebounds) is the one kink, and only while leaving a stop.

**Bumpers.** k = 3·10⁴ N·m/rad, c = 200 N·m·s/rad; how far a passive leg overshoots them is in
docs/models.md, "Leg, bumpers and smoothings".

**Integrator.** Fixed-step RK4 with `DEFAULT_SUBSTEPS` = 40 steps per knot (h = T/800 ≤
0.95 ms): at 20 the fibre of a weakly activated muscle with a taut tendon leaves RK4's stability
region. The accuracy, stability and speed measured at 10–80 steps are in docs/models.md,
"Discretisation"; [`max_stiffness`][] checks h·|λ| on any new (e.g. assisted) swing.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from .._pytree import pytree_dataclass
from . import _muscle as muscle
from ._integrate import Trajectory, rollout
from ._muscle import BICEPS_FEMORIS, RECTUS_FEMORIS, MuscleParams
from ._params import (
    GRAVITY_M_S2,
    LEG_LENGTH_M,
    N_KNOTS,
    THETA0_DEG,
    THETAT_DEG,
    LegParams,
    swing_time,
)

STATE_NAMES = (
    "theta_rad",
    "omega_rad_s",
    "activation_rf",
    "activation_bf",
    "fiber_length_rf_m",
    "fiber_length_bf_m",
    "error_integral_rad_s",
)
THETA, OMEGA, ACT_RF, ACT_BF, LCE_RF, LCE_BF, ERROR_INTEGRAL = range(len(STATE_NAMES))

DEFAULT_SUBSTEPS = 40
"""RK4 steps per knot interval (see the module docstring's measurements)."""

_CONTROLLED = (THETA, OMEGA, ERROR_INTEGRAL)  # the PID output u is linear in these
FIELD_CURVATURE = (
    # u enters the stimulations through the smooth split and clip; the bumpers and sin θ act
    # on (θ, ω) too
    *((i, j) for i in _CONTROLLED for j in _CONTROLLED),
    # each muscle's fibre velocity is nonlinear in its own (θ, a, l_CE), its tendon force in
    # its own (θ, l_CE); the muscles share only θ
    *((i, j) for act, lce in ((ACT_RF, LCE_RF), (ACT_BF, LCE_BF)) for i in (THETA, act, lce)
      for j in (THETA, act, lce)),
)  # fmt: skip
"""The pairs of state entries in which `leg_vector_field` is curved (`nlp.ShootingProblem`'s
`field_curvature`): everywhere else its second derivatives are zero, whatever the state; the
motor torque enters linearly. Checked against `jax.hessian` in `tests/test_leg.py`."""


# --------------------------------------------------------------------------------------------
# Parameters


@pytree_dataclass
class Controller:
    """The PID "human" (docs/models.md, "PID calibration") and the swing it is asked to make.

    The output u = kp·e + ki·∫e dt + kd·ė is a stimulation (dimensionless): u > 0 stimulates
    the RF, u < 0 the BF (see [`stimulation`][]).

    - `kp` [1/rad], `ki` [1/(rad·s)], `kd` [s/rad]: the gains (set by [`calibrate`][]).
    - `reference_tracking`: 1.0 tracks a minimum-jerk θ_ref(t) from `theta0_rad` to
      `thetaT_rad` over `swing_time_s`; 0.0 is the paper's setpoint θ_target = `thetaT_rad`.
      A float, so that it is a pytree leaf and batches may mix the two forms.
    - `swing_time_s`: T, so that the reference knows when to arrive.
    - `theta0_rad`, `thetaT_rad`: start and forward angle (−20°, +30°).
    - `pre_stimulation`: stimulation of both muscles at u = 0 (0.01).
    - `split_sharpness`: β of the smooth RF/BF split [1/unit stimulation].
    """

    kp: float = 1.0
    ki: float = 0.3
    kd: float = 0.1  # the calibration's prior (GAIN_PRIOR): uncalibrated, but a sane swing
    reference_tracking: float = 1.0
    swing_time_s: float = math.pi / math.sqrt(GRAVITY_M_S2 / LEG_LENGTH_M)  # T at 100 % NF
    theta0_rad: float = math.radians(THETA0_DEG)
    thetaT_rad: float = math.radians(THETAT_DEG)
    pre_stimulation: float = 0.01
    split_sharpness: float = 100.0


@pytree_dataclass
class Bumpers:
    """The rig's physical stops: stiff, smooth, one-sided spring-dampers.

    - `back_rad`, `front_rad`: the stop angles (−20°, +30°).
    - `stiffness_nm_rad`: k [N·m/rad].
    - `damping_nms_rad`: c [N·m·s/rad], faded in over the first `width_rad` of penetration.
    - `width_rad`: w, the width of the smooth onset of the spring and the damper.
    """

    back_rad: float = math.radians(THETA0_DEG)
    front_rad: float = math.radians(THETAT_DEG)
    stiffness_nm_rad: float = 3.0e4
    damping_nms_rad: float = 200.0
    width_rad: float = math.radians(0.25)


@pytree_dataclass
class MuscleLeg:
    """Everything the muscle-driven leg needs: a pytree, so that batches of it `vmap`.

    - `leg`: the pendulum ([`LegParams`][]).
    - `rf`, `bf`: the flexor and the extensor ([`MuscleParams`][]).
    - `bumpers`: the stops ([`Bumpers`][]).
    - `controller`: the PID and its swing ([`Controller`][]).
    """

    leg: LegParams = LegParams()
    rf: MuscleParams = RECTUS_FEMORIS
    bf: MuscleParams = BICEPS_FEMORIS
    bumpers: Bumpers = Bumpers()
    controller: Controller = Controller()


def muscle_leg(
    freq_factor: float = 1.0, *, leg: LegParams | None = None, **controller_fields
) -> MuscleLeg:
    """The default muscle leg whose controller swings in T = 1/(k·NF).

    **Arguments:**

    - `freq_factor`: k, the frequency as a fraction of the natural frequency NF.
    - `leg`: the pendulum (default [`LegParams`][]()).
    - `**controller_fields`: any [`Controller`][] field (gains, `reference_tracking`, ...).

    **Returns:** a [`MuscleLeg`][] (with the default, uncalibrated gains unless given).
    """
    leg = LegParams() if leg is None else leg
    controller = Controller(swing_time_s=swing_time(freq_factor, leg), **controller_fields)
    return MuscleLeg(leg=leg, controller=controller)


def with_gains(model: MuscleLeg, kp: ArrayLike, ki: ArrayLike, kd: ArrayLike) -> MuscleLeg:
    """`model` with the PID gains replaced (kp [1/rad], ki [1/(rad·s)], kd [s/rad])."""
    controller = dataclasses.replace(model.controller, kp=kp, ki=ki, kd=kd)
    return dataclasses.replace(model, controller=controller)


def _muscles(model: MuscleLeg) -> MuscleParams:
    # RF and BF as one MuscleParams with leaves of shape (2,): every muscle function then runs
    # once on a pair instead of twice on scalars (measured on CPU: about half the compile and
    # run time of the rollout's Jacobian).
    return muscle.stack_muscles(model.rf, model.bf)


# --------------------------------------------------------------------------------------------
# Controller


def minimum_jerk_reference(t: ArrayLike, controller: Controller) -> tuple[jax.Array, jax.Array]:
    """The controller's reference angle and its rate at time `t`.

    Minimum jerk from θ0 to θT over T, θ_ref = θ0 + (θT − θ0)(10s³ − 15s⁴ + 6s⁵), s = t/T,
    held at θT after T, blended with the setpoint θT by `reference_tracking`.

    **Arguments:**

    - `t`: time [s] (any shape).
    - `controller`: the [`Controller`][].

    **Returns:** `(theta_ref_rad, omega_ref_rad_s)`.
    """
    c = controller
    t = jnp.asarray(t)
    T = c.swing_time_s
    s = jnp.clip(t / T, 0.0, 1.0)
    amplitude = c.thetaT_rad - c.theta0_rad
    angle = c.theta0_rad + amplitude * s**3 * (10.0 - 15.0 * s + 6.0 * s * s)
    rate = amplitude / T * 30.0 * s * s * (1.0 - s) ** 2  # 0 for s ≥ 1 already
    w = c.reference_tracking
    return w * angle + (1.0 - w) * c.thetaT_rad, w * rate


def controller_output(t: ArrayLike, state: jax.Array, controller: Controller):
    """PID output u = kp·e + ki·∫e dt + kd·ė and the error e, at time `t` and `state` (..., 7).

    ė = θ̇_ref − ω is analytic (no numerical differentiation).

    **Returns:** `(u, e_rad)`.
    """
    theta_ref, omega_ref = minimum_jerk_reference(t, controller)
    e = theta_ref - state[..., THETA]
    de = omega_ref - state[..., OMEGA]
    u = controller.kp * e + controller.ki * state[..., ERROR_INTEGRAL] + controller.kd * de
    return u, e


def _split(u, sharpness):
    # ≈ max(0, u), smooth, exactly 0 at u = 0 and ≥ −ln2/β below (the stimulation clip at 0.01
    # then removes the negative part).
    return (jax.nn.softplus(sharpness * u) - math.log(2.0)) / sharpness


def stimulation(t: ArrayLike, state: jax.Array, controller: Controller) -> jax.Array:
    """Requested stimulations (S_RF, S_BF), before the clip to [0.01, 1].

    S_RF = pre + split(u), S_BF = pre + split(−u), split a smooth max(0, ·) of sharpness
    `split_sharpness` (module docstring).

    **Arguments:**

    - `t`: time [s].
    - `state`: state(s), shape (..., 7).
    - `controller`: the [`Controller`][].

    **Returns:** array of shape (..., 2): (S_RF, S_BF).
    """
    u, _ = controller_output(t, state, controller)
    k = controller.split_sharpness
    pre = controller.pre_stimulation
    return jnp.stack([pre + _split(u, k), pre + _split(-u, k)], axis=-1)


# --------------------------------------------------------------------------------------------
# Torques


def _contact_ramp(penetration, width):
    # C¹ ≈ max(0, p): exactly 0 for p ≤ 0 (a bumper never acts before its angle), p²/(2w) on
    # the onset, p − w/2 beyond.
    p = jnp.clip(penetration, 0.0, width)
    return jnp.where(penetration > width, penetration - 0.5 * width, 0.5 * p * p / width)


def bumper_torque(theta_rad: ArrayLike, omega_rad_s: ArrayLike, bumpers: Bumpers) -> jax.Array:
    """Torque of the two bumpers [N·m], positive = flexion (the back stop pushes forward).

    Each stop: F = max(0, k·ramp(p) + c·ṗ·smoothstep(p/w)) for penetration p beyond its
    angle, with ramp(p) = p²/(2w) for p < w and p − w/2 beyond (F = 0 for p ≤ 0). The clamp
    keeps the damper from pulling the leg back onto the stop as it rebounds (the only kink,
    and only while leaving a stop).

    **Arguments:**

    - `theta_rad`, `omega_rad_s`: hip angle and velocity (any shape).
    - `bumpers`: the [`Bumpers`][].

    **Returns:** τ_bumper [N·m].
    """
    b = bumpers
    theta = jnp.asarray(theta_rad)
    omega = jnp.asarray(omega_rad_s)

    def stop(penetration, rate):
        x = jnp.clip(penetration / b.width_rad, 0.0, 1.0)
        gate = x * x * (3.0 - 2.0 * x)  # C¹ fade-in of the damper
        force = (
            b.stiffness_nm_rad * _contact_ramp(penetration, b.width_rad)
            + b.damping_nms_rad * rate * gate
        )
        return jnp.maximum(force, 0.0)

    return stop(b.back_rad - theta, -omega) - stop(theta - b.front_rad, omega)


def _tendon_forces(state, model):
    mus = _muscles(model)
    l_mtc = muscle.mtc_length(mus, state[..., THETA, None])
    return muscle.muscle_force(mus, state[..., LCE_RF : LCE_BF + 1], l_mtc), mus


def bio_torque(state: jax.Array, model: MuscleLeg) -> jax.Array:
    """Biological torque τ_b = τ_RF − τ_BF [N·m], positive = flexion.

    **Arguments:**

    - `state`: state(s), shape (..., 7).
    - `model`: the [`MuscleLeg`][].

    **Returns:** τ_b with shape (...).
    """
    forces, mus = _tendon_forces(state, model)
    return jnp.sum(muscle.hip_torque(mus, forces), axis=-1)


def bio_torque_of(trajectory: Trajectory, model: MuscleLeg) -> jax.Array:
    """τ_b [N·m] on every grid point of a [`Trajectory`][] of this leg, shape (N, S+1)."""
    return bio_torque(trajectory.state, model)


# --------------------------------------------------------------------------------------------
# Dynamics


# Jitted so that JAX traces the model once per signature rather than at each of the dozens of
# places a solver program evaluates it (RK4 stages, rollouts, derivatives): eq. 3's solver
# lowers in 4 s instead of 10 s, every run, cache or not. The compiled code is the same.
@jax.jit
def leg_vector_field(
    t: ArrayLike, state: jax.Array, motor_torque_nm: ArrayLike, model: MuscleLeg
) -> jax.Array:
    """Time derivative of the state, in the signature `simulate.rollout` expects.

    **Arguments:**

    - `t`: time [s] (the controller's reference depends on it).
    - `state`: shape (7,): (θ, ω, a_RF, a_BF, l_CE,RF, l_CE,BF, ∫e dt).
    - `motor_torque_nm`: τ_m, positive = flexion.
    - `model`: the [`MuscleLeg`][].

    **Returns:** dstate/dt, shape (7,).
    """
    mus = _muscles(model)
    leg = model.leg
    theta, omega = state[THETA], state[OMEGA]
    activation = state[ACT_RF : ACT_BF + 1]
    l_ce = state[LCE_RF : LCE_BF + 1]
    l_mtc = muscle.mtc_length(mus, theta)
    forces = muscle.element_forces(mus, activation, l_ce, l_mtc)
    tau_b = jnp.sum(muscle.hip_torque(mus, forces.series_elastic_n))
    torque = tau_b + motor_torque_nm + bumper_torque(theta, omega, model.bumpers)
    domega = -leg.gravity_stiffness_s2 * jnp.sin(theta) + torque / leg.inertia_kg_m2
    u, e = controller_output(t, state, model.controller)
    k, pre = model.controller.split_sharpness, model.controller.pre_stimulation
    stim = pre + jnp.stack([_split(u, k), _split(-u, k)])
    dactivation = muscle.activation_rate(mus, activation, stim)
    dl_ce = forces.fiber_velocity_norm * mus.v_max_lopt_s * mus.l_opt_m
    return jnp.concatenate([jnp.stack([omega, domega]), dactivation, dl_ce, e[None]])


def initial_state(model: MuscleLeg) -> jax.Array:
    """Rest at θ0: ω = 0, both muscles at pre-stimulation, fibres in isometric equilibrium.

    The activations are the clipped stimulation the controller asks for at rest on its
    reference (u = 0): `clip_stimulation(0.01)` = 0.0107 with the smooth clip, so that
    ȧ = 0 as well as l̇_CE = 0 at t = 0 in reference-tracking mode.

    **Arguments:**

    - `model`: the [`MuscleLeg`][] (uses `controller.theta0_rad`).

    **Returns:** the state, shape (7,).
    """
    mus = _muscles(model)
    theta0 = jnp.asarray(model.controller.theta0_rad, dtype=float)
    pre = model.controller.pre_stimulation
    activation = muscle.clip_stimulation(mus, jnp.full(2, pre, dtype=float))
    l_ce = muscle.isometric_fiber_length(mus, activation, muscle.mtc_length(mus, theta0))
    zero = jnp.zeros((), dtype=float)
    return jnp.concatenate([jnp.stack([theta0, zero]), activation, l_ce, zero[None]])


def simulate_swing(
    model: MuscleLeg,
    motor_torque_knots: ArrayLike,
    swing_time_s: ArrayLike | None = None,
    substeps: int = DEFAULT_SUBSTEPS,
    interpolation: str = "zoh",
    *,
    vector_field: Callable | None = None,
) -> Trajectory:
    """One forward swing from [`initial_state`][] under knot motor torques, by fixed-step RK4.

    **Arguments:**

    - `model`: the [`MuscleLeg`][].
    - `motor_torque_knots`: (N,) motor torques τ_m [N·m] over N equal intervals of [0, T].
    - `swing_time_s`: T (default: the controller's `swing_time_s`, so that the reference and
      the knots span the same swing).
    - `substeps`: RK4 steps per knot interval (static).
    - `interpolation`: `"zoh"` or `"linear"` (static).
    - `vector_field`: a replacement for [`leg_vector_field`][] with its signature (static),
      e.g. one that gates the motor torque; default `leg_vector_field`.

    **Returns:** a [`Trajectory`][] with states of shape (N, S+1, 7).
    """
    T = model.controller.swing_time_s if swing_time_s is None else swing_time_s
    knots = jnp.asarray(motor_torque_knots, dtype=float)
    field = leg_vector_field if vector_field is None else vector_field
    return rollout(field, initial_state(model), knots, T, model, substeps, interpolation)


# --------------------------------------------------------------------------------------------
# Read-outs


class MuscleStates(NamedTuple):
    """Muscle states on a trajectory's grid, each (N, S+1, 2) with (RF, BF) last."""

    stimulation: jax.Array
    """Stimulation after the clip to [0.01, 1]."""
    activation: jax.Array
    """Activation a."""
    fiber_length_m: jax.Array
    """Fibre length l_CE [m]."""
    fiber_length_norm: jax.Array
    """l_CE/l_opt."""
    force_n: jax.Array
    """Tendon force F_SE [N] (what the muscle applies to the skeleton)."""
    contractile_force_n: jax.Array
    """Contractile-element force a·f_l·f_v·F_max [N]."""
    torque_nm: jax.Array
    """Signed hip torque [N·m], positive = flexion (RF ≥ 0, BF ≤ 0)."""


def muscle_states(trajectory: Trajectory, model: MuscleLeg) -> MuscleStates:
    """Activations, fibre lengths and forces of both muscles over a trajectory (for figures).

    **Arguments:**

    - `trajectory`: from [`simulate_swing`][].
    - `model`: the [`MuscleLeg`][] that made it.

    **Returns:** a [`MuscleStates`][].
    """
    mus = _muscles(model)
    x = trajectory.state
    activation = x[..., ACT_RF : ACT_BF + 1]
    l_ce = x[..., LCE_RF : LCE_BF + 1]
    l_mtc = muscle.mtc_length(mus, x[..., THETA, None])
    forces = muscle.element_forces(mus, activation, l_ce, l_mtc)
    stim = muscle.clip_stimulation(mus, stimulation(trajectory.t, x, model.controller))
    return MuscleStates(
        stimulation=stim,
        activation=activation,
        fiber_length_m=l_ce,
        fiber_length_norm=l_ce / mus.l_opt_m,
        force_n=forces.series_elastic_n,
        contractile_force_n=forces.contractile_n,
        torque_nm=muscle.hip_torque(mus, forces.series_elastic_n),
    )


def max_stiffness(trajectory: Trajectory, model: MuscleLeg) -> jax.Array:
    """Largest |eigenvalue| of the vector field's Jacobian over a trajectory's grid [1/s].

    Fixed-step RK4 is stable for h·|λ| ≲ 2.8 on the real axis; with h = T/(N·S) this checks
    that a swing (an optimised, assisted one, say) stayed inside the measured regime of
    `DEFAULT_SUBSTEPS` (module docstring). A diagnostic, not for use inside an optimisation
    (`jnp.linalg.eigvals` is not differentiable; it runs on CPU).

    **Arguments:**

    - `trajectory`: from [`simulate_swing`][].
    - `model`: the [`MuscleLeg`][] that made it.

    **Returns:** max |λ| over the grid (the motor torque does not enter the Jacobian).
    """
    t = trajectory.t.reshape(-1)
    x = trajectory.state.reshape(-1, trajectory.state.shape[-1])
    jac = jax.vmap(lambda ti, xi: jax.jacfwd(leg_vector_field, 1)(ti, xi, 0.0, model))(t, x)
    return jnp.max(jnp.abs(jnp.linalg.eigvals(jac)))


class SwingReport(NamedTuple):
    """Timing and end state of one swing (arrays under `vmap`)."""

    arrival_time_s: jax.Array
    """End of the forward swing: first time after T/4 the leg touches the forward bumper
    (θ ≥ θT) or stops (ω ≤ 0), linearly interpolated on the grid; searched up to 1.5·T."""
    timing_error_s: jax.Array
    """arrival − T (negative: early)."""
    timing_error_frac: jax.Array
    """(arrival − T)/T."""
    reach_time_s: jax.Array
    """First time θ ≥ θT − `REACH_MARGIN_DEG` (0.5°), interpolated (for comparison: the
    minimum-jerk reference itself gets there at 0.90·T)."""
    theta_end_deg: jax.Array
    """θ(T) [deg]."""
    omega_end_rad_s: jax.Array
    """ω(T) [rad/s]."""
    peak_angle_deg: jax.Array
    """max θ over [0, T] [deg]."""
    rms_bio_torque_nm: jax.Array
    """√(∫₀ᵀ τ_b² dt / T) [N·m]."""
    peak_activation: jax.Array
    """max a over [0, T], (RF, BF)."""


REACH_MARGIN_DEG = 0.5


def _first_crossing(t, g):
    # First time g reaches 0 from below, linear between grid points; the last time if never.
    hit = g >= 0.0
    i = jnp.argmax(hit)
    g0, g1 = g[i - 1], g[i]
    crossing = t[i] - (t[i] - t[i - 1]) * g1 / jnp.where(g1 > g0, g1 - g0, 1.0)
    return jnp.where(jnp.any(hit) & (i > 0), crossing, jnp.where(hit[0], t[0], t[-1]))


def swing_report(
    model: MuscleLeg,
    motor_torque_knots: ArrayLike | None = None,
    substeps: int = DEFAULT_SUBSTEPS,
    interpolation: str = "zoh",
    horizon_factor: float = 1.5,
    *,
    vector_field: Callable | None = None,
) -> SwingReport:
    """Simulate a swing and report its timing, end state and RMS biological torque.

    The arrival time needs the swing past T (a leg that is late arrives after T): the swing is
    integrated up to `horizon_factor`·T in one rollout whose knots past T are zero
    (assistance acts on the forward swing only). Up to T this is exactly
    [`simulate_swing`][]; with `"linear"` interpolation the last knot is repeated once so that
    it is still held over the last interval before T, and the torque then ramps to zero over
    the first interval after T.

    **Arguments:**

    - `model`: the [`MuscleLeg`][] (its controller's `swing_time_s` is T).
    - `motor_torque_knots`: (N,) τ_m [N·m]; default: N_KNOTS zeros (unassisted).
    - `substeps`, `interpolation`: as in [`simulate_swing`][] (static).
    - `horizon_factor`: how far past T to look for the arrival (static).
    - `vector_field`: as in [`simulate_swing`][] (static).

    **Returns:** a [`SwingReport`][].
    """
    knots = jnp.zeros(N_KNOTS) if motor_torque_knots is None else jnp.asarray(motor_torque_knots)
    knots = jnp.asarray(knots, dtype=float)
    n = knots.shape[0]
    n_more = max(1, round(n * (horizon_factor - 1.0)))
    pad = jnp.zeros(n_more)
    if interpolation == "linear":
        pad = pad.at[0].set(knots[-1])
    T = model.controller.swing_time_s
    full = simulate_swing(
        model,
        jnp.concatenate([knots, pad]),
        T * (n + n_more) / n,
        substeps,
        interpolation,
        vector_field=vector_field,
    )
    swing = Trajectory(t=full.t[:n], state=full.state[:n], torque_nm=full.torque_nm[:n])
    t = full.t[:, :-1].ravel()
    x = full.state[:, :-1].reshape(-1, full.state.shape[-1])
    c = model.controller
    # g ≥ 0 once the leg touches the bumper or stops; its first crossing is the arrival.
    g = jnp.maximum(x[:, THETA] - c.thetaT_rad, -x[:, OMEGA])
    g = jnp.where(t >= 0.25 * T, g, -1.0)
    arrival = _first_crossing(t, g)
    reach = _first_crossing(t, x[:, THETA] - (c.thetaT_rad - math.radians(REACH_MARGIN_DEG)))
    tau_b = bio_torque_of(swing, model)
    return SwingReport(
        arrival_time_s=arrival,
        timing_error_s=arrival - T,
        timing_error_frac=(arrival - T) / T,
        reach_time_s=reach,
        theta_end_deg=jnp.degrees(swing.final_state[THETA]),
        omega_end_rad_s=swing.final_state[OMEGA],
        peak_angle_deg=jnp.degrees(jnp.max(swing.state[..., THETA])),
        rms_bio_torque_nm=jnp.sqrt(swing.integral(tau_b**2) / T),
        peak_activation=jnp.max(swing.state[..., ACT_RF : ACT_BF + 1], axis=(0, 1)),
    )
