"""Real-time scheduling for the control thread: SCHED_FIFO below the kernel's IRQ threads, and
memory locked.

The CAN controller's interrupt is handled by a kernel thread, SCHED_FIFO priority 50 on Raspberry
Pi OS (threaded IRQs, and the PREEMPT_RT kernels). A loop at or above 50 can starve it: replies
then wait in the controller while the loop spins on a stale one. So the default is below it (40).
`mlockall` keeps the interpreter's pages in RAM, so that a page fault (a swapped-out page after an
idle minute, a first touch) cannot stall a cycle for milliseconds.

Only the calling thread is switched: threads started before it (the log writer) keep normal
scheduling, so they never compete with the loop.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

DEFAULT_PRIORITY = 40
IRQ_THREAD_PRIORITY = 50
_MCL_CURRENT, _MCL_FUTURE = 1, 2


def lock_memory() -> str | None:
    """`mlockall(MCL_CURRENT | MCL_FUTURE)`; None on success, else why not."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            return os.strerror(ctypes.get_errno())
    except (OSError, AttributeError) as exc:
        return str(exc)
    return None


def enter_realtime(priority: int = DEFAULT_PRIORITY) -> list[str]:
    """Switch this thread to SCHED_FIFO at `priority` and lock memory; return messages to show."""
    messages = []
    if priority >= IRQ_THREAD_PRIORITY:
        messages.append(
            f"warning: priority {priority} is not below the kernel's IRQ threads "
            f"({IRQ_THREAD_PRIORITY}): CAN receive can be starved; {DEFAULT_PRIORITY} is the "
            "default"
        )
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        messages.append(f"real-time scheduling: SCHED_FIFO priority {priority}")
    except (AttributeError, OSError, ValueError) as exc:
        messages.append(f"warning: --realtime not available ({exc}); normal scheduling")
    problem = lock_memory()
    messages.append(
        "memory locked (mlockall)"
        if problem is None
        else f"warning: memory not locked ({problem}); a page fault can stall a cycle"
    )
    return messages
