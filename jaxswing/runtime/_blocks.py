"""Batched programs run in blocks of one compiled shape.

Every batched computation of jaxswing (a solver over a batch of problems, a Monte-Carlo
population, a calibration over frequencies) is a row-wise function of a batch. A
[`BlockProgram`][] is such a function together with the block it runs on: `rows_per_device`
rows on each device, so that one compiled program serves every batch size (a sweep, its smoke
run and the tests share it through the compilation cache). [`run_blocks`][] pads the batch to
whole blocks, lays each block over the devices ([`chunk_blocks`][]), runs them, and joins the
rows back in order without the padding.

A program is defined once, where its function is built:

    @runtime.block_program(rows_per_device=24, padding_mask=True)
    def batch_solver(substeps, options):
        return jax.jit(...)          # a function of one block

    runtime.run_blocks(batch_solver(40, options), problems)

The decorated factory is cached on its arguments, and the program is named after it and them
(`module.factory(arg=value, ...)`): the name by which a later run finds the program traced by
an earlier one ([`jaxswing.runtime._programs`][]). With `padding_mask`, the function gets
`(rows, real)`, `real` False on the padding, and can leave the padding alone.

[`precompile`][] compiles a program for a batch's blocks in a background thread, ahead of its
first call: a sweep starts its later stages' big solvers while its earlier stages run.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import inspect
import logging
import threading
from collections.abc import Callable

import jax

from . import _collector, _programs
from ._sharding import batch_mesh, chunk_blocks, join_blocks, sharded_function


@dataclasses.dataclass(frozen=True, eq=False)
class BlockProgram:
    """A row-wise function of a batch and the shape of the blocks it runs in.

    **Fields:**
    - `fn`: maps one block (a pytree of arrays with a leading row axis, or `(rows, real)` with
      `padding_mask`) to a pytree with the same leading axis, row i of the output depending
      only on row i of the input.
    - `rows_per_device`: rows of one block on each device.
    - `padding_mask`: whether `fn` gets the mask of real rows.
    - `name`: what determines `fn`'s program besides its inputs, stable across runs.
    """

    fn: Callable
    rows_per_device: int
    padding_mask: bool
    name: str


def block_program(rows_per_device: int, *, padding_mask: bool = False):
    """Decorate a factory of row-wise batch functions: the factory then returns a cached
    [`BlockProgram`][] named after itself and its arguments (defaults filled in), so their
    `repr` must be stable across runs (numbers, strings, frozen dataclasses)."""

    def decorate(factory):
        signature = inspect.signature(factory)

        @functools.cache
        def program(arguments):
            text = ", ".join(f"{k}={v!r}" for k, v in arguments)
            name = f"{factory.__module__}.{factory.__qualname__}({text})"
            return BlockProgram(factory(**dict(arguments)), rows_per_device, padding_mask, name)

        @functools.wraps(factory)
        def build(*args, **kwargs):
            # Cached on the arguments as bound, defaults filled in: `f()` and `f(default)` are
            # one program.
            bound = signature.bind(*args, **kwargs)
            bound.apply_defaults()
            return program(tuple(bound.arguments.items()))

        return build

    return decorate


def run_blocks(program: BlockProgram, batch, *, rows_per_device: int | None = None, mesh=None):
    """`program.fn` over `batch`, in blocks of `rows_per_device` rows per device (default the
    program's), every block laid over the devices of `mesh` (default all of them).

    **Returns:** the rows of the outputs in the batch's order, padding dropped (numpy arrays).
    """
    mesh = batch_mesh() if mesh is None else mesh
    rows = program.rows_per_device if rows_per_device is None else rows_per_device
    blocks, positions = chunk_blocks(batch, rows, mesh, program.padding_mask)
    with _collector.paused():  # the first call traces and compiles, unless done before
        call = _precompiled(program, mesh, blocks[0])
        if call is None:
            call = _program(program, mesh, blocks[0])
        outs = [call(blocks[0])]
    outs += [call(b) for b in blocks[1:]]
    if mesh.size > 1 and jax.process_count() > 1:
        from jax.experimental import multihost_utils

        outs = [multihost_utils.process_allgather(o, tiled=True) for o in outs]
    return join_blocks(outs, positions)


def precompile(program: BlockProgram, example, *, rows_per_device: int | None = None):
    """Start compiling `program` for blocks like `example`'s (values do not matter) in a
    background thread; a later [`run_blocks`][] on blocks of that signature waits for it.
    A program an earlier run kept traced, or one already started, needs nothing here.

    **Returns:** a `concurrent.futures.Future` (done when the program is ready), or None.
    """
    mesh = batch_mesh()
    rows = program.rows_per_device if rows_per_device is None else rows_per_device
    block = chunk_blocks(example, rows, mesh, program.padding_mask)[0][0]
    key = (program, mesh, signature(block))
    with _LOCK:
        if key in _STARTED:
            return _STARTED[key]
        if _programs.is_stored(program.name, block):
            return None
        future = concurrent.futures.Future()
        _STARTED[key] = future

    def compile_it():
        if future.set_running_or_notify_cancel():
            try:
                with _collector.paused():
                    future.set_result(_program(program, mesh, block).lower(block).compile())
            except BaseException as e:  # noqa: BLE001 (handed to whoever waits on it)
                future.set_exception(e)

    # A daemon thread: an interrupted run exits at once.
    threading.Thread(target=compile_it, name="precompile", daemon=True).start()
    return future


_STARTED: dict = {}
_LOCK = threading.Lock()


def signature(block):
    """What determines a block's program besides the function: its structure, shapes and
    dtypes. Blocks are host arrays or laid out from them ([`chunk_blocks`][]), never weakly
    typed."""
    leaves, tree = jax.tree.flatten(block)
    return tree, tuple((x.shape, str(x.dtype)) for x in leaves)


def _program(program, mesh, block):
    call = program.fn if mesh.size == 1 else sharded_function(program.fn, 1, mesh)
    return _programs.stored(call, program.name, block)


def _precompiled(program, mesh, block):
    future = _STARTED.get((program, mesh, signature(block)))
    if future is None:
        return None
    try:
        return future.result()
    except Exception as e:  # noqa: BLE001 (the call compiles again, and raises a real error)
        logging.getLogger(__name__).warning("%s; compiling it here instead", e)
        return None
