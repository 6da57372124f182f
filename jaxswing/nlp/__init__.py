"""The interior-point solver for the swing problems: a shooting problem's description
([`ShootingProblem`][]), its options, result and result codes, and the batched solve.

Modules by concept: `_problem` (what a problem is), `_solver` (the iteration: state, step,
line search, stopping), `_derivatives` (the shooting Jacobians and Hessian, curvature
colouring), `_linalg` (the KKT solves, inertia correction, eigenvalue bound).

Imports `jaxswing.models` (the RK4 scheme it differentiates) and nothing else of jaxswing.
"""

from ._problem import EnsembleProblem as EnsembleProblem
from ._problem import ShootingProblem as ShootingProblem
from ._solver import NLPResult as NLPResult
from ._solver import SolverOptions as SolverOptions
from ._solver import SolverResult as SolverResult
from ._solver import default_lanes as default_lanes
from ._solver import solve as solve
from ._solver import solve_batch as solve_batch

__all__ = [
    "EnsembleProblem",
    "NLPResult",
    "ShootingProblem",
    "SolverOptions",
    "SolverResult",
    "default_lanes",
    "solve",
    "solve_batch",
]
