"""jaxswing: differentiable design of hip-exoskeleton swing-assistance torque profiles.

Importing jaxswing turns on float64 in JAX: the swing constraints are met to 1e-10 and
compared with an independent solver to 1e-9, which float32 cannot resolve. It also adds
XLA's fast-compile settings for the CPU to `XLA_FLAGS` (`jaxswing.xla_flags`), which take
effect if JAX has not run anything yet.
"""

import jax

from . import xla_flags

xla_flags.prefer_fast_compile()
jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"

from .costs import COSTS, exact_costs
from .nlp import NLPResult, ShootingProblem, SolverOptions
from .params import (
    FREQUENCY_FACTORS,
    LegParams,
    SwingTask,
    natural_frequency,
    swing_task,
    swing_time,
)
from .pendulum import pendulum_vector_field
from .simulate import RK4, Trajectory, rollout, rollout_diffrax
from .solve import DiscreteConfig, PendulumProblem, pendulum_problem, solve_pendulum

__all__ = [
    "COSTS",
    "FREQUENCY_FACTORS",
    "RK4",
    "DiscreteConfig",
    "LegParams",
    "NLPResult",
    "PendulumProblem",
    "ShootingProblem",
    "SolverOptions",
    "SwingTask",
    "Trajectory",
    "exact_costs",
    "natural_frequency",
    "pendulum_problem",
    "pendulum_vector_field",
    "rollout",
    "rollout_diffrax",
    "solve_pendulum",
    "swing_task",
    "swing_time",
]
