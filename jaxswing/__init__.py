"""jaxswing: differentiable design of hip-exoskeleton swing-assistance torque profiles.

Importing jaxswing changes nothing in the process: no JAX setting, no environment variable.
These settings are the caller's to make, at the start of the program:

- float64, which every solver needs (it refuses float32 with [`Float64Required`][]):
  `jax.config.update("jax_enable_x64", True)`;
- optionally, XLA's settings for the CPU (shorter compiles, small loops compiled whole),
  before JAX first runs anything: `jaxswing.enable_fast_compile()` (docs/performance.md says
  what they do);
- optionally, programs kept between runs, compiled and traced:
  `jaxswing.enable_compilation_cache()` (docs/performance.md, "Compilation cache").

The subpackages, each with its public API in its `__init__` (docs/architecture.md):
`models` → `nlp` → `problems` → `profiles` → `pipeline`, with `runtime` for batching.
"""

from . import models, nlp, problems, profiles, runtime
from ._float64 import Float64Required
from ._version import __version__
from .models import (
    FREQUENCY_FACTORS,
    RK4,
    LegParams,
    MuscleLeg,
    SwingTask,
    Trajectory,
    muscle_leg,
    natural_frequency,
    pendulum_vector_field,
    rollout,
    rollout_diffrax,
    swing_task,
    swing_time,
)
from .nlp import NLPResult, ShootingProblem, SolverOptions
from .problems import (
    COSTS,
    DiscreteConfig,
    PendulumProblem,
    calibrate,
    exact_costs,
    pendulum_problem,
    solve_eq3,
    solve_pendulum,
)
from .profiles import export_profile, family_torque, profile_document, reoptimise
from .runtime import enable_compilation_cache


def enable_fast_compile() -> list[str]:
    """Add XLA's settings for the CPU to `XLA_FLAGS` (two that shorten compiles, one that
    compiles the solvers' inner loops whole), which XLA reads when JAX first runs something:
    call it before that. A flag already in `XLA_FLAGS` stays as it is.

    **Returns:** the flags added (none once JAX has run, or on a jaxlib not known to take them).
    """
    return runtime.prefer_fast_compile()


__all__ = [
    "COSTS",
    "FREQUENCY_FACTORS",
    "RK4",
    "DiscreteConfig",
    "Float64Required",
    "LegParams",
    "MuscleLeg",
    "NLPResult",
    "PendulumProblem",
    "ShootingProblem",
    "SolverOptions",
    "SwingTask",
    "Trajectory",
    "__version__",
    "calibrate",
    "enable_compilation_cache",
    "enable_fast_compile",
    "exact_costs",
    "export_profile",
    "family_torque",
    "models",
    "muscle_leg",
    "natural_frequency",
    "nlp",
    "pendulum_problem",
    "pendulum_vector_field",
    "problems",
    "profile_document",
    "profiles",
    "reoptimise",
    "rollout",
    "rollout_diffrax",
    "runtime",
    "solve_eq3",
    "solve_pendulum",
    "swing_task",
    "swing_time",
]
