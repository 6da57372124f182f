"""The forward-swing gate: torque acts only while the leg swings forward (docs/models.md,
"Eq. 3 and its scaling")."""

from __future__ import annotations

import jax.numpy as jnp

# Forward-swing gate: 0 for ω ≤ 0, a C¹ smoothstep up to 1 at the bridge FSM's 10 deg/s
# deadband (0.175 rad/s), where the hardware enters FORWARD. Exactly 0 moving backward, so a
# τ ≥ 0 profile never does negative work.
FORWARD_GATE_WIDTH_RAD_S = 0.175


def forward_gate(omega_rad_s, width_rad_s: float = FORWARD_GATE_WIDTH_RAD_S):
    """Forward-swing indicator: 0 for ω ≤ 0, 3x² − 2x³ with x = ω/w on (0, w), 1 beyond.

    The bridge's state machine applies torque only in FORWARD, which it enters once the
    filtered velocity passes its 10 deg/s deadband; this gate is the C¹ version of that switch
    (w = the deadband). It is exactly 0 whenever ω ≤ 0, so a torque τ ≥ 0 times the gate never
    does negative work.
    """
    x = jnp.clip(omega_rad_s / width_rad_s, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)
