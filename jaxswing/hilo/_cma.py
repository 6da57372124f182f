"""CMA-ES (`cma`) with its noise handling, stepped one trial at a time.

`cma.NoiseHandler` (Hansen et al. 2009, "A method for handling uncertainty in evolutionary
optimization") measures the noise by re-evaluating a few of each generation's samples and
comparing their ranks: where the ranks change more than chance allows it raises σ (so the
search does not collapse onto noise) and the number of evaluations each fitness aggregates.
Its `__call__` re-evaluates through a function; a person is not a function, so the same
steps are taken here in ask/tell form: each sample is played `evaluations` times (its
fitness the median, as the handler aggregates), the generation is told, the handler's
`indices` are played again, and then its `update_measure` and `treat` scale σ.

Every step is replayed exactly from the list of costs told (the handler's one draw from
numpy's global generator decides nothing, since the number of re-evaluations is a whole
number), which is what lets a session stop and resume.
"""

from __future__ import annotations

import warnings

import numpy as np

CMA_SIGMA0 = 0.25
# The most trials one fitness may aggregate: a person's session is short.
CMA_MAX_EVALUATIONS = 3
# Samples re-evaluated per generation to measure the noise (the handler's default is
# 2 + popsize/20, a fraction drawn at random).
CMA_REEVALUATIONS = 2


class NoisyCMA:
    """CMA-ES on the unit cube from `x0`, asked for one point and told one cost at a time."""

    def __init__(self, x0, seed: int):
        import cma

        # cma draws from numpy's global generator, which another optimiser (or anything
        # else) reseeds or advances; its own generator keeps a run reproducible.
        rng = np.random.default_rng(seed)
        opts = {
            "seed": seed,
            "bounds": [0.0, 1.0],
            "verbose": -9,
            "randn": lambda lam, n: rng.standard_normal((lam, n)),
        }
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.es = cma.CMAEvolutionStrategy(np.asarray(x0, float), CMA_SIGMA0, opts)
        self.noise = cma.NoiseHandler(
            len(x0), maxevals=[1, 1, CMA_MAX_EVALUATIONS], reevals=CMA_REEVALUATIONS, epsilon=0
        )
        self._samples: list[np.ndarray] = []
        self._fitness: list[float] | None = None  # the told generation's, while re-evaluating
        self._queue: list[int] = []  # the sample of each trial still to play, in order
        self._costs: dict[int, list[float]] = {}  # this phase's costs per sample

    def ask(self) -> np.ndarray:
        """The point of the next trial."""
        if not self._queue:
            self._samples = [np.asarray(x) for x in self.es.ask()]
            self._fitness = None
            self._play(range(len(self._samples)))
        return self._samples[self._queue[0]]

    def tell(self, cost: float) -> None:
        """The cost measured at the point `ask` gave."""
        self.ask()  # a replayed tell comes without its ask
        self._costs[self._queue.pop(0)].append(float(cost))
        if self._queue:
            return
        medians = {i: float(np.median(c)) for i, c in self._costs.items()}
        if self._fitness is None:
            self._fitness = [medians[i] for i in range(len(self._samples))]
            self.es.tell(self._samples, self._fitness)
            self._play(int(i) for i in self.noise.indices(self._fitness))
        else:
            refit = list(self._fitness)
            for i, m in medians.items():
                refit[i] = m
            self.noise.fit, self.noise.fitre = self._fitness, refit
            self.noise.idx = np.asarray(sorted(medians))
            self.noise.update_measure()
            self.es.sigma *= self.noise.treat()

    def favourite(self) -> np.ndarray:
        """The distribution mean: CMA-ES's estimate of the optimum."""
        return np.asarray(self.es.result.xfavorite)

    def _play(self, samples) -> None:
        """Queue `samples`, each for as many trials as one fitness aggregates now."""
        repeats = int(self.noise.evaluations)
        self._costs = {int(i): [] for i in samples}
        self._queue = [i for i in self._costs for _ in range(repeats)]
