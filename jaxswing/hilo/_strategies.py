"""Ask/tell optimisers over one family's parameters: `bo-prior`, `bo`, `cma`, `random`.

**The search space.** A family's free parameters map one-to-one onto the unit cube [0, 1]^d:
each torque is lo + (hi − lo)·u (lo = 0 for the positive-work twin, else −M; hi = M, M the
bounds' `max_torque_nm`), and the locations by stick-breaking, so that every u gives ordered
locations `min_gap_deg` apart inside the swing (RMS's L, PKK's S; DISMM's C1 then C2 in what
is left above C1). Every point of the cube is a feasible profile, and a positive-work profile
stays positive.

**The candidates.** Trials are drawn from a fixed scrambled Sobol design of the cube
(`design(d, n, seed)`), the same design on which the simulation's prediction s is computed
once per family and frequency, so that s is known exactly at every candidate without a
simulation per proposal. CMA-ES samples the continuous cube; each sample is played as the
nearest design point (its cost is told back for the sample).

**Strategies.**

- `bo-prior`: the first trial is the simulation's optimum (argmin s over the design), the
  next `N_INIT_BO` are `bo`'s opening; then noisy EI under the GP with prior mean a + ρ·s
  (`_gp`). The opening spreads the first trials over the cube whatever s says, so that ρ is
  learned from trials the simulation did not choose: trials that all follow s sit where s is
  lowest, and say little about how the person's cost changes with s.
- `bo`: the first `N_INIT_BO` trials are design points in a seeded random order; then noisy
  EI under the GP with a constant mean.
- `cma`: CMA-ES (`cma`) started at the simulation's optimum, σ₀ = `CMA_SIGMA0` of the cube,
  default population size, bounded to the cube, with cma's noise handling (`_cma`): a
  generation's trials, then two of its samples played again.
- `random`: design points in a seeded random order.

The recommendation after any number of trials: for `bo`/`bo-prior` the trial with the
lowest posterior mean; for `cma` the distribution mean (`xfavorite`) snapped to the design;
for `random` the trial with the lowest measured cost.
"""

from __future__ import annotations

import numpy as np
import scipy.stats.qmc

from ..profiles import FamilyBounds
from ._cma import NoisyCMA
from ._gp import fit_gps, noisy_expected_improvements, posterior, posteriors

STRATEGIES = ("bo-prior", "bo", "cma", "random")
N_INIT_BO = 3
# A person-facing search stays at assistance levels a wearer tolerates: ±10 N·m, inside the
# motor's 25 N·m and the bridge's torque caps.
HILO_BOUNDS = FamilyBounds(max_torque_nm=10.0)
N_TORQUES = {"rms": 3, "pkk": 2, "dismm": 4}
N_LOCATIONS = {"rms": 1, "pkk": 1, "dismm": 2}


def n_dims(family: str) -> int:
    if family not in N_TORQUES:
        raise ValueError(f"unknown profile family {family!r}; choose from rms, pkk, dismm")
    return N_TORQUES[family] + N_LOCATIONS[family]


def to_params(family: str, u, positive_work=False, bounds: FamilyBounds = HILO_BOUNDS):
    """Parameter vectors (…, n_params) of unit-cube points `u` (…, d) (module docstring);
    PKK gets its fixed width W appended."""
    u = np.clip(np.asarray(u, float), 0.0, 1.0)
    nt = N_TORQUES[family]
    m = bounds.max_torque_nm
    lo = 0.0 if positive_work else -m
    torques = lo + (m - lo) * u[..., :nt]
    start, end = bounds.swing_deg
    gap = bounds.min_gap_deg
    locs = []
    floor = start
    k = N_LOCATIONS[family]
    for j in range(k):
        # Room for this location and the gaps of those after it.
        lo_j = floor + gap
        hi_j = end - gap * (k - j)
        loc = lo_j + (hi_j - lo_j) * u[..., nt + j]
        locs.append(loc)
        floor = loc
    parts = [torques, np.stack(locs, axis=-1)]
    if family == "pkk":
        parts.append(np.full(u.shape[:-1] + (1,), bounds.pkk_width_deg))
    return np.concatenate(parts, axis=-1)


def design(d: int, n: int, seed: int = 0) -> np.ndarray:
    """A scrambled Sobol design of `n` points (a power of two) in [0, 1]^d."""
    return scipy.stats.qmc.Sobol(d, scramble=True, seed=seed).random(n)


class Optimiser:
    """One strategy's ask/tell loop over a fixed design.

    **Arguments:**

    - `strategy`: one of `STRATEGIES`.
    - `candidates`: (n, d) design points on the unit cube.
    - `prior`: (n,) simulation predictions at the candidates (needed by `bo-prior` and
      `cma`; `bo` and `random` never read it).
    - `seed`: every random choice of the run.

    The state is the list of (candidate index, cost) told so far, plus the seed: the
    optimiser is rebuilt from that alone (CMA-ES by replaying its tells), which is what lets
    `_state` keep it in a plain JSON file.
    """

    def __init__(self, strategy, candidates, prior=None, seed=0):
        if strategy not in STRATEGIES:
            raise ValueError(f"unknown strategy {strategy!r}; choose from {', '.join(STRATEGIES)}")
        if strategy in ("bo-prior", "cma") and prior is None:
            raise ValueError(f"{strategy} needs the simulation's prediction on the design")
        self.strategy = strategy
        self.candidates = np.asarray(candidates, float)
        self.prior = None if prior is None else np.asarray(prior, float)
        self.seed = int(seed)
        self.indices: list[int] = []
        self.costs: list[float] = []
        self.order = np.random.default_rng(self.seed).permutation(len(self.candidates))
        self._opening = self._opening_trials()
        self._fit = None
        self._cma = None
        if strategy == "cma":
            self._cma = NoisyCMA(self.candidates[int(np.argmin(self.prior))], self.seed + 1)

    def _nearest(self, x) -> int:
        """The design point nearest a CMA-ES sample."""
        return int(np.argmin(np.sum((self.candidates - x) ** 2, axis=1)))

    # --- ask / tell ---------------------------------------------------------------------
    def ask(self) -> int:
        """The design index of the next trial."""
        return ask_all([self])[0]

    def _ask_without_model(self) -> int | None:
        """The next index where no GP is needed for it, else None."""
        n = len(self.indices)
        if self.strategy == "random":
            return int(self.order[n % len(self.order)])
        if self.strategy == "cma":
            return self._nearest(self._cma.ask())
        if n < len(self._opening):
            return self._opening[n]
        return None

    def _opening_trials(self) -> list[int]:
        """The BO strategies' first trials, chosen before any model (module docstring)."""
        if self.strategy == "bo":
            return [int(i) for i in self.order[:N_INIT_BO]]
        if self.strategy == "bo-prior":
            best = int(np.argmin(self.prior))
            return [best] + [int(i) for i in self.order if i != best][:N_INIT_BO]
        return []

    def tell(self, index: int, cost: float) -> None:
        """Record the measured cost of the trial at design index `index`."""
        index, cost = int(index), float(cost)
        if not np.isfinite(cost):
            raise ValueError(f"cost must be finite, got {cost}")
        self.indices.append(index)
        self.costs.append(cost)
        self._fit = None
        if self.strategy == "cma":
            self._cma.tell(cost)

    # --- the model ----------------------------------------------------------------------
    @property
    def X(self):
        return self.candidates[self.indices]

    @property
    def y(self):
        return np.asarray(self.costs)

    @property
    def _s_obs(self):
        return None if self.strategy != "bo-prior" else self.prior[self.indices]

    @property
    def _s_all(self):
        return None if self.strategy != "bo-prior" else self.prior

    def model(self):
        """The GP fitted to the trials so far (bo strategies), cached until the next tell."""
        if self.strategy not in ("bo", "bo-prior"):
            raise ValueError(f"{self.strategy} has no GP model")
        _fit_all([self])
        return self._fit

    def predict(self, Xc, sc=None):
        """Posterior mean and sd of the cost at unit-cube points `Xc`, with their simulation
        predictions `sc` (bo-prior only)."""
        return posterior(self.model(), self.X, self.y, self._s_obs, Xc, sc)

    def recommend(self) -> int:
        """The design index recommended now (module docstring); needs one trial at least."""
        return recommend_all([self])[0]


def _groups(optimisers, members):
    """`members` (indices into `optimisers`) grouped by what one batched GP call needs in
    common: the strategy (with or without the prior), the number of trials, the design's shape."""
    groups: dict[tuple, list[int]] = {}
    for k in members:
        opt = optimisers[k]
        key = (opt.strategy, len(opt.indices), opt.candidates.shape)
        groups.setdefault(key, []).append(k)
    return groups.values()


def _stacked(opts):
    X = np.stack([o.X for o in opts])
    y = np.stack([o.y for o in opts])
    s = None if opts[0].strategy != "bo-prior" else np.stack([o._s_obs for o in opts])
    return X, y, s


def _fit_all(optimisers) -> None:
    """Fit every BO optimiser's GP that is not cached, one `vmap`ped fit per group.

    No warm start from the previous fit: a resumed run has none, and must propose exactly
    what the uninterrupted one would.
    """
    todo = [k for k, o in enumerate(optimisers) if o._fit is None]
    for members in _groups(optimisers, todo):
        opts = [optimisers[k] for k in members]
        fits = fit_gps(*_stacked(opts), opts[0].strategy == "bo-prior", [o.seed for o in opts])
        for opt, fit in zip(opts, fits):
            opt._fit = fit


def ask_all(optimisers) -> list[int]:
    """Every optimiser's next design index (as each one's `ask` would give it), the BO ones
    fitted and scored together: one program per group of runs with the same strategy and
    number of trials, which is how the benchmark runs thousands of searches."""
    out = [opt._ask_without_model() for opt in optimisers]
    need = [k for k, i in enumerate(out) if i is None]
    _fit_all([optimisers[k] for k in need])
    for members in _groups(optimisers, need):
        opts = [optimisers[k] for k in members]
        ei = noisy_expected_improvements(
            [o._fit for o in opts],
            *_stacked(opts),
            np.stack([o.candidates for o in opts]),
            None if opts[0].strategy != "bo-prior" else np.stack([o.prior for o in opts]),
            [o.seed + len(o.indices) for o in opts],
        )
        for k, e in zip(members, ei):
            out[k] = int(np.argmax(e))
    return out


def recommend_all(optimisers) -> list[int]:
    """Every optimiser's recommended design index (as each one's `recommend` would give it),
    the BO ones' posterior means computed together."""
    out: list[int | None] = []
    for opt in optimisers:
        if not opt.indices:
            raise ValueError("nothing to recommend before the first trial")
        if opt.strategy == "cma":
            out.append(opt._nearest(opt._cma.favourite()))
        elif opt.strategy == "random" or len(opt.indices) < 2:
            out.append(opt.indices[int(np.argmin(opt.costs))])
        else:
            out.append(None)
    need = [k for k, i in enumerate(out) if i is None]
    _fit_all([optimisers[k] for k in need])
    for members in _groups(optimisers, need):
        opts = [optimisers[k] for k in members]
        # The mean on the whole design, read at the trials: the design's shape is fixed, the
        # trials' grows by one per proposal and would compile a program each time.
        mean, _ = posteriors(
            [o._fit for o in opts],
            *_stacked(opts),
            np.stack([o.candidates for o in opts]),
            None if opts[0].strategy != "bo-prior" else np.stack([o.prior for o in opts]),
        )
        for k, o, m in zip(members, opts, mean):
            observed = np.asarray(o.indices)
            out[k] = int(observed[np.argmin(m[observed])])
    return out
