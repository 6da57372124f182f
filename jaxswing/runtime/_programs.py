"""Solver programs kept between runs in their traced form (`jax.export`).

JAX's persistent compilation cache spares a second run XLA's compile, but not the Python
tracing and lowering that come before it: 2-8 s for each of the big solver programs, every
run. [`stored`][] returns the program of a jitted call on blocks of one signature, traced on
an earlier run and read back from disk, or traced now and written there. Either way the
same deserialised module runs, so the compilation cache holds it after the first run.

A program is found again by its name (its block program's: the factory and its arguments,
`jaxswing.runtime.block_program`), its inputs' structure, shapes, dtypes and shardings, the
versions of jax, jaxlib, diffrax, equinox and numpy, the backend and devices, and a digest of
every source file of jaxswing (all subpackages) and hardware_bridge: any edit to either traces
afresh, so a kept program is never stale. Nothing is kept until [`enable`][] names a folder;
[`enable_compilation_cache`][], for an entry point (a script, a notebook), turns on both
this and JAX's compilation cache in one folder. How to clear them is in docs/performance.md.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import pickle
import re
import threading
from collections.abc import Callable
from pathlib import Path

import jax

_FOLDER: Path | None = None
_LOADED: dict = {}
_LOCK = threading.Lock()


def enable(folder: str | os.PathLike | None) -> None:
    """Keep programs in `folder` (created if missing); None turns keeping off."""
    global _FOLDER
    _FOLDER = None if folder is None else Path(folder)


def stored(call: Callable, name: str, block) -> Callable:
    """A jitted function equal to `call` on inputs with `block`'s signature, from the folder
    if an earlier run traced it, else traced now (and written there). Without a folder, if
    exporting fails, or with several JAX processes (`jax.distributed`: each would write the
    same file), `call` itself.

    **Arguments:**
    - `call`: a jitted function of one pytree of arrays.
    - `name`: what determines `call`'s program besides its inputs (stable across runs).
    - `block`: an input (values do not matter).
    """
    if _FOLDER is None or jax.process_count() > 1:
        return call
    leaves, in_tree = jax.tree.flatten(block)
    specs = [_spec(x) for x in leaves]
    path = _path(name, in_tree, specs)
    with _LOCK:
        if path in _LOADED:
            return _LOADED[path]
    try:
        exported, out_tree = _read(path)
    except Exception:  # noqa: BLE001 (missing, or unreadable: trace afresh and replace it)
        try:
            exported, out_tree = _export(call, in_tree, specs)
        except Exception:  # noqa: BLE001 (a program that does not export runs as it is)
            return call
        _write(path, exported, out_tree)
    run = jax.jit(lambda tree: jax.tree.unflatten(out_tree, exported.call(*jax.tree.leaves(tree))))
    with _LOCK:
        return _LOADED.setdefault(path, run)


CACHE_ENV = "JAXSWING_CACHE_DIR"
DEFAULT_CACHE = Path("~/.cache/jaxswing/xla")


def enable_compilation_cache(folder: str | os.PathLike | None = None) -> Path | None:
    """Keep compiled XLA programs between runs (JAX's persistent compilation cache) and the
    block programs in traced form ([`enable`][], in the folder's `exported/`): a later
    process skips most of the JIT wait, tracing included. Set JAX's options: call it once, in
    an entry point, not from library code.

    **Arguments:**
    - `folder`: where; default `$JAXSWING_CACHE_DIR`, else `~/.cache/jaxswing/xla`. An empty
      `$JAXSWING_CACHE_DIR` turns both caches off. Removing the folder clears both.

    **Returns:** the folder, or None when off.
    """
    if folder is None:
        folder = os.environ.get(CACHE_ENV, str(DEFAULT_CACHE))
        if not folder:
            return None
    path = Path(folder).expanduser()
    jax.config.update("jax_compilation_cache_dir", str(path))
    # Also the programs of 0.1-1 s (fits, swings, reports: about 5 s a sweep). Caching every
    # program, tiny ones included, saved 7 s more of a cached smoke run but cost about as
    # much in writes on the first run.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.1)
    enable(path / "exported")
    return path


def folder() -> Path | None:
    """Where programs are kept (None: nowhere)."""
    return _FOLDER


def is_stored(name: str, block) -> bool:
    """Whether an earlier run kept the program `name` for inputs like `block`."""
    if _FOLDER is None:
        return False
    leaves, in_tree = jax.tree.flatten(block)
    return _path(name, in_tree, [_spec(x) for x in leaves]).exists()


def _path(name, in_tree, specs):
    key = _key(name, in_tree, specs)
    return _FOLDER / f"{re.sub(r'[^A-Za-z0-9_.]', '_', name)[:40]}-{key}.exported"


def _spec(x):
    sharding = getattr(x, "sharding", None)
    weak = getattr(x, "weak_type", False)
    return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding, weak_type=weak)


def _key(name, in_tree, specs):
    devices = jax.devices()
    parts = [
        name,
        str(in_tree),
        [(s.shape, str(s.dtype), s.weak_type, str(s.sharding)) for s in specs],
        _library_versions(),
        devices[0].platform,
        [str(d) for d in devices],
        jax.config.jax_enable_x64,
        _source_digest(),
    ]
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:32]


@functools.cache
def _source_digest():
    """Every source file a program can depend on: all of jaxswing, recursively, and the
    hardware_bridge modules it reads constants from."""
    import hardware_bridge

    digest = hashlib.sha256()
    for package in (Path(__file__).parents[1], Path(hardware_bridge.__file__).parent):
        for path in sorted(package.rglob("*.py")):
            digest.update(str(path.relative_to(package.parent)).encode() + path.read_bytes())
    return digest.hexdigest()


@functools.cache
def _library_versions():
    import importlib.metadata

    return [
        importlib.metadata.version(name)
        for name in ("jax", "jaxlib", "diffrax", "equinox", "numpy")
    ]


def _export(call, in_tree, specs):
    out_trees = []

    def flat(*leaves):
        leaves_out, out_tree = jax.tree.flatten(call(jax.tree.unflatten(in_tree, leaves)))
        out_trees.append(out_tree)
        return leaves_out

    exported = jax.export.export(jax.jit(flat))(*specs)
    return exported, out_trees[0]


def _read(path):
    with open(path, "rb") as f:
        serialized, out_tree = pickle.load(f)
    return jax.export.deserialize(serialized), out_tree


def _write(path, exported, out_tree):
    tmp = path.with_name(f"{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            pickle.dump((exported.serialize(), out_tree), f)
        os.replace(tmp, path)
    except OSError:  # a folder we cannot write: this run still has the program
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
