"""How jaxswing's batched programs run: a batch spread over the devices in blocks of one
compiled shape ([`block_program`][], [`run_blocks`][]), a program compiled in the background
ahead of its first call ([`precompile`][]), traced programs kept between runs
([`keep_programs`][], or with JAX's compilation cache [`enable_compilation_cache`][]), and
XLA's fast-compile settings for an entry point to opt in to.

Imports nothing else of jaxswing.
"""

from ._blocks import BlockProgram, block_program, precompile, run_blocks
from ._programs import enable as keep_programs
from ._programs import enable_compilation_cache
from ._sharding import (
    batch_mesh,
    chunk_blocks,
    cpu_devices_per_core,
    join_blocks,
    shard_map_batch,
    sharded_function,
)
from ._xla_flags import prefer_fast_compile

__all__ = [
    "BlockProgram",
    "batch_mesh",
    "block_program",
    "chunk_blocks",
    "cpu_devices_per_core",
    "enable_compilation_cache",
    "join_blocks",
    "keep_programs",
    "precompile",
    "prefer_fast_compile",
    "run_blocks",
    "shard_map_batch",
    "sharded_function",
]
