"""How jaxswing's batched programs run: a batch spread over the devices in blocks of one
compiled shape, programs compiled ahead of their first call, traced programs kept between runs,
and XLA's fast-compile settings for an entry point to opt in to.

Imports nothing else of jaxswing.
"""

from ._precompile import start as precompile
from ._programs import enable as keep_programs
from ._sharding import (
    batch_mesh,
    chunk_blocks,
    cpu_devices_per_core,
    join_blocks,
    map_in_chunks,
    shard_map_batch,
    sharded_function,
)
from ._xla_flags import prefer_fast_compile

__all__ = [
    "batch_mesh",
    "chunk_blocks",
    "cpu_devices_per_core",
    "join_blocks",
    "keep_programs",
    "map_in_chunks",
    "precompile",
    "prefer_fast_compile",
    "shard_map_batch",
    "sharded_function",
]
