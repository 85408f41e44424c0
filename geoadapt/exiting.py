"""A process's exit without the interpreter's last garbage collections.

At exit, after the ``atexit`` handlers, CPython tears its modules down and collects garbage over every object
still alive. A process holding torch, Tune and the env stack spends ~0.8 s of CPU on 2 cores there, for nothing
the process needs: its files are closed and its handlers have run. Freezing the collector first (``gc.freeze``:
every live object moves to a generation no collection visits) cuts that to ~0.15 s. It matters where something
waits for the exit: Tune ends a sweep only when each trial actor's process has gone, and a command's caller waits
for the command.
"""

from __future__ import annotations

import atexit
import gc

_REGISTERED = False


def freeze_at_exit() -> None:
    """Freeze the garbage collector when this process exits, after the ``atexit`` handlers registered later (it
    runs before those registered earlier: they still run, and may still allocate and free). Idempotent."""
    global _REGISTERED
    if not _REGISTERED:
        atexit.register(gc.freeze)
        _REGISTERED = True
