"""Least-squares fit of a profile family to a discrete optimum, torque against angle.

The data are the optimum's trajectory on the full integration grid: the angle θ(t) at every RK4
step and the torque u(t) acting there (zero-order hold: at a knot time the grid holds both the
old and the new knot torque, once each). The fit minimises the time-weighted squared error

    Σ_j w_j (τ_family(θ_j; p) − u_j)²,   w_j = trapezoid weights of the grid,

which is ∫ (τ_family(θ(t)) − u(t))² dt over the swing, exactly, for a ZOH optimum; the reported
`rmse_nm` is √(Σ w r² / Σ w), the time-RMS of the mismatch in N·m. Points where the leg moves
backward (ω < 0) get weight 0 by default: the family acts on the forward swing only.

**Method.** Levenberg–Marquardt in the unconstrained coordinates of
[`jaxswing.profiles.from_unconstrained`][] (so bounds, ordered locations and the positive-work
constraint hold at every iterate), Jacobians by forward-mode AD, a fixed number of iterations,
`vmap`ped over several starts and over a batch of fits, keeping the best start of each. Why LM:
the problem is a small (3–6 parameter), over-determined nonlinear least-squares problem, where
Gauss–Newton converges quadratically when the residual is small (a profile generated from known
parameters is recovered to round-off in a few iterations) and the damping makes it robust
elsewhere; first-order methods (Adam, L-BFGS on the summed cost) need hundreds of iterations for
the same accuracy. Multiple starts (locations spread over the swing) deal with the local minima
that piecewise-linear knots and the PKK switch create.
"""

from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from .. import runtime
from .._float64 import require_float64
from ._families import (
    LOCATION_NAMES,
    FamilyBounds,
    family_torque,
    from_unconstrained,
    params_to_dict,
    to_unconstrained,
)


@dataclasses.dataclass(frozen=True)
class FitOptions:
    """Fit settings (hashable, static).

    - `n_starts`: at least this many starts (DISMM uses every ordered pair of a location grid,
      so it may use a few more).
    - `iterations`: Levenberg–Marquardt iterations per start.
    - `bounds`: the feasible set ([`FamilyBounds`][]).
    """

    n_starts: int = 8
    iterations: int = 80
    bounds: FamilyBounds = dataclasses.field(default_factory=FamilyBounds)


@dataclasses.dataclass(frozen=True)
class FitResult:
    """One fit: the family, work mode, parameters (JSON names, N·m and deg) and errors.

    `rmse_nm` is the time-weighted RMS mismatch; `max_error_nm` the largest |mismatch| at a
    weighted point; `start_rmse_nm` the RMSE reached from every start (the best is kept).
    """

    family: str
    positive_work: bool
    params: dict
    params_vec: np.ndarray
    rmse_nm: float
    max_error_nm: float
    start_rmse_nm: np.ndarray


def trajectory_fit_data(trajectory, forward_only: bool = True):
    """(angle_deg, torque_nm, weights) of a trajectory on its full grid, flattened.

    **Arguments:**

    - `trajectory`: a `jaxswing.models.Trajectory` (state[..., 0] = θ in rad, state[..., 1]
      = ω in rad/s; any model whose state starts with (θ, ω)).
    - `forward_only`: give zero weight where ω < −1e-9 rad/s (moving backward; the tolerance
      only ignores round-off at the rest points).

    **Returns:** three `(N·(S+1),)` numpy arrays; the weights are the trapezoid weights of
    each knot interval (½ at its ends, 1 inside), so Σ w r²·h = ∫ r² dt for step h.
    """
    state = np.asarray(trajectory.state)
    torque = np.asarray(trajectory.torque_nm, dtype=float)
    weights = np.ones_like(torque)
    weights[:, 0] = weights[:, -1] = 0.5
    if forward_only:
        weights = np.where(state[..., 1] < -1e-9, 0.0, weights)
    return np.degrees(state[..., 0]).ravel(), torque.ravel(), weights.ravel()


def _location_starts(k: int, n_starts: int) -> np.ndarray:
    """(n, k) fractions in (0, 1) of the free swing, ordered: the locations to start from."""
    if k == 1:
        return ((np.arange(n_starts) + 0.5) / n_starts)[:, None]
    m = k
    while len(list(itertools.combinations(range(m), k))) < n_starts:
        m += 1
    grid = (np.arange(m) + 0.5) / m
    return np.array([grid[list(c)] for c in itertools.combinations(range(m), k)])


def _initial_params(family, fractions, angle_deg, torque_nm, weights, positive_work, bounds):
    """A start: locations from `fractions`, torques from the data near each anchor."""
    start, end = bounds.swing_deg
    k = len(LOCATION_NAMES[family])
    gap = bounds.min_gap_deg
    free = (end - start) - (k + 1) * gap
    # Ordered fractions f_1 < … < f_k of the free length, plus one gap per anchor passed.
    locations = start + gap * (1 + jnp.arange(k)) + free * fractions
    band = 0.1 * (end - start)  # data within ~5 deg of an anchor set its torque

    def local_mean(kernel):
        kw = kernel * weights
        return jnp.sum(kw * torque_nm) / jnp.maximum(jnp.sum(kw), 1e-300)

    if family == "pkk":
        below = jax.nn.sigmoid((locations[0] - angle_deg) / bounds.pkk_width_deg)
        torques = jnp.stack([local_mean(below), local_mean(1.0 - below)])
    else:
        anchors = jnp.concatenate([jnp.full(1, start), locations, jnp.full(1, end)])
        torques = jax.vmap(lambda a: local_mean(jnp.exp(-(((angle_deg - a) / band) ** 2))))(anchors)
    m = bounds.max_torque_nm
    # Start well inside the torque box, where the tanh/sigmoid maps still have slope.
    lo = jnp.where(positive_work > 0.5, 0.02 * m, -0.98 * m)
    torques = jnp.clip(torques, lo, 0.98 * m)
    params = jnp.concatenate([torques, locations])
    if family == "pkk":
        params = jnp.concatenate([params, jnp.full(1, bounds.pkk_width_deg)])
    return to_unconstrained(family, params, positive_work, bounds)


def _levenberg_marquardt(residual, z0, iterations):
    """Minimise ½‖r(z)‖² from z0 with a fixed number of damped Gauss–Newton steps."""

    def cost(z):
        r = residual(z)
        return 0.5 * jnp.dot(r, r)

    def body(_, carry):
        z, c, lam = carry
        r, linear = jax.linearize(residual, z)  # one primal pass shared by all columns
        jac = jax.vmap(linear, out_axes=1)(jnp.eye(z.shape[0]))
        a = jac.T @ jac
        g = jac.T @ r
        d = jnp.diag(a)
        # Marquardt scaling with a floor: a saturated coordinate (zero column) gets no step.
        damping = lam * (d + 1e-12 * jnp.max(d) + 1e-30)
        step = jnp.linalg.solve(a + jnp.diag(damping), -g)
        z_new = z + step
        c_new = cost(z_new)
        better = jnp.isfinite(c_new) & (c_new < c)
        z = jnp.where(better, z_new, z)
        c = jnp.where(better, c_new, c)
        lam = jnp.clip(jnp.where(better, lam / 3.0, lam * 4.0), 1e-12, 1e12)
        return z, c, lam

    z, c, _ = jax.lax.fori_loop(0, iterations, body, (z0, cost(z0), jnp.asarray(1e-3)))
    return z, c


# Data sets per device and block: a sweep's 8 per family in one block over two devices, a
# smoke run's 4 on the same program.
@runtime.block_program(rows_per_device=4)
def _batch_fitter(family: str, options: FitOptions):
    """A jitted fit of a batch of data sets (a tuple of arrays with a leading axis: angles,
    torques, weights, positive work) for one family."""
    bounds = options.bounds
    fractions = jnp.asarray(_location_starts(len(LOCATION_NAMES[family]), options.n_starts))

    def one(angle_deg, torque_nm, weights, positive_work):
        sqrt_w = jnp.sqrt(weights)

        def residual(z):
            params = from_unconstrained(family, z, positive_work, bounds)
            return sqrt_w * (family_torque(family, params, angle_deg, bounds.swing_deg) - torque_nm)

        def from_start(f):
            z0 = _initial_params(family, f, angle_deg, torque_nm, weights, positive_work, bounds)
            return _levenberg_marquardt(residual, z0, options.iterations)

        zs, costs = jax.vmap(from_start)(fractions)
        best = jnp.argmin(jnp.where(jnp.isfinite(costs), costs, jnp.inf))
        params = from_unconstrained(family, zs[best], positive_work, bounds)
        r = family_torque(family, params, angle_deg, bounds.swing_deg) - torque_nm
        total = jnp.sum(weights)
        return {
            "params": params,
            "rmse_nm": jnp.sqrt(jnp.sum(weights * r**2) / total),
            "max_error_nm": jnp.max(jnp.where(weights > 0, jnp.abs(r), 0.0)),
            "start_rmse_nm": jnp.sqrt(2.0 * costs / total),
        }

    return jax.jit(jax.vmap(lambda data: one(*data)))


def fit_families(
    family: str,
    angle_deg,
    torque_nm,
    positive_work,
    weights=None,
    options: FitOptions = FitOptions(),
) -> list[FitResult]:
    """Fit one family to a batch of data sets in one compiled, vmapped call.

    **Arguments:**

    - `family`: `"rms"`, `"pkk"` or `"dismm"`.
    - `angle_deg`, `torque_nm`: `(B, M)` angles (deg) and torques (N·m), B data sets of M
      points each (e.g. [`trajectory_fit_data`][] of B optima on the same grid).
    - `positive_work`: `(B,)` bools: fit the positive-work twin (torques ≥ 0).
    - `weights`: `(B, M)` non-negative weights (default 1).
    - `options`: [`FitOptions`][].

    **Returns:** a list of B [`FitResult`][]s.
    """
    require_float64("fit_families")
    angle_deg = jnp.atleast_2d(jnp.asarray(angle_deg, dtype=float))
    torque_nm = jnp.atleast_2d(jnp.asarray(torque_nm, dtype=float))
    if weights is None:
        weights = jnp.ones_like(angle_deg)
    weights = jnp.atleast_2d(jnp.asarray(weights, dtype=float))
    pw = np.atleast_1d(np.asarray(positive_work, dtype=bool))
    if not (angle_deg.shape == torque_nm.shape == weights.shape and pw.shape[0] == len(angle_deg)):
        raise ValueError(
            f"shapes disagree: angle {angle_deg.shape}, torque {torque_nm.shape}, "
            f"weights {weights.shape}, positive_work {pw.shape}"
        )
    if not np.all(np.asarray(jnp.sum(weights, axis=1)) > 0):
        raise ValueError("every data set needs some positive weight")
    out = runtime.run_blocks(
        _batch_fitter(family, options), (angle_deg, torque_nm, weights, jnp.asarray(pw, float))
    )
    return [
        FitResult(
            family=family,
            positive_work=bool(pw[i]),
            params=params_to_dict(family, out["params"][i]),
            params_vec=np.asarray(out["params"][i]),
            rmse_nm=float(out["rmse_nm"][i]),
            max_error_nm=float(out["max_error_nm"][i]),
            start_rmse_nm=np.asarray(out["start_rmse_nm"][i]),
        )
        for i in range(len(pw))
    ]


def fit_family(
    family: str,
    angle_deg,
    torque_nm,
    positive_work: bool = False,
    weights=None,
    options: FitOptions = FitOptions(),
) -> FitResult:
    """Fit one family to one data set: [`fit_families`][] with a batch of one."""
    w = None if weights is None else np.asarray(weights)[None]
    (result,) = fit_families(
        family,
        np.asarray(angle_deg)[None],
        np.asarray(torque_nm)[None],
        [positive_work],
        w,
        options,
    )
    return result


def fit_trajectories(
    family: str,
    trajectories,
    positive_work,
    options: FitOptions = FitOptions(),
    forward_only: bool = True,
) -> list[FitResult]:
    """Fit a family to several optimal trajectories (same grid) in one call.

    **Arguments:**

    - `trajectories`: a list of `Trajectory`s (e.g. `jaxswing.problems.trajectory_of(u, problem)`).
    - `positive_work`: one bool per trajectory.
    - `forward_only`: see [`trajectory_fit_data`][].

    **Returns:** a list of [`FitResult`][]s, in order.
    """
    data = [trajectory_fit_data(t, forward_only) for t in trajectories]
    angle, torque, weights = (np.stack(x) for x in zip(*data))
    return fit_families(family, angle, torque, positive_work, weights, options)


def fit_trajectory(
    family: str,
    trajectory,
    positive_work: bool = False,
    options: FitOptions = FitOptions(),
    forward_only: bool = True,
) -> FitResult:
    """Fit a family to one optimal trajectory ([`fit_trajectories`][] with one)."""
    (result,) = fit_trajectories(family, [trajectory], [positive_work], options, forward_only)
    return result
