"""Compile a batch solver's program ahead of its first call, in another process.

A sweep starts its later stages' big solver programs here ([`start`][]), and they compile on
a spare core while its earlier stages run; `sharding.map_in_chunks` then runs them.

    from . import _precompile as precompile
    precompile.start(target, *args)   # target(*args) -> (fn, example, chunk_size, name)
"""

from __future__ import annotations

import atexit
import logging
import threading
from collections.abc import Callable

import jax

from . import _programs as programs
from . import _sharding as sharding


def start(target: Callable, *args, padding_mask: bool = False):
    """Start compiling `sharding.map_in_chunks(fn, ·, chunk_size, name=name,
    padding_mask=padding_mask)`'s program.

    `target(*args)` returns `(fn, example, chunk_size, name)`: `map_in_chunks`'s arguments,
    with `example` for the batch (values do not matter; its blocks have the real ones'
    shapes); `name` may be None. A later `map_in_chunks` with blocks of that signature waits
    for the program, then reads it back (`programs.stored`) and loads it from the
    compilation cache; if compiling failed, it compiles again itself (and reports the error
    there). A program an earlier run kept needs nothing here.

    Why a process: XLA compiles one program at a time per process, so a big program
    compiling in a background thread makes every small program the main thread needs
    meanwhile wait (seconds each, a core idle). The other process
    (`jaxswing.runtime._precompile_worker`) runs `target(*args)` itself, so `target` must be a
    module-level function and `args` picklable; it has this process's XLA flags, JAX
    settings and devices, so it writes the files this process reads. Without a compilation
    cache and a `programs` folder, without a name, or with several JAX processes, the
    program compiles in a background thread instead.

    **Returns:** a `concurrent.futures.Future` (done when the program is ready), or None.
    """
    fn, example, chunk_size, name = target(*args)
    mesh = sharding.batch_mesh()
    block = sharding.chunk_blocks(example, chunk_size, mesh, padding_mask)[0][0]
    key = (fn, mesh, _signature(block))
    if key in _STARTED or (name is not None and programs.is_stored(name, block)):
        return _STARTED.get(key)
    importable = target.__module__ != "__main__" and "<" not in target.__qualname__
    if (
        importable
        and name is not None
        and jax.config.jax_compilation_cache_dir
        and programs.folder() is not None
        and jax.process_count() == 1
    ):
        job = {
            "target": f"{target.__module__}:{target.__qualname__}",
            "args": args,
            "padding_mask": padding_mask,
            "config": {k: getattr(jax.config, k) for k in _CONFIG_SHARED},
            "programs": str(programs.folder()),
            "device_count": jax.device_count(),
        }
        _STARTED[key] = _in_process(_run_compile_process, job, _import_root(target))
    else:
        _STARTED[key] = _in_process(
            lambda: sharding.program(fn, mesh, name, block).lower(block).compile()
        )
    return _STARTED[key]


_STARTED: dict = {}

# Settings the compiling process takes from this one: the same program, cached in the same place.
_CONFIG_SHARED = (
    "jax_enable_x64",
    "jax_compilation_cache_dir",
    "jax_persistent_cache_min_compile_time_secs",
    "jax_persistent_cache_min_entry_size_bytes",
)


def _signature(block):
    # Blocks are host arrays or laid out from them (`sharding.chunk_blocks`), never weakly
    # typed: structure, shapes and dtypes determine the program.
    leaves, tree = jax.tree.flatten(block)
    return tree, tuple((x.shape, str(x.dtype)) for x in leaves)


def compiled(fn, mesh, block):
    """The program [`start`][] compiled in this process for `fn` on blocks like `block`;
    None if there is none, if it failed, or once another process has compiled it (the
    caller then reads it back)."""
    future = _STARTED.get((fn, mesh, _signature(block)))
    if future is None:
        return None
    try:
        return future.result()
    except Exception as e:  # noqa: BLE001 (the call compiles again, and raises a real error)
        logging.getLogger(__name__).warning("%s; compiling it here instead", e)
        return None


def _in_process(work, *args):
    """`work(*args)` in a daemon thread (an interrupted run exits at once), as a Future."""
    import concurrent.futures

    future = concurrent.futures.Future()

    def run():
        if future.set_running_or_notify_cancel():
            try:
                future.set_result(work(*args))
            except BaseException as e:  # noqa: BLE001 (handed to whoever waits on it)
                future.set_exception(e)

    threading.Thread(target=run, name="precompile", daemon=True).start()
    return future


_RUNNING: set = set()


@atexit.register
def _kill_compile_processes():
    for proc in list(_RUNNING):
        proc.kill()


def _run_compile_process(job, root):
    import os
    import pickle
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory(prefix="jaxswing-precompile-") as tmp:
        job_path = os.path.join(tmp, "job.pkl")
        with open(job_path, "wb") as f:
            pickle.dump(job, f)
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        env["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"  # an accelerator's memory stays ours
        proc = subprocess.Popen(
            [sys.executable, "-m", "jaxswing.runtime._precompile_worker", job_path],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            env=env,
        )
        _RUNNING.add(proc)
        try:
            _, err = proc.communicate()
        finally:
            _RUNNING.discard(proc)
    if proc.returncode != 0:
        lines = err.decode(errors="replace").strip().splitlines() or ["(no output)"]
        raise RuntimeError(f"precompile {job['target']}: exit {proc.returncode}: {lines[-1]}")


def _import_root(target):
    """The sys.path entry from which `target`'s module was imported."""
    import os
    import sys

    path = os.path.abspath(sys.modules[target.__module__].__file__)
    depth = target.__module__.count(".") + (os.path.basename(path) == "__init__.py")
    for _ in range(depth + 1):
        path = os.path.dirname(path)
    return path
