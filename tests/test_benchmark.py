"""The solver benchmark (sweeps/solver_benchmark.py): its quick run, and its CasADi muscle model."""

import json
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

# The benchmark's quick run, in a subprocess, and its CasADi model (a compile each).
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "sweeps" / "solver_benchmark.py"
KEYS = {
    "batch",
    "jaxswing_s_per_problem",
    "casadi_s_per_problem",
    "scipy_s_per_problem",
    "jaxswing_compile_s",
    "ratio_vs_casadi",
    "ratio_vs_scipy",
    "max_rel_cost_diff",
}


def test_quick_run_prints_the_json_and_the_costs_agree():
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--quick", "--json"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout)
    assert KEYS <= set(out["pendulum"]) and KEYS <= set(out["muscle"])
    assert {"jax", "jaxlib", "date"} <= set(out["machine"])
    p = out["pendulum"]
    assert p["batch"] == 4 and [r["batch"] for r in out["pendulum_batches"]] == [4]
    assert p["jaxswing_converged"] == p["casadi_converged"] == 4
    assert p["max_rel_cost_diff"] < 1e-6
    assert p["scipy_converged"] == p["scipy_problems"] == 2
    assert p["scipy_max_rel_cost_diff"] < 1e-6
    for k in (
        "jaxswing_s_per_problem",
        "casadi_s_per_problem",
        "scipy_s_per_problem",
        "ratio_vs_casadi",
        "ratio_vs_scipy",
    ):
        assert p[k] > 0
    assert out["muscle"]["skipped"] == "--quick"
    assert set(out["pendulum_solver_compile"]) == {"no_rows", "all_rows"}
    for compile_s in out["pendulum_solver_compile"].values():
        assert set(compile_s) == {"trace_s", "lower_s", "xla_s", "total_s", "samples_total_s"}
        assert compile_s["samples_total_s"] == [compile_s["total_s"]]  # one sample when quick
        parts = compile_s["trace_s"] + compile_s["lower_s"] + compile_s["xla_s"]
        assert min(compile_s["trace_s"], compile_s["lower_s"], compile_s["xla_s"]) > 0
        assert abs(compile_s["total_s"] - parts) < 1e-6


def test_compile_samples_report_the_median_process(monkeypatch):
    """Of several fresh processes, the one with the median total is reported, with every
    total in order; a failed process is an error naming it."""
    sys.path.insert(0, str(SCRIPT.parent))
    import solver_benchmark as sb

    totals = iter([5.0, 3.0, 4.0, 9.0])

    def run(cmd, **kwargs):
        assert cmd[1:4] == [sb.__file__, "--solver-compile", "all_rows"]
        t = next(totals)
        stdout = json.dumps({"trace_s": t / 4, "lower_s": t / 4, "xla_s": t / 2, "total_s": t})
        return subprocess.CompletedProcess(cmd, 0, stdout=stdout, stderr="")

    monkeypatch.setattr(sb.subprocess, "run", run)
    out = sb.fresh_process_solver_compile("all_rows", 2, samples=3)
    assert out == {
        "trace_s": 1.0,
        "lower_s": 1.0,
        "xla_s": 2.0,
        "total_s": 4.0,
        "samples_total_s": [5.0, 3.0, 4.0],
    }
    monkeypatch.setattr(
        sb.subprocess, "run", lambda cmd, **kw: subprocess.CompletedProcess(cmd, 1, "", "boom")
    )
    with pytest.raises(RuntimeError, match="solver-compile process failed: boom"):
        sb.fresh_process_solver_compile("no_rows", 2, samples=2)


def test_casadi_muscle_model_is_jaxswings():
    """The CasADi vector field and τ_b, translated from the jaxprs, equal the JAX functions."""
    sys.path.insert(0, str(SCRIPT.parent))
    import casadi as ca
    import solver_benchmark as sb

    from jaxswing.models._leg import bio_torque, initial_state, muscle_leg
    from jaxswing.problems._eq3 import assisted_vector_field

    model = muscle_leg(0.9)
    leaves, treedef = jax.tree.flatten(model)
    x0 = np.asarray(initial_state(model))
    t, x, u, p = ca.SX.sym("t"), ca.SX.sym("x", 7), ca.SX.sym("u"), ca.SX.sym("p", len(leaves))
    ps = [p[i] for i in range(len(leaves))]
    field_jax = jax.jit(lambda t, x, u, *l: assisted_vector_field(t, x, u, treedef.unflatten(l)))
    tau_jax = jax.jit(lambda x, *l: bio_torque(x, treedef.unflatten(l)))
    field = sb.casadi_function("f", field_jax, [0.1, x0, 1.0, *leaves], [t, x, u, *ps])
    tau = sb.casadi_function("tau", tau_jax, [x0, *leaves], [x, *ps])
    values = np.array([float(v) for v in leaves])
    rng = np.random.default_rng(0)
    scale = np.array([0.4, 3.0, 0.2, 0.2, 0.005, 0.005, 0.05])
    for _ in range(20):
        xs = x0 + rng.normal(size=7) * scale
        ts, us = rng.uniform(0.0, 0.6), rng.normal() * 5.0
        a = np.asarray(field(ts, xs, us, *values)).ravel()
        b = np.asarray(field_jax(ts, xs, us, *leaves))
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.max(np.abs(b)))
        np.testing.assert_allclose(float(tau(xs, *values)), float(tau_jax(xs, *leaves)), rtol=1e-12)


def test_muscle_problems_are_built_from_calibrated_legs():
    """The muscle rows' problem set (skipped by --quick): calibrated legs, eq. 3's scale."""
    sys.path.insert(0, str(SCRIPT.parent))
    import solver_benchmark as sb

    from jaxswing.models._leg import DEFAULT_SUBSTEPS

    cases = [(1.2, False), (1.2, True)]
    problems = sb.eq3_problems(cases, DEFAULT_SUBSTEPS)
    assert np.asarray(problems.positive_work).tolist() == [0.0, 1.0]
    scale = np.asarray(problems.scale)
    assert scale.shape == (2,) and np.all(np.isfinite(scale)) and np.all(scale > 0)
