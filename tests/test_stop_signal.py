"""The stop flag a signal handler sets: a real signal, delivered to this process, while the main
thread waits on it."""

from __future__ import annotations

import os
import signal
import threading

from companion.stop_signal import StopSignal


def test_a_signal_while_waiting_sets_the_flag_and_the_old_handler_comes_back():
    before = signal.getsignal(signal.SIGTERM)
    stop = StopSignal().install()
    try:
        assert not stop.is_set() and stop.wait(0.05) is False
        timer = threading.Timer(0.1, os.kill, (os.getpid(), signal.SIGTERM))
        timer.start()
        assert stop.wait(30.0) is True  # (True: the signal, not the timeout, ended the wait)
        assert stop.signum == signal.SIGTERM
        timer.join()
    finally:
        stop.restore()
    assert signal.getsignal(signal.SIGTERM) is before


def test_many_signals_during_waits_never_hang():
    """Signals landing at any point of a wait loop: the flag is set each time, no deadlock
    (an Event.set() from the handler could block on the lock its own wait holds)."""
    for _ in range(20):
        stop = StopSignal().install()
        try:
            timer = threading.Timer(0.003, os.kill, (os.getpid(), signal.SIGINT))
            timer.start()
            while not stop.is_set():
                stop.wait(0.001)
            timer.join()
            assert stop.signum == signal.SIGINT
        finally:
            stop.restore()
