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
# Winter, Biomechanics and Motor Control of Human Movement, 4th ed. (2009), Table 4.1, "total
# leg" (greater trochanter to medial malleolus): centre of mass at 0.447 of the segment length
# from the proximal end, radius of gyration about the proximal end 0.560 of the segment length.
WINTER_LEG_COM_FRACTION = 0.447
WINTER_LEG_GYRATION_PROXIMAL = 0.560
# Winter (2009), Fig. 4.1: greater trochanter at 0.530 and medial malleolus at 0.039 of body
# height, so the total leg is 0.491 of height.
WINTER_LEG_LENGTH_PER_HEIGHT = 0.530 - 0.039
SEGMENT_MODELS = ("point-mass", "winter")
N_KNOTS = 20
FREQUENCY_FACTORS = (0.8, 0.9, 1.1, 1.2)
THETA0_DEG = -20.0
THETAT_DEG = 30.0


@pytree_dataclass
class LegParams:
    """Pendulum leg: gravity, hip-to-centre-of-mass length, leg mass and segment inertia.

    - `gyration_ratio`: radius of gyration about the hip divided by `length_m`. 1.0 is eq. 2's
      point mass (I = m·L², the default); [`segment_gyration_ratio`][]`("winter")` is Winter's
      leg (0.560/0.447 = 1.253, I = m·(1.253·L)²: 57 % more inertia, a lower natural frequency).
    """

    g_m_s2: float = GRAVITY_M_S2
    length_m: float = LEG_LENGTH_M
    mass_kg: float = LEG_MASS_FRACTION * SUBJECT_MASS_KG
    gyration_ratio: float = 1.0

    @property
    def inertia_kg_m2(self):
        """Moment of inertia about the hip, m·(r·L)² (eq. 2's m·L² at r = 1)."""
        return self.mass_kg * self.length_m**2 * self.gyration_ratio**2

    @property
    def gravity_stiffness_s2(self):
        """m·g·L/I [1/s²]: ω̇ = −(this)·sin θ + τ/I. At r = 1 exactly g/L, bit for bit."""
        return (self.g_m_s2 / self.length_m) / self.gyration_ratio**2


def segment_gyration_ratio(segment_model: str) -> float:
    """`LegParams.gyration_ratio` of a segment model: `"point-mass"` (eq. 2) or `"winter"`."""
    if segment_model == "point-mass":
        return 1.0
    if segment_model == "winter":
        return WINTER_LEG_GYRATION_PROXIMAL / WINTER_LEG_COM_FRACTION
    raise ValueError(f"unknown segment model {segment_model!r}; choose from {SEGMENT_MODELS}")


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


def physical_natural_frequency(leg: LegParams = LegParams()):
    """√(m·g·L/I)/π in Hz: forward swings per second of this leg's free small-angle swing.

    Equal to [`natural_frequency`][] for the point mass; lower for a distributed segment
    (Winter's leg: 1.317 Hz against 1.649 Hz at L = 0.365 m, so every rate of the study,
    1.32–1.97 Hz, is at or above its resonance). The study's frequency factors stay relative
    to eq. 2's NF (the metronome rates in Hz are the paper's).
    """
    return jnp.sqrt(leg.gravity_stiffness_s2) / jnp.pi


def swing_time(freq_factor, leg: LegParams = LegParams()):
    """Duration T = 1/(k·NF) of one forward swing at frequency factor k."""
    return 1.0 / (freq_factor * natural_frequency(leg))


def swing_task(freq_factor, leg: LegParams = LegParams(), **overrides) -> SwingTask:
    """The default forward swing at frequency factor `freq_factor` of NF."""
    return SwingTask(swing_time_s=swing_time(freq_factor, leg), **overrides)
