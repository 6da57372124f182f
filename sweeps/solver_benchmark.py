"""Side-by-side solver benchmark (issue 6): jaxswing vs CasADi + IPOPT vs scipy SLSQP.

    python sweeps/solver_benchmark.py [--batches 4,64,256] [--muscle-batch 8] [--repeats 3]
                                      [--scipy-max 16] [--compile-samples 3] [--json] [--quick]

The same problems, the same knots (N = 20, zero-order hold), the same dynamics, the same
integrator (classic RK4 on the same grid: 20 steps per knot for the pendulum, 40 for the
muscle leg) and the same constraint tolerance (1e-10) for every solver:

- **pendulum**: the minimum-RMS swing (min mean u², rest to rest from −20° to 30°), at
  frequency factors spread over 0.7–1.3, half general and half positive work (u ≥ 0 and
  ω ≥ 0 at every integrator step, i.e. τ·ω ≥ 0), for each batch size of `--batches`;
- **muscle**: eq. 3 on the calibrated muscle leg (`jaxswing.problems._eq3`, w = `DEFAULT_W`), at
  frequency factors 0.8, 0.9, 1.1, 1.2 (repeated as needed), general and positive work.

Solvers:
- (a) **jaxswing**: the library's compiled batch solver (`solve.batch_solver`,
  `assist.batch_solver`) over the solver's blocks of problems per device, each problem
  iterating only as long as it needs (`nlp.solve_batch`: on a CPU one after another, faster
  there than a `vmap`), the CPU split into one JAX device per core (`--cpu-devices`), as the
  sweep runs it; compile time reported separately, solve time after warm-up.
- (b) **CasADi + IPOPT**, written the way an expert would: multiple shooting, the integrator
  interval one `casadi.Function` (SX, expanded) mapped over the knots, `expand=True`, the NLP
  built once and re-solved with new parameters. Pendulum: `tests/casadi_reference.py`
  (imported, not copied). The headline peer is the *fair* one (`CASADI_VARIANTS["fair"]`):
  jaxswing's formulation (u ≥ 0 as bounds and ω ≥ 0 at the end of every RK4 step but the
  last, not the bilinear u·ω ≥ 0), jaxswing's stopping test as IPOPT's tolerances, and
  jaxswing's start point (its torques, with the knot states they produce). The other
  variants (jaxswing's rows at tol 1e-12 from the reference's own start; the bilinear rows,
  a different formulation of positive work) are reported beside it, labelled, not in the
  headline ratio. Muscle: the same construction, with the vector field and τ_b
  translated from jaxswing's own JAX code into CasADi SX expressions by walking their
  jaxprs (`jaxpr_to_casadi`: the identical model, no hand transcription); time of the
  `nlpsol` call per problem, the build (translation, NLP, code) reported separately.
- (c) **scipy** `minimize(method="SLSQP")` over the 20 torques with single shooting, what a
  scipy (or fmincon) user writes. Pendulum: a fixed-step RK4 in numpy on the same grid
  (not `solve_ivp`: a variable-step integrator would solve a different discretisation, so
  the costs could not agree to 1e-6), vectorised over the finite-difference perturbations
  (forward differences, h = 1e-7·max(1, |u|)) for the constraint Jacobians; the objective's
  gradient 2u/N is exact. Because it runs problem by problem at ~0.1–1 s each, it solves
  at most `--scipy-max` problems of a set (evenly spread over it), and its seconds per
  problem are the mean over those. Muscle: jaxswing's own eq. 3 function and its JAX
  gradients (jitted) as SLSQP's objective and constraints (the numpy muscle model would
  be a second transcription; with JAX gradients scipy gets every advantage but batching).

jaxswing's pendulum times are those of the public `solve_pendulum` (mixed, general only,
positive work only), with the process's first call (every compile it needs) and a one-problem
re-solve after it. jaxswing uses one JAX device per core (2 here); IPOPT and scipy one core:
`ratio_per_core_vs_casadi` divides by jaxswing's devices.

Reported per problem set: seconds per problem for each solver after warm-up (median of
`--repeats` for jaxswing and CasADi), jaxswing's compile time (pendulum: the seconds its
calls for that set spent tracing, lowering and compiling, from JAX's compile events, split in
`jaxswing_compile_parts_s`; the first set pays for the process, a later one only for what is
new to it), the largest relative
difference of the optimal costs against CasADi/IPOPT (`max_rel_cost_diff`: jaxswing;
`scipy_max_rel_cost_diff`: scipy), and the ratios (other solver's time / jaxswing's).

`--json` prints one JSON object: `pendulum` holds the largest batch's figures (keys `batch`,
`jaxswing_s_per_problem`, `casadi_s_per_problem`, `scipy_s_per_problem`,
`jaxswing_compile_s`, `ratio_vs_casadi`, `ratio_vs_scipy`, `max_rel_cost_diff`, ...) and
`pendulum_batches` the list of all batches; `pendulum_solver_compile` the seconds each of the
pendulum solver's two block programs took to trace, lower and compile (XLA) as the first work
of a fresh process (`no_rows`: the program for problems without inequality rows, which
`solve_pendulum` solves the general minimum-RMS ones with; `all_rows`: the one with every
row, for the others; each `trace_s`, `lower_s`, `xla_s`, `total_s` of the fresh process with
the median total of `--compile-samples` (3; 1 for `--quick`), and `samples_total_s` every
process's total; `--solver-compile ROWS` is one such process);
`muscle` the same keys for the muscle set
(`scipy_s_per_problem` is null when `--muscle-scipy-max 0`); `machine` the platform, jax and
jaxlib versions and date. `--quick` is the small version the test suite runs (~20 s):
pendulum batch 4, one repeat, scipy on 2 problems, and no muscle set (its calibration,
~40 s compile and ~100 s CasADi build do not fit a unit test; `muscle` then has the same keys,
null, and `skipped` says why).

Batch sizes are flags, so the same script runs unchanged on a GPU machine (CasADi and scipy
stay on the CPU).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import functools
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # tests/casadi_reference.py: the expert CasADi builder

N_KNOTS = 20


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batches", default="4,64,256", help="pendulum batch sizes (even)")
    p.add_argument("--muscle-batch", type=int, default=8, help="muscle eq. 3 batch size (even)")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats (median)")
    p.add_argument("--scipy-max", type=int, default=16, help="scipy problems per pendulum set")
    p.add_argument(
        "--muscle-scipy-max", type=int, default=8, help="scipy problems in the muscle set (0: skip)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quick", action="store_true", help="small and fast (for the tests)")
    p.add_argument("--skip-muscle", action="store_true", help="pendulum only")
    p.add_argument(
        "--compile-samples",
        type=int,
        default=3,
        help="fresh processes that time each solver program's compile (the median reported)",
    )
    p.add_argument(
        "--solver-compile",
        choices=SOLVER_PROGRAMS,
        help="only time the compile of the pendulum solver's program for problems with no "
        "inequality rows or with all, as this process's first work, print it as JSON (what the "
        "full run starts a fresh process for)",
    )
    p.add_argument(
        "--cpu-devices",
        type=int,
        default=0,
        help="split the CPU into this many JAX devices and shard jaxswing's batches over them "
        "(default 0: one per core, as the sweep does; 1: one device). CasADi and scipy stay serial",
    )
    args = p.parse_args(argv)
    if args.quick:
        args.batches, args.repeats, args.scipy_max = "4", 1, 2
        args.compile_samples = 1
        args.skip_muscle = True
    args.batches = [int(b) for b in args.batches.split(",") if b.strip()]
    for b in args.batches + [args.muscle_batch]:
        if b < 2 or b % 2:
            p.error(f"batch sizes must be even and ≥ 2, got {b}")
    if args.compile_samples < 1:
        p.error(f"--compile-samples must be at least 1, got {args.compile_samples}")
    if args.cpu_devices < 0:
        p.error(f"--cpu-devices must be 0 (one per core) or positive, got {args.cpu_devices}")
    return args


def log(msg, quiet):
    if not quiet:
        print(msg, flush=True)
    else:
        print(msg, file=sys.stderr, flush=True)


def median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def even_subset(n, k):
    """k indices spread evenly over range(n), both halves (general / PW) represented."""
    if k >= n:
        return list(range(n))
    half = n // 2
    ka = max(1, k // 2)
    pick = np.unique(np.round(np.linspace(0, half - 1, ka)).astype(int))
    return [int(i) for i in pick] + [int(half + i) for i in pick]


def rel_diffs(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.abs(a / b - 1.0)


# ============================================================================================
# Pendulum


def pendulum_cases(batch):
    ks = np.linspace(0.7, 1.3, batch // 2)
    return [(float(k), pw) for pw in (False, True) for k in ks]


# JAX's compile events, by the name this script reports them under.
COMPILE_EVENTS = {
    "/jax/core/compile/jaxpr_trace_duration": "trace",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
    "/jax/core/compile/backend_compile_duration": "xla",
}


@contextlib.contextmanager
def compile_seconds():
    """Seconds spent tracing, lowering and compiling (XLA) inside the block, by JAX's own
    compile events: what a set of calls waited on before running, whichever call compiled."""
    import jax.monitoring

    spent = dict.fromkeys(COMPILE_EVENTS.values(), 0.0)

    def listen(event, seconds, **_):
        if event in COMPILE_EVENTS:
            spent[COMPILE_EVENTS[event]] += seconds

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        yield spent
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)


def _blocks_and_function(program, batch):
    """`batch`'s blocks and the function that runs one, as `jaxswing.runtime.run_blocks` lays
    them out (sharded over the devices when there are several): `(blocks, positions, fn)`."""
    import jax

    from jaxswing import runtime

    blocks, positions = runtime.chunk_blocks(
        batch, program.rows_per_device, padding_mask=program.padding_mask
    )
    fn = program.fn if jax.device_count() == 1 else runtime.sharded_function(program.fn)
    return blocks, positions, fn


def compiled_batch_call(program, batch):
    """(compile seconds, a call on `batch` returning host results): the program's blocks, as
    the library runs them (`jaxswing.runtime.run_blocks`), compiled here so that the compile
    is timed apart from the solves."""
    import jax

    from jaxswing import runtime

    t0 = time.perf_counter()
    blocks, positions, fn = _blocks_and_function(program, batch)
    compiled = fn.lower(blocks[0]).compile()

    def call():
        return runtime.join_blocks(jax.block_until_ready([compiled(b) for b in blocks]), positions)

    return time.perf_counter() - t0, call


# The pendulum solver's block programs that `solve_pendulum` runs: for problems without
# inequality rows (a general minimum-RMS one) and with every row (a positive-work one).
SOLVER_PROGRAMS = ("no_rows", "all_rows")


def pendulum_solver_compile(rows):
    """Seconds to trace, lower and compile (XLA) one of the pendulum solver's block programs
    (`SOLVER_PROGRAMS`) as the first work of a process: what a user's first solve waits on for
    the solver itself (the first `solve_pendulum` call also compiles its diagnostics and small
    helpers, and a call with both kinds of problem both programs, side by side)."""
    from jaxswing.problems._pendulum_ocp import (
        ALL_ROWS,
        NO_ROWS,
        batch_solver,
        pendulum_problem,
        stack_problems,
    )
    from jaxswing.runtime import _collector

    every = rows == "all_rows"
    batch = stack_problems([pendulum_problem("rms", every, 1.0)])
    program = batch_solver(rows=ALL_ROWS if every else NO_ROWS)
    blocks, _, fn = _blocks_and_function(program, batch)
    with _collector.paused():  # as `runtime.run_blocks` compiles
        t0 = time.perf_counter()
        traced = fn.trace(blocks[0])
        t1 = time.perf_counter()
        lowered = traced.lower()
        t2 = time.perf_counter()
        lowered.compile()
        t3 = time.perf_counter()
    return {"trace_s": t1 - t0, "lower_s": t2 - t1, "xla_s": t3 - t2, "total_s": t3 - t0}


def fresh_process_solver_compile(rows, cpu_devices, samples=1):
    """`pendulum_solver_compile` in `samples` new processes (this one has compiled things
    already), one after another: the sample with the median total, and every total
    (`samples_total_s`, in order), since on a shared machine one sample can be far off."""
    cmd = [sys.executable, __file__, "--solver-compile", rows, "--cpu-devices", str(cpu_devices)]
    runs = []
    for _ in range(samples):
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
        if proc.returncode:
            raise RuntimeError(f"the solver-compile process failed: {proc.stderr[-2000:]}")
        runs.append(json.loads(proc.stdout))
    median = sorted(runs, key=lambda r: r["total_s"])[(samples - 1) // 2]
    return {**median, "samples_total_s": [r["total_s"] for r in runs]}


def jaxswing_pendulum(cases, repeats):
    """jaxswing through the public `solve_pendulum` (what a user calls: the solver's blocks
    per device, the diagnostics, the per-problem dicts): the mixed set, then its general and
    positive-work halves alone, with the seconds those calls spent compiling."""
    from jaxswing.problems._pendulum_ocp import pendulum_problem, solve_pendulum

    problems = [pendulum_problem("rms", pw, k) for k, pw in cases]
    out, results = {}, {}
    with compile_seconds() as compiling:
        t0 = time.perf_counter()
        solve_pendulum(problems[:1])  # the process's first call: every compile it needs
        first_call_s = time.perf_counter() - t0
        one_s = median_time(lambda: solve_pendulum(problems[:1]), max(repeats, 5))
        pw = np.asarray([pw for _, pw in cases])
        for part, keep in (("", np.ones(len(cases), bool)), ("_general", ~pw), ("_pw", pw)):
            chosen = [p for p, k in zip(problems, keep) if k]
            res = solve_pendulum(chosen)  # warm-up (a new number of blocks traces nothing new)
            seconds = median_time(lambda c=chosen: solve_pendulum(c), repeats)
            out["s_per_problem" + part] = seconds / len(chosen)
            results[part] = res
    mixed = results[""]
    u = np.stack([r["torque_nm"] for r in mixed])
    return out | {
        "compile_s": sum(compiling.values()),
        "compile_parts_s": dict(compiling),
        "first_call_s": first_call_s,
        "one_problem_s": one_s,
        "cost": np.mean(u**2, axis=1),
        "converged": np.asarray([r["converged"] for r in mixed]),
        "iterations": np.asarray([r["iterations"] for r in mixed]),
    }


# The CasADi peer's variants: (formulation, tolerances, start). The first is the fair peer
# (jaxswing's rows, jaxswing's stopping test, jaxswing's start point); the others are reported
# beside it, labelled.
CASADI_VARIANTS = {
    "fair": ("split", "jaxswing", "jaxswing"),
    "split_strict_own_start": ("split", "strict", "own"),
    "bilinear_strict_own_start": ("bilinear", "strict", "own"),
}


def casadi_pendulum(cases, repeats, formulation="split", tolerances="jaxswing", start="jaxswing"):
    """IPOPT on each problem (median of `repeats`), from jaxswing's start point (its torques
    and the knot states they produce) or from the reference's own (a cosine ramp)."""
    from casadi_reference import build_solver

    from jaxswing.problems._pendulum_ocp import DiscreteConfig, initial_guess, pendulum_problem

    t0 = time.perf_counter()
    solvers = {
        pw: build_solver(pw, formulation=formulation, tolerances=tolerances) for pw in (False, True)
    }
    build_s = time.perf_counter() - t0
    for s in solvers.values():
        s.solve(1.0)  # warm-up
    costs, ok, iters, per = [], [], [], []
    for k, pw in cases:
        x_init = None
        if start == "jaxswing":
            u0 = np.asarray(initial_guess(pendulum_problem("rms", pw, k), DiscreteConfig()))
            x_init = solvers[pw].consistent_start(u0[:N_KNOTS], k)
        times = []
        for _ in range(repeats):
            r = solvers[pw].solve(k, x_init=x_init)
            times.append(r["solve_time_s"])
        per.append(statistics.median(times))
        costs.append(r["cost"])
        ok.append(r["success"])
        iters.append(r["iterations"])
    per = np.asarray(per)
    pw = np.asarray([pw for _, pw in cases])
    return {
        "build_s": build_s,
        "s_per_problem": float(np.mean(per)),
        "s_per_problem_general": float(np.mean(per[~pw])),
        "s_per_problem_pw": float(np.mean(per[pw])),
        "cost": np.asarray(costs),
        "converged": np.asarray(ok),
        "iterations": np.asarray(iters),
        "variant": {"formulation": formulation, "tolerances": tolerances, "start": start},
    }


class ScipyPendulum:
    """Single shooting in numpy: fixed-step RK4 on jaxswing's grid, FD constraint Jacobians."""

    def __init__(
        self,
        freq_factor,
        positive_work,
        substeps=20,
        g=9.8,
        length_m=0.365,
        mass_kg=0.161 * 80.0,
        theta0_deg=-20.0,
        thetaT_deg=30.0,
    ):
        self.pw, self.substeps = positive_work, substeps
        self.g_l = g / length_m
        self.inertia = mass_kg * length_m**2
        self.T = math.pi / (freq_factor * math.sqrt(g / length_m))  # 1/(k·NF)
        self.th0, self.thT = math.radians(theta0_deg), math.radians(thetaT_deg)
        self._key, self._val = None, None

    def rollout(self, u):
        """u (L, N): per lane, ω after every RK4 step (L, N·S) and the final state."""
        lanes, n = u.shape
        s = self.substeps
        h = self.T / (n * s)
        th, om = np.full(lanes, self.th0), np.zeros(lanes)
        omegas = np.empty((lanes, n * s))
        g_l = self.g_l
        for k in range(n):
            acc = u[:, k] / self.inertia
            for i in range(s):
                k1t, k1o = om, -g_l * np.sin(th) + acc
                k2t, k2o = om + h / 2 * k1o, -g_l * np.sin(th + h / 2 * k1t) + acc
                k3t, k3o = om + h / 2 * k2o, -g_l * np.sin(th + h / 2 * k2t) + acc
                k4t, k4o = om + h * k3o, -g_l * np.sin(th + h * k3t) + acc
                th = th + h / 6 * (k1t + 2 * k2t + 2 * k3t + k4t)
                om = om + h / 6 * (k1o + 2 * k2o + 2 * k3o + k4o)
                omegas[:, k * s + i] = om
        return omegas, th, om

    def _evaluate(self, x):
        key = x.tobytes()
        if key != self._key:
            steps = 1e-7 * np.maximum(1.0, np.abs(x))
            lanes = np.vstack([x, x + np.diag(steps)])
            omegas, th, om = self.rollout(lanes)
            eq = np.stack([th - self.thT, om], axis=1)  # (1 + n, 2)
            ineq = omegas[:, :-1]  # ω ≥ 0 at every step but t = T
            self._val = (
                eq[0],
                ((eq[1:] - eq[0]) / steps[:, None]).T,
                ineq[0],
                ((ineq[1:] - ineq[0]) / steps[:, None]).T,
            )
            self._key = key
        return self._val

    def solve(self, x0):
        from scipy.optimize import minimize

        n = x0.shape[0]
        cons = [
            {
                "type": "eq",
                "fun": lambda x: self._evaluate(x)[0],
                "jac": lambda x: self._evaluate(x)[1],
            }
        ]
        if self.pw:
            cons.append(
                {
                    "type": "ineq",
                    "fun": lambda x: self._evaluate(x)[2],
                    "jac": lambda x: self._evaluate(x)[3],
                }
            )
        t0 = time.perf_counter()
        r = minimize(
            lambda x: float(np.mean(x**2)),
            x0,
            jac=lambda x: 2.0 * x / n,
            method="SLSQP",
            bounds=[(0.0, None)] * n if self.pw else None,
            constraints=cons,
            options={"maxiter": 1000, "ftol": 1e-14},
        )
        elapsed = time.perf_counter() - t0
        viol = np.max(np.abs(self._evaluate(r.x)[0]))
        if self.pw:
            viol = max(
                viol,
                -min(0.0, float(np.min(self._evaluate(r.x)[2]))),
                -min(0.0, float(np.min(r.x))),
            )
        return {
            "cost": float(np.mean(r.x**2)),
            "success": bool(r.success),
            "time_s": elapsed,
            "iterations": int(r.nit),
            "max_violation": float(viol),
        }


def scipy_pendulum(cases, max_problems):
    from jaxswing.problems._pendulum_ocp import DiscreteConfig, initial_guess, pendulum_problem

    idx = even_subset(len(cases), max_problems)
    out = {"indices": idx, "cost": [], "converged": [], "times": [], "max_violation": []}
    for i in idx:
        k, pw = cases[i]
        z0 = np.asarray(initial_guess(pendulum_problem("rms", pw, k), DiscreteConfig()))[:N_KNOTS]
        r = ScipyPendulum(k, pw).solve(z0)
        out["cost"].append(r["cost"])
        out["converged"].append(r["success"])
        out["times"].append(r["time_s"])
        out["max_violation"].append(r["max_violation"])
    out["s_per_problem"] = float(np.mean(out["times"]))
    return out


# ============================================================================================
# Muscle eq. 3


def muscle_cases(batch):
    freqs = (0.8, 0.9, 1.1, 1.2)
    ks = [freqs[i % len(freqs)] for i in range(batch // 2)]
    return [(k, pw) for pw in (False, True) for k in ks]


@functools.cache
def calibrated_models(freqs):
    import jax

    from jaxswing.problems import calibrate

    calibrated, _ = calibrate(list(freqs))
    return {k: jax.tree.map(lambda x, i=i: x[i], calibrated) for i, k in enumerate(freqs)}


def eq3_problems(cases, substeps):
    import jax.numpy as jnp

    from jaxswing.problems import _eq3 as assist

    models = calibrated_models(tuple(sorted({k for k, _ in cases})))
    batch_models = assist.stack([models[k] for k, _ in cases])
    scale = assist.unassisted_scale(batch_models, substeps)
    return assist.Eq3Problem(
        model=batch_models,
        w=jnp.full(len(cases), assist.DEFAULT_W),
        positive_work=jnp.asarray([float(pw) for _, pw in cases]),
        scale=scale,
    )


def jaxswing_muscle(cases, substeps, repeats):
    import jax

    from jaxswing.problems import _eq3 as assist

    problems = eq3_problems(cases, substeps)
    compile_s, call = compiled_batch_call(assist.batch_solver(substeps, N_KNOTS), problems)
    res = call()
    solve_s = median_time(call, repeats)
    res = jax.device_get(res)
    return {
        "compile_s": compile_s,
        "s_per_problem": solve_s / len(cases),
        "cost": np.asarray(res.objective),
        "converged": np.asarray(res.converged),
        "iterations": np.asarray(res.iterations),
        "z": np.asarray(res.z),
    }


# --- jaxpr → CasADi SX ----------------------------------------------------------------------


def _is_num(x):
    return isinstance(x, (bool, int, float, np.number, np.bool_))


def _elementwise(fn, nin):
    ufunc = np.frompyfunc(fn, nin, 1)
    return lambda *xs: ufunc(*[np.asarray(x) for x in xs])


def _casadi_rules():
    import casadi as ca

    def unary(np_fn, ca_fn):
        return _elementwise(lambda a: np_fn(a) if _is_num(a) else ca_fn(a), 1)

    def binary(py, sx):
        return _elementwise(lambda a, b: py(a, b) if _is_num(a) and _is_num(b) else sx(a, b), 2)

    def select(p, *cases):
        if _is_num(p):
            return cases[int(p)]
        out = cases[-1]
        for i in range(len(cases) - 2, -1, -1):
            out = ca.if_else(ca.eq(p, i), cases[i], out)
        return out

    rules = {
        name: unary(getattr(np, npn), getattr(ca, can))
        for name, npn, can in [
            ("exp", "exp", "exp"),
            ("log", "log", "log"),
            ("log1p", "log1p", "log1p"),
            ("expm1", "expm1", "expm1"),
            ("sqrt", "sqrt", "sqrt"),
            ("sin", "sin", "sin"),
            ("cos", "cos", "cos"),
            ("tan", "tan", "tan"),
            ("tanh", "tanh", "tanh"),
            ("abs", "abs", "fabs"),
            ("sign", "sign", "sign"),
            ("floor", "floor", "floor"),
            ("ceil", "ceil", "ceil"),
        ]
    }
    rules.update(
        add=binary(lambda a, b: a + b, lambda a, b: a + b),
        sub=binary(lambda a, b: a - b, lambda a, b: a - b),
        mul=binary(lambda a, b: a * b, lambda a, b: a * b),
        div=binary(lambda a, b: a / b, lambda a, b: a / b),
        pow=binary(lambda a, b: a**b, lambda a, b: a**b),
        max=binary(max, ca.fmax),
        min=binary(min, ca.fmin),
        atan2=binary(math.atan2, ca.atan2),
        lt=binary(lambda a, b: a < b, ca.lt),
        le=binary(lambda a, b: a <= b, ca.le),
        gt=binary(lambda a, b: a > b, lambda a, b: ca.lt(b, a)),
        ge=binary(lambda a, b: a >= b, lambda a, b: ca.le(b, a)),
        eq=binary(lambda a, b: a == b, ca.eq),
        ne=binary(lambda a, b: a != b, ca.ne),
        **{
            "and": binary(lambda a, b: a and b, ca.logic_and),
            "or": binary(lambda a, b: a or b, ca.logic_or),
        },
    )
    rules["not"] = unary(lambda a: not a, ca.logic_not)
    rules["neg"] = _elementwise(lambda a: -a, 1)
    rules["logistic"] = unary(
        lambda a: 1.0 / (1.0 + math.exp(-a)), lambda a: 1.0 / (1.0 + ca.exp(-a))
    )
    rules["select_n"] = lambda *xs: _elementwise(select, len(xs))(*xs)
    return rules


def _reduce(fn, x, axes):
    x = np.asarray(x, dtype=object)
    for ax in sorted(axes, reverse=True):
        parts = [np.take(x, i, axis=ax) for i in range(x.shape[ax])]
        x = functools.reduce(fn, parts)
    return x


def jaxpr_to_casadi(closed, *args):
    """Evaluate a (Closed)Jaxpr on numpy object arrays of CasADi SX scalars (or numbers).

    Covers the primitives of jaxswing's muscle-leg vector field and τ_b: elementwise
    arithmetic, comparisons and `select_n`, the usual functions, shape operations,
    reductions, and nested `jit` / `custom_jvp_call` bodies (whose primal is used; CasADi
    differentiates the expressions itself).
    """
    import casadi as ca
    from jax.extend.core import Literal

    rules = _casadi_rules()
    jaxpr = getattr(closed, "jaxpr", closed)
    env = {v: np.asarray(c) for v, c in zip(jaxpr.constvars, getattr(closed, "consts", []))}
    env.update(zip(jaxpr.invars, args))

    def read(v):
        return np.asarray(v.val) if isinstance(v, Literal) else env[v]

    obj = functools.partial(np.asarray, dtype=object)
    for eqn in jaxpr.eqns:
        name, p, ins = eqn.primitive.name, eqn.params, [read(v) for v in eqn.invars]
        if name in rules:
            out = rules[name](*ins)
        elif name == "integer_pow":
            out = _elementwise(lambda a, y=p["y"]: a**y, 1)(ins[0])
        elif name == "square":
            out = _elementwise(lambda a: a * a, 1)(ins[0])
        elif name == "clamp":
            out = rules["min"](rules["max"](ins[1], ins[0]), ins[2])
        elif name in ("convert_element_type", "copy", "copy_p", "reduce_precision"):
            out = ins[0]
        elif name == "broadcast_in_dim":
            x, shape = np.asarray(ins[0]), p["shape"]
            new = [1] * len(shape)
            for i, d in enumerate(p["broadcast_dimensions"]):
                new[d] = x.shape[i]
            out = obj(np.broadcast_to(x.reshape(new), shape)).copy()
        elif name == "reshape":
            out = np.reshape(obj(ins[0]), p["new_sizes"])
        elif name == "squeeze":
            out = np.squeeze(obj(ins[0]), axis=tuple(p["dimensions"]))
        elif name == "expand_dims":
            out = np.expand_dims(obj(ins[0]), p["dimensions"])
        elif name == "slice":
            strides = p["strides"] or (1,) * len(p["start_indices"])
            out = obj(ins[0])[
                tuple(
                    slice(a, b, c)
                    for a, b, c in zip(p["start_indices"], p["limit_indices"], strides)
                )
            ]
        elif name == "concatenate":
            out = np.concatenate([obj(x) for x in ins], axis=p["dimension"])
        elif name == "stack":
            out = np.stack([obj(x) for x in ins], axis=p["axis"])
        elif name == "transpose":
            out = np.transpose(obj(ins[0]), p["permutation"])
        elif name == "reduce_sum":
            out = _reduce(lambda a, b: a + b, ins[0], p["axes"])
        elif name in ("reduce_max", "reduce_min"):
            fn = ca.fmax if name == "reduce_max" else ca.fmin
            out = _reduce(_elementwise(fn, 2), ins[0], p["axes"])
        elif name == "dot_general":
            (lc, rc), (lb, rb) = p["dimension_numbers"]
            if lb or rb:
                raise NotImplementedError("jaxpr_to_casadi: batched dot_general")
            out = np.tensordot(obj(ins[0]), obj(ins[1]), axes=(lc, rc))
        elif name in ("pjit", "jit", "closed_call", "core_call", "remat", "checkpoint"):
            out = jaxpr_to_casadi(p["jaxpr"], *ins)
        elif name in ("custom_jvp_call", "custom_vjp_call", "custom_vjp_call_jaxpr"):
            out = jaxpr_to_casadi(p.get("call_jaxpr") or p["fun_jaxpr"], *ins)
        else:
            raise NotImplementedError(f"jaxpr_to_casadi: primitive {name!r}")
        if eqn.primitive.multiple_results:
            env.update(zip(eqn.outvars, out))
        else:
            env[eqn.outvars[0]] = out
    return [read(v) for v in jaxpr.outvars]


def casadi_function(name, fn, example_args, sym_args):
    """A casadi.Function of SX symbols `sym_args` computing the JAX function `fn`."""
    import casadi as ca
    import jax

    closed = jax.make_jaxpr(fn)(*example_args)
    ins = []
    for s, ex in zip(sym_args, example_args):
        entries = np.array([s[i] for i in range(s.shape[0])], dtype=object)
        ins.append(entries.reshape(np.shape(ex)) if np.ndim(ex) else entries[0])
    outs = jaxpr_to_casadi(closed, *ins)
    cols = [
        ca.vertcat(*[ca.SX(e) if _is_num(e) else e for e in np.asarray(o, dtype=object).ravel()])
        for o in outs
    ]
    return ca.Function(name, list(sym_args), cols)


class CasadiEq3:
    """Eq. 3 by multiple shooting in CasADi + IPOPT, built once, parameters per problem.

    Decision variables: the N knot torques and the 7 states at the N + 1 knots (the first
    fixed to the rest state by bounds); continuity at every knot; the objective's ∫τ_b² dt
    by the trapezoid rule on the RK4 grid (as jaxswing); θ(T) ≥ θT − 1°; τ_m ≥ 0 for PW.
    Parameters: the model's 61 leaves, w and the cost scale.
    """

    def __init__(self, model, positive_work, substeps):
        import casadi as ca
        import jax
        import jax.numpy as jnp
        from casadi_reference import TOLERANCES

        from jaxswing.models._leg import bio_torque, initial_state
        from jaxswing.problems._eq3 import SWING_MARGIN_DEG, assisted_vector_field

        self.positive_work, self.substeps = positive_work, substeps
        paths, self.treedef = jax.tree_util.tree_flatten_with_path(model)
        leaves = [jnp.asarray(x, float) for _, x in paths]
        names = [jax.tree_util.keystr(k) for k, _ in paths]
        n_p, n, s = len(leaves), N_KNOTS, substeps
        i_T = names.index(".controller.swing_time_s")
        i_thT = names.index(".controller.thetaT_rad")
        unflatten = self.treedef.unflatten
        x_ex = initial_state(model)
        t, x, u, p = ca.SX.sym("t"), ca.SX.sym("x", 7), ca.SX.sym("u"), ca.SX.sym("p", n_p)
        p_list = [p[i] for i in range(n_p)]
        field = casadi_function(
            "field",
            lambda t, x, u, *l: assisted_vector_field(t, x, u, unflatten(l)),
            [0.1, x_ex, 1.0, *leaves],
            [t, x, u, *p_list],
        )
        tau_b = casadi_function(
            "tau_b", lambda x, *l: bio_torque(x, unflatten(l)), [x_ex, *leaves], [x, *p_list]
        )
        f = lambda t, x, u: field(t, x, u, *p_list)
        # One knot interval: s RK4 steps from x at t0 (same arithmetic as simulate.rollout),
        # returning the end state and the interval's trapezoid ∫τ_b² dt.
        T = p[i_T]
        dt = T / n
        h = dt / s
        k_sym = ca.SX.sym("k")
        t0 = k_sym * dt
        xk, cost = x, 0.0
        tb_prev = tau_b(x, *p_list) ** 2
        for i in range(s):
            ti = t0 + i * h
            k1 = f(ti, xk, u)
            k2 = f(ti + h / 2, xk + h / 2 * k1, u)
            k3 = f(ti + h / 2, xk + h / 2 * k2, u)
            k4 = f(ti + h, xk + h * k3, u)
            xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            tb = tau_b(xk, *p_list) ** 2
            cost = cost + 0.5 * h * (tb_prev + tb)
            tb_prev = tb
        interval = ca.Function("interval", [x, u, k_sym, p], [xk, cost]).expand()
        U = ca.MX.sym("U", 1, n)
        X = ca.MX.sym("X", 7, n + 1)
        P = ca.MX.sym("P", n_p + 2)  # leaves, w, scale
        pm, w, scale = P[:n_p], P[n_p], P[n_p + 1]
        ends, costs = interval.map(n)(X[:, :-1], U, ca.DM(np.arange(n)).T, ca.repmat(pm, 1, n))
        objective = (w * ca.sum2(costs) + (1 - w) * ca.sumsqr(U) / (pm[i_T] / n)) / scale
        swing = X[0, n] - (pm[i_thT] - math.radians(SWING_MARGIN_DEG))
        g = ca.vertcat(ca.vec(ends - X[:, 1:]), swing)
        self.lbg = np.concatenate([np.zeros(7 * n), [0.0]])
        self.ubg = np.concatenate([np.zeros(7 * n), [np.inf]])
        nlp = {"x": ca.veccat(U, X), "p": P, "f": objective, "g": g}
        # jaxswing's stopping test (default `SolverOptions`, as `assist.batch_solver`).
        opts = {"expand": True, "print_time": False, "ipopt": dict(TOLERANCES["jaxswing"])}
        self.nlpsol = ca.nlpsol("eq3", "ipopt", nlp, opts)
        self.n = n

    def solve(self, model, w, scale, u_init, x_init):
        import jax

        from jaxswing.models._leg import initial_state

        n = self.n
        leaves = [float(x) for x in jax.tree.leaves(model)]
        x0 = np.asarray(initial_state(model))
        lbx = np.full(n + 7 * (n + 1), -np.inf)
        ubx = np.full(n + 7 * (n + 1), np.inf)
        if self.positive_work:
            lbx[:n] = 0.0
        lbx[n : n + 7] = ubx[n : n + 7] = x0
        guess = np.concatenate([u_init, np.asarray(x_init).T.ravel(order="F")])
        t0 = time.perf_counter()
        sol = self.nlpsol(
            x0=guess, p=np.array(leaves + [w, scale]), lbx=lbx, ubx=ubx, lbg=self.lbg, ubg=self.ubg
        )
        elapsed = time.perf_counter() - t0
        stats = self.nlpsol.stats()
        return {
            "cost": float(sol["f"]),
            "success": bool(stats["success"]),
            "time_s": elapsed,
            "iterations": int(stats["iter_count"]),
            "u": np.asarray(sol["x"]).ravel()[:n],
        }


def casadi_muscle(cases, substeps, repeats):
    import jax
    import jax.numpy as jnp

    from jaxswing.problems import _eq3 as assist

    problems = eq3_problems(cases, substeps)
    model0 = jax.tree.map(lambda x: x[0], problems.model)
    t0 = time.perf_counter()
    solvers = {pw: CasadiEq3(model0, pw, substeps) for pw in (False, True)}
    build_s = time.perf_counter() - t0
    # Initial guess: the same constant torque as jaxswing's start, with its simulated states
    # at the knots (a consistent multiple-shooting start).
    u_init = np.full(N_KNOTS, 0.5)
    knots = jax.jit(
        jax.vmap(lambda m: assist.assisted_swing(m, jnp.asarray(u_init), substeps).state[:, 0])
    )(problems.model)
    finals = jax.jit(
        jax.vmap(lambda m: assist.assisted_swing(m, jnp.asarray(u_init), substeps).final_state)
    )(problems.model)
    out = {"build_s": build_s, "cost": [], "converged": [], "iterations": [], "times": []}
    for i, (_, pw) in enumerate(cases):
        model = jax.tree.map(lambda x, i=i: x[i], problems.model)
        x_init = np.vstack([np.asarray(knots[i]), np.asarray(finals[i])[None]])  # (N+1, 7)
        args = (model, float(problems.w[i]), float(problems.scale[i]), u_init, x_init)
        if i == 0:
            solvers[pw].solve(*args)  # warm-up
        times = []
        for _ in range(repeats):
            r = solvers[pw].solve(*args)
            times.append(r["time_s"])
        out["times"].append(statistics.median(times))
        out["cost"].append(r["cost"])
        out["converged"].append(r["success"])
        out["iterations"].append(r["iterations"])
    out["s_per_problem"] = float(np.mean(out["times"]))
    return out


def scipy_muscle(cases, substeps, max_problems):
    import jax
    import jax.numpy as jnp
    from scipy.optimize import minimize

    from jaxswing.problems import _eq3 as assist

    problems = eq3_problems(cases, substeps)
    problem = functools.partial(assist._problem, substeps=substeps)
    objective = jax.jit(jax.value_and_grad(lambda z, p: problem(z, p)[0]))
    swing = jax.jit(lambda z, p: problem(z, p)[2][-1:])
    swing_jac = jax.jit(jax.jacfwd(lambda z, p: problem(z, p)[2][-1:]))
    idx = even_subset(len(cases), max_problems)
    out = {"indices": idx, "cost": [], "converged": [], "times": [], "iterations": []}
    for j, i in enumerate(idx):
        p = jax.tree.map(lambda x, i=i: x[i], problems)
        pw = cases[i][1]
        z0 = np.full(N_KNOTS, 0.5)

        def fun(z, p=p):
            v, g = objective(jnp.asarray(z), p)
            return float(v), np.asarray(g, float)

        cons = [
            {
                "type": "ineq",
                "fun": lambda z, p=p: np.asarray(swing(jnp.asarray(z), p)),
                "jac": lambda z, p=p: np.asarray(swing_jac(jnp.asarray(z), p)),
            }
        ]
        if j == 0:  # compile outside the timing
            fun(z0), cons[0]["fun"](z0), cons[0]["jac"](z0)
        t0 = time.perf_counter()
        r = minimize(
            fun,
            z0,
            jac=True,
            method="SLSQP",
            constraints=cons,
            bounds=[(0.0, None)] * N_KNOTS if pw else None,
            options={"maxiter": 1000, "ftol": 1e-14},
        )
        out["times"].append(time.perf_counter() - t0)
        out["cost"].append(float(r.fun))
        out["converged"].append(bool(r.success))
        out["iterations"].append(int(r.nit))
    out["s_per_problem"] = float(np.mean(out["times"]))
    return out


# ============================================================================================
# Report


def summarise(name, batch, jx, cas, sp, variants=None):
    both = jx["converged"] & cas["converged"]
    diff = rel_diffs(jx["cost"], cas["cost"])
    row = {
        "batch": batch,
        "jaxswing_s_per_problem": jx["s_per_problem"],
        "casadi_s_per_problem": cas["s_per_problem"],
        "scipy_s_per_problem": None if sp is None else sp["s_per_problem"],
        "jaxswing_compile_s": jx["compile_s"],
        "casadi_build_s": cas["build_s"],
        "ratio_vs_casadi": cas["s_per_problem"] / jx["s_per_problem"],
        "ratio_vs_scipy": None if sp is None else sp["s_per_problem"] / jx["s_per_problem"],
        "max_rel_cost_diff": float(np.max(diff[both])) if np.any(both) else None,
        "jaxswing_converged": int(np.sum(jx["converged"])),
        "casadi_converged": int(np.sum(cas["converged"])),
        "jaxswing_max_iterations": int(np.max(jx["iterations"])),
        "casadi_iterations_mean": float(np.mean(cas["iterations"])),
        "jaxswing_devices": _devices(),
        "casadi_cores": 1,
    }
    row["ratio_per_core_vs_casadi"] = row["ratio_vs_casadi"] / row["jaxswing_devices"]
    for part in ("general", "pw"):
        if f"s_per_problem_{part}" in jx and f"s_per_problem_{part}" in cas:
            row[f"jaxswing_s_per_problem_{part}"] = jx[f"s_per_problem_{part}"]
            row[f"casadi_s_per_problem_{part}"] = cas[f"s_per_problem_{part}"]
            row[f"ratio_vs_casadi_{part}"] = (
                cas[f"s_per_problem_{part}"] / jx[f"s_per_problem_{part}"]
            )
    for key in ("first_call_s", "one_problem_s", "compile_parts_s"):
        if key in jx:
            row[f"jaxswing_{key}"] = jx[key]
    if "variant" in cas:
        row["casadi_variant"] = cas["variant"]
    if variants:
        row["casadi_other_variants"] = {}
        for label, other in variants.items():
            ok = jx["converged"] & other["converged"]
            entry = {
                "variant": other["variant"],
                "casadi_s_per_problem": other["s_per_problem"],
                "casadi_s_per_problem_general": other["s_per_problem_general"],
                "casadi_s_per_problem_pw": other["s_per_problem_pw"],
                "ratio_vs_casadi": other["s_per_problem"] / jx["s_per_problem"],
                "casadi_converged": int(np.sum(other["converged"])),
                "casadi_iterations_mean": float(np.mean(other["iterations"])),
                "max_rel_cost_diff": float(np.max(rel_diffs(jx["cost"], other["cost"])[ok]))
                if np.any(ok)
                else None,
            }
            for part in ("general", "pw"):
                if f"s_per_problem_{part}" in jx:
                    entry[f"ratio_vs_casadi_{part}"] = (
                        other[f"s_per_problem_{part}"] / jx[f"s_per_problem_{part}"]
                    )
            row["casadi_other_variants"][label] = entry
    if sp is not None:
        idx = sp["indices"]
        ok = np.asarray(sp["converged"]) & cas["converged"][idx]
        sd = rel_diffs(sp["cost"], cas["cost"][idx])
        row.update(
            scipy_problems=len(idx),
            scipy_converged=int(np.sum(sp["converged"])),
            scipy_max_rel_cost_diff=float(np.max(sd[ok])) if np.any(ok) else None,
        )
    return row


def fmt_row(name, r):
    def ms(x):
        return "—" if x is None else f"{x * 1e3:.2f} ms"

    def ratio(x):
        return "—" if x is None else f"{x:.1f}×"

    jx = (
        f"  jaxswing {ms(r['jaxswing_s_per_problem'])}/problem "
        f"(compile {r['jaxswing_compile_s']:.1f} s, {r['jaxswing_converged']}/{r['batch']} "
        f"converged, ≤ {r['jaxswing_max_iterations']} iterations)"
    )
    cas = (
        f"  CasADi+IPOPT {ms(r['casadi_s_per_problem'])}/problem "
        f"(build {r['casadi_build_s']:.1f} s, {r['casadi_converged']}/{r['batch']} converged, "
        f"{r['casadi_iterations_mean']:.1f} iterations mean)"
        f"  → jaxswing {ratio(r['ratio_vs_casadi'])} faster"
    )
    lines = [f"{name}, batch {r['batch']}:", jx, cas]
    if "ratio_vs_casadi_general" in r:
        lines.append(
            f"  general {ms(r['jaxswing_s_per_problem_general'])} vs "
            f"{ms(r['casadi_s_per_problem_general'])} → {ratio(r['ratio_vs_casadi_general'])}; "
            f"positive work {ms(r['jaxswing_s_per_problem_pw'])} vs "
            f"{ms(r['casadi_s_per_problem_pw'])} → {ratio(r['ratio_vs_casadi_pw'])}; "
            f"jaxswing on {r['jaxswing_devices']} device(s), IPOPT on 1 core "
            f"(per core {ratio(r['ratio_per_core_vs_casadi'])})"
        )
    if "jaxswing_first_call_s" in r:
        parts = ", ".join(f"{k} {v:.2f} s" for k, v in r["jaxswing_compile_parts_s"].items())
        lines.append(
            f"  first solve_pendulum call in the process {r['jaxswing_first_call_s']:.2f} s "
            f"(compiling: {parts}); then one problem {ms(r['jaxswing_one_problem_s'])}"
        )
    for label, v in (r.get("casadi_other_variants") or {}).items():
        d = v["max_rel_cost_diff"]
        lines.append(
            f"  other peer {label} {v['variant']}: {ms(v['casadi_s_per_problem'])}/problem "
            f"(general {ms(v['casadi_s_per_problem_general'])}, PW "
            f"{ms(v['casadi_s_per_problem_pw'])}; {v['casadi_iterations_mean']:.1f} it. mean) "
            f"→ {ratio(v['ratio_vs_casadi'])}; cost diff {'—' if d is None else f'{d:.1e}'}"
        )
    if r["scipy_s_per_problem"] is not None:
        lines.append(
            f"  scipy SLSQP {ms(r['scipy_s_per_problem'])}/problem ({r['scipy_converged']}/{r['scipy_problems']} "
            f"converged) → jaxswing {ratio(r['ratio_vs_scipy'])} faster; "
            f"max rel. cost diff vs IPOPT {r['scipy_max_rel_cost_diff']:.1e}"
        )
    else:
        lines.append("  scipy SLSQP skipped")
    d = r["max_rel_cost_diff"]
    lines.append(
        f"  max relative cost difference jaxswing vs IPOPT: {'—' if d is None else f'{d:.1e}'}"
    )
    return "\n".join(lines)


def _devices():
    import jax

    return jax.device_count()


def machine_info():
    import jax
    import jaxlib

    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "device": str(jax.devices()[0].device_kind),
        "devices": jax.device_count(),
        "date": datetime.date.today().isoformat(),
    }


def main(argv=None):
    args = parse_args(argv)
    import jaxswing
    from jaxswing import runtime

    # Before JAX runs anything: the sweep's own compile settings and device split.
    jaxswing.enable_fast_compile()
    runtime.cpu_devices_per_core(args.cpu_devices)
    import jax

    jax.config.update("jax_enable_x64", True)  # jaxswing's solvers run in float64

    from jaxswing.models._leg import DEFAULT_SUBSTEPS

    if args.solver_compile:
        print(json.dumps(pendulum_solver_compile(args.solver_compile)))
        return 0
    quiet = args.json
    info = machine_info()
    log(
        f"jax {info['jax']} / jaxlib {info['jaxlib']} on {info['device']} ×{info['devices']}, "
        f"{info['cpu_count']} CPUs, {info['date']}",
        quiet,
    )
    result = {"machine": info, "pendulum_batches": []}
    result["pendulum_solver_compile"] = {}
    for rows in SOLVER_PROGRAMS:
        log(f"pendulum solver's block ({rows}): compiling in a fresh process ...", quiet)
        compile_fresh = fresh_process_solver_compile(rows, args.cpu_devices, args.compile_samples)
        result["pendulum_solver_compile"][rows] = compile_fresh
        parts = ("trace_s", "lower_s", "xla_s")
        log(
            "  median "
            + ", ".join(f"{k[:-2]} {compile_fresh[k]:.2f} s" for k in parts)
            + f": {compile_fresh['total_s']:.2f} s (samples "
            + " / ".join(f"{t:.2f}" for t in compile_fresh["samples_total_s"])
            + " s)",
            quiet,
        )
    for batch in args.batches:
        cases = pendulum_cases(batch)
        log(f"pendulum batch {batch}: jaxswing ...", quiet)
        jx = jaxswing_pendulum(cases, args.repeats)
        log("  CasADi/IPOPT, the fair peer ...", quiet)
        cas = casadi_pendulum(cases, args.repeats, *CASADI_VARIANTS["fair"])
        variants = {}
        if not args.quick:
            for label, variant in CASADI_VARIANTS.items():
                if label != "fair":
                    log(f"  CasADi/IPOPT, {label} ...", quiet)
                    variants[label] = casadi_pendulum(cases, args.repeats, *variant)
        sp = None
        if args.scipy_max > 0:
            log(f"  scipy SLSQP on {min(args.scipy_max, batch)} of the problems ...", quiet)
            sp = scipy_pendulum(cases, args.scipy_max)
        row = summarise("pendulum", batch, jx, cas, sp, variants)
        result["pendulum_batches"].append(row)
        log(fmt_row("pendulum min-RMS (general + PW)", row), quiet)
    result["pendulum"] = max(result["pendulum_batches"], key=lambda r: r["batch"])
    if not args.skip_muscle:
        cases = muscle_cases(args.muscle_batch)
        s = DEFAULT_SUBSTEPS
        log(
            f"muscle eq. 3 batch {args.muscle_batch} ({s} RK4 steps per knot): calibrating ...",
            quiet,
        )
        calibrated_models(tuple(sorted({k for k, _ in cases})))
        log("  jaxswing ...", quiet)
        jx = jaxswing_muscle(cases, s, args.repeats)
        log("  CasADi/IPOPT (model translated from the jaxpr) ...", quiet)
        cas = casadi_muscle(cases, s, args.repeats)
        cas["cost"], cas["converged"] = np.asarray(cas["cost"]), np.asarray(cas["converged"])
        cas["iterations"] = np.asarray(cas["iterations"])
        sp = None
        if args.muscle_scipy_max > 0:
            log(
                f"  scipy SLSQP (JAX gradients) on {min(args.muscle_scipy_max, len(cases))} problems ...",
                quiet,
            )
            sp = scipy_muscle(cases, s, args.muscle_scipy_max)
        row = summarise("muscle", args.muscle_batch, jx, cas, sp)
        row["substeps"] = s
        result["muscle"] = row
        log(fmt_row("muscle eq. 3 (general + PW)", row), quiet)
    else:
        keys = result["pendulum"].keys()
        result["muscle"] = {k: None for k in keys} | {
            "skipped": "--quick" if args.quick else "--skip-muscle"
        }
    if args.json:
        print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
