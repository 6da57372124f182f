"""A simulated session trial: the muscle leg swinging back and forth to the metronome while the
bridge's control law ([`rig_step`][]) plays a profile at 500 Hz, with the worn device's inertia
and friction, and the EMG metric of eq. 5 predicted from the simulated activations.

**The human.** The PID of `jaxswing.models._leg` tracks a periodic minimum-jerk reference: in
beat j (t ∈ [jT, (j+1)T]) it goes from θ0 to θT when j is even and back when j is odd (the
controller's reference with its ends swapped), so each metronome beat is one swing, forward
or backward; the error integral runs on through the whole trial. With `continuous = False`
the trial is eq. 4's single forward swing from rest, captured over [0, T].

**The device.** Worn (`worn = 1`), it adds its inertia about the hip (folded into the leg's
radius of gyration, the gravity torque unchanged) and the friction of the unpowered device,
τ_f = −b·ω − c·tanh(ω/`COULOMB_SMOOTHING_RAD_S`) (the tanh is a smooth sign: within 1 % of
±c above 0.13 rad/s, about 3 % of the swing's peak speed).

**The metric** (eq. 5 with activation for the normalised EMG envelope): RMS over the whole
capture of each muscle's activation, then the mean of RF and BF. The normalisation by MVC
cancels in every ratio, so it is not modelled. RMS τ_b over the capture is reported beside it.

**Integration.** Fixed-step RK4, `TRIAL_SUBSTEPS` steps per 2 ms loop cycle (h = 0.5 ms, so
h·|λ| ≤ 1.4 for the 2700 1/s of `jaxswing.models._leg`'s measurements); the motor torque is
held over the cycle (the bridge's zero-order hold), and each cycle's angle sample is the state
at its start.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from .. import runtime
from .._pytree import pytree_dataclass
from ..models import (
    ACT_BF,
    ACT_RF,
    OMEGA,
    THETA,
    bio_torque,
    initial_state,
    leg_vector_field,
    minimum_jerk_reference,
)
from ..problems import log_gain_levenberg_marquardt
from ._rig_law import RigLaw, RigState, rig_step

TRIAL_SUBSTEPS = 4
COULOMB_SMOOTHING_RAD_S = 0.05
N_CYCLES = 3
"""Back-and-forth cycles of a continuous trial (6 beats), captured whole: long enough that
the start from rest is a small part of the capture, short enough for CPU batches."""


@pytree_dataclass
class TrialDevice:
    """The device as the leg feels it in one trial (a pytree: batches mix conditions).

    - `worn`: 1 in ZA and AP, 0 in NE (then nothing below acts).
    - `inertia_kg_m2`, `viscous_nms_rad`, `coulomb_nm`: from the subject file's [`Device`][].
    - `assistance`: the loop's assistance factor: 1 in AP, 0 in NE and ZA.
    """

    worn: float = 0.0
    inertia_kg_m2: float = 0.0
    viscous_nms_rad: float = 0.0
    coulomb_nm: float = 0.0
    assistance: float = 0.0


def worn_device(device, assistance: float = 0.0) -> TrialDevice:
    """The [`TrialDevice`][] of a subject file's [`Device`][] worn: ZA with `assistance` 0,
    AP with 1."""
    return TrialDevice(
        worn=1.0,
        inertia_kg_m2=device.added_inertia_kg_m2,
        viscous_nms_rad=device.viscous_nms_rad,
        coulomb_nm=device.coulomb_nm,
        assistance=assistance,
    )


def wearing(model, device: TrialDevice):
    """`model` with the worn device's inertia added about the hip (gravity torque unchanged)."""
    leg = model.leg
    extra = device.worn * device.inertia_kg_m2 / (leg.mass_kg * leg.length_m**2)
    ratio = jnp.sqrt(leg.gyration_ratio**2 + extra)
    return dataclasses.replace(model, leg=dataclasses.replace(leg, gyration_ratio=ratio))


def _beat(t, model, continuous):
    # The controller of beat j: its own clock from jT, ends swapped on backward beats.
    c = model.controller
    T = c.swing_time_s
    j = jnp.floor(t / T) * continuous
    backward = jnp.mod(j, 2.0)
    a = jnp.where(backward > 0, c.thetaT_rad, c.theta0_rad)
    b = jnp.where(backward > 0, c.theta0_rad, c.thetaT_rad)
    beat = dataclasses.replace(c, theta0_rad=a, thetaT_rad=b)
    return t - j * T, dataclasses.replace(model, controller=beat)


def trial_vector_field(t, state, motor_torque_nm, args):
    """The leg's field under the beat's reference, the motor torque and the device's friction."""
    model, device, continuous = args
    local_t, beat_model = _beat(t, model, continuous)
    omega = state[OMEGA]
    friction = -device.worn * (
        device.viscous_nms_rad * omega
        + device.coulomb_nm * jnp.tanh(omega / COULOMB_SMOOTHING_RAD_S)
    )
    return leg_vector_field(local_t, state, motor_torque_nm + friction, beat_model)


def trial_reference(t, model, continuous):
    """The human's reference angle [rad] at `t` (for the tracking report)."""
    local_t, beat_model = _beat(t, model, continuous)
    return minimum_jerk_reference(local_t, beat_model.controller)[0]


def _rk4(x, t0, torque, h, args):
    # TRIAL_SUBSTEPS classic RK4 steps over one loop cycle, the torque held (zero-order hold).
    def step(x, i):
        t = t0 + i * h
        k1 = trial_vector_field(t, x, torque, args)
        k2 = trial_vector_field(t + h / 2, x + h / 2 * k1, torque, args)
        k3 = trial_vector_field(t + h / 2, x + h / 2 * k2, torque, args)
        k4 = trial_vector_field(t + h, x + h * k3, torque, args)
        return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), None

    return jax.lax.scan(step, x, jnp.arange(TRIAL_SUBSTEPS, dtype=float))[0]


def _run(model, device, table, law, continuous, n_ticks):
    # The scan of a trial: accumulated squares over the capture, and θ, ω at every cycle.
    worn_model = wearing(model, device)
    T = model.controller.swing_time_s
    capture = jnp.where(continuous > 0, 2.0 * N_CYCLES * T, T)
    dt = 1.0 / law.rate_hz
    h = dt / TRIAL_SUBSTEPS
    args = (worn_model, device, continuous)

    def cycle(carry, k):
        x, rig, acc = carry
        t = k * dt
        rig, torque = rig_step(rig, jnp.degrees(x[THETA]), t, table, law, device.assistance)
        torque = torque * device.worn  # no device, no motor
        inside = (t < capture).astype(float)
        tau_b = bio_torque(x, worn_model)
        err = x[THETA] - trial_reference(t, worn_model, continuous)
        a = x[ACT_RF : ACT_BF + 1]
        acc = acc + inside * jnp.concatenate([a**2, jnp.stack([tau_b**2, torque**2, err**2])])
        return (_rk4(x, t, torque, h, args), rig, acc), x[jnp.array([THETA, OMEGA])]

    init = (initial_state(worn_model), RigState(), jnp.zeros(5))
    (_, _, acc), trace = jax.lax.scan(cycle, init, jnp.arange(n_ticks, dtype=float))
    return acc / jnp.ceil(capture / dt), trace, capture


def simulate_trial(model, device, table, law: RigLaw, continuous, n_ticks: int):
    """One trial: `n_ticks` loop cycles from rest at θ0, captured over its beats.

    **Arguments:**

    - `model`: the calibrated [`MuscleLeg`][] (without the device; [`wearing`][] adds it).
    - `device`: the [`TrialDevice`][] of the condition.
    - `table`: the profile's [`profile_table`][] (ignored where `assistance` = 0).
    - `law`: the bridge's [`RigLaw`][].
    - `continuous`: 1.0 for back-and-forth swinging over `N_CYCLES`, 0.0 for one forward swing.
    - `n_ticks`: loop cycles simulated (static, at least the capture: [`ticks_for`][]); the
      capture is 2·N_CYCLES·T (or T).

    **Returns:** a dict of scalars: `rms_activation` (RF, BF), `emg_metric` (their mean),
    `rms_bio_torque_nm`, `rms_motor_torque_nm`, `tracking_rms_deg`, `beat_error_deg` (RMS
    over the beats of θ at each beat's end against its target), `theta_min_deg`,
    `theta_max_deg` (over the capture), `capture_s`.
    """
    mean_sq, trace, capture = _run(model, device, table, law, continuous, n_ticks)
    rms = jnp.sqrt(mean_sq)
    dt = 1.0 / law.rate_hz
    inside = jnp.arange(n_ticks) * dt < capture
    theta = jnp.degrees(trace[:, 0])
    beats = _beat_misfit(trace, model, law, continuous, n_ticks)[0]
    n_beats = jnp.where(continuous > 0, 2 * N_CYCLES, 1)
    return {
        "rms_activation": rms[:2],
        "emg_metric": jnp.mean(rms[:2]),
        "rms_bio_torque_nm": rms[2],
        "rms_motor_torque_nm": rms[3],
        "tracking_rms_deg": jnp.degrees(rms[4]),
        "beat_error_deg": jnp.degrees(jnp.sqrt(jnp.sum(beats**2) / n_beats)),
        "theta_min_deg": jnp.min(jnp.where(inside, theta, jnp.inf)),
        "theta_max_deg": jnp.max(jnp.where(inside, theta, -jnp.inf)),
        "capture_s": capture,
    }


def _beat_misfit(trace, model, law, continuous, n_ticks):
    # θ − target [rad] and ω [rad/s] at the end of every beat (the cycle nearest jT); beats
    # past the capture (a single swing has one) are masked to 0.
    c = model.controller
    T = c.swing_time_s
    j = jnp.arange(1, 2 * N_CYCLES + 1, dtype=float)
    index = jnp.clip(jnp.round(j * T * law.rate_hz).astype(int), 0, n_ticks - 1)
    target = jnp.where(jnp.mod(j, 2.0) > 0, c.thetaT_rad, c.theta0_rad)
    used = jnp.where(continuous > 0, 1.0, (j == 1).astype(float))
    return used * (trace[index, 0] - target), used * trace[index, 1]


ADAPTATION_SCALES = {"theta_rad": math.radians(1.0), "omega_rad_s": 0.2, "log_gain": 3.0}
"""Scales of the adaptation residuals: θ at each beat's end within about 1° of its target and
ω near rest (the metronome kept), and a weak pull of the log gains towards the start gains."""


def adapt_gains(model, device, table, law, continuous, n_ticks: int, iterations: int = 6):
    """The human's PID gains recalibrated in this condition, to keep the metronome.

    Levenberg–Marquardt on log gains (exact forward-mode Jacobian through the whole trial,
    the bridge's law included), warm-started from `model`'s gains: residuals are θ − target
    and ω at the end of every beat (`ADAPTATION_SCALES`) and a weak prior on the start gains.

    **Returns:** `(model with the adapted gains, final cost)`.
    """
    c = model.controller
    start = jnp.log(jnp.stack([c.kp, c.ki, c.kd]))
    s = ADAPTATION_SCALES

    def residuals(z):
        m = dataclasses.replace(
            model,
            controller=dataclasses.replace(c, kp=jnp.exp(z[0]), ki=jnp.exp(z[1]), kd=jnp.exp(z[2])),
        )
        _, trace, _ = _run(m, device, table, law, continuous, n_ticks)
        dth, om = _beat_misfit(trace, m, law, continuous, n_ticks)
        return jnp.concatenate(
            [dth / s["theta_rad"], om / s["omega_rad_s"], (z - start) / s["log_gain"]]
        )

    z, cost, _ = log_gain_levenberg_marquardt(residuals, start, iterations, max_log_step=0.5)
    g = jnp.exp(z)
    adapted = dataclasses.replace(
        model, controller=dataclasses.replace(c, kp=g[0], ki=g[1], kd=g[2])
    )
    return adapted, cost


# 26 rows per device and block: a trial stage's frequency at a time (its NE, ZA and assisted
# trials) in one block over two devices.
@runtime.block_program(rows_per_device=26)
def batch_trial(n_ticks: int, adapt: bool, iterations: int = 6):
    """The trial's block program: a jitted, vmapped trial over rows `(model, device, table,
    law, continuous)`; with `adapt`, the gains are first adapted ([`adapt_gains`][]).

    **Returns:** per row `(result dict, kp, ki, kd, adaptation cost)`.
    """

    def one(model, device, table, law, continuous):
        cost = jnp.zeros(())
        if adapt:
            model, cost = adapt_gains(model, device, table, law, continuous, n_ticks, iterations)
        c = model.controller
        out = simulate_trial(model, device, table, law, continuous, n_ticks)
        return out, c.kp, c.ki, c.kd, cost

    return jax.jit(jax.vmap(lambda rows: one(*rows)))


def ticks_for(swing_time_s, law_rate_hz=500.0, continuous=True):
    """Loop cycles that cover the capture of the slowest trial (static size of a batch)."""
    longest = max(float(t) for t in swing_time_s) * (2 * N_CYCLES if continuous else 1)
    return math.ceil(longest * law_rate_hz) + 1
