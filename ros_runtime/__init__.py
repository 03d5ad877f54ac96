"""Runtime seam: write a node once, run it under rclpy or on bare Cyclone DDS.

With rclpy importable (a sourced ROS 2 Jazzy) the names below are plain
rclpy objects. Without it (or with ``DEFORMABLE_HAPTICS_BACKEND=cyclonedds``)
they come from a small runtime over Eclipse Cyclone DDS that is a ROS 2 peer
on the wire: same topic and type names, same CDR bytes, REP-2011 type
hashes, and ``ros_discovery_info`` so ``ros2 node list`` sees the node.

Usage::

    import sys
    import ros_runtime as rt
    from ros_runtime.msgs import PoseStamped, WrenchStamped

    class Simulator(rt.Node):
        def __init__(self):
            super().__init__('simulator')
            self.declare_parameter('dt', 0.001, rt.ParameterDescriptor(
                description='time step [s]', floating_point_range=(1e-5, 0.1)))
            self.feedback = self.create_publisher(WrenchStamped, 'haptic/feedback',
                                                  rt.QOS_SENSOR_DATA)
            self.create_subscription(PoseStamped, 'haptic/pose', self.on_pose,
                                     rt.QOS_SENSOR_DATA)
            self.create_timer(self.get_parameter('dt').value, self.step)

    def main(args=None):
        rt.init(args=sys.argv if args is None else args)
        node = None
        try:
            node = Simulator()
            rt.spin(node)            # Ctrl-C / SIGTERM return normally
        finally:
            if node is not None:
                node.destroy_node()
            rt.try_shutdown()

Public names: ``init(args=None)``, ``Node(name, *, namespace=None)``,
``spin(node)``, ``spin_once(node, timeout_sec=None)``,
``spin_until_future_complete(node, future, timeout_sec=None)``, ``try_shutdown()``,
``shutdown()``, ``ok()``, ``QOS_DEFAULT`` (keep-last 10, reliable, volatile),
``QOS_SENSOR_DATA`` (keep-last 5, best effort, volatile), ``QOS_SENSOR_STREAM``
(keep-last 50, best effort, volatile: a 1 kHz input read by a node that also
runs millisecond-long work), ``QOS_LATCHED``
(keep-last 1, reliable, transient-local), ``ParameterDescriptor(description=,
read_only=, floating_point_range=(lo, hi), integer_range=(lo, hi),
additional_constraints=)``, ``Parameter``, ``SetParametersResult``, ``Time``,
``Duration``, ``remove_ros_args(args)``, the exceptions
``InvalidParameterValueException`` / ``InvalidParameterTypeException``
raised for bad parameter values (the message names the parameter), and
``backend()`` -> ``'rclpy'`` or ``'cyclonedds'``. Message classes live in
``ros_runtime.msgs``.

Hostile input: no sample a peer sends can raise into spin. A sample that
does not decode (bad UTF-8, an unknown or unsupported encapsulation, a short
buffer, a length past the end, a string over ``max_string_bytes``) is
dropped, counted per subscription and reason, and warned about at most once
per 5 s per subscription (text shortened); lost samples, and full reader
queues that may have overwritten some, are counted too
(:mod:`ros_runtime.input_health`). ``drop_counts(node)`` ->
``{topic: {reason: n}}`` and ``subscription_drop_counts(sub)`` -> ``{reason:
n}`` read them on either backend, e.g. for diagnostics.

Security: ``init`` raises :class:`SecurityError` (one line naming the
variables) when ``ROS_SECURITY_ENABLE=true`` under
``ROS_SECURITY_STRATEGY=Enforce`` cannot be honoured, and warns under
Permissive (:mod:`ros_runtime.security`).
"""
import os as _os
from typing import Dict as _Dict

from ros_runtime._select import choose_backend as _choose_backend
from ros_runtime.input_health import health_of as _health_of
from ros_runtime.security import SecurityError  # noqa: F401

_BACKEND = _choose_backend(_os.environ)

if _BACKEND == 'rclpy':
    from ros_runtime._rclpy_backend import (  # noqa: F401
        Duration, InvalidParameterTypeException, InvalidParameterValueException, Node,
        Parameter, ParameterDescriptor, QOS_DEFAULT, QOS_LATCHED, QOS_SENSOR_DATA,
        QOS_SENSOR_STREAM, SetParametersResult, Time, init, ok, remove_ros_args, shutdown, spin,
        spin_once, spin_until_future_complete, try_shutdown)
else:
    from ros_runtime._cyclone_backend import (  # noqa: F401
        Node, init, ok, remove_ros_args, shutdown, spin, spin_once, spin_until_future_complete,
        try_shutdown)
    from ros_runtime.clock import Duration, Time  # noqa: F401
    from ros_runtime.parameters import (  # noqa: F401
        InvalidParameterTypeException, InvalidParameterValueException, Parameter,
        ParameterDescriptor, SetParametersResult)
    from ros_runtime.qos import (  # noqa: F401
        QOS_DEFAULT, QOS_LATCHED, QOS_SENSOR_DATA, QOS_SENSOR_STREAM)

__all__ = ['init', 'Node', 'spin', 'spin_once', 'spin_until_future_complete', 'try_shutdown',
           'shutdown', 'ok', 'QOS_DEFAULT', 'QOS_SENSOR_DATA', 'QOS_SENSOR_STREAM', 'QOS_LATCHED',
           'ParameterDescriptor', 'Parameter', 'SetParametersResult', 'Time', 'Duration',
           'remove_ros_args',
           'InvalidParameterValueException', 'InvalidParameterTypeException', 'backend',
           'PARAMETER_ERRORS', 'describe_parameter_error', 'SecurityError', 'drop_counts',
           'subscription_drop_counts']

# What a bad parameter raises on either backend (rclpy's parameter exceptions are
# not ValueError/TypeError; ours are both).
PARAMETER_ERRORS = (InvalidParameterValueException, InvalidParameterTypeException, ValueError,
                    TypeError)


def describe_parameter_error(exc: BaseException) -> str:
    """One line naming the parameter, the same on both backends.

    rclpy's messages end with ``': <name>'``; ours carry ``exc.name``.
    """
    text = str(exc)
    name = getattr(exc, 'name', None)
    if name is None and isinstance(exc, (InvalidParameterValueException,
                                         InvalidParameterTypeException)):
        head, sep, tail = text.rpartition(': ')
        if sep and tail and ' ' not in tail:
            name, text = tail, head
    if name and f'{name!r}' not in text and f'"{name}"' not in text:
        return f'parameter "{name}": {text}'
    return text


def backend() -> str:
    """'rclpy' or 'cyclonedds': the runtime in use (fixed at import)."""
    return _BACKEND


def subscription_drop_counts(subscription) -> _Dict[str, int]:
    """{reason: samples dropped or lost} of one subscription since it was created.

    Reasons: ``encapsulation``, ``truncated``, ``length``, ``utf8``,
    ``string_size``, ``bound``, ``malformed``, ``take_error`` (decoding), and
    ``queue_full`` (takes that found a keep-last queue full: events, not
    samples), ``queue_overflow``, ``sample_lost``, ``sample_rejected``
    (losses); only reasons with drops appear. Empty before the first spin
    under rclpy.
    """
    counts = getattr(subscription, 'drop_counts', None)  # Cyclone: polls DDS statuses too
    if isinstance(counts, dict):
        return counts
    health = _health_of(subscription)
    return {} if health is None else health.counts


def drop_counts(node) -> _Dict[str, _Dict[str, int]]:
    """{topic: {reason: samples}} of every subscription of ``node`` (topics with drops only)."""
    out: _Dict[str, _Dict[str, int]] = {}
    for subscription in node.subscriptions:
        counts = subscription_drop_counts(subscription)
        if counts:
            merged = out.setdefault(subscription.topic_name, {})
            for reason, n in counts.items():
                merged[reason] = merged.get(reason, 0) + n
    return out
