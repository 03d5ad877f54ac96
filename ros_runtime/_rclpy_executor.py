"""A lean single-threaded rclpy executor for the 1 kHz haptic topics.

rclpy's ``SingleThreadedExecutor`` (Jazzy, rclpy 7.1) rebuilds its wait set,
allocates a timeout Timer and wraps every callback in a Task and a coroutine
on each ``spin_once``, and it takes ONE message per ready subscription per
wait. At a 1 kHz pose stream plus 1 kHz replies on 2 cores that overhead was
measured to halve the bridge's pose rate (467 Hz) and drop half of the poses
in the simulator's keep-last-5 reader (``python -m benchmarks backends``).

This executor keeps rclpy's semantics where our nodes rely on them and cuts
the cost of the hot path:

- timers and subscriptions run their callbacks directly (no Task), and a
  ready subscription is drained (up to ``max_takes_per_wait`` messages) in
  one pass, so a burst never overflows a shallow best-effort queue;
- each sample is taken serialised and checked (:mod:`ros_runtime._rclpy_input`):
  one that does not decode is dropped and counted per subscription
  (``rt.drop_counts(node)``), never raised into spin;
- the entity lists and wait sets are rebuilt only when rclpy signals that a
  node's entities changed (the executor guard);
- QoS event handlers (waitables that only report incompatible QoS or types)
  are polled every 50 ms instead of on every wake-up;
- services (the parameter services), clients, guard conditions, waitables
  (QoS event handlers) and tasks go through rclpy's own handler machinery
  unchanged.

Only plain (non-async) timer and subscription callbacks take the fast path;
a coroutine callback is handed to rclpy's Task machinery.
"""
from __future__ import annotations

import inspect
import time
from typing import List, Optional

from rclpy.exceptions import InvalidHandle
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.qos import HistoryPolicy
from rclpy.subscription import Subscription

from ros_runtime._rclpy_input import attach_health, take_checked
from ros_runtime.input_health import QUEUE_FULL

__all__ = ['LeanExecutor']


class LeanExecutor(Executor):
    """Single-threaded executor with a drained, Task-free hot path.

    Args:
        context: rclpy context (default: the global one).
        max_takes_per_wait: most messages taken from one subscription per wake-up;
            bounds the time one flooded topic can hold the thread.
    """

    WAITABLES_PERIOD_NS = 50_000_000

    def __init__(self, *, context=None, max_takes_per_wait: int = 64):
        super().__init__(context=context)
        if int(max_takes_per_wait) < 1:
            raise ValueError(f'max_takes_per_wait must be >= 1, got {max_takes_per_wait!r}')
        self.max_takes_per_wait = int(max_takes_per_wait)
        self._entity_key = None
        self._entities = None
        self._wait_sets = {}
        self._rebuild = True
        self._next_waitables_ns = 0

    # --- entity bookkeeping --------------------------------------------------
    def _gather(self):
        subs, timers, services, clients, guards, waitables = [], [], [], [], [], []
        for node in self.get_nodes():
            for sub in node.subscriptions:
                attach_health(sub, node)  # first sight: counters and a message-lost handler
            subs.extend((s, node) for s in node.subscriptions)
            timers.extend((t, node) for t in node.timers)
            services.extend((s, node) for s in node.services)
            clients.extend((c, node) for c in node.clients)
            guards.extend((g, node) for g in node.guards)
            waitables.extend((w, node) for w in node.waitables)
        return subs, timers, services, clients, guards, waitables

    def _ensure_wait_set(self, *, with_waitables: bool):
        if self._entities is None or self._rebuild:
            self._rebuild = False
            entities = self._gather()
            key = tuple(tuple(id(e) for e, _ in group) for group in entities)
            if key != self._entity_key:
                self._entity_key = key
                self._entities = entities
                self._wait_sets = {}
        subs, timers, services, clients, guards, waitables = self._entities
        if not with_waitables:
            waitables = []
        ws = self._wait_sets.get(with_waitables)
        if ws is None:
            extra = [w.get_num_entities() for w, _ in waitables]
            n_subs = len(subs) + sum(e.num_subscriptions for e in extra)
            n_guards = len(guards) + 2 + sum(e.num_guard_conditions for e in extra)
            n_timers = len(timers) + sum(e.num_timers for e in extra)
            n_clients = len(clients) + sum(e.num_clients for e in extra)
            n_services = len(services) + sum(e.num_services for e in extra)
            n_events = sum(e.num_events for e in extra)
            with self._context.handle:
                ws = _rclpy.WaitSet(n_subs, n_guards, n_timers, n_clients, n_services,
                                    n_events, self._context.handle)
            self._wait_sets[with_waitables] = ws
        return ws, (subs, timers, services, clients, guards, waitables)

    # --- one iteration ---------------------------------------------------------
    def spin_once(self, timeout_sec: Optional[float] = None) -> None:
        """Wait up to ``timeout_sec`` (None: forever) and run everything that is ready."""
        if self._is_shutdown:
            return
        self._run_tasks()
        # QoS event handlers (incompatible QoS / type warnings: about two per endpoint)
        # are polled at WAITABLES_PERIOD_NS, not on every 1 kHz wake-up.
        now_ns = time.monotonic_ns()
        with_waitables = now_ns >= self._next_waitables_ns
        if with_waitables:
            self._next_waitables_ns = now_ns + self.WAITABLES_PERIOD_NS
        ws, entities = self._ensure_wait_set(with_waitables=with_waitables)
        subs, timers, services, clients, guards, waitables = entities
        timeout_ns = -1 if timeout_sec is None or timeout_sec < 0 else int(timeout_sec * 1e9)
        if not with_waitables:
            until_poll = max(self._next_waitables_ns - now_ns, 0)
            timeout_ns = until_poll if timeout_ns < 0 else min(timeout_ns, until_poll)
        added_waitables = []
        try:
            ws.clear_entities()
            for sub, _ in subs:
                ws.add_subscription(sub.handle)
            for tmr, _ in timers:
                ws.add_timer(tmr.handle)
            for srv, _ in services:
                ws.add_service(srv.handle)
            for cli, _ in clients:
                ws.add_client(cli.handle)
            for gc, _ in guards:
                ws.add_guard_condition(gc.handle)
            ws.add_guard_condition(self._guard.handle)
            ws.add_guard_condition(self._sigint_gc.handle)
            for wt, node in waitables:
                wt.add_to_wait_set(ws)
                added_waitables.append((wt, node))
        except InvalidHandle:
            # An entity was destroyed between gathering and adding: rebuild next time.
            self._rebuild = True
            return
        ws.wait(timeout_ns)
        if self._is_shutdown:
            return
        if not self._context.ok():
            raise ExternalShutdownException()

        timers_ready = ws.get_ready_entities('timer')
        subs_ready = ws.get_ready_entities('subscription')
        services_ready = ws.get_ready_entities('service')
        clients_ready = ws.get_ready_entities('client')
        guards_ready = ws.get_ready_entities('guard_condition')
        if self._guard.handle.pointer in guards_ready:
            # rclpy triggers the executor's guard when a node gains or loses an entity.
            self._rebuild = True
        ready_waitables = [(wt, node) for wt, node in added_waitables if wt.is_ready(ws)]

        for tmr, node in timers:
            if tmr.handle.pointer in timers_ready:
                self._run_timer(tmr, node)
        for sub, node in subs:
            if sub.handle.pointer in subs_ready:
                self._drain(sub, node)
        for srv, node in services:
            if srv.handle.pointer in services_ready:
                self._run_handler(srv, node, self._take_service)
        for cli, node in clients:
            if cli.handle.pointer in clients_ready:
                self._run_handler(cli, node, self._take_client)
        for gc, node in guards:
            if gc.handle.pointer in guards_ready and gc.callback is not None:
                self._run_handler(gc, node, self._take_guard_condition)
        for wt, node in ready_waitables:
            self._run_handler(wt, node, self._take_waitable)
        self._run_tasks()

    def spin_once_until_future_complete(self, future, timeout_sec=None) -> None:
        """As spin_once (the future wakes this executor through its done callback)."""
        if hasattr(timeout_sec, 'timeout'):
            timeout_sec = timeout_sec.timeout
        self.spin_once(timeout_sec)

    # --- fast path -------------------------------------------------------------
    def _run_timer(self, tmr, node) -> None:
        try:
            with tmr.handle:
                if not tmr.handle.is_timer_ready():
                    return
                tmr.handle.call_timer()
        except InvalidHandle:
            return
        result = tmr.callback()
        if inspect.isawaitable(result):
            self.create_task(result)

    def _drain(self, sub, node) -> None:
        with_info = sub._callback_type is not Subscription.CallbackType.MessageOnly
        callback = sub.callback
        health = attach_health(sub, node)
        taken_count = 0
        for _ in range(self.max_takes_per_wait):
            try:
                more, taken = take_checked(sub, health)
            except InvalidHandle:
                return
            if not more:
                break
            taken_count += 1
            if taken is None:
                continue  # dropped and counted by take_checked
            result = callback(*taken) if with_info else callback(taken[0])
            if inspect.isawaitable(result):
                self.create_task(result)
        _count_queue_full(sub, health, taken_count)

    # --- everything else: rclpy's own handlers ---------------------------------
    def _run_handler(self, entity, node, take) -> None:
        handler = self._make_handler(entity, node, take)
        handler()
        exc = handler.exception()
        if exc is not None:
            raise exc

    def _run_tasks(self) -> None:
        with self._tasks_lock:
            pending: List = list(self._tasks)
        if not pending:
            return
        for task, _entity, _node in pending:
            if not task.executing() and not task.done():
                task()
                if task.exception() is not None:
                    raise task.exception()
        with self._tasks_lock:
            self._tasks = [t for t in self._tasks if not t[0].done()]


def _count_queue_full(sub, health, taken_count: int) -> None:
    """One ``queue_full`` event when a pass took a whole keep-last history.

    rmw keeps no count of the samples a keep-last reader overwrote, so (as on the
    Cyclone path) a pass that found the history full says "at least one sample may
    have been overwritten"; a reader that keeps up counts nothing.
    """
    qos = sub.qos_profile
    if qos.history != HistoryPolicy.KEEP_LAST or qos.depth < 1 or taken_count < qos.depth:
        return
    health.drop(QUEUE_FULL, f'a take found the keep-last {qos.depth} reader queue full: '
                'samples may have been overwritten before the executor took them')
