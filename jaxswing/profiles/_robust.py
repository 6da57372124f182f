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

**Distribution.** `perturbed_subjects` (the validation's population: leg mass, RF and BF
strength, PID gains, start angle) with every spread multiplied by `spread_scale` (default
`SPREAD_SCALE` = 2: the model knows a person less well than the validation's spreads say).
Seeds: subject streams are drawn with `numpy.random.default_rng(seed)` inside
`perturbed_subjects`, seed = `TRAIN_SEED` + frequency index for the stochastic gradient's
stream, `SAA_SEED` + index for the sample-average set and `HELD_OUT_SEED` + index for the
held-out judges; the three never overlap, and every family at one frequency sees the same
subjects (common random numbers).

**Two solvers that check each other.**

- [`optax_reoptimise`][]: Adam (optax) with a warm-up + cosine schedule on the unconstrained
  parameters of `_families.from_unconstrained` (bounds and positive work hold for every
  iterate), each step on a fresh minibatch of subjects (a slice of a pre-drawn stream, never
  reused), `vmap`ped over them; the CVaR's t is one more variable.
- [`saa_reoptimise`][]: the sample-average problem on a fixed set of subjects, solved by the
  project's interior-point method (`nlp.solve_batch`) with the nominal problem's bound rows
  and swing row (the mean end angle ≥ θT − `SWING_MARGIN_DEG`: with one subject, or zero
  spread, it is the nominal problem). `nlp.ShootingProblem` describes one trajectory; a sum
  over subjects is S trajectories, so the SAA is a black-box problem over the `vmap`ped
  rollouts (exact derivatives by `jax.jacfwd`/`jax.hessian` with 6 tangents, n = 6 for the
  mean; for CVaR the epigraph form adds t and one u_i ≥ max(L_i − t, 0) per subject).

Both minimise the exact same per-subject loss, with the profile's kinks rounded over
`SMOOTHING_DEG` as in the nominal solve (the exported profile is the exact one).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .. import nlp, runtime
from .._float64 import require_float64
from .._pytree import pytree_dataclass
from ..models import DEFAULT_SUBSTEPS, MuscleLeg
from ._families import FAMILIES, from_unconstrained, n_free, params_to_dict, to_unconstrained
from ._reoptimise import (
    BOUNDS,
    N_PAD,
    REOPT_OPTIONS,
    SMOOTHING_DEG,
    _bound_rows,
    _params,
    _unused,
    family_terms,
    onehot,
    padded_start,
)
from ._validate import SPREADS, perturbed_subjects

SPREAD_SCALE = 2.0
ALPHA = 0.9
OBJECTIVES = ("mean", "cvar90")
TRAIN_SEED = 26_000
SAA_SEED = 26_100
HELD_OUT_SEED = 26_200


@dataclasses.dataclass(frozen=True)
class RobustOptions:
    """How a robust design is made (hashable: its solver programs are cached on it).

    - `objective`: `"mean"` (E[L]) or `"cvar90"` (CVaR of L at `ALPHA`).
    - `spread_scale`: multiplies every spread of the validation's population.
    - `steps`, `batch`: Adam steps and fresh subjects per step.
    - `learning_rate`, `warmup_steps`, `final_lr_fraction`: the schedule (linear warm-up to
      the peak, cosine decay to `final_lr_fraction` of it), in unconstrained units (a torque
      τ = M·tanh(z) moves by up to M·lr per step near 0, M = 25 N·m).
    - `saa_subjects`: the sample-average set's size.
    - `substeps`: RK4 steps per knot (the nominal solve's 40).
    """

    objective: str = "mean"
    spread_scale: float = SPREAD_SCALE
    steps: int = 100
    batch: int = 8
    learning_rate: float = 0.03
    warmup_steps: int = 10
    final_lr_fraction: float = 0.03
    saa_subjects: int = 16
    substeps: int = DEFAULT_SUBSTEPS

    def __post_init__(self):
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective {self.objective!r}: choose from {OBJECTIVES}")
        if self.spread_scale < 0 or self.steps < 1 or self.batch < 1 or self.saa_subjects < 1:
            raise ValueError(f"invalid robust options {self}")


def design_spreads(spread_scale: float = SPREAD_SCALE) -> dict:
    """The validation's spreads (`_validate.SPREADS`), each times `spread_scale`."""
    return {k: spread_scale * v for k, v in SPREADS.items()}


def design_subjects(model: MuscleLeg, n: int, seed: int, spread_scale: float = SPREAD_SCALE):
    """`n` subjects of the design distribution around `model`, and each one's eq. 3 scale.

    **Returns:** `(subjects, scales)`: a `MuscleLeg` batch (leading axis n) and the (n,)
    unassisted ∫τ_b² dt of each.
    """
    from ..problems import unassisted_scale

    subjects = perturbed_subjects(model, n, seed=seed, spreads=design_spreads(spread_scale))
    return subjects, jnp.asarray(unassisted_scale(subjects))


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


def _unconstrained_params(u, positive_work):
    """Every family's parameter vector from one padded unconstrained u (bounds built in)."""
    return [from_unconstrained(f, u[: n_free(f)], positive_work, BOUNDS) for f in FAMILIES]


@pytree_dataclass
class AdamCell:
    """One family profile to design by Adam: its start, selector, work mode and stream."""

    u0: jax.Array  # (N_PAD,) unconstrained start
    t0: jax.Array  # CVaR's t at the start
    family_onehot: jax.Array
    positive_work: jax.Array
    w: jax.Array
    subjects: MuscleLeg  # leaves (steps, batch)
    scales: jax.Array  # (steps, batch)


# Cells per device and block: the caller sizes one block per device for its batch.
@runtime.block_program(rows_per_device=1)
def adam_program(options: RobustOptions):
    """A jitted Adam run for a block of `AdamCell`s: returns (u, t, loss trace (steps,)).

    Every cell of a block runs the same number of steps, so the block is one `vmap`."""
    o = options
    schedule = optax.warmup_cosine_decay_schedule(
        init_value=0.0,
        peak_value=o.learning_rate,
        warmup_steps=o.warmup_steps,
        decay_steps=o.steps,
        end_value=o.final_lr_fraction * o.learning_rate,
    )
    optimiser = optax.adam(schedule)

    def one(cell: AdamCell):
        def objective(x, subjects, scales):
            u, t = x
            params = _unconstrained_params(u, cell.positive_work)
            losses, _ = subject_losses(
                params, cell.family_onehot, subjects, scales, cell.w, o.substeps
            )
            return risk(losses, t, o.objective)

        def step(carry, minibatch):
            x, state = carry
            value, grad = jax.value_and_grad(objective)(x, *minibatch)
            updates, state = optimiser.update(grad, state, x)
            return (optax.apply_updates(x, updates), state), value

        x0 = (cell.u0, cell.t0)
        (x, _), trace = jax.lax.scan(step, (x0, optimiser.init(x0)), (cell.subjects, cell.scales))
        return x[0], x[1], trace

    return jax.jit(jax.vmap(one))


def _stream(model, options, seed):
    """The Adam run's subjects, (steps, batch), drawn at once and sliced step by step."""
    n = options.steps * options.batch
    subjects, scales = design_subjects(model, n, seed, options.spread_scale)
    shape = (options.steps, options.batch)
    return jax.tree.map(lambda x: x.reshape(shape + x.shape[1:]), (subjects, scales))


def optax_reoptimise(models, seeds, families, start_params, positive_work, w, options):
    """Robust re-optimisation by Adam on fresh minibatches (module docstring).

    **Arguments:**
    - `models`: the calibrated nominal `MuscleLeg` of each problem.
    - `seeds`: the stream's seed of each problem (equal seeds: the same subjects).
    - `families`, `start_params`, `positive_work`: family, start parameter vector (e.g. the
      nominal optimum) and work mode of each problem.
    - `w`: the eq. 3 weight; `options`: a `RobustOptions`.

    **Returns:** a list of dicts: `params` (JSON names), `params_vec`, `t` (CVaR's t; for
    `"mean"` unused), `loss_trace` (the minibatch objective at every step).
    """
    require_float64("optax_reoptimise")
    streams = {}
    for m, s in zip(models, seeds):
        if s not in streams:
            streams[s] = _stream(m, options, s)
    cells = []
    for m, s, f, p, pw in zip(models, seeds, families, start_params, positive_work):
        subjects, scales = streams[s]
        vec = np.asarray(p, float)
        u0 = np.zeros(N_PAD)
        u0[: n_free(f)] = np.asarray(to_unconstrained(f, jnp.asarray(vec), pw, BOUNDS))
        # CVaR's t starts at the first minibatch's 0.9 quantile of the loss of the start.
        losses, _ = _losses_jit(options.substeps)(
            _all_free(f, vec), jnp.asarray(onehot(f)), subjects, scales, w
        )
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
    u, t, trace = jax.device_get(
        runtime.run_blocks(adam_program(options), batch, rows_per_device=per_device)
    )
    out = []
    for i, (f, pw) in enumerate(zip(families, positive_work)):
        vec = np.asarray(from_unconstrained(f, jnp.asarray(u[i][: n_free(f)]), pw, BOUNDS))
        out.append(
            {
                "params": params_to_dict(f, vec),
                "params_vec": vec,
                "t": float(t[i]),
                "loss_trace": np.asarray(trace[i]),
            }
        )
    return out


def _all_free(family, vec):
    """The list-of-families layout of `vec` (a full parameter vector) padded like z."""
    z = np.zeros(N_PAD)
    z[: n_free(family)] = np.asarray(vec)[: n_free(family)]
    return _params(jnp.asarray(z))


@functools.cache
def _losses_jit(substeps):
    """`subject_losses` over a (steps, batch) stream's first step."""

    def first(params, family_onehot, subjects, scales, w):
        head = jax.tree.map(lambda x: x[0], (subjects, scales))
        return subject_losses(params, family_onehot, *head, w, substeps)

    return jax.jit(first)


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


def saa_problem(objective: str, substeps: int = DEFAULT_SUBSTEPS):
    """The black-box `(f, c, h)` of the sample-average problem (module docstring)."""
    from ..problems import SWING_MARGIN_DEG

    def problem(z, p: SAAProblem):
        zp = z[:N_PAD]
        losses, theta_end = subject_losses(
            _params(zp), p.family_onehot, p.subjects, p.scales, p.w, substeps
        )
        target = jnp.mean(p.subjects.controller.thetaT_rad) - math.radians(SWING_MARGIN_DEG)
        swing = jnp.mean(theta_end) - target
        bounds = sum(
            p.family_onehot[i] * _bound_rows(f, zp, p.positive_work) for i, f in enumerate(FAMILIES)
        )
        pinned = jnp.sum(_unused(zp, p) ** 2)
        rows = [swing[None], bounds]
        if objective == "mean":
            f = jnp.mean(losses) + pinned
        else:
            t, u = z[N_PAD], z[N_PAD + 1 :]
            f = t + jnp.mean(u) / (1 - ALPHA) + pinned
            rows += [u - (losses - t), u]
        return f, jnp.zeros(0), jnp.concatenate(rows)

    return problem


@runtime.block_program(rows_per_device=1, padding_mask=True)
def saa_program(objective: str, substeps: int = DEFAULT_SUBSTEPS, options=REOPT_OPTIONS):
    """A jitted interior-point solver for a block `(problems, queued)` of `SAAProblem`s."""
    problem = saa_problem(objective, substeps)

    def solver(block):
        p, queued = block
        return nlp.solve_batch(problem, p.z0, p, options, queued=queued)

    return jax.jit(solver)


@functools.cache
def _saa_losses(substeps):
    def losses(params, family_onehot, subjects, scales, w):
        return subject_losses(params, family_onehot, subjects, scales, w, substeps)

    return jax.jit(losses)


# The CVaR epigraph's u_i start this far above max(L_i − t, 0), strictly inside its rows.
U_PUSH = 0.01


def saa_reoptimise(models, seeds, families, start_params, positive_work, w, options):
    """Robust re-optimisation as a sample-average problem solved by the interior-point method.

    **Arguments:** as [`optax_reoptimise`][]; `seeds` seed each problem's fixed set of
    `options.saa_subjects` subjects.

    **Returns:** a list of dicts: `params`, `params_vec`, `converged`, `iterations`,
    `dual_infeasibility`, `objective` (the sample's rounded-profile objective).
    """
    require_float64("saa_reoptimise")
    from ..problems import stack

    sets = {}
    for m, s in zip(models, seeds):
        if s not in sets:
            sets[s] = design_subjects(m, options.saa_subjects, s, options.spread_scale)
    problems = []
    for s, f, p, pw in zip(seeds, families, start_params, positive_work):
        subjects, scales = sets[s]
        z0 = padded_start(f, p, pw)
        if options.objective != "mean":
            losses, _ = _saa_losses(options.substeps)(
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
    for i, f in enumerate(families):
        vec = np.asarray(_params(jnp.asarray(res.z[i][:N_PAD]))[FAMILIES.index(f)])
        out.append(
            {
                "params": params_to_dict(f, vec),
                "params_vec": vec,
                "converged": bool(res.converged[i]),
                "iterations": int(res.iterations[i]),
                "dual_infeasibility": float(res.dual_infeasibility[i]),
                "objective": float(res.objective[i]),
            }
        )
    return out


# --------------------------------------------------------------------------- judging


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
