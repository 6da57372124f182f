"""The interior-point solver for the swing problems: a shooting problem's description
([`ShootingProblem`][]), its options and result, and the batched solve.

Imports `jaxswing.models` (the RK4 scheme it differentiates) and nothing else of jaxswing.
"""

from ._solver import NLPResult, ShootingProblem, SolverOptions, default_lanes, solve, solve_batch

__all__ = ["NLPResult", "ShootingProblem", "SolverOptions", "default_lanes", "solve", "solve_batch"]
