"""Python's cyclic garbage collector held off while JAX traces and compiles a program.

Tracing a solver program builds tens of thousands of small objects (tracers, equations,
avals) that live until the trace ends; each time CPython's allocation counters pass their
thresholds it collects, walking those objects (and, every so often, every object the process
holds), none of which is garbage yet. That was about 8 % of tracing and lowering the pendulum solver's program
(docs/solver.md, "Where the compile goes"). [`paused`][] turns the collector off for the
duration and back on after (it collects then as usual); nested and concurrent pauses (a
program compiling in the background while another compiles) share one pause.
"""

from __future__ import annotations

import contextlib
import gc
import threading

_LOCK = threading.Lock()
_DEPTH = 0
_WAS_ENABLED = False


@contextlib.contextmanager
def paused():
    """The collector off inside the block, if it was on when the outermost pause began."""
    global _DEPTH, _WAS_ENABLED
    with _LOCK:
        if _DEPTH == 0:
            _WAS_ENABLED = gc.isenabled()
            gc.disable()
        _DEPTH += 1
    try:
        yield
    finally:
        with _LOCK:
            _DEPTH -= 1
            if _DEPTH == 0 and _WAS_ENABLED:
                gc.enable()
