"""`children.held_signals`: a signal that arrives inside the block runs its handler when the block ends, never
inside it; this is what keeps `opdsynth train`'s stop line and checkpoint.pt on the same step (issue 15's flake:
Ctrl-C between the rename and the record named the step before)."""

from __future__ import annotations

import os
import signal
import threading

import pytest

from opdsynth.children import held_signals


def test_a_signal_inside_the_block_waits_until_it_ends():
    seen: list[str] = []
    with pytest.raises(KeyboardInterrupt):
        with held_signals((signal.SIGINT,)):
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # bytecodes at which Python would run a pending handler
                pass
            seen.append("block finished")
        seen.append("after the block")  # not reached: KeyboardInterrupt comes as the block ends
    assert seen == ["block finished"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_signals_held_together_run_once_each_in_order_and_handlers_come_back():
    ran: list[int] = []
    old = {s: signal.signal(s, lambda n, _: ran.append(n)) for s in (signal.SIGUSR1, signal.SIGUSR2)}
    try:
        with held_signals((signal.SIGUSR1, signal.SIGUSR2)):
            os.kill(os.getpid(), signal.SIGUSR2)
            os.kill(os.getpid(), signal.SIGUSR1)
            os.kill(os.getpid(), signal.SIGUSR2)
            assert ran == []
        assert ran == [signal.SIGUSR2, signal.SIGUSR1]
        os.kill(os.getpid(), signal.SIGUSR1)  # the handler before the block is back
        assert ran[-1] == signal.SIGUSR1 and len(ran) == 3
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def test_outside_the_main_thread_the_block_runs_as_it_is():
    done: list[bool] = []

    def body() -> None:
        with held_signals((signal.SIGINT,)):  # signal.signal would raise ValueError here
            done.append(True)

    t = threading.Thread(target=body)
    t.start()
    t.join()
    assert done == [True]
