"""XLA settings for the CPU: shorter compiles, and small loops run as compiled code.

A sweep's first run waits mostly on XLA compiling its solver programs. On the CPU, two
settings cut that by a third with no measurable change in run time (docs/performance.md, "XLA flags"):

- `--xla_cpu_use_fusion_emitters=false`: each fused kernel is emitted straight as LLVM IR
  instead of through XLA's MLIR fusion emitters, which cost most for many small kernels;
- `--xla_backend_optimization_level=1`: LLVM's lighter optimisation pipeline; the kernels are
  small scalar loops that level 3's passes barely improve.

A third shortens the solves themselves, with compile times within their run-to-run spread:

- `xla_cpu_small_while_loop_byte_threshold=131072` (in `--xla_backend_extra_options`): XLA's
  CPU runtime dispatches every kernel of a loop's body one at a time, except in loops whose
  body touches fewer bytes than this (1024 by default), which it compiles into one function.
  The solvers' inner loops (the interval and step chains of the derivatives, the KKT
  elimination) touch a few tens of kB; at 128 KiB all of them are compiled whole, and a
  pendulum solve launches about a fifth as many kernels.

[`prefer_fast_compile`][] adds them to `XLA_FLAGS` before JAX first runs anything (through
`jaxswing.enable_fast_compile()`, which an entry point calls). A flag the user already sets in
`XLA_FLAGS` is theirs and stays as it is.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import os
import pkgutil
from collections.abc import MutableMapping

# XLA aborts the process on a flag it does not know: only jaxlib releases checked to take
# them get them (0.6.0 is the first with the fusion-emitter flag).
JAXLIB_RANGE = ((0, 6), (0, 11))
CPU_FLAGS = {"--xla_cpu_use_fusion_emitters": "false"}
# These apply to every backend, so only where JAX can run on nothing but the CPU. (XLA
# ignores an `xla_` key of the extra options that it does not know; other keys go to LLVM.)
CPU_ONLY_FLAGS = {
    "--xla_backend_optimization_level": "1",
    "--xla_backend_extra_options": "xla_cpu_small_while_loop_byte_threshold=131072",
}


def prefer_fast_compile(environ: MutableMapping[str, str] | None = None) -> list[str]:
    """Add the flags above to `environ["XLA_FLAGS"]` (default `os.environ`), except
    those it already names, on a jaxlib known to accept them. XLA reads `XLA_FLAGS` once, when
    JAX first runs something, so once JAX has run, `os.environ` is left as it is.

    **Returns:** the flags added.
    """
    if environ is None:
        if _jax_has_run():
            # Too late for this process; the compile processes it starts (`precompile`) must
            # still compile as it does, or their cached programs would not be its own.
            return []
        environ = os.environ
    if not _jaxlib_in_range():
        return []
    flags = dict(CPU_FLAGS)
    if _cpu_only(environ):
        flags.update(CPU_ONLY_FLAGS)
    current = environ.get("XLA_FLAGS", "").split()
    named = {f.split("=", 1)[0] for f in current}
    added = [f"{k}={v}" for k, v in flags.items() if k not in named]
    if added:
        environ["XLA_FLAGS"] = " ".join(current + added)
    return added


def _jax_has_run() -> bool:
    try:
        from jax._src import xla_bridge
    except ImportError:
        return False
    is_initialised = getattr(xla_bridge, "backends_are_initialized", None)
    return bool(is_initialised and is_initialised())


def _jaxlib_in_range() -> bool:
    try:
        version = importlib.metadata.version("jaxlib")
        release = tuple(int(part) for part in version.split(".")[:2])
    except (importlib.metadata.PackageNotFoundError, ValueError):
        return False
    low, high = JAXLIB_RANGE
    return low <= release < high


def _cpu_only(environ) -> bool:
    """Whether JAX will find no accelerator: `JAX_PLATFORMS` names only the CPU, or none of
    the places JAX discovers plugins from (entry points, `jax_plugins.*` modules, libtpu)
    holds one."""
    platforms = environ.get("JAX_PLATFORMS", "").replace(" ", "")
    if platforms:
        return platforms == "cpu"
    if importlib.metadata.entry_points(group="jax_plugins"):
        return False
    if importlib.util.find_spec("libtpu") is not None:
        return False
    try:
        import jax_plugins
    except ImportError:
        return True
    return not any(pkgutil.iter_modules(jax_plugins.__path__))
