"""Sharding a batch over devices: identical results, padding undone."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxswing import runtime
from jaxswing.runtime import _blocks as blocks_module
from jaxswing.runtime import _sharding as sharding

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent(
    """
    import json
    import jax
    import numpy as np
    import jaxswing
    from jaxswing import runtime
    from jaxswing.runtime import _sharding as sharding
    from jaxswing.problems._pendulum_ocp import DiscreteConfig, batch_solver, pendulum_problem, stack_problems
    jax.config.update("jax_enable_x64", True)

    assert jax.device_count() == 2, jax.devices()
    # 5 problems: an odd batch, so that padding to the device count is exercised.
    cases = [("rms", False, 0.8), ("rms", True, 0.9), ("peak", True, 1.1), ("jerk", False, 1.2),
             ("rms", True, 1.3)]
    batch = stack_problems([pendulum_problem(c, pw, k) for c, pw, k in cases])
    program = batch_solver(DiscreteConfig(substeps=10))
    solver = program.fn
    plain = jax.device_get(solver((batch, np.ones(5, bool))))
    laid_out, n = sharding.shard_batch(batch)
    devices = sorted({d.id for d in laid_out.task.swing_time_s.sharding.device_set})
    rows = [s.data.shape[0] for s in laid_out.task.swing_time_s.addressable_shards]
    sharded = jax.device_get(sharding.shard_map_batch(solver, (batch, np.ones(5, bool))))
    out = {"devices": devices, "rows": rows, "n": n, "shape": list(np.shape(sharded.z))}
    for name in ("z", "objective", "eq_multipliers", "ineq_multipliers", "max_violation"):
        a, b = np.asarray(getattr(plain, name)), np.asarray(getattr(sharded, name))
        out[name] = float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(a))))
    out["iterations_equal"] = bool(np.array_equal(plain.iterations, sharded.iterations))
    out["converged_equal"] = bool(np.array_equal(plain.converged, sharded.converged))
    out["all_converged"] = bool(np.all(plain.converged))
    # Blocks of 2 rows per device (two calls of 4 rows, the second padded), as the library runs.
    chunked = jax.device_get(runtime.run_blocks(program, batch, rows_per_device=2))
    out["chunked_z"] = float(np.max(np.abs(np.asarray(plain.z) - np.asarray(chunked.z))))
    out["chunked_iterations_equal"] = bool(
        np.array_equal(plain.iterations, chunked.iterations)
    )
    # Each block deals its rows to the devices in turn; the join undoes it.
    blocks, positions = sharding.chunk_blocks(np.arange(5.0), 2, padding_mask=True)
    def per_device(x):
        return [s.data.tolist() for s in sorted(x.addressable_shards, key=lambda s: s.device.id)]
    out["dealt"] = [per_device(rows) for rows, _ in blocks]
    out["dealt_real"] = [per_device(real) for _, real in blocks]
    out["joined"] = sharding.join_blocks([rows for rows, _ in blocks], positions).tolist()
    # The same blocks through a program compiled in the background (runtime.precompile).
    from jaxswing.runtime import _blocks
    runtime.precompile(program, batch, rows_per_device=2).result()
    early = jax.device_get(runtime.run_blocks(program, batch, rows_per_device=2))
    out["precompiled_z"] = float(np.max(np.abs(np.asarray(chunked.z) - np.asarray(early.z))))
    # The program kept traced between runs (jaxswing.runtime._programs), then read back as a new run.
    import tempfile
    from jaxswing.runtime import _programs as programs
    _blocks._STARTED.clear()
    jax.config.update("jax_compilation_cache_dir", tempfile.mkdtemp())
    programs.enable(tempfile.mkdtemp())
    def kept():
        return runtime.run_blocks(program, batch, rows_per_device=2)

    stored = jax.device_get(kept())
    programs._LOADED.clear()
    again = jax.device_get(kept())
    for name, res in (("stored_z", stored), ("read_back_z", again)):
        out[name] = float(np.max(np.abs(np.asarray(chunked.z) - np.asarray(res.z))))
    print(json.dumps(out))
    """
)


@pytest.mark.slow
def test_sharded_pendulum_batch_equals_unsharded_on_two_cpu_devices():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["devices"] == [0, 1] and out["rows"] == [3, 3] and out["n"] == 5  # padded, split
    assert out["shape"] == [5, 21]  # padding removed
    assert out["all_converged"] and out["iterations_equal"] and out["converged_equal"]
    for name in ("z", "objective", "eq_multipliers", "ineq_multipliers", "max_violation"):
        assert out[name] <= 1e-12, (name, out[name])
    assert out["chunked_z"] <= 1e-12 and out["chunked_iterations_equal"]
    # Rows 0-3 in turn over the two devices, then row 4 and the padding (its repeats).
    assert out["dealt"] == [[[0, 2], [1, 3]], [[4, 4], [4, 4]]]
    assert out["dealt_real"] == [[[True, True], [True, True]], [[True, False], [False, False]]]
    assert out["joined"] == [0, 1, 2, 3, 4]
    assert out["precompiled_z"] == 0.0
    assert out["stored_z"] == 0.0 and out["read_back_z"] == 0.0


def test_one_device_is_the_plain_call():
    # On one device the function sees the batch as it is: one call, no padding, no layout.
    seen = []

    def fn(x):
        seen.append(x.shape)
        return jnp.sin(x) * 2.0

    x = jnp.linspace(0.0, 1.0, 7)
    one = sharding.batch_mesh(jax.devices()[:1])
    out = sharding.shard_map_batch(fn, x, mesh=one)
    assert seen == [(7,)]
    np.testing.assert_allclose(out, np.sin(np.linspace(0.0, 1.0, 7)) * 2.0, rtol=1e-15)


def test_pad_and_unpad():
    tree = {"a": jnp.arange(5.0), "b": jnp.arange(10.0).reshape(5, 2)}
    padded, n = sharding.pad_batch(tree, 4)
    assert n == 5 and padded["a"].shape == (8,) and padded["b"].shape == (8, 2)
    np.testing.assert_array_equal(padded["a"][5:], [4.0, 4.0, 4.0])  # the last row repeated
    back = sharding.unpad_batch(padded, n)
    np.testing.assert_array_equal(back["b"], tree["b"])
    same, m = sharding.pad_batch(tree, 5)
    assert m == 5 and same["a"].shape == (5,)


def test_cpu_devices_per_core_sets_the_host_device_flag(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_foo=1 --xla_force_host_platform_device_count=7")
    assert sharding.cpu_devices_per_core(3) == 3
    assert os.environ["XLA_FLAGS"].split() == [
        "--xla_cpu_foo=1",
        "--xla_force_host_platform_device_count=3",
    ]
    cores = len(os.sched_getaffinity(0))
    assert sharding.cpu_devices_per_core(0) == cores
    assert os.environ["XLA_FLAGS"].endswith(f"--xla_force_host_platform_device_count={cores}")


def test_run_blocks_calls_one_shape_and_equals_the_whole_call():
    shapes = []

    def fn(tree):
        shapes.append(tree["a"].shape)
        return {"y": jnp.sin(tree["a"]) + tree["b"].sum(axis=1), "empty": tree["b"][:, :0]}

    tree = {"a": jnp.arange(11.0), "b": jnp.arange(22.0).reshape(11, 2)}
    one = sharding.batch_mesh(jax.devices()[:1])
    program = runtime.BlockProgram(fn, rows_per_device=4, padding_mask=False, name="test.fn")
    out = runtime.run_blocks(program, tree, mesh=one)
    assert shapes == [(4,), (4,), (4,)]  # 11 rows: three blocks of 4, the last padded
    whole = fn(tree)
    np.testing.assert_array_equal(out["y"], whole["y"])
    assert out["empty"].shape == (11, 0)
    # A block size for this call alone: one block of 11, unpadded.
    shapes.clear()
    runtime.run_blocks(program, tree, rows_per_device=11, mesh=one)
    assert shapes == [(11,)]


TRACES = []


def _sin(x):
    TRACES.append(1)  # runs only while JAX traces
    return jnp.sin(x) * 2.0


@runtime.block_program(rows_per_device=2)
def sin_program(scale=2.0):
    return jax.jit(jax.vmap(lambda x: _sin(x) * scale / 2.0))


def test_a_block_program_is_named_after_its_factory_and_arguments():
    program = sin_program()
    assert program is sin_program(2.0)  # cached on its arguments, defaults filled in
    assert program.name == "test_sharding.sin_program(scale=2.0)"
    assert sin_program(3.0).name == "test_sharding.sin_program(scale=3.0)"
    assert program.rows_per_device == 2 and not program.padding_mask


def test_precompiled_program_is_the_one_run_blocks_runs(monkeypatch):
    monkeypatch.setattr(blocks_module, "_STARTED", {})
    program = sin_program()
    batch = jnp.arange(5.0)
    compiled = runtime.precompile(program, jnp.zeros(3)).result()  # values do not matter
    blocks, _ = sharding.chunk_blocks(batch, 2)
    mesh = sharding.batch_mesh()
    assert blocks_module._precompiled(program, mesh, blocks[0]) is compiled
    TRACES.clear()
    np.testing.assert_array_equal(runtime.run_blocks(program, batch), jnp.sin(batch) * 2.0)
    assert not TRACES  # the precompiled program ran: nothing was traced again
    # Blocks of another signature take the plain call.
    other, _ = sharding.chunk_blocks(jnp.arange(5), 2)
    assert blocks_module._precompiled(program, mesh, other[0]) is None


def test_a_program_an_earlier_run_kept_needs_no_precompile(tmp_path, monkeypatch):
    from jaxswing.runtime import _programs as programs

    monkeypatch.setattr(blocks_module, "_STARTED", {})
    monkeypatch.setattr(programs, "_LOADED", {})
    programs.enable(tmp_path)
    try:
        program = sin_program(5.0)
        batch = jnp.arange(5.0)
        first = runtime.run_blocks(program, batch)  # traced and kept
        monkeypatch.setattr(programs, "_LOADED", {})  # as in a new run
        assert runtime.precompile(program, batch) is None
        TRACES.clear()
        np.testing.assert_array_equal(runtime.run_blocks(program, batch), first)
        assert not TRACES  # read back, not traced
    finally:
        programs.enable(None)


def test_precompile_examples_have_the_signature_of_the_stages_blocks(monkeypatch):
    # Otherwise the background compile is wasted: the stage misses it and compiles again.
    from jaxswing.problems import _eq3 as assist
    from jaxswing.problems._calibration import calibrate
    from jaxswing.profiles import _reoptimise as reoptimise

    started = []
    monkeypatch.setattr(
        runtime, "precompile", lambda program, example, **kw: started.append((program, example))
    )
    assist.precompile()
    reoptimise.precompile()
    assert len(started) == 2
    calls = []

    class Called(Exception):
        pass

    real = runtime.run_blocks

    def record(program, tree, **kw):
        if not any(program is p for p, _ in started):  # the stages' other programs (the scale)
            return real(program, tree, **kw)
        block = sharding.chunk_blocks(tree, program.rows_per_device, padding_mask=True)[0][0]
        calls.append((program, blocks_module.signature(block)))
        raise Called

    batch, _ = calibrate([0.8, 1.2])
    monkeypatch.setattr(runtime, "run_blocks", record)
    models = [jax.tree.map(lambda x, i=i: x[i], batch) for i in range(2)]
    with pytest.raises(Called):
        assist.solve_eq3(models, [0.9, 0.99], [False, True])
    start = np.zeros(reoptimise.N_PAD)
    with pytest.raises(Called):
        reoptimise.reoptimise(
            models, ["rms", "dismm"], [start, start], [False, True], 0.995, [1, 2]
        )
    for (program, signature), (program_pre, example) in zip(calls, started, strict=True):
        assert program is program_pre
        block = sharding.chunk_blocks(example, program.rows_per_device, padding_mask=True)[0][0]
        assert signature == blocks_module.signature(block)


def test_blocks_of_weakly_typed_inputs_have_the_plain_signature():
    # A weakly typed input lowers to another program: blocks are host arrays, never weak.
    weak, plain = jnp.full(4, 0.5), jnp.full(4, 0.5, dtype=float)  # whole blocks: no padding
    assert weak.weak_type and not plain.weak_type
    (block_weak, *_), _ = sharding.chunk_blocks({"w": weak}, 2)
    (block_plain, *_), _ = sharding.chunk_blocks({"w": plain}, 2)
    assert not getattr(block_weak["w"], "weak_type", False)
    assert blocks_module.signature(block_weak) == blocks_module.signature(block_plain)
