"""/rosout for the Cyclone DDS backend: each written log line as rcl_interfaces/msg/Log.

rcl gives every node a ``/rosout`` publisher (rcl_logging_rosout.c) with
``rcl_qos_profile_rosout_default``: reliable, transient-local, keep-last
1000, lifespan 10 s. ``Log.name`` is the logger's name (``simulator``, or
``simulator.child`` for a child logger), the stamp is the wall-clock time of
the line, and file, function and line name the caller.
"""
import threading

from ros_runtime._idl_msgs import Time
from ros_runtime._idl_rcl_interfaces import Log
from ros_runtime.rosargs import LogLevel

__all__ = ['RosoutSink']


class RosoutSink:
    """A log sink (see ``_logging.LogSink``) that publishes on a /rosout publisher.

    Args:
        publisher: a Cyclone backend Publisher of rcl_interfaces/msg/Log.
    """

    def __init__(self, publisher):
        self._publisher = publisher
        self._busy = threading.local()

    def __call__(self, logger_name: str, level: LogLevel, stamp_ns: int, message: str,
                 file: str, function: str, line: int) -> None:
        if getattr(self._busy, 'active', False):
            return  # a line logged while publishing one (e.g. a slow reader): stderr only
        self._busy.active = True
        try:
            self._publisher.publish(Log(
                stamp=Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000),
                level=int(level), name=logger_name, msg=message, file=file,
                function=function, line=max(0, min(int(line), 0xFFFFFFFF))))
        except Exception:  # noqa: BLE001 - logging must never raise into the caller
            pass
        finally:
            self._busy.active = False
