"""The paper's optimisation problems on the leg models: the pendulum's 20-knot torque problem
under the six costs (general and positive work), eq. 3 on the muscle-driven leg, and the PID
calibration that makes the unassisted swing keep the metronome's timing.

Imports `jaxswing.models`, `jaxswing.nlp` and `jaxswing.runtime`.
"""

from ._calibration import (
    FEASIBILITY,
    CalibrationReport,
    calibrate,
    log_gain_levenberg_marquardt,
)
from ._costs import COSTS, REGULARISATION, SMOOTHING, exact_costs
from ._eq3 import (
    DEFAULT_W,
    EQ3_WEIGHTINGS,
    SWING_MARGIN_DEG,
    WEIGHTS,
    assisted_swing,
    assisted_vector_field,
    consistent_weight,
    effort_ratio,
    eq3_cost,
    eq3_terms,
    solve_eq3,
    stack,
    unassisted_scale,
)
from ._pendulum_ocp import (
    DiscreteConfig,
    PendulumProblem,
    pendulum_problem,
    solve_pendulum,
    trajectory_of,
)

__all__ = [
    "COSTS",
    "DEFAULT_W",
    "EQ3_WEIGHTINGS",
    "FEASIBILITY",
    "REGULARISATION",
    "SMOOTHING",
    "SWING_MARGIN_DEG",
    "WEIGHTS",
    "CalibrationReport",
    "DiscreteConfig",
    "PendulumProblem",
    "assisted_swing",
    "assisted_vector_field",
    "calibrate",
    "consistent_weight",
    "effort_ratio",
    "eq3_cost",
    "eq3_terms",
    "exact_costs",
    "log_gain_levenberg_marquardt",
    "pendulum_problem",
    "solve_eq3",
    "solve_pendulum",
    "stack",
    "trajectory_of",
    "unassisted_scale",
]
