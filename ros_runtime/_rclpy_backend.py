"""The rclpy backend: the seam's names mapped onto plain rclpy.

This module, ``_rclpy_executor`` and ``_rclpy_input`` are the only ones of
the project that import rclpy.
"""
import os
import signal
import threading
import time
import weakref

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.logging import get_logger
from rclpy.exceptions import (InvalidParameterTypeException,  # noqa: F401 - re-exported
                              InvalidParameterValueException)
from rclpy.node import Node  # noqa: F401 - re-exported
from rclpy.parameter import Parameter  # noqa: F401 - re-exported
from rclpy.signals import SignalHandlerOptions
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from rclpy.time import Time  # noqa: F401 - re-exported
from rclpy.utilities import remove_ros_args  # noqa: F401 - re-exported
from rcl_interfaces.msg import FloatingPointRange, IntegerRange
from rcl_interfaces.msg import ParameterDescriptor as _ParameterDescriptorMsg
from rcl_interfaces.msg import SetParametersResult  # noqa: F401 - re-exported

from ros_runtime import _stop_signals, security
from ros_runtime._rclpy_executor import LeanExecutor
from ros_runtime.hang_watchdog import HangWatchdog, timeout_from_env

__all__ = ['init', 'shutdown', 'try_shutdown', 'ok', 'Node', 'spin', 'spin_once',
           'spin_until_future_complete', 'QOS_DEFAULT', 'QOS_SENSOR_DATA', 'QOS_SENSOR_STREAM',
           'QOS_LATCHED', 'ParameterDescriptor', 'Parameter',
           'SetParametersResult', 'Time', 'Duration', 'remove_ros_args',
           'InvalidParameterValueException', 'InvalidParameterTypeException']

QOS_DEFAULT = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
QOS_SENSOR_DATA = qos_profile_sensor_data
QOS_SENSOR_STREAM = QoSProfile(depth=50, history=HistoryPolicy.KEEP_LAST,
                               reliability=ReliabilityPolicy.BEST_EFFORT,
                               durability=DurabilityPolicy.VOLATILE)
QOS_LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


_stop_requested = threading.Event()
_signal_received = threading.Event()     # a real SIGINT/SIGTERM, not request_stop()
_first_signal_s = [None]                  # its time.monotonic()
_executors: 'weakref.WeakSet' = weakref.WeakSet()
_spin_executors: 'weakref.WeakKeyDictionary' = weakref.WeakKeyDictionary()
_previous_handlers: dict = {}


def _on_signal(signum, frame) -> None:
    """SIGINT/SIGTERM: ask every spin to return; the context stays valid until try_shutdown.

    rclpy's own handlers shut the context down inside the signal, so a timer or
    reply callback that was running publishes on an invalid context and raises
    RCLError, and the node's final log lines and summary cannot reach /rosout.
    Stopping the loop first and shutting down afterwards makes SIGTERM and
    Ctrl-C normal exits.
    """
    _stop_requested.set()
    for executor in list(_executors):
        try:
            executor.wake()
        except Exception:  # noqa: BLE001 - an executor being destroyed
            pass


def _handle_signal(signum, frame) -> None:
    if _signal_received.is_set():
        if signum == signal.SIGINT and not _stop_signals.is_duplicate(_first_signal_s[0]):
            raise KeyboardInterrupt  # a later Ctrl-C interrupts a hanging clean-up
        return                       # the stopping signal's forwarded copy
    _first_signal_s[0] = time.monotonic()
    _signal_received.set()
    _on_signal(signum, frame)


def _install_signal_handlers() -> None:
    if threading.current_thread() is not threading.main_thread():
        return
    for signum in (signal.SIGINT, signal.SIGTERM):
        previous = signal.signal(signum, _handle_signal)
        _previous_handlers.setdefault(signum, previous)


def _restore_signal_handlers() -> None:
    if threading.current_thread() is not threading.main_thread():
        return
    if _signal_received.is_set():
        # Stopped on a signal: its forwarded copy must not kill the exiting process.
        _stop_signals.keep_duplicates_out(_first_signal_s[0], dict(_previous_handlers))
        _previous_handlers.clear()
        return
    for signum, previous in list(_previous_handlers.items()):
        signal.signal(signum, previous if previous is not None else signal.SIG_DFL)
    _previous_handlers.clear()


def init(args=None, **kwargs) -> None:
    """rclpy.init(args=args) with the seam's SIGINT/SIGTERM handling.

    Unless the caller passes ``signal_handler_options``, rclpy's handlers are
    not installed; ours make spin() return on SIGINT/SIGTERM and leave the
    context valid until try_shutdown(), as on the Cyclone backend.

    Raises:
        SecurityError: ``ROS_SECURITY_ENABLE=true`` under Enforce without the
            enclave's keys (rcl's own refusal is raised as one too); under
            Permissive a missing keystore is warned about, where rcl is silent.
    """
    ours = 'signal_handler_options' not in kwargs
    if ours:
        kwargs['signal_handler_options'] = SignalHandlerOptions.NO
    _stop_requested.clear()
    _signal_received.clear()
    _first_signal_s[0] = None
    request = security.SecurityRequest.from_environ(os.environ, _enclave_of(args))
    security.check_request(request, backend='rclpy', warn=get_logger('ros_runtime').warning)
    try:
        rclpy.init(args=args, **kwargs)
    except _rclpy.RCLError as exc:
        if 'SECURITY' in str(exc):  # rcl refused the keys: one line, not a traceback
            raise security.SecurityError(str(exc).split(', at ')[0]) from None
        raise
    if ours:
        _install_signal_handlers()


def _enclave_of(args):
    """The ``--enclave`` of ``args`` (None: the default ``/``)."""
    from ros_runtime import rosargs
    try:
        return rosargs.parse_ros_args(args)[0].enclave
    except ValueError:
        return None  # rcl reports malformed arguments itself


def shutdown() -> None:
    """rclpy.shutdown()."""
    _restore_signal_handlers()
    rclpy.shutdown()


def try_shutdown() -> None:
    """rclpy.try_shutdown()."""
    _restore_signal_handlers()
    rclpy.try_shutdown()


def ok() -> bool:
    """rclpy.ok(), and False once SIGINT/SIGTERM asked the nodes to stop."""
    return rclpy.ok() and not _stop_requested.is_set()


def _executor_for(node) -> LeanExecutor:
    executor = _spin_executors.get(node)
    if executor is None:
        executor = LeanExecutor(context=node.context)
        executor.add_node(node)
        _spin_executors[node] = executor
        _executors.add(executor)
    return executor


def spin(node) -> None:
    """Run the node's callbacks until SIGINT/SIGTERM or shutdown; both return normally.

    A loop that stops coming round is dumped and ended (:mod:`ros_runtime.hang_watchdog`).
    """
    executor = _executor_for(node)
    try:
        with HangWatchdog(timeout_from_env()) as watchdog:
            while ok():
                executor.spin_once(timeout_sec=0.1)
                watchdog.pet()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass


def spin_once(node, timeout_sec=None) -> None:
    """Run what is ready within ``timeout_sec``; Ctrl-C and shutdown return normally."""
    if not ok():
        return
    try:
        _executor_for(node).spin_once(timeout_sec=timeout_sec)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass


def request_stop() -> None:
    """Make spin() return as SIGTERM would (for embedding and tests)."""
    _on_signal(signal.SIGTERM, None)


def ParameterDescriptor(*, description: str = '', read_only: bool = False,  # noqa: N802
                        floating_point_range=None, integer_range=None,
                        additional_constraints: str = '', dynamic_typing: bool = False):
    """rcl_interfaces/msg/ParameterDescriptor from the seam's keyword arguments.

    Ranges are ``(lo, hi)`` or ``(lo, hi, step)``, inclusive.
    """
    descriptor = _ParameterDescriptorMsg(
        description=description, read_only=read_only,
        additional_constraints=additional_constraints, dynamic_typing=dynamic_typing)
    if floating_point_range is not None:
        lo, hi, *step = floating_point_range
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(lo), to_value=float(hi), step=float(step[0]) if step else 0.0)]
    if integer_range is not None:
        lo, hi, *step = integer_range
        descriptor.integer_range = [IntegerRange(
            from_value=int(lo), to_value=int(hi), step=int(step[0]) if step else 0)]
    return descriptor


def spin_until_future_complete(node, future, timeout_sec=None) -> None:
    """rclpy.spin_until_future_complete; Ctrl-C and shutdown return normally."""
    try:
        rclpy.spin_until_future_complete(node, future, timeout_sec=timeout_sec)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
