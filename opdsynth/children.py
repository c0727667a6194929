"""Child processes that no signal meant for the parent can hurt, and that never outlive it.

Used by every process opdsynth starts: the renderer workers (batch/executors.py) and the merge's workers
(dataset/writer.py). Imports nothing of opdsynth, so any stage may use it.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

_DEFERRED = (2, 15)  # SIGINT, SIGTERM: held back while a child starts (start_child)
_PR_SET_PDEATHSIG = 1  # prctl(2)


@contextlib.contextmanager
def held_signals(signums: tuple[int, ...] = _DEFERRED) -> Iterator[None]:
    """Signals in `signums` that reach this process inside the block run their handlers only when it ends, in the
    order they came: a block that must finish whole (a file renamed into place and the record that says so) is
    never cut in half by Ctrl-C, SIGTERM or torch's SIGCHLD check of its loader workers. Python runs handlers
    between bytecodes of the main thread, whichever thread the kernel delivered to, so a Python handler that only
    records is what holds a signal back (a thread's signal mask does not: another thread takes it). Outside the
    main thread handlers cannot be set, and the block runs as it is."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    # a handler set outside Python (getsignal None) could not be put back: such a signal is left as it is
    handlers = {
        s: signal.signal(s, lambda n, _: caught.append(n)) for s in signums if signal.getsignal(s) is not None
    }
    try:
        yield
    finally:
        for s, handler in handlers.items():
            signal.signal(s, handler)
        for s in dict.fromkeys(caught):
            signal.raise_signal(s)  # now, through the handler there was before the block


def start_child(proc) -> None:
    """Start a multiprocessing child so that no signal meant for the parent can hurt it. SIGINT is blocked while it
    starts: it inherits the mask, so a Ctrl-C before its first line (`live_as_child`, which ignores it) is dropped
    instead of raising in its start-up. And SIGINT and SIGTERM that reach the parent meanwhile wait until the
    start is over (`held_signals`): interrupted halfway, it would leave a child reading a start message that
    never comes."""
    import signal
    from multiprocessing import resource_tracker

    with held_signals():
        old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            resource_tracker.ensure_running()  # else started by the first child, unblocking SIGINT on the way
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
            proc.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)


def live_as_child(parent_pid: int, die_with_parent: bool = True) -> None:
    """A child's first lines. Ctrl-C reaches the whole process group, but stopping is the parent's job (it kills
    its children): ignored here, so no child prints a KeyboardInterrupt traceback. And it must not outlive the
    parent: SIGKILL when the parent dies (Linux; only for a child started from the parent's main thread, as the
    signal follows the starting thread), and an exit now if the parent is already gone. `watch_parent` adds a
    check every half second."""
    import signal
    import sys

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # blocked by start_child, for the line above
    if die_with_parent and sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass  # watch_parent still ends the process, a little later
    if os.getppid() != parent_pid:
        os._exit(1)


def watch_parent(parent_pid: int) -> None:
    """A thread that ends this process within half a second of its parent's death (no death signal needed)."""
    import threading
    import time

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="opdsynth-parent-watch", daemon=True).start()
