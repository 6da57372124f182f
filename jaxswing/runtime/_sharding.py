"""Spread a batch over every JAX device: pad, shard the leading axis, run, unpad.

Every batched computation of jaxswing (a solver over a batch of problems, a Monte-Carlo
population, a frequency × weight grid) maps a function over the leading axis of a pytree of
arrays, problem by problem. [`shard_map_batch`][] runs such a function on all
devices at once: the batch is padded to a multiple of the device count (repeating its last
entry), its leading axis split over a one-axis `jax.sharding.Mesh` ("batch") with a
`NamedSharding`, the function applied to each device's block by `jax.shard_map` (so that
each device's while loops stop when *its* problems have converged, with no cross-device
traffic), and the padding dropped from the result. On one device it is the plain call.

    from jaxswing import runtime
    res = runtime.shard_map_batch(solver, batch)   # solver: a row-wise (vmapped) function

Results are identical to the unsharded call: the problems are independent and every device
runs the same compiled program on its rows (tests/test_sharding.py checks it on two CPU
devices, made with `XLA_FLAGS=--xla_force_host_platform_device_count=2`; that flag also lets
a multi-core CPU run one block per core).

**Several machines.** Call `jax.distributed.initialize()` (coordinator address, process
count and id, or the cluster's environment) at the start of every process, before any other
JAX call; `jax.devices()` then lists the devices of all processes and the same script runs
unchanged: every process builds the same whole batch (a sweep's grid is cheap to build), each
contributes the rows its own devices hold (`jax.make_array_from_callback`), and the result
is gathered back to every process (`multihost_utils.process_allgather`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

AXIS = "batch"


def cpu_devices_per_core(count: int = 0) -> int:
    """Expose the CPU as `count` JAX devices (0: one per core this process may use), so that
    `shard_map_batch` runs one block per core. It sets
    `XLA_FLAGS=--xla_force_host_platform_device_count`, which XLA reads when JAX first runs
    something: call it before that. It only splits the CPU: accelerators are unaffected.

    One XLA CPU device parallelises only large operations across cores; the solvers' loops
    over small arrays mostly run on one, so a 2-core CPU solves a sweep's batches about 2x
    faster as two devices (docs/performance.md, "Large batches and devices per core").

    **Returns:** the device count asked for.
    """
    import os

    if count <= 0:
        count = (
            len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        ) or 1
    flags = [
        f
        for f in os.environ.get("XLA_FLAGS", "").split()
        if not f.startswith("--xla_force_host_platform_device_count")
    ]
    flags.append(f"--xla_force_host_platform_device_count={count}")
    os.environ["XLA_FLAGS"] = " ".join(flags)
    return count


def batch_mesh(devices=None) -> Mesh:
    """A one-axis mesh named "batch" over `devices` (default: all devices of all processes)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), (AXIS,))


def batch_size(tree) -> int:
    """The common leading-axis length of a pytree's leaves."""
    sizes = {np.shape(x)[0] for x in jax.tree.leaves(tree)}
    if len(sizes) != 1:
        raise ValueError(f"leaves disagree on the batch size: {sorted(sizes)}")
    return sizes.pop()


def pad_batch(tree, multiple: int):
    """Pad every leaf's leading axis to a multiple of `multiple` by repeating its last row.

    The batch plumbing here works on host (numpy) arrays: each eager JAX operation on a new
    shape would compile a program of its own, and a sweep makes dozens of such shapes. Host
    arrays are never weakly typed either, so a block's program depends only on its shapes
    and dtypes (a weakly typed input would lower to another program).

    **Returns:** `(padded, n)` with n the original batch size; the leaves numpy arrays.
    """
    n = batch_size(tree)
    pad = -n % multiple

    def one(x):
        x = np.asarray(x)
        return np.concatenate([x, np.repeat(x[-1:], pad, axis=0)]) if pad else x

    return jax.tree.map(one, tree), n


def unpad_batch(tree, n: int):
    """The first `n` rows of every leaf, as numpy arrays."""
    return jax.tree.map(lambda x: np.asarray(x)[:n], tree)


def shard_batch(tree, mesh: Mesh | None = None):
    """Pad `tree` to a multiple of the mesh size and lay its leading axis over the devices.

    **Returns:** `(sharded, n)`: arrays with a `NamedSharding(mesh, P("batch"))` and the
    original batch size (for [`unpad_batch`][]).
    """
    mesh = batch_mesh() if mesh is None else mesh
    padded, n = pad_batch(tree, mesh.size)
    sharding = NamedSharding(mesh, P(AXIS))
    if jax.process_count() == 1:
        return jax.device_put(padded, sharding), n

    def global_array(x):
        x = np.asarray(x)  # every process holds the whole batch; each gives its devices' rows
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree.map(global_array, padded), n


def shard_map_batch(fn: Callable, *batches, mesh: Mesh | None = None):
    """`fn(*batches)` for a row-wise `fn`, with the rows spread over all devices.

    **Arguments:**
    - `fn`: maps pytrees of arrays with a common leading batch axis to a pytree with the same
      leading axis, each output row depending only on the same input row (a vmapped solver).
      It may be jitted already.
    - `*batches`: its arguments.
    - `mesh`: a one-axis mesh named "batch" (default [`batch_mesh`][]()).

    **Returns:** what `fn(*batches)` returns, unpadded (on every process, for several).
    """
    mesh = batch_mesh() if mesh is None else mesh
    if mesh.size == 1:
        return fn(*batches)
    sharded, n = shard_batch(batches, mesh)
    out = sharded_function(fn, len(batches), mesh)(*sharded)
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        out = multihost_utils.process_allgather(out, tiled=True)
    return unpad_batch(out, n)


def chunk_blocks(tree, chunk_size: int, mesh: Mesh | None = None, padding_mask: bool = False):
    """Split a batch into blocks of `chunk_size` rows per device, the last padded (repeating
    the batch's last row), each laid over the mesh ([`shard_batch`][]). A block deals its
    rows to the devices in turn: neighbouring rows (a sweep's similar problems, or a small
    batch before its padding) go to different devices, which then finish at about the same
    time. With `padding_mask`, each block is `(rows, real)`, `real` a boolean per row, False
    on the padding.

    **Returns:** `(blocks, positions)`: `positions[i]` is where row i of the batch is in the
    blocks' outputs joined ([`join_blocks`][]).
    """
    mesh = batch_mesh() if mesh is None else mesh
    rows = chunk_size * mesh.size
    padded, n = pad_batch(tree, rows)
    # order[k]: the batch row at place k, device d's j-th row of block b at place
    # (b, d, j) being row (b, j, d).
    order = np.arange(batch_size(padded)).reshape(-1, chunk_size, mesh.size)
    order = order.transpose(0, 2, 1).ravel()
    padded = jax.tree.map(lambda x: x[order], padded)
    if padding_mask:
        padded = (padded, order < n)
    blocks = [
        jax.tree.map(lambda x, i=i: x[i : i + rows], padded)
        for i in range(0, batch_size(padded), rows)
    ]
    blocks = [shard_batch(b, mesh)[0] if mesh.size > 1 else b for b in blocks]
    return blocks, np.argsort(order)[:n]


def join_blocks(outs, positions):
    """The outputs of [`chunk_blocks`][]'s blocks joined along the batch axis, in the batch's
    order, padding dropped (numpy arrays)."""
    return jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs])[positions], *outs)


def sharded_function(fn: Callable, n_args: int = 1, mesh: Mesh | None = None):
    """The jitted `fn` applied blockwise on every device (`jax.shard_map`), cached.

    Its inputs are [`shard_batch`][]'s output (padded, laid over the mesh); its outputs keep
    that layout and padding. `.lower(...).compile()` works on it, for timing the compile.
    """
    return _sharded(fn, batch_mesh() if mesh is None else mesh, n_args)


@functools.lru_cache(maxsize=64)
def _sharded(fn, mesh, n_args):
    # check_vma=False: fn's internals (while loops, scans) need no replication checks; each
    # device's block is independent.
    mapped = jax.shard_map(
        fn, mesh=mesh, in_specs=(P(AXIS),) * n_args, out_specs=P(AXIS), check_vma=False
    )
    return jax.jit(mapped)
