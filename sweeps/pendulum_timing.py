"""Compile and solve times of the pendulum optimiser (README, "Speed").

    python sweeps/pendulum_timing.py [--batch 256] [--repeats 3]

Times after a warm-up call (compile reported separately), median of repeats:
the 48 default problems (6 costs × 2 work modes × 4 frequencies), and a batch of
minimum-RMS problems with frequency factors spread over 0.7–1.3, both work modes.
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import numpy as np

import jaxswing  # noqa: F401
from jaxswing.costs import COSTS
from jaxswing.solve import DiscreteConfig, batch_solver, pendulum_problem, stack_problems


def timed(problems, repeats):
    batch = stack_problems(problems)
    solver = batch_solver(DiscreteConfig())
    t0 = time.perf_counter()
    compiled = solver.lower(batch).compile()
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = jax.block_until_ready(compiled(batch))
        times.append(time.perf_counter() - t0)
    return compile_s, statistics.median(times), res


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}")
    grid = [
        pendulum_problem(c, pw, k)
        for c in COSTS
        for pw in (False, True)
        for k in (0.8, 0.9, 1.1, 1.2)
    ]
    c, s, res = timed(grid, args.repeats)
    print(
        f"48 default problems: compile {c:.2f} s, solve {s:.3f} s ({s / 48 * 1e3:.2f} ms/problem), "
        f"{int(np.sum(res.converged))}/48 converged, max {int(np.max(res.iterations))} iterations"
    )
    ks = np.linspace(0.7, 1.3, args.batch // 2)
    rms = [pendulum_problem("rms", pw, k) for pw in (False, True) for k in ks]
    c, s, res = timed(rms, args.repeats)
    n = len(rms)
    print(
        f"min-RMS batch {n}: compile {c:.2f} s, solve {s:.3f} s ({s / n * 1e3:.3f} ms/problem), "
        f"{int(np.sum(res.converged))}/{n} converged, max {int(np.max(res.iterations))} iterations"
    )


if __name__ == "__main__":
    main()
