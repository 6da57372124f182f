import importlib.metadata
import os
import subprocess
import sys

import pytest

from jaxswing.runtime import _xla_flags as xla_flags

SMALL_LOOPS = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=131072"
ALL = ["--xla_cpu_use_fusion_emitters=false", "--xla_backend_optimization_level=1", SMALL_LOOPS]


def test_adds_every_flag_on_a_cpu_only_jax():
    env = {"JAX_PLATFORMS": "cpu", "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    assert xla_flags.prefer_fast_compile(env) == ALL
    assert env["XLA_FLAGS"].split() == ["--xla_force_host_platform_device_count=2", *ALL]
    assert xla_flags.prefer_fast_compile(env) == []  # a second call adds nothing
    assert env["XLA_FLAGS"].split() == ["--xla_force_host_platform_device_count=2", *ALL]


def test_a_flag_the_user_sets_is_kept():
    env = {"JAX_PLATFORMS": "cpu", "XLA_FLAGS": "--xla_cpu_use_fusion_emitters=true"}
    assert xla_flags.prefer_fast_compile(env) == ["--xla_backend_optimization_level=1", SMALL_LOOPS]
    assert env["XLA_FLAGS"].split() == [
        "--xla_cpu_use_fusion_emitters=true",
        "--xla_backend_optimization_level=1",
        SMALL_LOOPS,
    ]


def test_the_users_own_backend_options_are_kept_whole():
    # The extra options are one flag: adding ours beside the user's would replace theirs.
    theirs = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=0"
    env = {"JAX_PLATFORMS": "cpu", "XLA_FLAGS": theirs}
    assert SMALL_LOOPS not in xla_flags.prefer_fast_compile(env)
    assert env["XLA_FLAGS"].split()[0] == theirs
    assert sum("--xla_backend_extra_options" in f for f in env["XLA_FLAGS"].split()) == 1


def test_an_accelerator_keeps_its_optimisation_level():
    for platforms in ("cuda", "cuda,cpu", "tpu"):
        env = {"JAX_PLATFORMS": platforms}
        assert xla_flags.prefer_fast_compile(env) == ["--xla_cpu_use_fusion_emitters=false"]


def test_an_installed_accelerator_plugin_counts_as_an_accelerator(monkeypatch):
    monkeypatch.setattr(importlib.metadata, "entry_points", lambda group: ["jax_cuda12_plugin"])
    assert not xla_flags._cpu_only({})
    assert xla_flags._cpu_only({"JAX_PLATFORMS": "cpu"})


def test_an_unchecked_jaxlib_gets_no_flags(monkeypatch):
    # XLA aborts on a flag it does not know, so an unchecked release must get none.
    for version in ("0.5.3", "0.11.0", "1.0", "dev"):
        monkeypatch.setattr(importlib.metadata, "version", lambda _, v=version: v)
        env = {"JAX_PLATFORMS": "cpu"}
        assert xla_flags.prefer_fast_compile(env) == []
        assert "XLA_FLAGS" not in env


def _run_without_xla_flags(code, *args):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"
    return subprocess.run(
        [sys.executable, "-c", code, *args], env=env, capture_output=True, text=True, timeout=120
    )


@pytest.mark.slow
def test_importing_jaxswing_changes_no_process_state():
    # A library import must leave the user's JAX alone: no XLA flags, no float64.
    code = (
        "import os, jax, jaxswing, jaxswing.pipeline, hardware_analysis.emg;"
        "print(os.environ.get('XLA_FLAGS', '<unset>'));"
        "print(jax.config.jax_enable_x64)"
    )
    out = _run_without_xla_flags(code)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["<unset>", "False"]


@pytest.mark.slow
def test_enable_fast_compile_sets_them_and_xla_accepts_them():
    # An unknown flag would abort this process at its first computation.
    code = (
        "import os, jaxswing, jax.numpy as jnp;"
        "print(jaxswing.enable_fast_compile() == os.environ['XLA_FLAGS'].split());"
        "print(float(jnp.sin(jnp.asarray(1.0)) + 1));"
        "print(os.environ['XLA_FLAGS'])"
    )
    out = _run_without_xla_flags(code)
    assert out.returncode == 0, out.stderr
    returned, value, flags = out.stdout.splitlines()
    assert returned == "True"
    assert abs(float(value) - 1.8414709848) < 1e-6
    assert flags.split() == ALL


@pytest.mark.slow
def test_the_loop_threshold_compiles_a_mid_sized_loop_whole():
    # A loop whose body touches about 10 kB: dispatched kernel by kernel at XLA's default
    # threshold (1 kB), compiled into one function (a "small call") under the flags.
    code = (
        "import sys, jaxswing;"
        "sys.argv[1:] and jaxswing.enable_fast_compile();"
        "import jax, jax.numpy as jnp;"
        "body = lambda i, x: x * 1.0001 + jnp.sin(x);"
        "f = jax.jit(lambda x: jax.lax.fori_loop(0, 20, body, x));"
        "print('xla_cpu_small_call' in f.lower(jnp.ones(600)).compile().as_text())"
    )
    default = _run_without_xla_flags(code)
    flagged = _run_without_xla_flags(code, "--flags")
    assert default.returncode == 0 and flagged.returncode == 0, default.stderr + flagged.stderr
    assert (default.stdout.strip(), flagged.stdout.strip()) == ("False", "True")


@pytest.mark.slow
def test_once_jax_has_run_the_environment_is_left_alone():
    # The process would not use them, and its compile processes must compile as it does.
    code = (
        "import os, jax.numpy as jnp; jnp.ones(2).block_until_ready();"
        "import jaxswing; jaxswing.enable_fast_compile();"
        "print(os.environ.get('XLA_FLAGS', '<unset>'))"
    )
    out = _run_without_xla_flags(code)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "<unset>"


@pytest.mark.slow
def test_solvers_refuse_float32_with_one_clear_error():
    code = (
        "import jaxswing\n"
        "try:\n"
        "    jaxswing.solve_pendulum([jaxswing.pendulum_problem('rms', False, 1.0)])\n"
        "except jaxswing.Float64Required as e:\n"
        "    print('refused:', e)\n"
    )
    out = _run_without_xla_flags(code)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("refused: solve_pendulum needs float64")
