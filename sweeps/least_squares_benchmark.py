"""Compile and run time of jaxswing's two hand-written Levenberg–Marquardt loops (the PID
calibration and the profile fits) against `optimistix.LevenbergMarquardt` on the same residuals
from the same starts (the candidates, kept here; why jaxswing keeps its loops:
docs/least_squares.md).

    python sweeps/least_squares_benchmark.py [--repeats 7] [--only calibration,fit]

Both sides solve the same residuals from the same starts at the same batch (the PID
calibration at the four default frequencies; the three profile families fitted to the eight
minimum-RMS pendulum optima, general and positive work, on the 20 × 21 trajectory grid), on
one CPU device, in float64, without a persistent compilation cache. Compile time is
`jit(...).lower(...).compile()`; run time is the median of `--repeats` calls after a warm-up,
each ended by `block_until_ready`. Prints both, their ratio (optimistix / hand-written), and
how far apart the two optima are. Results: docs/least_squares.md.
"""

from __future__ import annotations

import argparse
import statistics
import time
from unittest import mock

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import optimistix as optx

from jaxswing.models import DEFAULT_SUBSTEPS, swing_report, swing_time, with_gains
from jaxswing.models._params import FREQUENCY_FACTORS
from jaxswing.problems import _calibration as cal
from jaxswing.profiles import _fit as fit

# ------------------------------------------------------------- the optimistix candidates


CALIBRATION_TOLERANCE = {"rtol": 1e-10, "atol": 1e-10}
CALIBRATION_STEPS = 64  # the four default frequencies converge in 26-46 steps


def _residuals_jacobian_ahead(log_gains, model, substeps):
    """The calibration residuals, whose linearisation holds the Jacobian as a 3-column matrix.

    `optimistix.LevenbergMarquardt` linearises the residuals once a step and then applies the
    linear map several times (damped system, predicted reduction). Left to `jax.linearize`,
    every application replays the tangent of the whole rollout (measured: 5× the run time of
    the hand-written loop). Here the three tangents are propagated once with the primal, at
    a point the derivative does not see; r + J·(z − z) has r's value and J as its derivative.
    """
    z = jax.lax.stop_gradient(log_gains)
    jac, r = jax.jacfwd(
        lambda z: (cal._calibration_residuals(z, model, substeps),) * 2, has_aux=True
    )(z)
    return r + jax.lax.stop_gradient(jac) @ (log_gains - z)


def optimistix_calibration_lm(model, substeps, max_steps):
    """The candidate for `_calibration._levenberg_marquardt`. **Returns:** `(log_gains, cost,
    gradient_max)`, the last two from the solver's residual and Jacobian at its solution."""
    w = model.controller.reference_tracking
    start = w * jnp.log(jnp.asarray(cal.GAIN_START["tracking"])) + (1.0 - w) * jnp.log(
        jnp.asarray(cal.GAIN_START["setpoint"])
    )
    solution = optx.least_squares(
        lambda z, _: _residuals_jacobian_ahead(z, model, substeps),
        optx.LevenbergMarquardt(**CALIBRATION_TOLERANCE),
        start,
        max_steps=max_steps,
        throw=False,
    )
    info = solution.state.f_info
    r, jac = info.residual, info.jac.as_matrix()
    return solution.value, 0.5 * jnp.sum(r**2), jnp.max(jnp.abs(jac.T @ r))


def optimistix_fit_lm(residual, z0, iterations, rtol=1e-10, atol=1e-10):
    """The candidate that did not replace `jaxswing.profiles._fit._levenberg_marquardt`:
    `optimistix.LevenbergMarquardt` on the same residuals, from the same start, with the same
    budget. **Returns:** `(z, cost)`, like the hand-written loop."""
    solution = optx.least_squares(
        lambda z, _: residual(z),
        optx.LevenbergMarquardt(rtol=rtol, atol=atol),
        z0,
        max_steps=iterations,
        throw=False,
    )
    r = solution.state.f_info.residual
    return solution.value, 0.5 * jnp.dot(r, r)


# ------------------------------------------------------------------------------ programs


def calibrator(solve, substeps, iterations):
    """`_calibration._batch_calibrator`'s program with `solve` as the least-squares step."""

    def one(model):
        z, cost, grad = solve(model, substeps, iterations)
        calibrated = with_gains(model, *jnp.exp(z))
        return calibrated, cost, grad, swing_report(calibrated, substeps=substeps)

    return jax.jit(jax.vmap(one))


def calibration_batch():
    import dataclasses

    from jaxswing.models import muscle_leg

    model = muscle_leg()
    k = jnp.asarray(FREQUENCY_FACTORS, float)
    batch = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x, float), k.shape), model)
    return dataclasses.replace(
        batch,
        controller=dataclasses.replace(batch.controller, swing_time_s=swing_time(k, batch.leg)),
    )


def fit_batch():
    """(angle, torque, weights, positive work) of the 8 minimum-RMS pendulum optima."""
    from jaxswing.problems import pendulum_problem, solve_pendulum, trajectory_of

    cases = [(pw, k) for pw in (False, True) for k in FREQUENCY_FACTORS]
    problems = [pendulum_problem("rms", pw, k) for pw, k in cases]
    results = solve_pendulum(problems)
    data = [
        fit.trajectory_fit_data(trajectory_of(jnp.asarray(r["torque_nm"]), p))
        for r, p in zip(results, problems)
    ]
    angle, torque, weights = (jnp.asarray(np.stack(x)) for x in zip(*data))
    return angle, torque, weights, jnp.asarray([float(pw) for pw, _ in cases])


def timed(jitted, arg, repeats, patch=None):
    """(compile s, [run s …], output) of `jitted(arg)`; `patch` stands in for
    `_fit._levenberg_marquardt` while tracing."""
    ctx = mock.patch.object(fit, "_levenberg_marquardt", patch) if patch else _nothing()
    t0 = time.perf_counter()
    with ctx:
        compiled = jitted.lower(arg).compile()
    compile_s = time.perf_counter() - t0
    out = jax.block_until_ready(compiled(arg))  # warm-up
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(arg))
        runs.append(time.perf_counter() - t0)
    return compile_s, runs, out


class _nothing:
    def __enter__(self):
        return None

    def __exit__(self, *exc):
        return False


def _line(label, compile_s, runs):
    med = statistics.median(runs)
    print(
        f"  {label:<14} compile {compile_s:7.2f} s   run median {1e3 * med:8.1f} ms "
        f"(min {1e3 * min(runs):.1f}, max {1e3 * max(runs):.1f}, n={len(runs)})"
    )
    return med


def _rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.abs(a - b) / np.maximum(np.abs(b), 1e-300)


def bench_calibration(repeats):
    print(f"calibration: 4 frequencies, tracking form, {DEFAULT_SUBSTEPS} RK4 steps per knot")
    batch = calibration_batch()
    # calibrate's budget (25 iterations), optimistix on the same budget, and optimistix with
    # enough steps for every frequency to converge.
    variants = [
        ("hand-written 25", cal._levenberg_marquardt, 25),
        ("optimistix 25", optimistix_calibration_lm, 25),
        (f"optimistix {CALIBRATION_STEPS}", optimistix_calibration_lm, CALIBRATION_STEPS),
    ]
    results = {}
    for label, solve, steps in variants:
        c, runs, out = timed(calibrator(solve, DEFAULT_SUBSTEPS, steps), batch, repeats)
        results[label] = (c, _line(label, c, runs), out)
    base_c, base_run, (bm, _, _, _) = results[variants[0][0]]
    for label, (c, run, (m, cost, grad, _)) in results.items():
        gains = np.stack([np.asarray(getattr(m.controller, n)) for n in ("kp", "ki", "kd")])
        ref = np.stack([np.asarray(getattr(bm.controller, n)) for n in ("kp", "ki", "kd")])
        print(f" {label}: compile/hand {c / base_c:.2f}, run/hand {run / base_run:.2f}")
        print(f"   gains (kp, ki, kd) per frequency:\n{np.array2string(gains.T, precision=10)}")
        print(
            f"   max rel diff of gains from hand-written, per frequency: {_rel(gains, ref).max(0)}"
        )
        print(f"   cost {np.array2string(np.asarray(cost), precision=16)}")
        print(f"   gradient max {np.asarray(grad)}")


def bench_fit(repeats):
    print("fit: 3 families × 8 minimum-RMS pendulum optima (4 frequencies × 2 work modes)")
    data = fit_batch()
    options = fit.FitOptions()
    totals = {"hand-written": [0.0, 0.0], "optimistix": [0.0, 0.0]}
    for family in ("rms", "pkk", "dismm"):
        print(f" family {family}")
        outs = {}
        for label, solve in (
            ("hand-written", fit._levenberg_marquardt),
            ("optimistix", optimistix_fit_lm),
        ):
            call = fit._batch_fitter.__wrapped__(family, options)
            c, runs, out = timed(call, data, repeats, patch=solve)
            totals[label][0] += c
            totals[label][1] += _line(label, c, runs)
            outs[label] = out
        h, o = outs["hand-written"], outs["optimistix"]
        print(
            f"  best rmse: hand {np.asarray(h['rmse_nm'])}\n"
            f"             optx {np.asarray(o['rmse_nm'])}\n"
            f"  rmse rel diff max {_rel(o['rmse_nm'], h['rmse_nm']).max():.1e}, "
            f"params abs diff max {np.abs(np.asarray(o['params'] - h['params'])).max():.1e}"
        )
    (hc, hr), (oc, or_) = totals["hand-written"], totals["optimistix"]
    print(f" all families: compile hand {hc:.2f} s, optx {oc:.2f} s (ratio {oc / hc:.2f}); ")
    print(
        f"  run (sum of medians) hand {1e3 * hr:.1f} ms, optx {1e3 * or_:.1f} ms (ratio {or_ / hr:.2f})"
    )


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--only", default="calibration,fit")
    args = p.parse_args(argv)
    print(f"jax {jax.__version__}, devices {jax.devices()}, float64")
    only = args.only.split(",")
    if "calibration" in only:
        bench_calibration(args.repeats)
    if "fit" in only:
        bench_fit(args.repeats)


if __name__ == "__main__":
    main()
