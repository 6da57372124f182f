"""Angle-based torque profile families RMS, PKK and DISMM (docs/models.md, "Families"), in JAX.

A profile is torque as a function of hip angle, applied on the forward swing only. Angles are in
degrees here, as in the profile JSON (`hardware_bridge/profile.schema.json`), so that a parameter
vector *is* the file's `params`; [`family_torque_rad`][] and [`forward_swing_torque`][] take the
simulation's radians. The formulas are exactly those of `hardware_bridge.profile.evaluate_profile`
(the numpy evaluator the Pi runs), so the two agree to round-off (tests/test_export.py checks 1e-9
N·m):

| family | params (order of the vector) | torque τ(θ), θ clipped to the swing [start, end] |
| --- | --- | --- |
| `rms` | P1, P2, P3 (N·m), L (deg) | piecewise linear through (start, P1), (L, P2), (end, P3) |
| `pkk` | V1, V2 (N·m), S, W (deg) | V1 + (V2 − V1)·½·(1 + tanh((θ − S)/W)) |
| `dismm` | D1..D4 (N·m), C1, C2 (deg) | piecewise linear through (start, D1), (C1, D2), (C2, D3), (end, D4) |

The PKK width W is part of the profile (the bridge reads it from the file) but not a free
parameter: fits and re-optimisations hold it at [`DEFAULT_PKK_WIDTH_DEG`][] = 2°, a step whose
10–90 % rise spans 4.4° of a 50° swing: sharp enough for the near bang-bang peak-cost optimum,
smooth enough that the gradient w.r.t. S carries information and that encoder noise of a few
tenths of a degree does not chatter the torque.

Each family has a positive-work twin (`positive_work=True`): every torque parameter ≥ 0. Linear
interpolation and the smooth step are convex combinations of their torque parameters, so the
whole curve is then ≥ 0, which on the forward swing (ω > 0) is τ·ω ≥ 0.

**Reparametrisation.** [`from_unconstrained`][] maps any z ∈ Rⁿ (n = number of free parameters,
W excluded) onto a feasible parameter vector, smoothly, for gradient-based optimisation:

- general torques τ = M·tanh(z), in (−M, M); positive-work torques τ = M·sigmoid(z), in (0, M);
  M = `FamilyBounds.max_torque_nm` (default the motor's 25 N·m);
- the k locations (L; S; C1 < C2) split the swing into k + 1 gaps, each at least
  `min_gap_deg` (1°): gaps = gap + (span − (k+1)·gap)·softmax(z_1..z_k, 0), locations =
  start + cumulative gaps. Every z gives locations inside the swing, in order, ≥ 1° apart.

[`to_unconstrained`][] inverts it (clipping a hair inside the bounds, so a parameter on a bound
maps to a large but finite z).

The evaluation and reparametrisation functions are jitted (the family name and the bounds are
static), so eager calls compile once per family and input shape.

**Gradients.** The piecewise-linear families are written as an explicit segment formula (pick
the segment by comparisons, then slope·(θ − x₀) + f₀) rather than `jnp.interp`, so that the
derivative w.r.t. the locations L, C1, C2 is the exact one inside each segment, and at a knot
exactly it is the (finite) one-sided derivative of the segment above it.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from hardware_bridge.motor_config import default_motor_config
from hardware_bridge.profile import DEFAULT_SWING_DEG, FAMILY_PARAMS

from ..models import FORWARD_GATE_WIDTH_RAD_S, forward_gate

FAMILIES = ("rms", "pkk", "dismm")
# The bridge owns the contract: torque and location names come from its table.
TORQUE_NAMES = {f: FAMILY_PARAMS[f][0] for f in FAMILIES}
LOCATION_NAMES = {f: FAMILY_PARAMS[f][1] for f in FAMILIES}
PARAM_NAMES = {
    f: TORQUE_NAMES[f] + LOCATION_NAMES[f] + (("W",) if f == "pkk" else ()) for f in FAMILIES
}
FREE_PARAM_NAMES = {f: TORQUE_NAMES[f] + LOCATION_NAMES[f] for f in FAMILIES}

DEFAULT_PKK_WIDTH_DEG = 2.0
DEFAULT_MIN_GAP_DEG = 1.0
MOTOR_MAX_TORQUE_NM = default_motor_config().max_torque_nm  # AK70-10: 25 N·m


def _check_family(family: str) -> None:
    if family not in FAMILIES:
        raise ValueError(f"unknown profile family {family!r}; choose from {', '.join(FAMILIES)}")


def param_names(family: str) -> tuple[str, ...]:
    """Names of a family's parameter vector, in order (the profile JSON's `params` keys)."""
    _check_family(family)
    return PARAM_NAMES[family]


def free_param_names(family: str) -> tuple[str, ...]:
    """Names of the parameters that fits and optimisations vary (PKK's W is held fixed)."""
    _check_family(family)
    return FREE_PARAM_NAMES[family]


def params_from_dict(family: str, params: Mapping, pkk_width_deg: float = DEFAULT_PKK_WIDTH_DEG):
    """A parameter vector (jnp, float64) from a `params` mapping keyed by the JSON names.

    **Arguments:**

    - `family`: one of `FAMILIES`.
    - `params`: mapping name → value; extra keys are an error, a missing PKK `W` takes
      `pkk_width_deg`.

    **Returns:** a `(len(param_names(family)),)` array.
    """
    names = param_names(family)
    extra = set(params) - set(names)
    if extra:
        raise ValueError(f"unknown {family} parameters {sorted(extra)}; expected {names}")
    values = []
    for name in names:
        if name == "W" and name not in params:
            values.append(pkk_width_deg)
        elif name not in params:
            raise ValueError(f"missing {family} parameter {name!r}; expected {names}")
        else:
            values.append(params[name])
    return jnp.asarray(np.asarray(values, dtype=float))


def params_to_dict(family: str, params) -> dict[str, float]:
    """The JSON `params` mapping (Python floats) of a parameter vector."""
    values = np.asarray(params, dtype=float)
    names = param_names(family)
    if values.shape != (len(names),):
        raise ValueError(f"{family} needs a vector of {len(names)} ({names}), got {values.shape}")
    return {name: float(v) for name, v in zip(names, values)}


# --------------------------------------------------------------------------- evaluation


def _piecewise_linear(theta, xp, fp):
    """Linear interpolation through (xp, fp) at θ ∈ [xp[0], xp[-1]], segment by segment.

    Same arithmetic as `np.interp` (slope·(θ − x₀) + f₀ on the segment with x₀ ≤ θ < x₁), and
    differentiable w.r.t. xp: only the selected segment enters, so the gradient never sees
    another segment's (possibly degenerate) denominator.
    """
    seg = jnp.sum(theta[..., None] >= xp[1:-1], axis=-1)
    x0, x1 = xp[seg], xp[seg + 1]
    f0, f1 = fp[seg], fp[seg + 1]
    dx = x1 - x0
    slope = (f1 - f0) / jnp.where(dx > 0, dx, 1.0)  # dx ≤ 0 only for infeasible params
    return slope * (theta - x0) + f0


def _softplus_ramp(x, width):
    """max(x, 0) rounded over `width`: width·softplus(x/width)."""
    return width * jax.nn.softplus(x / width)


def _piecewise_linear_smoothed(theta, xp, fp, width):
    """`_piecewise_linear` with each interior kink rounded by a softplus of `width` (deg):
    f₀ + s₀(θ − x₀) + Σᵢ (sᵢ − sᵢ₋₁)·w·softplus((θ − xᵢ)/w). It differs from the exact
    interpolation by at most w·ln 2·|Δs| near a kink, and its curvature no longer jumps
    when a kink crosses an integrator step, which is what stalls Newton's method."""
    dx = jnp.diff(xp)
    slopes = jnp.diff(fp) / jnp.where(dx > 0, dx, 1.0)
    ramps = _softplus_ramp(theta[..., None] - xp[1:-1], width)
    return fp[0] + slopes[0] * (theta - xp[0]) + ramps @ jnp.diff(slopes)


@functools.partial(jax.jit, static_argnames=("family", "smoothing_deg"))
def family_torque(
    family: str, params, angle_deg, swing_deg=DEFAULT_SWING_DEG, smoothing_deg: float = 0.0
):
    """Torque (N·m) of a family profile at hip angle `angle_deg` (deg), in JAX.

    **Arguments:**

    - `family`: `"rms"`, `"pkk"` or `"dismm"` (static).
    - `params`: parameter vector in `param_names(family)` order (N·m and deg).
    - `angle_deg`: scalar or array of angles; clipped to the swing first, as the bridge does.
    - `swing_deg`: (start, end) of the forward swing, the fixed end anchors.
    - `smoothing_deg`: 0 (the default) for the exact profile that is exported and played;
      > 0 rounds the piecewise-linear kinks (`_piecewise_linear_smoothed`) and the clip to
      the swing over that angle (for optimisation only).

    **Returns:** torque with the shape of `angle_deg`. Differentiable w.r.t. `params` and
    `angle_deg` everywhere (finite one-sided derivatives at the knots).
    """
    _check_family(family)
    params = jnp.asarray(params, dtype=float)
    start, end = (jnp.asarray(s, dtype=float) for s in swing_deg)
    theta = jnp.asarray(angle_deg, dtype=float)
    if smoothing_deg > 0:  # a soft clip: the hard one is a kink where the leg leaves the swing
        ramp = functools.partial(_softplus_ramp, width=smoothing_deg)
        theta = theta - ramp(theta - end) + ramp(start - theta)
    else:
        theta = jnp.clip(theta, start, end)
    if family == "pkk":
        v1, v2, s, w = params[0], params[1], params[2], params[3]
        return v1 + (v2 - v1) * 0.5 * (1.0 + jnp.tanh((theta - s) / w))
    n_torque = len(TORQUE_NAMES[family])
    xp = jnp.concatenate([start[None], params[n_torque:], end[None]])
    if smoothing_deg > 0:
        return _piecewise_linear_smoothed(theta, xp, params[:n_torque], smoothing_deg)
    return _piecewise_linear(theta, xp, params[:n_torque])


@functools.partial(jax.jit, static_argnames=("family", "smoothing_deg"))
def family_torque_rad(
    family: str, params, angle_rad, swing_deg=DEFAULT_SWING_DEG, smoothing_deg: float = 0.0
):
    """[`family_torque`][] at an angle in radians (the simulation's unit)."""
    return family_torque(family, params, jnp.degrees(angle_rad), swing_deg, smoothing_deg)


@functools.partial(jax.jit, static_argnames=("family",))
def forward_swing_torque(
    family: str,
    params,
    angle_rad,
    omega_rad_s,
    swing_deg=DEFAULT_SWING_DEG,
    gate_width_rad_s: float = FORWARD_GATE_WIDTH_RAD_S,
):
    """The torque a family profile applies in simulation: on the forward swing only.

    **Arguments:**

    - `family`, `params`, `swing_deg`: as in [`family_torque`][].
    - `angle_rad`, `omega_rad_s`: hip angle (rad) and angular velocity (rad/s).
    - `gate_width_rad_s`: width w of the gate ([`forward_gate`][]), default 0.175 rad/s.

    **Returns:** τ(θ)·gate(ω) in N·m. For a positive-work profile τ ≥ 0, so the power τ·gate·ω
    is ≥ 0 everywhere.
    """
    return family_torque_rad(family, params, angle_rad, swing_deg) * forward_gate(
        omega_rad_s, gate_width_rad_s
    )


# --------------------------------------------------------------------------- bounds


@dataclasses.dataclass(frozen=True)
class FamilyBounds:
    """Feasible set of the free parameters (hashable: pass it as a static argument).

    - `swing_deg`: the swing (start, end); locations stay strictly inside.
    - `max_torque_nm`: |torque parameter| < this (positive work: 0 < τ < this).
    - `min_gap_deg`: smallest distance between consecutive anchors, swing ends included.
    - `pkk_width_deg`: the fixed PKK step width W put into every PKK vector.
    """

    swing_deg: tuple[float, float] = DEFAULT_SWING_DEG
    max_torque_nm: float = MOTOR_MAX_TORQUE_NM
    min_gap_deg: float = DEFAULT_MIN_GAP_DEG
    pkk_width_deg: float = DEFAULT_PKK_WIDTH_DEG

    def __post_init__(self):
        start, end = self.swing_deg
        k = 2  # the most locations of any family
        if not (self.max_torque_nm > 0 and self.pkk_width_deg > 0 and self.min_gap_deg >= 0):
            raise ValueError(f"invalid bounds {self}")
        if not end - start > (k + 1) * self.min_gap_deg:
            raise ValueError(f"swing {self.swing_deg} too short for gaps of {self.min_gap_deg} deg")


def n_free(family: str) -> int:
    """Number of free (unconstrained) parameters of a family."""
    return len(free_param_names(family))


@functools.partial(jax.jit, static_argnames=("family", "bounds"))
def from_unconstrained(family: str, z, positive_work=False, bounds: FamilyBounds = FamilyBounds()):
    """Map z ∈ Rⁿ to a feasible parameter vector (module docstring, "Reparametrisation").

    **Arguments:**

    - `family`: static family name.
    - `z`: `(n_free(family),)` unconstrained values: torques first, then locations.
    - `positive_work`: bool or traced 0/1 scalar (so a batch can mix work modes).
    - `bounds`: the feasible set.

    **Returns:** the full parameter vector (PKK's W = `bounds.pkk_width_deg` appended).
    """
    z = jnp.asarray(z, dtype=float)
    n_torque = len(TORQUE_NAMES[family])
    m = bounds.max_torque_nm
    zt, zl = z[:n_torque], z[n_torque:]
    torques = jnp.where(jnp.asarray(positive_work) > 0.5, m * jax.nn.sigmoid(zt), m * jnp.tanh(zt))
    start, end = bounds.swing_deg
    k = zl.shape[0]
    free = (end - start) - (k + 1) * bounds.min_gap_deg
    gaps = bounds.min_gap_deg + free * jax.nn.softmax(jnp.concatenate([zl, jnp.zeros(1)]))
    locations = start + jnp.cumsum(gaps[:k])
    parts = [torques, locations]
    if family == "pkk":
        parts.append(jnp.full(1, bounds.pkk_width_deg))
    return jnp.concatenate(parts)


@functools.partial(jax.jit, static_argnames=("family", "bounds", "eps"))
def to_unconstrained(
    family: str, params, positive_work=False, bounds: FamilyBounds = FamilyBounds(), eps=1e-9
):
    """Inverse of [`from_unconstrained`][]: z for a feasible parameter vector.

    Values on or beyond a bound are first moved `eps` (relative) inside it, so z stays finite.
    PKK's W is dropped (it is not free).

    **Returns:** `(n_free(family),)` array.
    """
    params = jnp.asarray(params, dtype=float)
    n_torque = len(TORQUE_NAMES[family])
    k = len(LOCATION_NAMES[family])
    m = bounds.max_torque_nm
    q = params[:n_torque] / m
    z_pw = jax.scipy.special.logit(jnp.clip(q, eps, 1 - eps))
    z_gen = jnp.arctanh(jnp.clip(q, -1 + eps, 1 - eps))
    zt = jnp.where(jnp.asarray(positive_work) > 0.5, z_pw, z_gen)
    start, end = bounds.swing_deg
    free = (end - start) - (k + 1) * bounds.min_gap_deg
    xp = jnp.concatenate([jnp.full(1, start), params[n_torque : n_torque + k], jnp.full(1, end)])
    shares = jnp.clip((jnp.diff(xp) - bounds.min_gap_deg) / free, eps, None)
    zl = jnp.log(shares[:k]) - jnp.log(shares[k])
    return jnp.concatenate([zt, zl])


def is_feasible(
    family: str, params, positive_work=False, bounds: FamilyBounds = FamilyBounds(), tol=1e-9
) -> bool:
    """Whether a parameter vector lies in the bounds: torques within ±M (PW: [0, M]),
    locations inside the swing, ordered, `min_gap_deg` apart (all to `tol`), PKK W > 0."""
    p = np.asarray(params, dtype=float)
    n_torque = len(TORQUE_NAMES[family])
    k = len(LOCATION_NAMES[family])
    torques = p[:n_torque]
    lo = 0.0 if positive_work else -bounds.max_torque_nm
    ok = bool(np.all(torques >= lo - tol) and np.all(torques <= bounds.max_torque_nm + tol))
    start, end = bounds.swing_deg
    gaps = np.diff(np.concatenate([[start], p[n_torque : n_torque + k], [end]]))
    ok &= bool(np.all(gaps >= bounds.min_gap_deg - tol))
    if family == "pkk":
        ok &= bool(p[3] > 0)
    return ok and bool(np.all(np.isfinite(p)))
