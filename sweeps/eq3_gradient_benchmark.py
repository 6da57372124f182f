"""Eq. 3 gradient: JAX reverse mode against central finite differences over scipy's solve_ivp.

    python sweeps/eq3_gradient_benchmark.py [--repeats 3] [--no-grid]

Both differentiate the same model (the muscle leg's vector field, compiled once and called
from solve_ivp for the scipy side, as a MATLAB/scipy workflow would call its own model) at the
same 20 knot torques. solve_ivp integrates interval by interval with RK45 at rtol = atol =
1e-8 (one call per knot, so the zero-order hold is exact); finite differences take 2 × 20
extra solves. Also times the compile and the solve of the whole weight × frequency ×
work-mode grid of the muscle stage. Times are medians after a warm-up call.
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
import scipy.integrate

from jaxswing.models import bio_torque, initial_state
from jaxswing.problems import WEIGHTS, assisted_vector_field, calibrate, eq3_cost, solve_eq3

jax.config.update("jax_enable_x64", True)  # jaxswing's solvers run in float64


def median_time(fn, repeats):
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def scipy_cost(model, u, w, field, tau_b):
    """Eq. 3 by solve_ivp: ∫τ_b² dt rides along as an extra state."""
    T = float(model.controller.swing_time_s)
    n = u.shape[0]
    dt = T / n

    def rhs(t, y, uk):
        dx = np.asarray(field(t, y[:-1], uk))
        return np.concatenate([dx, [float(tau_b(y[:-1])) ** 2]])

    y = np.concatenate([np.asarray(initial_state(model)), [0.0]])
    for k in range(n):
        sol = scipy.integrate.solve_ivp(
            rhs, (k * dt, (k + 1) * dt), y, args=(u[k],), rtol=1e-8, atol=1e-8
        )
        y = sol.y[:, -1]
    return w * y[-1] + (1 - w) * float(u @ u) / dt


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-grid", action="store_true", help="skip the whole-grid timing")
    args = ap.parse_args()
    models, _ = calibrate([0.9])
    model = jax.tree_util.tree_map(lambda x: x[0], models)
    w = 0.995
    u = np.linspace(2.0, -1.0, 20)

    grad = jax.jit(jax.grad(lambda u: eq3_cost(model, w, u)))
    t0 = time.perf_counter()
    jax.block_until_ready(grad(jnp.asarray(u)))
    compile_s = time.perf_counter() - t0
    jax_s = median_time(lambda: jax.block_until_ready(grad(jnp.asarray(u))), args.repeats)

    field = jax.jit(lambda t, x, uk: assisted_vector_field(t, x, uk, model))
    tau_b = jax.jit(lambda x: bio_torque(x, model))

    def fd():
        g = np.zeros(20)
        for i in range(20):
            e = np.zeros(20)
            e[i] = 1e-4
            g[i] = (
                scipy_cost(model, u + e, w, field, tau_b)
                - scipy_cost(model, u - e, w, field, tau_b)
            ) / 2e-4
        return g

    fd_s = median_time(fd, 1)
    g_jax, g_fd = np.asarray(grad(jnp.asarray(u))), fd()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}")
    print(f"eq. 3 gradient, JAX reverse mode: {jax_s * 1e3:.1f} ms (compile {compile_s:.1f} s)")
    print(f"eq. 3 gradient, central FD over solve_ivp: {fd_s:.2f} s")
    print(
        f"ratio (FD / JAX): {fd_s / jax_s:.0f}x; max relative difference of the gradients: "
        f"{np.max(np.abs(g_jax - g_fd)) / np.max(np.abs(g_jax)):.1e}"
    )
    if args.no_grid:
        return
    freqs = (0.8, 0.9, 1.1, 1.2)
    models, _ = calibrate(list(freqs))
    cases = [(wi, pw, i) for wi in WEIGHTS for pw in (False, True) for i in range(len(freqs))]
    per = [jax.tree_util.tree_map(lambda x, i=i: x[i], models) for _, _, i in cases]
    t0 = time.perf_counter()
    out = solve_eq3(per, [c[0] for c in cases], [c[1] for c in cases])
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    solve_eq3(per, [c[0] for c in cases], [c[1] for c in cases])
    again = time.perf_counter() - t0
    print(
        f"whole grid ({len(cases)} problems): first call {first:.1f} s (compile included), "
        f"solve {again:.1f} s, {sum(r['converged'] for r in out)}/{len(out)} converged"
    )


if __name__ == "__main__":
    main()
