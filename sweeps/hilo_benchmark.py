"""Human-in-the-loop optimisation without hardware: the strategies on synthetic people.

    python sweeps/hilo_benchmark.py [--json] [--quick] [--people N] [--seeds N] [--trials N]
        [--design N] [--freq 1.2]

A synthetic person (docs/hilo.md, "Benchmark"): subject i of the validation population
(`perturbed_subjects`, the calibrated nominal leg at the frequency, perturbed), whose true
cost over the family's design is a blend of that subject's simulated PR and a smooth random
function g (a random-Fourier-feature draw of a squared-exponential GP, length scale 0.3 of
the unit cube):

    f = mean(PR_i) + sd(PR_i) · (cos φ · z(PR_i) + sin φ · z(g)) / sd(…),   z: standardised,

with φ ∈ [0, π] found by bisection so that the Spearman correlation between the nominal
simulation (what the optimiser is told) and f over the design hits the target (+0.8, 0,
−0.57: past π/2 the simulation enters with a negative sign, which is what a negative
correlation needs). Every trial measures f at the proposal plus N(0, 0.05²): 5 percentage
points of noise. The person's response is precomputed on the design, and every strategy
proposes design points (CMA-ES's samples snapped to the nearest), so "best attainable" is
the best design point.

Per strategy, family and mismatch: the median and 90th percentile of trials until the
recommended profile is within 2 pp of that person's best (null when more than half / a
tenth of the runs never got there within `--trials`), the regret after 10 and 20 trials
(median over runs, pp), and the share of runs within 2 pp by 30 trials.

Exit status 2 with a one-line message for bad options.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import jax
import numpy as np
import scipy.stats

FAMILIES = ("rms", "pkk", "dismm")
MISMATCH = (0.8, 0.0, -0.57)
NOISE = 0.05
WITHIN = 0.02
RFF_FEATURES = 256
RFF_LENGTH = 0.3


def smooth_random_function(u, seed):
    """A random-Fourier-feature draw at points `u` (n, d), standardised over them."""
    rng = np.random.default_rng(seed)
    d = u.shape[1]
    omega = rng.standard_normal((RFF_FEATURES, d)) / RFF_LENGTH
    phase = rng.uniform(0, 2 * np.pi, RFF_FEATURES)
    weight = rng.standard_normal(RFF_FEATURES)
    g = np.cos(u @ omega.T + phase) @ weight
    return (g - g.mean()) / g.std()


def blend(sim, pr_i, g, target):
    """The person's response with Spearman(sim, f) = target (module docstring)."""
    z = (pr_i - pr_i.mean()) / pr_i.std()

    def f_of(phi):
        mix = np.cos(phi) * z + np.sin(phi) * g
        return pr_i.mean() + pr_i.std() * mix / mix.std()

    def rho(phi):
        return scipy.stats.spearmanr(sim, f_of(phi)).statistic

    lo, hi = 0.0, math.pi
    if rho(lo) < target:  # the subject alone is further from the simulation than asked
        return f_of(lo), rho(lo)
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if rho(mid) > target:
            lo = mid
        else:
            hi = mid
    return f_of(0.5 * (lo + hi)), rho(0.5 * (lo + hi))


def run_cell(hilo, strategy, u, sim, responses, seeds, trials):
    """Every (person, seed) run of one strategy on one cell, stepped together: at each trial
    all runs ask at once (`ask_all`: the BO runs' GPs fitted and scored as one batch), then
    each measures its person and is told.

    **Returns:** `(regret, step_s)`: regret (runs, trials) of the recommendation after each
    trial, and the seconds of each trial's asks and recommendations, all runs together.
    """
    runs = [(f, seed) for f in responses for seed in range(seeds)]
    opts = [hilo.Optimiser(strategy, u, sim, seed=seed) for _, seed in runs]
    rngs = [np.random.default_rng(10_000 + seed) for _, seed in runs]
    regret = np.empty((len(runs), trials))
    step_s = []
    for t in range(trials):
        start = time.perf_counter()
        asked = hilo.ask_all(opts)
        for opt, rng, (f, _), i in zip(opts, rngs, runs, asked):
            opt.tell(i, f[i] + NOISE * rng.standard_normal())
        recommended = hilo.recommend_all(opts)
        step_s.append(time.perf_counter() - start)
        for k, ((f, _), i) in enumerate(zip(runs, recommended)):
            regret[k, t] = f[i] - f.min()
    return regret, step_s


def single_proposal_s(hilo, u, sim, f, trials, repeats=3):
    """Seconds of one `bo-prior` proposal alone, as on the rig (one run, its model refitted
    after a tell): the median of `repeats` proposals after `trials` random trials, past one
    that compiles."""
    opt = hilo.Optimiser("bo-prior", u, sim, seed=0)
    rng = np.random.default_rng(0)
    order = rng.permutation(len(u))
    times = []
    for k, i in enumerate(order[: trials + repeats + 1]):
        opt.tell(int(i), f[i] + NOISE * rng.standard_normal())
        if k >= trials:
            start = time.perf_counter()
            opt.ask()
            times.append(time.perf_counter() - start)
    return float(np.median(times[1:]))


def summarise(regrets, trials):
    regrets = np.asarray(regrets)  # (runs, trials)
    within = regrets <= WITHIN
    first = np.where(within.any(axis=1), within.argmax(axis=1) + 1, np.inf)

    def pct(q):
        v = float(np.percentile(first, q, method="higher"))
        return None if not math.isfinite(v) else v

    def at(t):
        return None if trials < t else float(np.median(regrets[:, t - 1]) * 100)

    by30 = None if trials < 30 else float(np.mean(first <= 30))
    return {
        "median_trials_to_2pp": pct(50),
        "p90_trials_to_2pp": pct(90),
        "regret_10_pp": at(10),
        "regret_20_pp": at(20),
        "share_within_2pp_by_30": by30,
    }


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quick", action="store_true", help="a smoke run (1 person, 10 trials)")
    p.add_argument("--people", type=int, default=None)
    p.add_argument("--seeds", type=int, default=None)
    p.add_argument("--trials", type=int, default=None)
    p.add_argument("--design", type=int, default=None, help="design points per family (2^k)")
    p.add_argument("--freq", type=float, default=1.2, help="frequency factor (default 1.2)")
    p.add_argument("--strategies", default="bo-prior,bo,cma,random")
    args = p.parse_args(argv)
    quick = {"people": 1, "seeds": 1, "trials": 10, "design": 64}
    full = {"people": 50, "seeds": 10, "trials": 30, "design": 256}
    for key, value in (quick if args.quick else full).items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    n = args.design
    if n < 8 or n & (n - 1):
        raise ValueError(f"--design must be a power of two >= 8, got {n}")
    if args.people < 1 or args.seeds < 1 or args.trials < 1:
        raise ValueError("--people, --seeds and --trials must be >= 1")
    if not 0.8 <= args.freq <= 1.2:
        raise ValueError(f"--freq {args.freq} outside the paper's 0.8 … 1.2")
    return args


def main(argv=None) -> int:
    try:
        args = parse_args(argv)
    except ValueError as exc:
        print(f"hilo_benchmark: {exc}", file=sys.stderr)
        return 2
    from jaxswing import hilo
    from jaxswing.hilo._strategies import STRATEGIES

    strategies = tuple(args.strategies.split(","))
    for s in strategies:
        if s not in STRATEGIES:
            print(f"hilo_benchmark: unknown strategy {s!r}", file=sys.stderr)
            return 2
    jax.config.update("jax_enable_x64", True)
    from jaxswing.problems import calibrate
    from jaxswing.profiles import perturbed_subjects

    start = time.perf_counter()
    models, _ = calibrate([args.freq])
    nominal = jax.tree.map(lambda x: x[0], models)
    people = perturbed_subjects(nominal, args.people, seed=2026)
    subjects = jax.tree.map(lambda a, b: np.concatenate([np.asarray(a)[None], b]), nominal, people)
    sim_s = time.perf_counter() - start
    rows, achieved, single_s, batched_s = [], [], [], []
    for family in FAMILIES:
        u = hilo.design(hilo.n_dims(family), args.design, seed=0)
        t = time.perf_counter()
        pr = hilo.simulation_prior(subjects, family, hilo.to_params(family, u))
        sim_s += time.perf_counter() - t
        sim = pr[0]
        for target in MISMATCH:
            responses = []
            for person in range(args.people):
                g = smooth_random_function(u, seed=1000 * person + 7)
                f, rho = blend(sim, pr[1 + person], g, target)
                achieved.append(abs(rho - target))
                responses.append(f)
            for strategy in strategies:
                regret, step_s = run_cell(
                    hilo, strategy, u, sim, responses, args.seeds, args.trials
                )
                if strategy.startswith("bo"):
                    # Past the first step (which compiles), per run and proposal.
                    batched_s += [t / len(regret) for t in step_s[1:]]
                rows.append(
                    {
                        "strategy": strategy,
                        "family": family.upper(),
                        "mismatch_spearman": target,
                        **summarise(regret, args.trials),
                        "people": args.people,
                        "seeds": args.seeds,
                    }
                )
            print(f"hilo_benchmark: {family} {target:+g} done", file=sys.stderr, flush=True)
        if any(s.startswith("bo") for s in strategies):
            single_s.append(single_proposal_s(hilo, u, sim, responses[0], args.trials - 4))
    doc = {
        "schema": "jaxswing.hilo_benchmark/1",
        "synthetic": True,
        "freq_factor": args.freq,
        "trials": args.trials,
        "design_points": args.design,
        "noise_pp": NOISE * 100,
        "max_spearman_error": float(max(achieved)),
        "results": rows,
        "timing_s": {"total": time.perf_counter() - start, "simulation": sim_s},
        # One proposal alone, as on the rig (the slowest family's), and the benchmark's
        # amortised cost of one when all runs of a cell ask together.
        "seconds_per_proposal": max(single_s) if single_s else None,
        "seconds_per_proposal_batched": float(np.median(batched_s)) if batched_s else None,
    }
    if args.json:
        print(json.dumps(doc))
    else:
        print(f"{'strategy':9} {'family':6} {'rho':>6} {'median':>7} {'p90':>5} {'r10':>6} ")
        for r in rows:
            print(
                f"{r['strategy']:9} {r['family']:6} {r['mismatch_spearman']:+6.2f} "
                f"{r['median_trials_to_2pp']!s:>7} {r['p90_trials_to_2pp']!s:>5} "
                f"{r['regret_10_pp']!s:>6}"
            )
        print(f"timing {doc['timing_s']}, {doc['seconds_per_proposal']} s per proposal")
    return 0


if __name__ == "__main__":
    sys.exit(main())
