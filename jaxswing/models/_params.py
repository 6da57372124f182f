"""Default parameters of the leg and the swing task, in one place (docs/models.md, "Pendulum").

Every field is overridable: the containers are frozen dataclasses registered as
pytrees, so a batch of them can be `vmap`ped (e.g. `LegParams(mass_kg=jnp.array([...]))`).
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from .._pytree import pytree_dataclass

GRAVITY_M_S2 = 9.8
LEG_LENGTH_M = 0.365
SUBJECT_MASS_KG = 80.0
LEG_MASS_FRACTION = 0.161  # Winter's whole-leg mass fraction
N_KNOTS = 20
FREQUENCY_FACTORS = (0.8, 0.9, 1.1, 1.2)
THETA0_DEG = -20.0
THETAT_DEG = 30.0


@pytree_dataclass
class LegParams:
    """Pendulum leg: gravity, hip-to-centre-of-mass length and leg mass."""

    g_m_s2: float = GRAVITY_M_S2
    length_m: float = LEG_LENGTH_M
    mass_kg: float = LEG_MASS_FRACTION * SUBJECT_MASS_KG

    @property
    def inertia_kg_m2(self):
        """Point-mass moment of inertia m·L² about the hip (eq. 2)."""
        return self.mass_kg * self.length_m**2


@pytree_dataclass
class SwingTask:
    """One forward swing: from rest at `theta0` to rest at `thetaT` in `swing_time_s`."""

    swing_time_s: float
    theta0_rad: float = math.radians(THETA0_DEG)
    thetaT_rad: float = math.radians(THETAT_DEG)


def natural_frequency(leg: LegParams = LegParams()):
    """NF = √(g/L)/π in Hz: forward swings per second of the free small-angle pendulum.

    A free forward swing lasts half a period, so NF counts forward swings per second.
    """
    return jnp.sqrt(leg.g_m_s2 / leg.length_m) / jnp.pi


def swing_time(freq_factor, leg: LegParams = LegParams()):
    """Duration T = 1/(k·NF) of one forward swing at frequency factor k."""
    return 1.0 / (freq_factor * natural_frequency(leg))


def swing_task(freq_factor, leg: LegParams = LegParams(), **overrides) -> SwingTask:
    """The default forward swing at frequency factor `freq_factor` of NF."""
    return SwingTask(swing_time_s=swing_time(freq_factor, leg), **overrides)
