"""Angle-based profile families on the muscle leg: simulation and eq. 3 re-optimisation.

A family profile τ(θ) acts on the forward swing only: the applied torque is
τ(θ)·g(ω) with the forward gate g of `jaxswing.families` (exactly 0 for ω ≤ 0), the same
function the bridge plays in FORWARD. Eq. 3's motor term for a continuous profile is
∫τ² dt / Δt², which equals τ_mᵀτ_m/Δt for a zero-order-hold profile on N knots of Δt = T/N,
so families and discrete optima are scored on the same scale.

All three families share one compiled problem: the decision vector is padded to the largest
family (DISMM, 6 free parameters); a one-hot family selector picks the torque, and unused
entries are pinned to 0 by a z² term. The parameters are optimised in the unconstrained
coordinates of `families.from_unconstrained`, so locations stay inside the swing and in
order, and PW torques stay ≥ 0, at every iterate.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from . import nlp
from .families import (
    FAMILIES,
    FamilyBounds,
    family_torque_rad,
    forward_gate,
    from_unconstrained,
    n_free,
    params_to_dict,
    to_unconstrained,
)
from .leg import (
    DEFAULT_SUBSTEPS,
    OMEGA,
    THETA,
    MuscleLeg,
    bio_torque_of,
    initial_state,
    leg_vector_field,
)
from .params import N_KNOTS, _pytree
from .simulate import rollout

N_PAD = max(n_free(f) for f in FAMILIES)
BOUNDS = FamilyBounds()


def _params(z, positive_work):
    """Full parameter vectors of all families from one padded z (only the selected one matters)."""
    return [from_unconstrained(f, z[: n_free(f)], positive_work, BOUNDS) for f in FAMILIES]


def _applied_torque(family_onehot, params, theta, omega):
    tau = sum(
        family_onehot[i] * family_torque_rad(f, params[i], theta) for i, f in enumerate(FAMILIES)
    )
    return tau * forward_gate(omega)


def _field(t, state, _unused, args):
    model, onehot, params = args
    tau = _applied_torque(onehot, params, state[THETA], state[OMEGA])
    return leg_vector_field(t, state, tau, model)


def family_swing(model: MuscleLeg, family_onehot, params, substeps: int = DEFAULT_SUBSTEPS):
    """One swing with a family profile; returns (trajectory, applied torque on the grid).

    `params` is a list of full parameter vectors, one per family in `FAMILIES` order (only
    the one selected by `family_onehot` acts).
    """
    T = model.controller.swing_time_s
    args = (model, family_onehot, params)
    traj = rollout(_field, initial_state(model), jnp.zeros(N_KNOTS), T, args, substeps)
    torque = _applied_torque(family_onehot, params, traj.state[..., THETA], traj.state[..., OMEGA])
    return traj, torque


def family_terms(model, family_onehot, params, substeps: int = DEFAULT_SUBSTEPS):
    """(∫τ_b² dt, ∫τ² dt/Δt², RMS τ_b, θ(T)) of a swing with a family profile."""
    traj, torque = family_swing(model, family_onehot, params, substeps)
    T = model.controller.swing_time_s
    dt = T / N_KNOTS
    bio = traj.integral(bio_torque_of(traj, model) ** 2)
    return bio, traj.integral(torque**2) / dt**2, jnp.sqrt(bio / T), traj.final_state[THETA]


@_pytree
class FamilyProblem:
    """Eq. 3 over a family's parameters on one calibrated leg."""

    model: MuscleLeg
    family_onehot: jax.Array
    w: float
    positive_work: float
    scale: float
    z0: jax.Array


def _problem(z, p: FamilyProblem, substeps):
    from .assist import SWING_MARGIN_DEG

    params = _params(z, p.positive_work)
    bio, motor, _, theta_end = family_terms(p.model, p.family_onehot, params, substeps)
    n_used = jnp.sum(p.family_onehot * jnp.array([n_free(f) for f in FAMILIES]))
    used = (jnp.arange(N_PAD) < n_used).astype(float)
    objective = (p.w * bio + (1 - p.w) * motor) / p.scale + jnp.sum((1 - used) * z**2)
    swing = theta_end - (p.model.controller.thetaT_rad - math.radians(SWING_MARGIN_DEG))
    return objective, jnp.zeros(0), swing[None]


# Torques near a bound sit on the flat tail of their sigmoid/tanh map, where stationarity in z
# is reached slowly; 60 Newton iterations bound the stage's time, and a problem that has not
# met the tolerances by then is reported as not converged.
REOPT_OPTIONS = nlp.SolverOptions(max_iterations=60)


@functools.cache
def batch_solver(substeps: int = DEFAULT_SUBSTEPS, options=REOPT_OPTIONS):
    problem = functools.partial(_problem, substeps=substeps)
    return jax.jit(jax.vmap(lambda p: nlp.solve(problem, p.z0, p, options)))


def padded_start(family, params_vec, positive_work):
    """Unconstrained start point (padded to `N_PAD`) of a fitted parameter vector."""
    z = np.asarray(to_unconstrained(family, jnp.asarray(params_vec), positive_work, BOUNDS))
    return np.concatenate([z, np.zeros(N_PAD - z.shape[0])])


def onehot(family):
    return np.eye(len(FAMILIES))[FAMILIES.index(family)]


def reoptimise(models, families, start_params, positive_work, w, scales, substeps=DEFAULT_SUBSTEPS):
    """Re-optimise fitted family profiles on the muscle leg with eq. 3, in one compiled call.

    **Arguments:**
    - `models`: one calibrated `MuscleLeg` per problem.
    - `families`, `start_params`, `positive_work`: the family, its fitted parameter vector
      and the work mode of each problem.
    - `w`: the eq. 3 weight; `scales`: the unassisted ∫τ_b² dt of each model.

    **Returns:** a list of dicts: `params` (JSON names), `params_vec`, `converged`,
    `iterations`, `rms_bio_torque_nm`, `motor_effort`, `theta_end_deg`.
    """
    from .assist import stack

    problems = FamilyProblem(
        model=stack(models),
        family_onehot=jnp.asarray(np.stack([onehot(f) for f in families])),
        w=jnp.full(len(models), float(w)),
        positive_work=jnp.asarray(positive_work, float),
        scale=jnp.asarray(scales, float),
        z0=jnp.asarray(
            np.stack(
                [padded_start(f, p, pw) for f, p, pw in zip(families, start_params, positive_work)]
            )
        ),
    )
    res = jax.device_get(batch_solver(substeps)(problems))
    out = []
    for i, (family, pw) in enumerate(zip(families, positive_work)):
        vec = np.asarray(from_unconstrained(family, res.z[i, : n_free(family)], pw, BOUNDS))
        _bio, motor, rms, theta_end = jax.device_get(
            _terms_jit(substeps)(models[i], jnp.asarray(onehot(family)), _all_params(family, vec))
        )
        out.append(
            {
                "params": params_to_dict(family, vec),
                "params_vec": vec,
                "converged": bool(res.converged[i]),
                "iterations": int(res.iterations[i]),
                "rms_bio_torque_nm": float(rms),
                "motor_effort": float(motor),
                "theta_end_deg": math.degrees(float(theta_end)),
            }
        )
    return out


def _all_params(family, vec):
    """The list-of-families parameter layout with `vec` in `family`'s place (zeros elsewhere)."""
    sizes = {f: n_free(f) + (1 if f == "pkk" else 0) for f in FAMILIES}
    return [jnp.asarray(vec) if f == family else jnp.zeros(sizes[f]) for f in FAMILIES]


@functools.cache
def _terms_jit(substeps):
    return jax.jit(functools.partial(family_terms, substeps=substeps))
