"""Human-in-the-loop optimisation of one profile family on a person (docs/hilo.md): the
simulation proposes, the person's measured cost decides. Bayesian optimisation with the
simulation as the GP's prior mean (`bo-prior`), without it (`bo`), CMA-ES started at the
simulation's optimum (`cma`), and random search, behind one ask/tell [`Optimiser`][] whose
state is a plain JSON file.

Imports `jaxswing.profiles` (the families' bounds) and, for the simulation's prediction,
`jaxswing.problems` and `jaxswing.models`.
"""

from ._gp import GPFit, fit_gp, noisy_expected_improvement, posterior
from ._prior import PRIOR_KINDS, simulation_prior, trial_prior
from ._state import (
    SCHEMA,
    StateError,
    load_state,
    new_state,
    optimiser_of,
    params_at,
    record_trial,
    save_state,
)
from ._strategies import (
    HILO_BOUNDS,
    STRATEGIES,
    Optimiser,
    ask_all,
    design,
    n_dims,
    recommend_all,
    to_params,
)

__all__ = [
    "HILO_BOUNDS",
    "PRIOR_KINDS",
    "SCHEMA",
    "STRATEGIES",
    "GPFit",
    "Optimiser",
    "StateError",
    "ask_all",
    "design",
    "fit_gp",
    "load_state",
    "n_dims",
    "new_state",
    "noisy_expected_improvement",
    "optimiser_of",
    "params_at",
    "posterior",
    "recommend_all",
    "record_trial",
    "save_state",
    "simulation_prior",
    "to_params",
    "trial_prior",
]
