"""Programs kept traced between runs: the same results, read back without tracing, keyed
by everything that makes the program."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxswing import runtime
from jaxswing.models._params import LegParams
from jaxswing.runtime import _programs as programs

TRACES = []


def _swing_measure(leg: LegParams):
    TRACES.append(1)  # runs only while JAX traces
    return {"period_s": 2 * jnp.pi * jnp.sqrt(leg.length_m / leg.g_m_s2), "mass": leg.mass_kg}


def _fresh():
    """The function as a new run has it: a new jitted object, traced on its first call."""
    return jax.jit(jax.vmap(lambda leg: _swing_measure(leg)))


FN = _fresh()


def _block(n=3, mass=7.0):
    return LegParams(
        mass_kg=np.full(n, mass),
        length_m=np.linspace(0.8, 1.0, n),
        g_m_s2=np.full(n, 9.81),
        gyration_ratio=np.ones(n),  # every leaf batched: the block is vmapped over all of them
    )


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setattr(programs, "_LOADED", {})
    programs.enable(tmp_path)
    yield tmp_path
    programs.enable(None)


def _equal(a, b):
    return jax.tree.all(jax.tree.map(lambda x, y: np.array_equal(x, y), a, b))


def test_a_program_is_read_back_without_tracing(folder):
    block = _block()
    expected = jax.device_get(FN(block))
    TRACES.clear()
    first = programs.stored(_fresh(), "swing_measure", block)
    assert len(TRACES) == 1 and len(list(folder.glob("*.exported"))) == 1
    assert _equal(jax.device_get(first(block)), expected)
    programs._LOADED.clear()  # as in a new run
    second = programs.stored(_fresh(), "swing_measure", _block(mass=9.0))  # values do not matter
    assert len(TRACES) == 1  # read back, not traced
    assert _equal(jax.device_get(second(block)), expected)
    # In one run, the same function object serves every call.
    assert programs.stored(_fresh(), "swing_measure", block) is second


def test_the_key_holds_name_signature_and_source(folder, monkeypatch):
    programs.stored(FN, "swing_measure", _block())
    programs.stored(FN, "swing_measure", _block(n=4))  # another shape
    programs.stored(FN, "swing_measure_v2", _block())  # another name
    monkeypatch.setattr(programs, "_source_digest", lambda: "edited")
    programs.stored(FN, "swing_measure", _block())  # the package's source changed
    assert len(list(folder.glob("*.exported"))) == 4


def test_an_unreadable_file_is_traced_again(folder):
    block = _block()
    programs.stored(FN, "swing_measure", block)
    (path,) = folder.glob("*.exported")
    path.write_bytes(b"not a program")
    programs._LOADED.clear()
    TRACES.clear()
    run = programs.stored(_fresh(), "swing_measure", block)
    assert len(TRACES) == 1
    assert _equal(jax.device_get(run(block)), jax.device_get(FN(block)))
    programs._LOADED.clear()
    programs.stored(_fresh(), "swing_measure", block)  # the rewritten file reads back
    assert len(TRACES) == 1


def test_nothing_is_kept_without_a_folder(tmp_path):
    programs.enable(None)
    assert programs.stored(FN, "swing_measure", _block()) is FN


def test_run_blocks_runs_the_stored_program(folder):
    tree = _block(n=5)
    program = runtime.BlockProgram(FN, rows_per_device=2, padding_mask=False, name="swing")
    kept = runtime.run_blocks(program, tree)
    assert len(list(folder.glob("*.exported"))) == 1
    assert _equal(kept, jax.device_get(FN(tree)))
