"""The process `precompile.start` starts: trace and compile one program into the
`programs` folder and the compilation cache, for the process that asked to read back.

    python -m jaxswing.runtime._precompile_worker JOB.pkl

JOB.pkl holds the target ("module:function"), its arguments, and the JAX settings, programs
folder and device count of the process that asked.
"""

import importlib
import os
import pickle
import sys
import threading
import time


def main(job_path):
    with open(job_path, "rb") as f:
        job = pickle.load(f)
    import jax

    for name, value in job["config"].items():
        jax.config.update(name, value)
    from . import _programs as programs
    from . import _sharding as sharding

    if jax.device_count() != job["device_count"]:
        sys.exit(f"{jax.device_count()} devices here, {job['device_count']} in the caller")
    programs.enable(job["programs"])
    module, qualname = job["target"].split(":")
    fn, example, chunk_size, name = getattr(importlib.import_module(module), qualname)(*job["args"])
    mesh = sharding.batch_mesh()
    block = sharding.chunk_blocks(example, chunk_size, mesh, job["padding_mask"])[0][0]
    sharding.program(fn, mesh, name, block).lower(block).compile()


def _exit_with_parent():
    """Stop when the process that asked is gone (killed, say): nobody would read our files."""
    parent = os.getppid()

    def watch():
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


if __name__ == "__main__":
    _exit_with_parent()
    os.nice(5)  # behind the process that waits for us: its own work comes first
    main(sys.argv[1])
