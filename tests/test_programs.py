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


@pytest.fixture
def jax_options(monkeypatch):
    """JAX's options as `enable_compilation_cache` sets them, recorded instead of set (the
    process's own compilation cache is set up once and stays as it is); the kept-programs
    folder restored after."""
    options = {}
    monkeypatch.setattr(jax.config, "update", lambda name, value: options.__setitem__(name, value))
    monkeypatch.setattr(programs, "_LOADED", {})
    kept = programs.folder()
    yield options
    programs.enable(kept)


def test_enable_compilation_cache_keeps_both_in_one_folder(tmp_path, monkeypatch, jax_options):
    """The folder from the argument, else the environment, else ~/.cache/jaxswing/xla: JAX's
    compilation cache there, the traced programs in its exported/; an empty variable is off."""
    monkeypatch.setenv("JAXSWING_CACHE_DIR", str(tmp_path / "env"))
    assert runtime.enable_compilation_cache(tmp_path / "arg") == tmp_path / "arg"
    assert jax_options == {
        "jax_compilation_cache_dir": str(tmp_path / "arg"),
        "jax_persistent_cache_min_compile_time_secs": 0.1,
    }
    assert programs.folder() == tmp_path / "arg" / "exported"

    assert runtime.enable_compilation_cache() == tmp_path / "env"
    assert jax_options["jax_compilation_cache_dir"] == str(tmp_path / "env")
    assert programs.folder() == tmp_path / "env" / "exported"

    monkeypatch.delenv("JAXSWING_CACHE_DIR")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    home = tmp_path / "home" / ".cache" / "jaxswing" / "xla"
    assert runtime.enable_compilation_cache() == home
    assert programs.folder() == home / "exported"

    monkeypatch.setenv("JAXSWING_CACHE_DIR", "")
    jax_options.clear()
    programs.enable(None)
    assert runtime.enable_compilation_cache() is None
    assert jax_options == {}  # JAX's options left as they were
    assert programs.folder() is None


def test_enable_compilation_cache_is_the_public_one():
    import jaxswing

    assert jaxswing.enable_compilation_cache is runtime.enable_compilation_cache
    assert "enable_compilation_cache" in jaxswing.__all__
