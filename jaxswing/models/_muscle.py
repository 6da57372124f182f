"""Hill-type muscle–tendon unit: Geyer & Herr 2010 curves, Song & Geyer 2015 RF and BF.

One muscle–tendon complex (MTC) is a contractile element (CE) in parallel with a parallel-elastic
element (PE) and a buffer element (BE), all in series with a series-elastic tendon (SE). The fibre
length `l_ce_m` is the state; the tendon takes up the rest of the MTC length, so its force follows
from the state, and the fibre velocity follows from the force balance

    F_SE + F_BE = a·f_l·f_v·F_max + F_PE·f_v

solved for `f_v` and inverted to a fibre velocity. Activation follows ȧ = (S − a)/τ.

Normalised quantities: fibre length l̃ = l_CE/l_opt, tendon strain ε = (l_SE − l_slack)/l_slack,
fibre velocity ṽ = v_CE/(v_max·l_opt) with ṽ > 0 lengthening.

Every function is pure JAX, elementwise and broadcasting, differentiable and `vmap`-able over a
batch of [`MuscleParams`][] (see [`stack_muscles`][]).

**Smoothings.** The published curves have kinks (the onsets of the elastic elements, the join
of the two force–velocity branches, the clip of the stimulation) and a singular inversion
(f_v = (F_SE + F_BE)/(a·f_l·F_max + F_PE) divides by zero at zero activation and is not invertible
above the eccentric asymptote). Each is replaced by a smooth version whose sharpness is a field of
`MuscleParams`, documented where it is used, and tested to change forces by < 1 % of F_max.
Every such function takes `smooth=False` to get the exact (kinked) published curve instead.

| what | exact | smooth | parameter | worst change |
| --- | --- | --- | --- | --- |
| SE/PE/BE onset | max(0, x)² | (softplus(k·x)/k)² | `elastic_sharpness` k = 50 | 0.03 % F_max |
| f_v branch join (in the inverse) | switch at f_v = 1 | logistic blend | `fv_join_width` 0.005 | 0.003 in f_v |
| f_v range before inversion | clip to [0, N] | softplus min at N | `fv_cap_sharpness` 500 | 0.0014 in f_v |
| activation in the f_v denominator | max(a, 1e-3) | softplus max | `activation_floor(_sharpness)` 1e-3, 1e4 | 7e-5 in a |
| stimulation clip | clip to [0.01, 1] | softplus clip | `stim_sharpness` 1000 | 7e-4 in S |

"Worst change" is the largest difference between the smooth and the exact function over the
physiological range, measured in `tests/test_muscle.py`. f_v and a multiply F_max in the active
force a·f_l·f_v·F_max, so a change of 0.003 in either is at most 0.3 % of F_max.

f_l = exp(ln 0.05·|u|³) needs no smoothing: |u|³ is twice continuously differentiable.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jax.typing import ArrayLike

from .._pytree import pytree_dataclass

_LN_005 = math.log(0.05)  # f_l falls to 5 % of its peak at l̃ = 1 ± w


@pytree_dataclass
class MuscleParams:
    """One muscle–tendon unit: its own parameters, hip geometry, the shared curve constants and
    the sharpness of every smoothing.

    All fields are pytree leaves, so a batch of muscles (`stack_muscles(RF, BF)`) or of
    perturbed subjects can be `vmap`ped.

    **Muscle (Song & Geyer 2015):**

    - `f_max_n`: maximum isometric force F_max [N].
    - `l_opt_m`: optimal fibre length l_opt [m].
    - `l_slack_m`: tendon slack length l_slack [m].
    - `v_max_lopt_s`: maximum shortening velocity v_max [l_opt/s].

    **Hip geometry (one degree of freedom, knee frozen):**

    - `moment_arm_m`: hip moment arm r [m].
    - `phi_ref_rad`: reference hip angle φ_ref [rad], with φ = π − θ.
    - `rho`: pennation/compliance factor ρ of the length change.
    - `flexion_sign`: +1 for a flexor (RF: shortens with flexion, torque +r·F), −1 for an
      extensor (BF: lengthens with flexion, torque −r·F).

    **Curve constants (Geyer & Herr 2010):**

    - `fl_width`: w, width of the force–length curve; the buffer element engages below
      l̃ = 1 − w with width w/2.
    - `fv_k`: K, curvature of the force–velocity curve.
    - `fv_n`: N, eccentric force enhancement (f_v → N at ṽ = 1).
    - `fv_ecc_factor`: 7.56, the eccentric-branch factor (the branch is
      N + (N−1)(ṽ−1)/(1 + 7.56·K·ṽ)).
    - `se_ref_strain`: ε_ref, tendon strain at F_max.
    - `tau_act_s`: activation time constant τ [s].
    - `stim_min`, `stim_max`: stimulation bounds (0.01 is the pre-stimulation).

    **Smoothings (see the module docstring):**

    - `elastic_sharpness`: k of the softplus onset of SE, PE and BE, per unit normalised stretch.
    - `fv_join_width`: width (f_v units) of the logistic blend of the two inverse f_v branches.
    - `fv_cap_sharpness`: k of the softplus cap of f_v at N before inversion.
    - `activation_floor`, `activation_floor_sharpness`: smooth lower bound of the activation in
      the f_v denominator.
    - `stim_sharpness`: k of the softplus clip of the stimulation.
    """

    f_max_n: float
    l_opt_m: float
    l_slack_m: float
    v_max_lopt_s: float
    moment_arm_m: float
    phi_ref_rad: float
    rho: float
    flexion_sign: float
    fl_width: float = 0.56
    fv_k: float = 5.0
    fv_n: float = 1.5
    fv_ecc_factor: float = 7.56
    se_ref_strain: float = 0.04
    tau_act_s: float = 0.01
    stim_min: float = 0.01
    stim_max: float = 1.0
    elastic_sharpness: float = 50.0
    fv_join_width: float = 0.005
    fv_cap_sharpness: float = 500.0
    activation_floor: float = 1e-3
    activation_floor_sharpness: float = 1e4
    stim_sharpness: float = 1000.0


RECTUS_FEMORIS = MuscleParams(
    f_max_n=1200.0,
    l_opt_m=0.08,
    l_slack_m=0.35,
    v_max_lopt_s=12.0,
    moment_arm_m=0.08,
    phi_ref_rad=math.radians(170.0),
    rho=0.3,
    flexion_sign=1.0,
)
"""Rectus femoris (hip flexor), Song & Geyer 2015."""

BICEPS_FEMORIS = MuscleParams(
    f_max_n=3000.0,
    l_opt_m=0.10,
    l_slack_m=0.31,
    v_max_lopt_s=12.0,
    moment_arm_m=0.08,
    phi_ref_rad=math.radians(150.0),
    rho=0.5,
    flexion_sign=-1.0,
)
"""Biceps femoris, Song & Geyer's hamstrings (HAM) at the hip (hip extensor)."""


def stack_muscles(*muscles: MuscleParams) -> MuscleParams:
    """Stack muscles into one `MuscleParams` whose leaves have a leading batch axis.

    **Arguments:**

    - `*muscles`: muscles with scalar leaves, e.g. `RECTUS_FEMORIS, BICEPS_FEMORIS`.

    **Returns:** a `MuscleParams` with leaves of shape `(len(muscles),)`, ready for `jax.vmap`.
    """
    return jax.tree.map(lambda *leaves: jnp.stack([jnp.asarray(x) for x in leaves]), *muscles)


# --------------------------------------------------------------------------------------------
# Smooth building blocks


def _ramp(x, sharpness):
    """softplus(k·x)/k ≈ max(0, x): C∞, above max(0, x) by at most ln2/k (at x = 0)."""
    return jax.nn.softplus(sharpness * x) / sharpness


def _smooth_max(x, lower, sharpness):
    """≈ max(x, lower), never below `lower`, within ln2/k of the exact max."""
    return lower + _ramp(x - lower, sharpness)


def _smooth_min(x, upper, sharpness):
    """≈ min(x, upper), never above `upper`, within ln2/k of the exact min."""
    return upper - _ramp(upper - x, sharpness)


def _onset_squared(x, sharpness, smooth):
    """max(0, x)², the shape of every elastic element past its onset."""
    x = _ramp(x, sharpness) if smooth else jnp.maximum(x, 0.0)
    return x * x


# --------------------------------------------------------------------------------------------
# Curves


def force_length(params: MuscleParams, l_norm: ArrayLike) -> jax.Array:
    """Force–length factor f_l = exp(ln(0.05)·|(l̃ − 1)/w|³).

    Not smoothed: |u|³ = u²·|u| has continuous first (3u|u|) and second (6|u|) derivatives, and
    JAX differentiates u²·|u| to exactly 0 at u = 0.

    **Arguments:**

    - `params`: the muscle (uses `fl_width`).
    - `l_norm`: normalised fibre length l̃ = l_CE/l_opt.

    **Returns:** f_l ∈ (0, 1], 1 at l̃ = 1 and 0.05 at l̃ = 1 ± w.
    """
    u = (jnp.asarray(l_norm) - 1.0) / params.fl_width
    return jnp.exp(_LN_005 * u * u * jnp.abs(u))


def force_velocity(params: MuscleParams, v_norm: ArrayLike) -> jax.Array:
    """Force–velocity factor f_v(ṽ), exact Geyer & Herr branches.

    f_v = (1 + ṽ)/(1 − K·ṽ) for ṽ < 0 (shortening) and N + (N − 1)(ṽ − 1)/(1 + 7.56·K·ṽ) for
    ṽ ≥ 0 (lengthening). The branches meet at f_v(0) = 1 with slopes 1 + K = 6 and
    (N − 1)(1 + 7.56·K) = 19.4: continuous, with a kink in slope. The model never evaluates
    this curve (it inverts it, see [`inverse_force_velocity`][], where the kink is smoothed), so
    it is kept exact here for reporting and tests.

    **Arguments:**

    - `params`: the muscle (uses `fv_k`, `fv_n`, `fv_ecc_factor`).
    - `v_norm`: normalised fibre velocity ṽ = v_CE/(v_max·l_opt), > 0 lengthening; the
      shortening branch is meaningful for ṽ ≥ −1 (f_v = 0 at ṽ = −1).

    **Returns:** f_v, 0 at ṽ = −1, 1 at ṽ = 0, N at ṽ = 1, → N + (N−1)/(7.56·K) as ṽ → ∞.
    """
    v = jnp.asarray(v_norm)
    k, n, c = params.fv_k, params.fv_n, params.fv_ecc_factor * params.fv_k
    # Evaluate each branch only where it is defined, so neither branch's pole leaks a NaN into
    # the gradient through `where`.
    v_con = jnp.minimum(v, 0.0)
    v_ecc = jnp.maximum(v, 0.0)
    concentric = (1.0 + v_con) / (1.0 - k * v_con)
    eccentric = n + (n - 1.0) * (v_ecc - 1.0) / (1.0 + c * v_ecc)
    return jnp.where(v < 0.0, concentric, eccentric)


def inverse_force_velocity(
    params: MuscleParams, fv: ArrayLike, *, smooth: bool = True
) -> jax.Array:
    """Normalised fibre velocity ṽ whose force–velocity factor is `fv`.

    Two guards make the inverse total and smooth:

    1. **Range cap.** The eccentric branch tends to N + (N−1)/(7.56·K) ≈ 1.513 and is not
       invertible above it, while the force balance can ask for any f_v ≥ 0 (a stretched
       tendon at low activation). f_v is capped at N = 1.5 (ṽ = 1: the fibre lengthens at
       most at v_max). Exact: `clip(fv, 0, N)`; smooth: `N − softplus(k·(N − fv))/k` with
       k = `fv_cap_sharpness` (500), below the hard cap by ≤ ln2/k = 0.0014 (0.14 % of f_v)
       and by < 1e-100 at f_v ≤ 1, so isometric states are untouched. Because the eccentric
       branch is so flat there, the cap does change the velocity at its end: f_v = N gives
       ṽ = 0.90 instead of 1 (ṽ → 1 as f_v → ∞). f_v < 0 cannot occur
       (all forces are ≥ 0) and the shortening inverse is regular down to f_v = 0 (ṽ = −1),
       so there is no lower cap.
    2. **Branch join.** The two inverse branches
       ṽ = (f − 1)/(1 + K·f) (shortening) and ṽ = (f − 1)/((N − 1) + 7.56·K·(N − f))
       (lengthening) both vanish at f = 1 but with slopes 1/6 and 1/19.4. Exact: switch at
       f = 1; smooth: blend them with the logistic weight σ((f − 1)/δ), δ = `fv_join_width`
       (0.005). Both branches are regular over [0, N] and both are 0 at f = 1, so ṽ(1) = 0
       exactly (isometric equilibria are exact); fed back through the exact f_v, the blend
       reproduces f to within 0.003 (0.3 % of the isometric force). Without the blend the
       fibre ODE's right-hand side would have a kink in slope exactly at rest, where every
       swing starts.

    **Arguments:**

    - `params`: the muscle.
    - `fv`: force–velocity factor, ≥ 0.
    - `smooth`: `False` gives the exact piecewise inverse with a hard cap.

    **Returns:** ṽ ∈ [−1, 1] (> 0 lengthening).
    """
    return _invert_capped(params, _cap_force_velocity(params, jnp.asarray(fv), smooth), smooth)


def _cap_force_velocity(params, fv, smooth):
    # Guard 1 of `inverse_force_velocity`: keep f_v below the eccentric asymptote.
    if smooth:
        return _smooth_min(fv, params.fv_n, params.fv_cap_sharpness)
    return jnp.clip(fv, 0.0, params.fv_n)


def _invert_capped(params, f, smooth):
    # Guard 2 of `inverse_force_velocity`: the two inverse branches, switched or blended at f = 1.
    k, n, c = params.fv_k, params.fv_n, params.fv_ecc_factor * params.fv_k
    concentric = (f - 1.0) / (1.0 + k * f)
    eccentric = (f - 1.0) / ((n - 1.0) + c * (n - f))
    if smooth:
        weight = jax.nn.sigmoid((f - 1.0) / params.fv_join_width)
        return concentric + weight * (eccentric - concentric)
    return jnp.where(f < 1.0, concentric, eccentric)


def series_elastic_force(
    params: MuscleParams, strain: ArrayLike, *, smooth: bool = True
) -> jax.Array:
    """Tendon (SE) force F_SE = F_max·(ε/ε_ref)² for ε > 0, 0 for a slack tendon.

    Smoothing: max(0, ε/ε_ref) → softplus(k·ε/ε_ref)/k with k = `elastic_sharpness` (50, per
    unit ε/ε_ref, i.e. 1250 per unit strain, a width of about 0.3 mm of tendon). The exact
    curve is C¹ (its stiffness is continuous, but its curvature jumps from 0 to 2F_max/ε_ref²
    at the slack length); the smooth one is C∞ and its curvature rises over about 3/k in
    ε/ε_ref to the exact value (overshooting it by at most 5 %), so it makes the tendon no
    stiffer for the integrator. Worst change 0.03 % F_max, just above ε = 0 ((ln2/k)² F_max
    = 0.02 % at ε = 0), decaying exponentially either side.

    **Arguments:**

    - `params`: the muscle.
    - `strain`: tendon strain ε = (l_SE − l_slack)/l_slack.
    - `smooth`: `False` gives the exact kinked curve.

    **Returns:** F_SE [N], ≥ 0.
    """
    x = jnp.asarray(strain) / params.se_ref_strain
    return params.f_max_n * _onset_squared(x, params.elastic_sharpness, smooth)


def parallel_elastic_force(
    params: MuscleParams, l_norm: ArrayLike, *, smooth: bool = True
) -> jax.Array:
    """Parallel-elastic (PE) force F_PE = F_max·((l̃ − 1)/w)² for l̃ > 1, 0 below l_opt.

    Smoothing: the same softplus onset as [`series_elastic_force`][], on x = (l̃ − 1)/w with
    k = `elastic_sharpness` (50); worst change 0.03 % F_max, near l̃ = 1.

    **Arguments:**

    - `params`: the muscle.
    - `l_norm`: normalised fibre length l̃.
    - `smooth`: `False` gives the exact kinked curve.

    **Returns:** F_PE [N], ≥ 0.
    """
    x = (jnp.asarray(l_norm) - 1.0) / params.fl_width
    return params.f_max_n * _onset_squared(x, params.elastic_sharpness, smooth)


def buffer_force(params: MuscleParams, l_norm: ArrayLike, *, smooth: bool = True) -> jax.Array:
    """Buffer-element (BE) force F_BE = F_max·((1 − w − l̃)/(w/2))² for l̃ < 1 − w.

    It pushes the fibre back out when it would collapse (it enters the force balance on the
    tendon side: F_SE + F_BE = F_CE + F_PE). Smoothing: softplus onset on
    x = (1 − w − l̃)/(w/2) with k = `elastic_sharpness` (50); worst change 0.03 % F_max, near
    l̃ = 1 − w.

    **Arguments:**

    - `params`: the muscle.
    - `l_norm`: normalised fibre length l̃.
    - `smooth`: `False` gives the exact kinked curve.

    **Returns:** F_BE [N], ≥ 0.
    """
    w = params.fl_width
    x = ((1.0 - w) - jnp.asarray(l_norm)) / (0.5 * w)
    return params.f_max_n * _onset_squared(x, params.elastic_sharpness, smooth)


# --------------------------------------------------------------------------------------------
# Contraction dynamics


class MuscleForces(NamedTuple):
    """The forces of one muscle–tendon unit at one state (all in N except `force_velocity`)."""

    series_elastic_n: jax.Array
    """Tendon force F_SE, the force the MTC applies to the skeleton."""
    parallel_elastic_n: jax.Array
    """Parallel-elastic force F_PE (before the f_v factor)."""
    buffer_n: jax.Array
    """Buffer-element force F_BE."""
    contractile_n: jax.Array
    """Contractile force a·f_l·f_v·F_max, with f_v from the force balance (after its cap)."""
    force_velocity: jax.Array
    """f_v = (F_SE + F_BE)/(a·f_l·F_max + F_PE), after the cap at N."""
    fiber_velocity_norm: jax.Array
    """ṽ = f_v⁻¹(f_v), > 0 lengthening."""


def _effective_activation(params, activation, smooth):
    # The f_v denominator a·f_l·F_max + F_PE vanishes at a = 0 on a short fibre (F_PE = 0); a
    # floor far below the 0.01 pre-stimulation keeps it positive. Smooth: a floor that equals
    # `a` to within e^(-k·(a − floor)) above it (exact to double precision at a ≥ 0.01).
    if smooth:
        return _smooth_max(activation, params.activation_floor, params.activation_floor_sharpness)
    return jnp.maximum(activation, params.activation_floor)


def _passive_forces(params, l_ce_m, l_mtc_m, smooth):
    l_norm = l_ce_m / params.l_opt_m
    strain = (l_mtc_m - l_ce_m - params.l_slack_m) / params.l_slack_m
    f_se = series_elastic_force(params, strain, smooth=smooth)
    f_pe = parallel_elastic_force(params, l_norm, smooth=smooth)
    f_be = buffer_force(params, l_norm, smooth=smooth)
    return l_norm, f_se, f_pe, f_be


def element_forces(
    params: MuscleParams,
    activation: ArrayLike,
    l_ce_m: ArrayLike,
    l_mtc_m: ArrayLike,
    *,
    smooth: bool = True,
) -> MuscleForces:
    """All forces of the muscle–tendon unit and the fibre velocity they imply.

    The tendon length is l_SE = l_MTC − l_CE (the fibre is in series with the tendon, pennation
    folded into ρ). The force balance F_SE + F_BE = a·f_l·f_v·F_max + F_PE·f_v gives
    f_v = (F_SE + F_BE)/(a·f_l·F_max + F_PE) (f_v multiplies the PE term too, as in Geyer &
    Herr's implementation: PE then acts as a damped spring), with the activation floored (see
    `activation_floor`), capped and inverted by [`inverse_force_velocity`][].

    **Arguments:**

    - `params`: the muscle.
    - `activation`: a ∈ [0, 1].
    - `l_ce_m`: fibre length l_CE [m].
    - `l_mtc_m`: muscle–tendon length l_MTC [m].
    - `smooth`: `False` uses every exact (kinked) curve and hard guard.

    **Returns:** a [`MuscleForces`][].
    """
    activation = jnp.asarray(activation)
    l_ce_m = jnp.asarray(l_ce_m)
    l_norm, f_se, f_pe, f_be = _passive_forces(params, l_ce_m, jnp.asarray(l_mtc_m), smooth)
    isometric_active_n = (
        _effective_activation(params, activation, smooth) * force_length(params, l_norm)
    ) * params.f_max_n
    fv = _cap_force_velocity(params, (f_se + f_be) / (isometric_active_n + f_pe), smooth)
    v_norm = _invert_capped(params, fv, smooth)
    return MuscleForces(
        series_elastic_n=f_se,
        parallel_elastic_n=f_pe,
        buffer_n=f_be,
        contractile_n=isometric_active_n * fv,
        force_velocity=fv,
        fiber_velocity_norm=v_norm,
    )


def fiber_velocity(
    params: MuscleParams,
    activation: ArrayLike,
    l_ce_m: ArrayLike,
    l_mtc_m: ArrayLike,
    *,
    smooth: bool = True,
) -> jax.Array:
    """Contraction dynamics: the fibre velocity dl_CE/dt that balances the forces.

    dl_CE/dt = ṽ·v_max·l_opt with ṽ from [`element_forces`][]. Zero exactly at the
    [`isometric_fiber_length`][].

    **Arguments:**

    - `params`: the muscle.
    - `activation`: a ∈ [0, 1].
    - `l_ce_m`: fibre length l_CE [m].
    - `l_mtc_m`: muscle–tendon length l_MTC [m].
    - `smooth`: `False` uses the exact curves.

    **Returns:** dl_CE/dt [m/s], > 0 lengthening, within ±v_max·l_opt.
    """
    v_norm = element_forces(params, activation, l_ce_m, l_mtc_m, smooth=smooth).fiber_velocity_norm
    return v_norm * params.v_max_lopt_s * params.l_opt_m


def muscle_force(
    params: MuscleParams, l_ce_m: ArrayLike, l_mtc_m: ArrayLike, *, smooth: bool = True
) -> jax.Array:
    """Force the muscle–tendon unit transmits, F_SE(l_MTC − l_CE) [N].

    **Arguments:**

    - `params`: the muscle.
    - `l_ce_m`: fibre length l_CE [m].
    - `l_mtc_m`: muscle–tendon length l_MTC [m].
    - `smooth`: `False` uses the exact tendon curve.

    **Returns:** F_SE [N], ≥ 0.
    """
    strain = (jnp.asarray(l_mtc_m) - jnp.asarray(l_ce_m) - params.l_slack_m) / params.l_slack_m
    return series_elastic_force(params, strain, smooth=smooth)


def _isometric_residual(params, activation, l_ce_m, l_mtc_m, smooth):
    # F_SE + F_BE − (a·f_l·F_max + F_PE): zero where f_v = 1, i.e. where the fibre is at rest.
    # Decreasing in l_CE (longer fibre: slacker tendon, less buffer, more PE) except where
    # −a·f_l' outweighs the tendon and PE stiffness, which for RF and BF needs f_l below about
    # 0.07·a, i.e. fibre lengths far from l_opt: the bisection below relies on one sign change.
    l_norm, f_se, f_pe, f_be = _passive_forces(params, l_ce_m, l_mtc_m, smooth)
    active = _effective_activation(params, activation, smooth) * force_length(params, l_norm)
    return f_se + f_be - active * params.f_max_n - f_pe


@functools.partial(jax.jit, static_argnames=("iterations", "smooth"))
def isometric_fiber_length(
    params: MuscleParams,
    activation: ArrayLike,
    l_mtc_m: ArrayLike,
    *,
    iterations: int = 60,
    smooth: bool = True,
) -> jax.Array:
    """Fibre length at which the muscle is in isometric equilibrium (f_v = 1, ṽ = 0).

    Solves F_SE + F_BE = a·f_l·F_max + F_PE for l_CE: the initial fibre length of a swing from
    rest. The root is bracketed in [0.2·l_opt, max(l_MTC − l_slack, l_opt) + 0.1·l_opt] (at the
    lower end the buffer element wins, at the upper end the tendon is slack and PE or the
    active force wins) and found by `iterations` bisection steps (60 halve the bracket to below
    1e-17 m). Bisection has no useful derivative, so it runs on stopped gradients and one
    Newton step from its root carries the implicit-function derivative
    dl/dp = −(∂r/∂p)/(∂r/∂l): `jax.grad` through this function is exact. Jitted (the
    bisection loop would otherwise be retraced on every eager call).

    **Arguments:**

    - `params`: the muscle.
    - `activation`: constant activation a.
    - `l_mtc_m`: muscle–tendon length l_MTC [m].
    - `iterations`: bisection steps (static).
    - `smooth`: `False` solves with the exact curves.

    **Returns:** l_CE [m] with [`fiber_velocity`][] ≈ 0.
    """
    activation = jnp.asarray(activation)
    l_mtc_m = jnp.asarray(l_mtc_m)

    def residual(p, a, l_ce, l_mtc):
        return _isometric_residual(p, a, l_ce, l_mtc, smooth)

    p0, a0, lm0 = jax.lax.stop_gradient((params, activation, l_mtc_m))
    shape = jnp.broadcast_shapes(jnp.shape(a0), jnp.shape(lm0), jnp.shape(p0.l_opt_m))
    lo = jnp.broadcast_to(0.2 * p0.l_opt_m, shape)
    hi = jnp.broadcast_to(jnp.maximum(lm0 - p0.l_slack_m, p0.l_opt_m) + 0.1 * p0.l_opt_m, shape)

    def bisect(_, bracket):
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        positive = residual(p0, a0, mid, lm0) > 0.0  # root lies at longer fibres
        return jnp.where(positive, mid, lo), jnp.where(positive, hi, mid)

    lo, hi = lax.fori_loop(0, iterations, bisect, (lo, hi))
    root = jax.lax.stop_gradient(0.5 * (lo + hi))
    # One Newton step at the converged root: its value moves by ~r/r' ≈ 0, its derivative with
    # respect to (params, activation, l_mtc) is the implicit-function derivative.
    r = residual(params, activation, root, l_mtc_m)
    dr_dl = jax.lax.stop_gradient(_elementwise_grad(residual, p0, a0, root, lm0))
    return root - r / dr_dl


def _elementwise_grad(residual, params, activation, l_ce, l_mtc):
    # ∂r/∂l_CE for scalar or batched inputs: r is elementwise in l_CE, so the gradient of its
    # sum is the diagonal of the Jacobian.
    return jax.grad(lambda l: jnp.sum(residual(params, activation, l, l_mtc)))(l_ce)


# --------------------------------------------------------------------------------------------
# Geometry and activation


def mtc_length(params: MuscleParams, theta_rad: ArrayLike) -> jax.Array:
    """Muscle–tendon length at hip flexion θ: l_slack + l_opt + s·ρ·r·(φ − φ_ref), φ = π − θ.

    s = `flexion_sign`: the flexor (RF, s = +1) shortens as θ grows, the extensor (BF, s = −1)
    lengthens.

    **Arguments:**

    - `params`: the muscle.
    - `theta_rad`: hip flexion angle θ [rad], 0 = thigh vertical, positive forward.

    **Returns:** l_MTC [m].
    """
    phi = jnp.pi - jnp.asarray(theta_rad)
    return (
        params.l_slack_m
        + params.l_opt_m
        + params.flexion_sign * params.rho * params.moment_arm_m * (phi - params.phi_ref_rad)
    )


def hip_torque(params: MuscleParams, force_n: ArrayLike) -> jax.Array:
    """Signed hip torque of a muscle force, positive = flexion: s·r·F.

    RF gives +r·F and BF −r·F, so the biological torque τ_b = τ_RF − τ_BF (with τ_BF the extensor's
    magnitude; docs/models.md, "Conventions") is the *sum*
    `hip_torque(RF, F_RF) + hip_torque(BF, F_BF)`.

    **Arguments:**

    - `params`: the muscle.
    - `force_n`: muscle–tendon force F [N] (from [`muscle_force`][]).

    **Returns:** torque [N·m], positive = flexion.
    """
    return params.flexion_sign * params.moment_arm_m * jnp.asarray(force_n)


def clip_stimulation(params: MuscleParams, stim: ArrayLike, *, smooth: bool = True) -> jax.Array:
    """Stimulation S limited to [`stim_min`, `stim_max`] = [0.01, 1].

    Smooth: `stim_min + softplus(k·(S − stim_min))/k − softplus(k·(S − stim_max))/k`, k =
    `stim_sharpness` (1000): within ln2/k = 7e-4 of the hard clip (0.07 % of full activation,
    so ≤ 0.07 % of F_max in active force) and it keeps a small gradient when the controller
    saturates, which gain calibration by gradient needs. A stimulation of 0 (a muscle the
    controller switches off) gives 0.01 to within 5e-8.

    **Arguments:**

    - `params`: the muscle.
    - `stim`: requested stimulation S (any real).
    - `smooth`: `False` gives the hard clip.

    **Returns:** S within [0.01, 1] (the smooth version may exceed 0.01 by ≤ 7e-4 near the
    lower bound).
    """
    s = jnp.asarray(stim)
    if not smooth:
        return jnp.clip(s, params.stim_min, params.stim_max)
    k = params.stim_sharpness
    return params.stim_min + _ramp(s - params.stim_min, k) - _ramp(s - params.stim_max, k)


def activation_rate(
    params: MuscleParams, activation: ArrayLike, stim: ArrayLike, *, smooth: bool = True
) -> jax.Array:
    """First-order activation dynamics ȧ = (S − a)/τ with S from [`clip_stimulation`][].

    **Arguments:**

    - `params`: the muscle (uses `tau_act_s` and the stimulation bounds).
    - `activation`: a.
    - `stim`: requested stimulation S.
    - `smooth`: `False` uses the hard clip of S.

    **Returns:** da/dt [1/s].
    """
    s = clip_stimulation(params, stim, smooth=smooth)
    return (s - jnp.asarray(activation)) / params.tau_act_s
