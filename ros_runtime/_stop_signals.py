"""What a SIGINT / SIGTERM does after a node has stopped on one (both backends).

``ros2 launch`` forwards Ctrl-C to its nodes, which the terminal has already sent them
(the whole foreground group gets it): each node sees SIGINT twice within milliseconds.
The second one must not kill a node that is exiting cleanly (exit -2, or a
KeyboardInterrupt traceback); a Ctrl-C the user presses later still interrupts a
clean-up that hangs.
"""
from __future__ import annotations

import os
import signal
import time

#: A signal this soon [s] after the one that stopped the node is its forwarded copy.
DUPLICATE_WINDOW_S = 2.0


def is_duplicate(first_monotonic_s) -> bool:
    """Whether a signal now is the copy of the one at ``first_monotonic_s`` (None: none)."""
    return (first_monotonic_s is not None
            and time.monotonic() - first_monotonic_s < DUPLICATE_WINDOW_S)


def keep_duplicates_out(first_monotonic_s: float, previous: dict) -> None:
    """Install, for each signal in ``previous`` (signum -> the handler before the node's),
    a handler that drops the stopping signal's copies and otherwise does what the previous
    handler did (Python's default SIGINT handler raises KeyboardInterrupt).
    """
    def handle(signum, frame) -> None:
        if is_duplicate(first_monotonic_s):
            return
        before = previous.get(signum)
        if callable(before):
            before(signum, frame)
        elif before != signal.SIG_IGN:           # SIG_DFL (or unknown): the default action
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)

    for signum in previous:
        signal.signal(signum, handle)
