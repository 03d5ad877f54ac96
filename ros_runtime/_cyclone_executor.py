"""The executor of the Cyclone DDS backend: spin, spin_once, spin_until_future_complete.

One single-threaded executor per node, made on its first spin. It blocks in
a DDS WaitSet on the read conditions of the node's subscriptions, services
and clients and on its guard condition until data arrives, a timer is due,
or the guard fires (new entities, shutdown, SIGINT / SIGTERM); it polls only
while a service reply waits for its client's reply reader (every
``PENDING_RETRY_S``). No DDS listener is involved: no Python runs on a DDS
thread. Callbacks run on the spinning thread: subscriptions first, then
services and clients, then due timers.
"""
import time
from typing import Optional

from cyclonedds.core import DDSException, WaitSet

from ros_runtime._cyclone_node import Node
from ros_runtime._cyclone_services import PENDING_RETRY_S, Future
from ros_runtime.hang_watchdog import HangWatchdog, timeout_from_env

__all__ = ['Executor', 'spin', 'spin_once', 'spin_until_future_complete']

MAX_WAIT_NS = 1_000_000_000
"""Upper bound of one wait [ns], in case a wake-up is lost."""


class Executor:
    """Single-threaded executor for one node.

    Args:
        node: the node to spin (its guard and subscriptions go in the WaitSet).
    """

    def __init__(self, node: Node):
        self.node = node
        self.waitset = WaitSet(node.context.participant)
        self._attached_version = -1
        self._attached: list = []  # subscriptions, services and clients (with .condition)
        self.waitset.attach(node._rt_guard)

    def _detach(self, condition) -> None:
        try:
            self.waitset.detach(condition)
        except DDSException:
            pass  # already gone with its reader

    def _sync(self) -> None:
        """Attach new readers' conditions and detach removed ones (after a node change)."""
        node = self.node
        if node._rt_version == self._attached_version:
            return
        with node._rt_lock:
            current = (list(node._rt_subscriptions) + list(node._rt_services)
                       + list(node._rt_clients))
            version = node._rt_version
        for entity in self._attached:
            if not any(entity is c for c in current):
                self._detach(entity.condition)
        for entity in current:
            if not any(entity is a for a in self._attached):
                self.waitset.attach(entity.condition)
        self._attached = current
        self._attached_version = version

    def forget(self, entity) -> None:
        """Detach ``entity`` if it is attached (the node deletes it)."""
        if any(s is entity for s in self._attached):
            self._detach(entity.condition)
            self._attached = [s for s in self._attached if s is not entity]

    def close(self) -> None:
        """Detach everything and delete the WaitSet."""
        for sub in self._attached:
            self._detach(sub.condition)
        self._attached = []
        self._detach(self.node._rt_guard)
        self.waitset.__del__()

    def spin_once(self, timeout_ns: Optional[int]) -> bool:
        """Wait up to ``timeout_ns`` (None: until something happens); run ready callbacks.

        Returns:
            True if any callback ran.
        """
        node = self.node
        self._sync()
        timers = list(node._rt_timers)
        wait_ns = MAX_WAIT_NS if timeout_ns is None else max(0, min(timeout_ns, MAX_WAIT_NS))
        for timer in timers:
            due = timer.time_until_next_call()
            if due is not None:
                wait_ns = min(wait_ns, due)
        endpoints = node._rt_endpoints()
        retrying = any(e.waits_for_match for e in endpoints)
        if retrying:
            wait_ns = min(wait_ns, int(PENDING_RETRY_S * 1e9))
        now = time.monotonic_ns()
        if any(t.is_ready(now) for t in timers):
            wait_ns = 0
        # One C call tells whether any reader or the guard triggered (0: none, or timeout).
        triggered = self.waitset.wait(wait_ns)
        ran = False
        if triggered:
            node._rt_guard.take()
            for sub in list(node._rt_subscriptions):
                for msg in sub.take():
                    sub.callback(msg)
                    ran = True
        if triggered or retrying:
            ran |= node._rt_process_ready()
        now = time.monotonic_ns()
        for timer in list(node._rt_timers):
            if timer.is_ready(now):
                timer._advance(now)
                timer.callback()
                ran = True
        return ran


def _executor(node: Node) -> Executor:
    """The node's executor, made on first use."""
    executor = node._rt_executor
    if executor is None:
        executor = node._rt_executor = Executor(node)
    return executor


def spin_once(node: Node, timeout_sec: Optional[float] = None) -> None:
    """Process what is ready, waiting up to ``timeout_sec`` [s] (None: until an event)."""
    timeout_ns = None if timeout_sec is None else int(timeout_sec * 1e9)
    deadline = None if timeout_ns is None else time.monotonic_ns() + timeout_ns
    executor = _executor(node)
    while True:
        remaining = None if deadline is None else max(0, deadline - time.monotonic_ns())
        if executor.spin_once(remaining) or node.context.is_shutdown or node._rt_destroyed:
            return
        if remaining == 0:
            return


def spin_until_future_complete(node: Node, future: Future,
                               timeout_sec: Optional[float] = None) -> None:
    """Spin ``node`` until ``future`` is done or ``timeout_sec`` [s] passed (None: no limit)."""
    deadline = None if timeout_sec is None else time.monotonic() + timeout_sec
    while not future.done() and not node.context.is_shutdown and not node._rt_destroyed:
        remaining = None if deadline is None else deadline - time.monotonic()
        if remaining is not None and remaining <= 0:
            return
        spin_once(node, timeout_sec=remaining if remaining is not None else 0.1)


def spin(node: Node) -> None:
    """Run the node's callbacks until shutdown, SIGINT or SIGTERM; then return normally.

    A loop that stops coming round is dumped and ended (:mod:`ros_runtime.hang_watchdog`);
    an idle wait returns within MAX_WAIT_NS (1 s = REARM_PERIOD_S) to pet it.
    """
    executor = _executor(node)
    with HangWatchdog(timeout_from_env()) as watchdog:
        while not node.context.is_shutdown and not node._rt_destroyed:
            executor.spin_once(None)
            watchdog.pet()
