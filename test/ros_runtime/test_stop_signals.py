"""After a node stopped on a signal: its forwarded copy is dropped, a later one is not."""
import os
import signal
import time

from ros_runtime import _stop_signals


def test_the_stopping_signals_copy_is_dropped_and_a_later_one_is_not(monkeypatch):
    seen = []
    before = signal.getsignal(signal.SIGUSR1)
    try:
        first = time.monotonic()
        _stop_signals.keep_duplicates_out(first, {signal.SIGUSR1: lambda s, f: seen.append(s)})
        os.kill(os.getpid(), signal.SIGUSR1)          # the copy, within the window
        assert seen == []
        later = first + _stop_signals.DUPLICATE_WINDOW_S + 1.0
        monkeypatch.setattr(_stop_signals.time, 'monotonic', lambda: later)
        os.kill(os.getpid(), signal.SIGUSR1)          # the user's, later: the old handler
        assert seen == [signal.SIGUSR1]
    finally:
        signal.signal(signal.SIGUSR1, before)


def test_no_stopping_signal_means_no_duplicate():
    assert not _stop_signals.is_duplicate(None)
    assert _stop_signals.is_duplicate(time.monotonic())
