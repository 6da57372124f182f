"""The pendulum leg, eq. 1–2: θ̇ = ω, ω̇ = −(g/L) sin θ + u/(mL²)."""

from __future__ import annotations

import jax.numpy as jnp

from ._params import LegParams


def pendulum_vector_field(t, state, torque_nm, leg: LegParams, linearised: bool = False):
    """Time derivative of the state (θ, ω) under hip torque `torque_nm`.

    **Arguments:**
    - `t`: time in s (unused; the field is autonomous, the torque carries the time).
    - `state`: array `(θ_rad, ω_rad_s)`.
    - `torque_nm`: applied torque u, positive = flexion.
    - `leg`: the leg's parameters.
    - `linearised`: replace sin θ by θ (the small-angle model with a closed-form optimum).

    **Returns:** array `(ω, ω̇)`.
    """
    theta, omega = state[0], state[1]
    gravity = theta if linearised else jnp.sin(theta)
    return jnp.stack([omega, -leg.gravity_stiffness_s2 * gravity + torque_nm / leg.inertia_kg_m2])
