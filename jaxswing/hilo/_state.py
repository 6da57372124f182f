"""The optimiser's state as a plain JSON file (`jaxswing.hilo/1`), so that a session can stop
and resume: the strategy, family, work mode, frequency, seed, the design (size and seed, so
it is regenerated bit for bit), the simulation's prediction on it and which kind it is
(`prior_kind`; a state written before it was recorded holds PR), and every trial told (its
design index, parameters and cost). Loading replays the tells into a fresh
[`Optimiser`][], which makes the same next proposal as the one that was saved.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ._prior import PRIOR_KINDS
from ._strategies import STRATEGIES, Optimiser, design, n_dims, to_params

SCHEMA = "jaxswing.hilo/1"


class StateError(ValueError):
    """A state file that cannot be read or does not describe a run."""


def new_state(
    strategy,
    family,
    positive_work,
    freq_factor,
    seed,
    n_design,
    design_seed,
    prior,
    prior_kind="pr",
):
    """A state document with no trials yet.

    **Arguments:** as named; `prior` is the simulation's prediction on the design (a
    sequence of `n_design` floats) or None, and `prior_kind` which prediction it is
    (`_prior.PRIOR_KINDS`: `"emg"`, the trial simulation's EMG change against ZA, or `"pr"`).

    **Returns:** the document (a dict ready for `json.dump`).
    """
    if strategy not in STRATEGIES:
        raise StateError(f"unknown strategy {strategy!r}; choose from {', '.join(STRATEGIES)}")
    if prior is not None and prior_kind not in PRIOR_KINDS:
        raise StateError(f"unknown prior kind {prior_kind!r}; choose from {', '.join(PRIOR_KINDS)}")
    n_dims(family)
    return {
        "schema": SCHEMA,
        "strategy": strategy,
        "family": family,
        "positive_work": bool(positive_work),
        "freq_factor": float(freq_factor),
        "seed": int(seed),
        "design": {"n": int(n_design), "seed": int(design_seed)},
        "prior": None if prior is None else [float(v) for v in prior],
        "prior_kind": None if prior is None else prior_kind,
        "trials": [],
    }


def optimiser_of(state) -> Optimiser:
    """Rebuild the optimiser a state describes, with its trials told in order.

    **Raises:** `StateError` naming what is wrong.
    """
    try:
        if state.get("schema") != SCHEMA:
            raise StateError(f"schema is {state.get('schema')!r}, expected {SCHEMA!r}")
        d = n_dims(state["family"])
        cands = design(d, int(state["design"]["n"]), int(state["design"]["seed"]))
        prior = state["prior"]
        if prior is not None and len(prior) != len(cands):
            raise StateError(f"prior has {len(prior)} values for a design of {len(cands)}")
        opt = Optimiser(state["strategy"], cands, prior, int(state["seed"]))
        for t in state["trials"]:
            index = int(t["index"])
            if not 0 <= index < len(cands):
                raise StateError(f"trial index {index} outside the design")
            opt.tell(index, float(t["cost"]))
    except StateError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise StateError(f"not a {SCHEMA} state ({type(exc).__name__}: {exc})") from None
    return opt


def record_trial(state, index, cost, **extra) -> dict:
    """Append a trial (design index, cost, and its parameters) to `state`; returns `state`."""
    opt_family, pw = state["family"], state["positive_work"]
    d = n_dims(opt_family)
    u = design(d, int(state["design"]["n"]), int(state["design"]["seed"]))[int(index)]
    state["trials"].append(
        {
            "index": int(index),
            "cost": float(cost),
            "params": [float(v) for v in to_params(opt_family, u, pw)],
            **extra,
        }
    )
    return state


def save_state(path, state) -> Path:
    """Write `state` atomically (a temporary file renamed over the old one)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(state, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


def load_state(path) -> dict:
    """Read a state file. **Raises:** `StateError` (one line) if it is missing or corrupt."""
    path = Path(path)
    try:
        state = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise StateError(f"{path}: cannot read the state ({exc})") from None
    if not isinstance(state, dict):
        raise StateError(f"{path}: not a {SCHEMA} state")
    optimiser_of(state)  # validates it
    return state


def params_at(state, index) -> np.ndarray:
    """The parameter vector of design point `index` of a state's design."""
    d = n_dims(state["family"])
    u = design(d, int(state["design"]["n"]), int(state["design"]["seed"]))[int(index)]
    return to_params(state["family"], u, state["positive_work"])
