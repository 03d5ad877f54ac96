"""Checked takes for the rclpy backend: a malformed sample is dropped and counted, never raised.

rmw_cyclonedds hands rclpy what it can make of a sample: invalid UTF-8
becomes U+FFFD, and a short buffer or an XCDR2 header is taken as a message
of zeros (measured with Jazzy's rclpy 7.1 / rmw_cyclonedds 2.2). So the
LeanExecutor takes each sample serialised (:func:`take_checked`), checks the
encapsulation header (``00 01`` only: rmw cannot decode XCDR2), deserialises
it with rclpy (a short buffer raises there), and checks the message's
string fields outside sequences (U+FFFD: ``utf8``; longer than
``MAX_STRING_BYTES``: ``string_size``). Each drop is counted in the
subscription's :class:`~ros_runtime.input_health.InputHealth`
(``sub._rt_health``), and rmw's message-lost event adds ``sample_lost``.
"""
import functools
import importlib
import operator
from typing import Any, Callable, List, Optional, Tuple

from rclpy.event_handler import EventHandler, QoSSubscriptionEventType
from rclpy.serialization import deserialize_message

from ros_runtime._cdr_decode import ENCAPSULATION_NAMES, DropReason
from ros_runtime.input_health import SAMPLE_LOST, InputHealth

__all__ = ['MAX_STRING_BYTES', 'attach_health', 'take_checked', 'string_fields']

MAX_STRING_BYTES = 65536
"""Longest string field accepted [bytes], as the Cyclone backend's default."""


def _nested_class(type_name: str) -> Optional[type]:
    pkg, _, name = type_name.partition('/')
    try:
        return getattr(importlib.import_module(f'{pkg}.msg'), name)
    except (ImportError, AttributeError):
        return None


@functools.lru_cache(maxsize=None)
def string_fields(msg_type: type) -> Tuple[str, ...]:
    """Dotted paths of the string fields of ``msg_type`` that are not in a sequence or array."""
    paths: List[str] = []
    for name, kind in msg_type.get_fields_and_field_types().items():
        if kind == 'string' or kind.startswith('string<='):
            paths.append(name)
        elif '/' in kind and '<' not in kind and '[' not in kind:
            nested = _nested_class(kind)
            if nested is not None:
                paths.extend(f'{name}.{sub}' for sub in string_fields(nested))
    return tuple(paths)


@functools.lru_cache(maxsize=None)
def _string_getters(msg_type: type) -> Tuple[Tuple[str, Callable[[Any], str]], ...]:
    return tuple((path, operator.attrgetter(path)) for path in string_fields(msg_type))


def _check_strings(msg, limit: Optional[int]) -> Optional[Tuple[DropReason, str]]:
    for path, getter in _string_getters(type(msg)):
        text = getter(msg)
        if limit is not None and len(text) > limit // 4 and len(text.encode('utf-8')) > limit:
            return DropReason.STRING_SIZE, (f'{path}: string of {len(text.encode("utf-8"))} '
                                            f'bytes exceeds max_string_bytes {limit}')
        if '\ufffd' in text:
            return DropReason.UTF8, f'{path}: invalid UTF-8 (replaced by rmw): {text[:32]!r}'
    return None


def attach_health(sub, node) -> InputHealth:
    """Give ``sub`` its InputHealth and a message-lost event handler (once)."""
    health = getattr(sub, '_rt_health', None)
    if health is not None:
        return health
    health = sub._rt_health = InputHealth(sub.topic_name, node.get_logger())
    sub._rt_max_string_bytes = MAX_STRING_BYTES

    def on_lost(info) -> None:
        health.drop(SAMPLE_LOST, 'rmw reported messages lost on the way',
                    int(info.total_count_change))
    try:
        handler = EventHandler(
            callback_group=sub.callback_group, callback=on_lost,
            event_type=QoSSubscriptionEventType.RCL_SUBSCRIPTION_MESSAGE_LOST,
            parent_impl=sub.handle)
    except Exception as exc:  # noqa: BLE001 - an rmw without the event: count the rest
        node.get_logger().debug(f'{sub.topic_name}: no message-lost event ({exc})')
    else:
        node.add_waitable(handler)
    return health


def take_checked(sub, health: InputHealth) -> Tuple[bool, Optional[Tuple[Any, Any]]]:
    """Take one sample of ``sub``: (taken, (message, info) or None if it was dropped).

    ``taken`` is False when the queue was empty. Raises only what the handle
    raises when it is destroyed (rclpy's InvalidHandle).
    """
    try:
        with sub.handle:
            taken = sub.handle.take_message(sub.msg_type, True)
    except (UnicodeDecodeError, ValueError, TypeError, RuntimeError) as exc:
        health.drop(DropReason.TAKE_ERROR, f'{type(exc).__name__}: {exc}')
        return True, None
    if taken is None:
        return False, None
    data, info = taken
    if sub.raw:
        return True, (data, info)
    if len(data) < 4 or data[:2] != b'\x00\x01':
        name = ENCAPSULATION_NAMES.get(bytes(data[:2]), 'unknown')
        reason = DropReason.TRUNCATED if len(data) < 4 else DropReason.ENCAPSULATION
        health.drop(reason, f'data: expected a little-endian plain CDR header 00 01, got '
                    f'{bytes(data[:4]).hex(" ")} ({name}), {len(data)} bytes')
        return True, None
    try:
        msg = deserialize_message(data, sub.msg_type)
    except Exception as exc:  # noqa: BLE001 - rmw's RMWError and friends
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        reason = DropReason.TRUNCATED if 'invalid data size' in text else DropReason.MALFORMED
        health.drop(reason, f'{type(exc).__name__}: {text}')
        return True, None
    bad = _check_strings(msg, getattr(sub, '_rt_max_string_bytes', MAX_STRING_BYTES))
    if bad is not None:
        health.drop(*bad)
        return True, None
    return True, (msg, info)
