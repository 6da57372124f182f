"""The one precision check every solver entry makes.

jaxswing does not switch JAX to float64 itself: importing a library must not change the
numbers of its user's other JAX code. The swing constraints are met to 1e-10 and the solvers
are compared with independent ones to 1e-9, which float32 cannot resolve, so each solver entry
refuses to run without float64 rather than return float32 answers that look converged.
Entry points (`sweeps/`, the tests' conftest, the notebook) turn it on at their start.
"""

from __future__ import annotations

import jax


class Float64Required(RuntimeError):
    """A jaxswing solver was called while JAX computes in float32."""


def require_float64(entry: str) -> None:
    """Raise [`Float64Required`][] unless `jax_enable_x64` is on."""
    if not jax.config.jax_enable_x64:
        raise Float64Required(
            f"{entry} needs float64: call jax.config.update('jax_enable_x64', True) "
            "at the start of your program, before creating any JAX array"
        )
