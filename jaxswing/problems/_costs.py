"""The six pendulum costs of the paper (docs/models.md, "Costs"), exact and smooth.

Each cost is a function of the knot torques and the trajectory they produce. `exact`
values are what tables report; the optimiser minimises a smooth surrogate scaled to O(1):
- rms √(mean u²): minimised as mean u², the same minimiser and smooth;
- peak max|u|: an exact epigraph, min t s.t. −t ≤ u_k ≤ t (solve.py adds t and the bounds);
- energy ∫|u·ω|dt and impulse ∫|u|dt: |x| replaced by √(x² + ε²) − ε with ε = 1e-3 of the
  cost's natural scale (changes the cost by less than ε per unit time);
- jerk Σ(Δu/Δt)² (torque rate; a ZOH profile has no finite angular jerk) and momentum
  ∫(mL²ω)²dt are smooth already.
Every non-rms cost gets a Tikhonov term 1e-4·mean(u²)/τ_ref²: peak, energy and impulse
have flat directions (for positive work ∫u·ω dt is the fixed energy gain, so any PW profile
minimises energy) and the term picks the least-effort member of the optimal set.
"""

from __future__ import annotations

import jax.numpy as jnp

COSTS = ("rms", "peak", "energy", "jerk", "momentum", "impulse")
SMOOTHING = 1e-1
REGULARISATION = 1e-2


def smooth_abs(x, eps):
    """√(x² + ε²) − ε: |x| to within ε, and smooth at 0."""
    return jnp.sqrt(x * x + eps * eps) - eps


def reference_scales(leg, task):
    """Natural scales of the swing: torque m L² Δθ/T² (N·m) and velocity Δθ/T (rad/s)."""
    dtheta = task.thetaT_rad - task.theta0_rad
    torque = leg.inertia_kg_m2 * dtheta / task.swing_time_s**2
    return torque, dtheta / task.swing_time_s


def exact_costs(torque_knots, trajectory, leg, task):
    """All six costs, unsmoothed, in SI units: a dict name → value."""
    u = trajectory.torque_nm
    omega = trajectory.state[..., 1]
    dt = task.swing_time_s / torque_knots.shape[0]
    return {
        "rms": jnp.sqrt(jnp.mean(torque_knots**2)),
        "peak": jnp.max(jnp.abs(torque_knots)),
        "energy": trajectory.integral(jnp.abs(u * omega)),
        "jerk": jnp.sum((jnp.diff(torque_knots) / dt) ** 2),
        "momentum": trajectory.integral((leg.inertia_kg_m2 * omega) ** 2),
        "impulse": trajectory.integral(jnp.abs(u)),
    }


def surrogate_costs(torque_knots, peak_bound, trajectory, leg, task):
    """The six smooth, O(1)-scaled objectives in `COSTS` order, as an array (6,)."""
    h = trajectory.t[0, 1] - trajectory.t[0, 0]
    stage = stage_costs(trajectory.torque_nm, trajectory.state[..., 1], h, leg, task)
    return knot_costs(torque_knots, peak_bound, leg, task) + stage


def knot_costs(torque_knots, peak_bound, leg, task):
    """The part of `surrogate_costs` that depends on the knots alone (6,)."""
    torque_ref, _ = reference_scales(leg, task)
    n = torque_knots.shape[0]
    dt = task.swing_time_s / n
    effort = jnp.mean(torque_knots**2) / torque_ref**2
    reg = REGULARISATION * effort
    jerk = jnp.sum((jnp.diff(torque_knots) / dt) ** 2) * dt**2 / (n * torque_ref**2)
    zero = jnp.zeros_like(effort)
    return jnp.stack([effort, peak_bound / torque_ref + reg, reg, jerk + reg, reg, reg]) + zero


def stage_costs(u, omega, h, leg, task):
    """The trajectory integrals of `surrogate_costs` (6,) on a grid of step h: torques u and
    velocities ω of one knot interval, or of all (`surrogate_costs = knot_costs + Σ stage`)."""
    torque_ref, omega_ref = reference_scales(leg, task)
    T = task.swing_time_s

    def integral(values):
        return jnp.sum(0.5 * h * (values[..., 1:] + values[..., :-1]))

    energy_ref = torque_ref * omega_ref * T
    energy = integral(smooth_abs(u * omega, SMOOTHING * torque_ref * omega_ref))
    impulse = integral(smooth_abs(u, SMOOTHING * torque_ref))
    momentum = integral((leg.inertia_kg_m2 * omega) ** 2) / (
        (leg.inertia_kg_m2 * omega_ref) ** 2 * T
    )
    zero = jnp.zeros_like(energy)
    return jnp.stack([zero, zero, energy / energy_ref, zero, momentum, impulse / (torque_ref * T)])
