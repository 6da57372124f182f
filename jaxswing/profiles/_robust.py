"""Robust re-optimisation of family profiles: designed for a population of subjects.

The nominal re-optimisation (`_reoptimise`) tunes a family's parameters for one calibrated
subject; the validation then judges them on perturbed ones. Here the design itself sees the
variability: per subject i of a distribution, the loss is eq. 3 on that subject divided by
its own unassisted ∫τ_b² dt,

    L_i(p) = (w·∫τ_b,i² dt + (1 − w)·∫τ² dt/Δt²) / ∫τ_b,i,unassisted² dt,

(the nominal problem's objective, same `DEFAULT_W`; dividing by each subject's own scale
weighs every subject alike, as PR does), and the design minimises either its mean E[L]
(`"mean"`) or its CVaR at α = 0.9 (`"cvar90"`, Rockafellar–Uryasev: over (p, t),
t + E[(L − t)₊]/(1 − α), whose minimum over t is the mean of the worst tenth of L).

**Distribution.** The validation's population ([`design_populations`][]):
`perturbed_subjects` (leg mass, RF and BF strength, PID gains, start angle, the rear stop
following the start) with every spread multiplied by `spread_scale` (default `SPREAD_SCALE` = 2:
the model knows a person less well than the validation's spreads say), each subject then
recalibrated to the metronome (its own PID gains, `recalibrated_subjects`), those who cannot
meet the timing dropped as in the validation. Seeds: subjects are drawn inside
`perturbed_subjects`, seed = `TRAIN_SEED` + frequency index for the stochastic gradient's
stream and `HELD_OUT_SEED` + index for the held-out judges (independent draws,
`numpy.random.default_rng(seed)`), `SAA_SEED` + index for the sample-average set (a scrambled
Sobol set by default, `RobustOptions.saa_sampling`); the three never overlap, and every
family at one frequency sees the same subjects (common random numbers).

**Two solvers that check each other.**

- [`optax_reoptimise`][]: Adam (optax) with a warm-up + cosine schedule, the torques projected
  onto their bounds (positive work: τ ≥ 0) after every step and the locations in the softmax
  coordinates of `_families.from_unconstrained` (every iterate feasible), each step on a fresh minibatch of subjects (a slice of a pre-drawn stream, never
  reused), `vmap`ped over them; the CVaR's t is one more variable. The swing row (below) is
  kept by an augmented Lagrangian with a stochastic multiplier update, and a design that
  still ends past it is moved onto it by Newton steps on the stream's last subjects
  (`adam_program`).
- [`saa_reoptimise`][]: the sample-average problem on a fixed set of subjects, solved by the
  project's interior-point method (`nlp.solve_batch`) with the nominal problem's bound rows
  and swing row (the mean end angle ≥ θT − `SWING_MARGIN_DEG`: with one subject, or zero
  spread, it is the nominal problem). It is an `nlp.EnsembleProblem`: every subject the
  nominal re-optimisation's shooting problem on that subject, the profile shared, so the
  solver takes each subject's exact derivatives with the nominal solve's shooting machinery
  (`vmap`ped over subjects) instead of a black-box Hessian through all the rollouts. For CVaR
  the epigraph form adds t and one u_i ≥ max(L_i − t, 0) per subject.

Both minimise the exact same per-subject loss under the same swing row and bounds, with the
profile's kinks rounded over `SMOOTHING_DEG` as in the nominal solve (the exported profile is
the exact one). The swing row matters: at 0.8 NF the nominal general-work optima end on it
(θ(T) = θT − 1°), and an Adam run without it moved off that row to a different design.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .. import nlp, runtime
from .._float64 import require_float64
from .._pytree import pytree_dataclass
from ..models import DEFAULT_SUBSTEPS, MuscleLeg
from ._families import (
    FAMILIES,
    TORQUE_NAMES,
    from_unconstrained,
    n_free,
    params_to_dict,
    to_unconstrained,
)
from ._reoptimise import (
    BOUNDS,
    N_PAD,
    REOPT_OPTIONS,
    SMOOTHING_DEG,
    FamilyProblem,
    _params,
    _unused,
    family_terms,
    onehot,
    padded_start,
    shooting_problem,
)
from ._validate import SAMPLINGS, SPREADS, perturbed_subjects

SPREAD_SCALE = 2.0
ALPHA = 0.9
OBJECTIVES = ("mean", "cvar90")
TRAIN_SEED = 26_000
SAA_SEED = 26_100
HELD_OUT_SEED = 26_200
RESTORE_ITERATIONS = 3


@dataclasses.dataclass(frozen=True)
class RobustOptions:
    """How a robust design is made (hashable: its solver programs are cached on it).

    - `objective`: `"mean"` (E[L]) or `"cvar90"` (CVaR of L at `ALPHA`).
    - `spread_scale`: multiplies every spread of the validation's population.
    - `steps`, `batch`: Adam steps and fresh subjects per step.
    - `learning_rate`, `warmup_steps`, `final_lr_fraction`: the schedule (linear warm-up to
      the peak, cosine decay to `final_lr_fraction` of it), in Adam's variables (a torque, in
      units of the motor limit M, moves by about M·lr per step; `_adam_params`).
    - `saa_subjects`, `saa_sampling`: the sample-average set's size and how it is drawn
      (`perturbed_subjects`' `sampling`: a Sobol set spreads its subjects evenly over the
      distribution, so its average is nearer the population's than an independent draw's).
    - `swing_penalty`: ρ of Adam's augmented Lagrangian for the swing row (per rad²).
    - `restore_subjects`: the stream's last subjects on which a design past the swing row is
      moved back onto it (`adam_program`).
    - `average_fraction`: the design is the mean of Adam's iterates over this last share of
      its steps (Polyak–Ruppert tail averaging: the last iterate carries the last minibatches'
      noise).
    - `substeps`: RK4 steps per knot (the nominal solve's 40).
    """

    objective: str = "mean"
    spread_scale: float = SPREAD_SCALE
    steps: int = 400
    batch: int = 8
    learning_rate: float = 0.03
    warmup_steps: int = 10
    final_lr_fraction: float = 0.03
    saa_subjects: int = 64
    saa_sampling: str = "sobol"
    swing_penalty: float = 100.0
    restore_subjects: int = 256
    average_fraction: float = 0.25
    substeps: int = DEFAULT_SUBSTEPS

    def __post_init__(self):
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective {self.objective!r}: choose from {OBJECTIVES}")
        if self.saa_sampling not in SAMPLINGS:
            raise ValueError(f"saa_sampling {self.saa_sampling!r}: choose from {SAMPLINGS}")
        if (
            self.spread_scale < 0
            or self.steps < 1
            or self.batch < 1
            or self.saa_subjects < 1
            or not 0 < self.average_fraction <= 1
        ):
            raise ValueError(f"invalid robust options {self}")


def design_spreads(spread_scale: float = SPREAD_SCALE) -> dict:
    """The validation's spreads (`_validate.SPREADS`), each times `spread_scale`."""
    return {k: spread_scale * v for k, v in SPREADS.items()}


# Draws beyond n, so that n subjects remain after those who cannot meet the metronome timing
# are dropped (at 2× the validation's spreads, 2–3 % of subjects; measured).
EXTRA_DRAWS = 0.15


class PopulationRequest(NamedTuple):
    """One population of [`design_populations`][]: `n` subjects around the calibrated nominal
    `model` at `freq_factor`, drawn with `seed` by `sampling` (`perturbed_subjects`)."""

    model: MuscleLeg
    freq_factor: float
    n: int
    seed: int
    sampling: str = "random"


def design_populations(requests, spread_scale: float = SPREAD_SCALE):
    """Populations of the design distribution, all recalibrated in one batched calibration.

    Each request, a [`PopulationRequest`][] or a tuple `(model, freq_factor, n, seed[,
    sampling])`, draws subjects around the calibrated nominal `model` with
    `perturbed_subjects` (spreads × `spread_scale`, the request's seed and sampling),
    gives each its own PID gains for the metronome at `freq_factor`
    (`_validate.recalibrated_subjects`, as the validation's population), and keeps the first n
    whose unassisted swing meets the timing (`EXTRA_DRAWS` more are drawn for those who do
    not).

    **Returns:** one `(subjects, scales)` per request: a `MuscleLeg` batch (leading axis n) and
    the (n,) unassisted ∫τ_b² dt of each (eq. 3's per-subject scale).
    """
    from ..problems import unassisted_scale
    from ._validate import recalibrated_subjects

    spreads = design_spreads(spread_scale)
    requests = [PopulationRequest(*r) for r in requests]
    drawn, ks = [], []
    for model, k, n, seed, sampling in requests:
        m = n + math.ceil(EXTRA_DRAWS * n) + 4
        drawn.append(perturbed_subjects(model, m, seed=seed, spreads=spreads, sampling=sampling))
        ks.append(np.full(m, float(k)))
    everyone = jax.tree.map(lambda *xs: jnp.concatenate(xs), *drawn)
    calibrated, meets, _ = recalibrated_subjects(everyone, np.concatenate(ks))
    scales_all = np.asarray(unassisted_scale(calibrated))
    out, start = [], 0
    for (_, k, n, seed, _), ki in zip(requests, ks):
        rows = np.arange(start, start + ki.shape[0])
        start += ki.shape[0]
        keep = rows[meets[rows]][:n]
        if keep.shape[0] < n:
            raise RuntimeError(
                f"design population (seed {seed}, {k:g} NF): only {keep.shape[0]} of "
                f"{rows.shape[0]} drawn subjects meet the metronome timing, {n} wanted"
            )
        out.append(
            (jax.tree.map(lambda x, keep=keep: x[keep], calibrated), jnp.asarray(scales_all[keep]))
        )
    return out


def design_subjects(model: MuscleLeg, freq_factor, n: int, seed: int, spread_scale=SPREAD_SCALE):
    """`n` subjects of the design distribution around `model` at `freq_factor`
    ([`design_populations`][] with one request): `(subjects, scales)`."""
    return design_populations([(model, freq_factor, n, seed)], spread_scale)[0]


# --------------------------------------------------------------------------- the loss


def subject_losses(params, family_onehot, subjects, scales, w, substeps=DEFAULT_SUBSTEPS):
    """Per-subject eq. 3 loss L_i and end angle θ_i(T) of one (rounded) family profile.

    **Arguments:**
    - `params`: the list-of-families parameter layout (`_reoptimise._params`).
    - `family_onehot`: the family selector; `subjects`, `scales`: a batch and its scales.
    - `w`: the eq. 3 weight.

    **Returns:** `(losses, theta_end_rad)`, each (n,).
    """

    def one(subject, scale):
        bio, motor, _, theta_end = family_terms(
            subject, family_onehot, params, substeps, SMOOTHING_DEG
        )
        return (w * bio + (1 - w) * motor) / scale, theta_end

    return jax.vmap(one)(subjects, scales)


def _swing_margin_rad(theta_end_rad, subjects):
    """The swing row's margin on a set of subjects: the mean end angle − (mean θT −
    `SWING_MARGIN_DEG`); a design is feasible where it is ≥ 0."""
    from ..problems import SWING_MARGIN_DEG

    target = jnp.mean(subjects.controller.thetaT_rad) - math.radians(SWING_MARGIN_DEG)
    return jnp.mean(theta_end_rad) - target


def risk(losses, t, objective: str, alpha: float = ALPHA):
    """The design objective of a sample of losses: their mean, or Rockafellar–Uryasev's
    t + mean((L − t)₊)/(1 − α), whose minimum over t is the CVaR at α."""
    if objective == "mean":
        return jnp.mean(losses)
    return t + jnp.mean(jax.nn.relu(losses - t)) / (1 - alpha)


def cvar(values, alpha: float = ALPHA) -> float:
    """CVaR of a sample at α by sorting: the mean of its worst (largest) ⌈(1 − α)·n⌉ values."""
    v = np.sort(np.asarray(values, dtype=float))[::-1]
    k = max(1, math.ceil(round((1 - alpha) * v.shape[0], 9)))
    return float(np.mean(v[:k]))


# --------------------------------------------------------------------------- optax


def _adam_params(u, positive_work):
    """Every family's parameter vector from Adam's padded variables u: the torques themselves,
    in units of the motor limit M (kept in their box by projection, `_torque_box`), and the
    locations in the softmax coordinates of `_families.from_unconstrained` (in order and the
    minimum gap apart at every iterate).

    Torques are not reparametrised (as τ = M·sigmoid(z) for positive work would do): a torque
    on its bound (0 in a positive-work optimum) would sit at z → −∞, where Adam cannot move it
    off the bound in any number of steps; projected, it leaves the bound as soon as the
    gradient says so, as the interior-point solve's does."""
    out = []
    for f in FAMILIES:
        n_t = len(TORQUE_NAMES[f])
        vec = from_unconstrained(f, u[: n_free(f)], positive_work, BOUNDS)
        out.append(vec.at[:n_t].set(BOUNDS.max_torque_nm * u[:n_t]))
    return out


def _torque_box(family_onehot, positive_work):
    """The box of Adam's variables u: torques in [−1, 1] (in [0, 1] for positive work), in
    units of M; the location coordinates free."""
    n_t = jnp.sum(family_onehot * jnp.array([len(TORQUE_NAMES[f]) for f in FAMILIES]))
    torque = jnp.arange(N_PAD) < n_t
    lower = jnp.where(torque, jnp.where(positive_work > 0.5, 0.0, -1.0), -jnp.inf)
    return lower, jnp.where(torque, 1.0, jnp.inf)


def _adam_start(family, vec, positive_work):
    """Adam's u (`_adam_params`) for a full parameter vector."""
    u = np.zeros(N_PAD)
    n_t = len(TORQUE_NAMES[family])
    u[: n_free(family)] = np.asarray(
        to_unconstrained(family, jnp.asarray(vec), positive_work, BOUNDS)
    )
    u[:n_t] = np.asarray(vec)[:n_t] / BOUNDS.max_torque_nm
    return u


@pytree_dataclass
class AdamCell:
    """One family profile to design by Adam: its start, selector, work mode and stream."""

    u0: jax.Array  # (N_PAD,) start (`_adam_params`)
    t0: jax.Array  # CVaR's t at the start
    family_onehot: jax.Array
    positive_work: jax.Array
    w: jax.Array
    subjects: MuscleLeg  # leaves (steps, batch)
    scales: jax.Array  # (steps, batch)


# Cells per device and block: the caller sizes one block per device for its batch.
@runtime.block_program(rows_per_device=1)
def adam_program(options: RobustOptions):
    """A jitted Adam run for a block of `AdamCell`s: returns (u, t, λ, loss trace (steps,),
    swing row trace (steps,), rad, the swing margin of the tail average and of u on the
    restoration set, rad).

    The swing row (the minibatch's mean end angle ≥ θT − `SWING_MARGIN_DEG`, the sample-average
    problem's row) is kept by an augmented Lagrangian, ρ/2·max(0, λ/ρ − g)² with
    ρ = `swing_penalty`, its multiplier λ updated after every step by λ ← max(0, λ − η_k ρ g),
    η_k the schedule's fraction of its peak (dual steps shrink with the primal ones, so that λ
    averages the minibatches' noise). Every cell of a block runs the same number of steps, so
    the block is one `vmap`. The returned t is the tail average (`average_fraction`), and so is
    u unless that ends past the swing row on the stream's last `restore_subjects`: then u is
    moved onto the row (`RESTORE_ITERATIONS` Newton steps). The multiplier's shrinking steps
    let the average end a little past an active row (0.08° on DISMM at 0.8 NF with 200 steps),
    enough to move its PR by half a point against the sample-average design."""
    o = options
    schedule = optax.warmup_cosine_decay_schedule(
        init_value=0.0,
        peak_value=o.learning_rate,
        warmup_steps=o.warmup_steps,
        decay_steps=o.steps,
        end_value=o.final_lr_fraction * o.learning_rate,
    )
    optimiser = optax.adam(schedule)
    rho = o.swing_penalty
    n_restore = min(o.steps, math.ceil(o.restore_subjects / o.batch))
    n_averaged = max(1, math.ceil(o.average_fraction * o.steps))
    first_averaged = o.steps - n_averaged

    def one(cell: AdamCell):
        def objective(x, lam, subjects, scales):
            u, t = x
            params = _adam_params(u, cell.positive_work)
            losses, theta_end = subject_losses(
                params, cell.family_onehot, subjects, scales, cell.w, o.substeps
            )
            g = _swing_margin_rad(theta_end, subjects)
            penalty = 0.5 * rho * jnp.maximum(0.0, lam / rho - g) ** 2
            return risk(losses, t, o.objective) + penalty, g

        def step(carry, inputs):
            x, state, lam, mean = carry
            k, subjects, scales = inputs
            (value, g), grad = jax.value_and_grad(objective, has_aux=True)(x, lam, subjects, scales)
            updates, state = optimiser.update(grad, state, x)
            u, t = optax.apply_updates(x, updates)
            u = optax.projections.projection_box(u, *box)
            lam = jnp.maximum(0.0, lam - schedule(k) / o.learning_rate * rho * g)
            # The tail average of the iterates (`average_fraction`).
            weight = jnp.where(k >= first_averaged, 1.0 / n_averaged, 0.0)
            mean = jax.tree.map(lambda m, v: m + weight * v, mean, (u, t))
            return ((u, t), state, lam, mean), (value, g)

        box = _torque_box(cell.family_onehot, cell.positive_work)
        x0 = (cell.u0, cell.t0)
        zero = jax.tree.map(jnp.zeros_like, x0)
        carry0 = (x0, optimiser.init(x0), jnp.zeros_like(cell.t0), zero)
        steps = jnp.arange(cell.scales.shape[0])
        (_, _, lam, mean), (trace, swing) = jax.lax.scan(
            step, carry0, (steps, cell.subjects, cell.scales)
        )

        # The swing row restored where the tail average ends past it: Newton steps on the
        # margin g along its gradient (the least change of u that meets the row, to first
        # order), projected onto the box, on the stream's last `restore_subjects`.
        tail = jax.tree.map(
            lambda x: x[-n_restore:].reshape((-1,) + x.shape[2:]), (cell.subjects, cell.scales)
        )

        def margin(u):
            params = _adam_params(u, cell.positive_work)
            _, theta_end = subject_losses(params, cell.family_onehot, *tail, cell.w, o.substeps)
            return _swing_margin_rad(theta_end, tail[0])

        past = margin(mean[0])

        def restore(u, _):
            # Newton on g = 0 (from either side once started: the first step may overshoot).
            g, grad = jax.value_and_grad(margin)(u)
            newton = -g / jnp.maximum(jnp.sum(grad**2), 1e-30) * grad
            return jnp.where(past < 0, optax.projections.projection_box(u + newton, *box), u), None

        u, _ = jax.lax.scan(restore, mean[0], None, length=RESTORE_ITERATIONS)
        return u, mean[1], lam, trace, swing, past, margin(u)

    return jax.jit(jax.vmap(one))


def stream_shape(options: RobustOptions) -> tuple[int, int]:
    """Adam's subjects: (steps, batch), one fresh minibatch per step."""
    return options.steps, options.batch


def _as_stream(population, options):
    subjects, scales = population
    shape = stream_shape(options)
    n = shape[0] * shape[1]
    if scales.shape[0] != n:
        raise ValueError(f"Adam's stream needs steps × batch = {n} subjects, got {scales.shape[0]}")
    return jax.tree.map(lambda x: x.reshape(shape + x.shape[1:]), (subjects, scales))


def optax_reoptimise(streams, families, start_params, positive_work, w, options):
    """Robust re-optimisation by Adam on fresh minibatches (module docstring).

    **Arguments:**
    - `streams`: each problem's subjects, `(subjects, scales)` of steps × batch subjects from
      [`design_populations`][], sliced into one fresh minibatch per step (problems that share
      a stream see the same subjects).
    - `families`, `start_params`, `positive_work`: family, start parameter vector (e.g. the
      nominal optimum) and work mode of each problem.
    - `w`: the eq. 3 weight; `options`: a `RobustOptions`.

    **Returns:** a list of dicts: `params` (JSON names), `params_vec`, `t` (CVaR's t; for
    `"mean"` unused), `swing_multiplier` (λ), `loss_trace` (the minibatch objective with the
    swing term at every step), `swing_trace_rad` (the minibatch's swing row g),
    `swing_margin_average_rad` and `swing_margin_rad` (g of the tail average and of the design
    on the restoration set: they differ where the design was moved onto the row), `finite` (whether
    the final iterate is finite; a non-finite one is the start, never exported).
    """
    require_float64("optax_reoptimise")
    cells = []
    for population, f, p, pw in zip(streams, families, start_params, positive_work):
        subjects, scales = _as_stream(population, options)
        vec = np.asarray(p, float)
        u0 = _adam_start(f, vec, pw)
        # CVaR's t starts at the first minibatch's 0.9 quantile of the loss of the start.
        first = jax.tree.map(lambda x: x[0], (subjects, scales))
        losses, _ = _losses(options.substeps)(_all_free(f, vec), jnp.asarray(onehot(f)), *first, w)
        t0 = float(np.quantile(np.asarray(losses).ravel(), ALPHA))
        cells.append(
            AdamCell(
                u0=jnp.asarray(u0),
                t0=jnp.asarray(t0),
                family_onehot=jnp.asarray(onehot(f)),
                positive_work=jnp.asarray(float(pw)),
                w=jnp.asarray(float(w)),
                subjects=subjects,
                scales=scales,
            )
        )
    from ..problems import stack

    batch = stack(cells)
    per_device = -(-len(cells) // runtime.batch_mesh().size)
    u, t, lam, trace, swing, margin_average, margin = jax.device_get(
        runtime.run_blocks(adam_program(options), batch, rows_per_device=per_device)
    )
    out = []
    for i, (f, p, pw) in enumerate(zip(families, start_params, positive_work)):
        vec = np.asarray(_adam_params(jnp.asarray(u[i]), float(pw))[FAMILIES.index(f)])
        finite = bool(np.all(np.isfinite(vec)) and np.isfinite(t[i]))
        if not finite:
            vec = np.asarray(p, float)
        out.append(
            {
                "params": params_to_dict(f, vec),
                "params_vec": vec,
                "t": float(t[i]),
                "swing_multiplier": float(lam[i]),
                "loss_trace": np.asarray(trace[i]),
                "swing_trace_rad": np.asarray(swing[i]),
                "swing_margin_average_rad": float(margin_average[i]),
                "swing_margin_rad": float(margin[i]),
                "finite": finite,
            }
        )
    return out


def _all_free(family, vec):
    """The list-of-families layout of `vec` (a full parameter vector) padded like z."""
    z = np.zeros(N_PAD)
    z[: n_free(family)] = np.asarray(vec)[: n_free(family)]
    return _params(jnp.asarray(z))


# --------------------------------------------------------------------------- sample average


@pytree_dataclass
class SAAProblem:
    """The sample-average problem of one family profile on a fixed set of subjects."""

    subjects: MuscleLeg  # leaves (S,)
    scales: jax.Array  # (S,)
    family_onehot: jax.Array
    w: jax.Array
    positive_work: jax.Array
    z0: jax.Array  # (N_PAD,) mean; (N_PAD + 1 + S,) CVaR: params, t, u


def _members(p: SAAProblem):
    """One nominal `FamilyProblem` per subject (its own leg and scale, the shared profile)."""
    n = p.scales.shape[0]
    zp0 = p.z0[:N_PAD]
    return FamilyProblem(
        model=p.subjects,
        family_onehot=jnp.broadcast_to(p.family_onehot, (n, *p.family_onehot.shape)),
        w=jnp.broadcast_to(p.w, (n,)),
        positive_work=jnp.broadcast_to(p.positive_work, (n,)),
        scale=p.scales,
        z0=jnp.broadcast_to(zp0, (n, N_PAD)),
    )


def saa_problem(objective: str, substeps: int = DEFAULT_SUBSTEPS) -> nlp.EnsembleProblem:
    """The sample-average problem as an `nlp.EnsembleProblem` (module docstring).

    Each subject is a member: the nominal re-optimisation's shooting problem on that subject,
    whose outputs are y_i = (L_i + pinned, swing row_i, the 11 bound rows). The rows combine
    them affinely: the mean of the members' objectives (mean) or the epigraph
    t + mean(u)/(1 − α) with u_i ≥ L_i − t and u_i ≥ 0 (CVaR), the mean of their swing rows
    (the mean end angle ≥ mean θT − margin) and the bound rows, which are the same in every
    member (they depend on the profile alone)."""

    def combine(z, y, p: SAAProblem):
        zp = z[:N_PAD]
        swing = jnp.mean(y[:, 1])
        rows = [swing[None], y[0, 2:]]
        if objective == "mean":
            f = jnp.mean(y[:, 0])
        else:
            pinned = jnp.sum(_unused(zp, p) ** 2)
            t, u = z[N_PAD], z[N_PAD + 1 :]
            f = t + jnp.mean(u) / (1 - ALPHA) + pinned
            # u_i − (L_i − t), with L_i = y_i[0] − pinned.
            rows += [u + t + pinned - y[:, 0], u]
        return f, jnp.zeros(0), jnp.concatenate(rows)

    return nlp.EnsembleProblem(
        member=shooting_problem(substeps),
        members=_members,
        member_decision=lambda z, p: z[:N_PAD],
        combine=combine,
    )


@runtime.block_program(rows_per_device=1, padding_mask=True)
def saa_program(objective: str, substeps: int = DEFAULT_SUBSTEPS, options=REOPT_OPTIONS):
    """A jitted interior-point solver for a block `(problems, queued)` of `SAAProblem`s."""
    problem = saa_problem(objective, substeps)

    def solver(block):
        p, queued = block
        return nlp.solve_batch(problem, p.z0, p, options, queued=queued)

    return jax.jit(solver)


@functools.cache
def _losses(substeps):
    """`subject_losses`, jitted: the losses of a start point (CVaR's t and u start there)."""
    return jax.jit(functools.partial(subject_losses, substeps=substeps))


# The CVaR epigraph's u_i start this far above max(L_i − t, 0), strictly inside its rows.
U_PUSH = 0.01


def saa_reoptimise(populations, families, start_params, positive_work, w, options):
    """Robust re-optimisation as a sample-average problem solved by the interior-point method.

    **Arguments:** as [`optax_reoptimise`][], with `populations` each problem's fixed set
    `(subjects, scales)` (e.g. `options.saa_subjects` subjects from [`design_populations`][]).

    **Returns:** a list of dicts: `params`, `params_vec`, `converged`, `iterations`,
    `dual_infeasibility`, `objective` (the sample's rounded-profile objective), `finite`
    (a non-finite iterate is replaced by the start, and is never `converged`).
    """
    require_float64("saa_reoptimise")
    from ..problems import stack

    problems = []
    for (subjects, scales), f, p, pw in zip(populations, families, start_params, positive_work):
        z0 = padded_start(f, p, pw)
        if options.objective != "mean":
            losses, _ = _losses(options.substeps)(
                _params(jnp.asarray(z0)), jnp.asarray(onehot(f)), subjects, scales, float(w)
            )
            losses = np.asarray(losses)
            t0 = float(np.quantile(losses, ALPHA))
            z0 = np.concatenate([z0, [t0], np.maximum(losses - t0, 0.0) + U_PUSH])
        problems.append(
            SAAProblem(
                subjects=subjects,
                scales=scales,
                family_onehot=jnp.asarray(onehot(f)),
                w=jnp.asarray(float(w)),
                positive_work=jnp.asarray(float(pw)),
                z0=jnp.asarray(z0),
            )
        )
    per_device = -(-len(problems) // runtime.batch_mesh().size)
    res = jax.device_get(
        runtime.run_blocks(
            saa_program(options.objective, options.substeps),
            stack(problems),
            rows_per_device=per_device,
        )
    )
    out = []
    for i, (f, p) in enumerate(zip(families, start_params)):
        vec = np.asarray(_params(jnp.asarray(res.z[i][:N_PAD]))[FAMILIES.index(f)])
        finite = bool(np.all(np.isfinite(res.z[i])) and np.isfinite(res.objective[i]))
        if not finite:
            vec = np.asarray(p, float)
        out.append(
            {
                "params": params_to_dict(f, vec),
                "params_vec": vec,
                "converged": bool(res.converged[i]) and finite,
                "iterations": int(res.iterations[i]),
                "dual_infeasibility": float(res.dual_infeasibility[i]),
                "objective": float(res.objective[i]),
                "finite": finite,
            }
        )
    return out


# --------------------------------------------------------------------------- judging


def population_losses(subjects, scales, families, params_vecs, w, substeps=DEFAULT_SUBSTEPS):
    """The design's own loss L_i (eq. 3 over each subject's scale, the profile rounded as the
    designs see it) of every subject with every profile: (n_profiles, n_subjects).

    The held-out check that a design did what it minimises, beside the PR figures (PR is
    the RMS of τ_b alone; eq. 3 also prices the motor's effort)."""
    return population_terms(subjects, scales, families, params_vecs, w, substeps)[0]


def population_terms(subjects, scales, families, params_vecs, w, substeps=DEFAULT_SUBSTEPS):
    """[`population_losses`][] and each profile's swing-row margin on the set (mean end
    angle − (mean θT − `SWING_MARGIN_DEG`), ≥ 0 where feasible), from the same swings:
    `(losses (n_profiles, n_subjects), margins_rad (n_profiles,))`."""
    z = np.zeros((len(families), N_PAD))
    for i, (f, v) in enumerate(zip(families, params_vecs)):
        z[i, : n_free(f)] = np.asarray(v)[: n_free(f)]
    onehots = np.stack([onehot(f) for f in families])
    losses, margins = _population_terms(substeps)(
        jnp.asarray(z), jnp.asarray(onehots), subjects, scales, w
    )
    return np.asarray(losses), np.asarray(margins)


@functools.cache
def _population_terms(substeps):
    def program(z, onehots, subjects, scales, w):
        def one(profile):
            zi, oh = profile
            losses, theta_end = subject_losses(_params(zi), oh, subjects, scales, w, substeps)
            return losses, _swing_margin_rad(theta_end, subjects)

        return jax.lax.map(one, (z, onehots))  # one profile at a time: a batch of n swings

    return jax.jit(program)


def pr_figures(rms, rms_unassisted, nominal_subject_pr):
    """The held-out figures of one profile: `pr_mean`, `pr_ci95` (Student's t over subjects),
    `pr_cvar90` (mean of the worst tenth of PR, i.e. its largest values), `pr_nominal_subject`.

    **Arguments:** `rms`, `rms_unassisted`: (n,) RMS τ_b of each held-out subject with the
    profile and without; `nominal_subject_pr`: PR on the nominal subject.
    """
    from ._validate import paired_significance

    rms, rms_unassisted = np.asarray(rms), np.asarray(rms_unassisted)
    stats = paired_significance(rms, rms_unassisted)
    pr = (rms - rms_unassisted) / rms_unassisted
    return {
        "pr_mean": stats["pr_mean"],
        "pr_ci95": stats["pr_ci95"],
        "pr_cvar90": cvar(pr),
        "pr_nominal_subject": float(nominal_subject_pr),
    }


BOOTSTRAP_SEED = 26_300
N_BOOTSTRAP = 2000


def paired_comparison(pr_nominal, pr_robust, seed: int = BOOTSTRAP_SEED):
    """Robust against nominal on the same held-out subjects.

    **Returns:** `p_value` (two-sided Wilcoxon signed-rank test of the paired PRs; 1 when
    they are all equal), `pr_mean_diff` and its 95 % t interval `pr_mean_diff_ci95`, and
    `pr_cvar90_diff` with a 95 % paired-bootstrap percentile interval `pr_cvar90_diff_ci95`
    (`N_BOOTSTRAP` resamples of subjects, `numpy.random.default_rng(seed)`). Differences are
    robust − nominal: negative is better.
    """
    import scipy.stats

    a, b = np.asarray(pr_nominal, float), np.asarray(pr_robust, float)
    d = b - a
    n = d.shape[0]
    half = float(scipy.stats.t.ppf(0.975, n - 1) * np.std(d, ddof=1) / math.sqrt(n))
    p = 1.0 if np.all(d == 0) else float(scipy.stats.wilcoxon(b, a).pvalue)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(N_BOOTSTRAP, n))
    k = max(1, math.ceil(round((1 - ALPHA) * n, 9)))
    boot = np.mean(-np.sort(-b[idx], axis=1)[:, :k], axis=1) - np.mean(
        -np.sort(-a[idx], axis=1)[:, :k], axis=1
    )
    return {
        "p_value": p,
        "pr_mean_diff": float(np.mean(d)),
        "pr_mean_diff_ci95": [float(np.mean(d)) - half, float(np.mean(d)) + half],
        "pr_cvar90_diff": cvar(b) - cvar(a),
        "pr_cvar90_diff_ci95": [float(x) for x in np.percentile(boot, [2.5, 97.5])],
    }
