"""rclpy-shaped node loggers for the Cyclone DDS backend.

Lines look like rcutils' default console format and go to stderr::

    [WARN] [1712345678.123456789] [simulator]: step took 3.1 ms

A node's logger (and its children) also hands every line it writes to a
sink, which publishes it on ``/rosout`` as rcl does; suppressed lines
(below the level, throttled, once, skip_first) are neither written nor
published.
"""
import sys
import threading
import time
from typing import Callable, Dict, Optional, Tuple

from ros_runtime.rosargs import LogLevel

__all__ = ['RcutilsLogger', 'set_logger_levels', 'get_logger', 'LogSink']

LogSink = Callable[[str, LogLevel, int, str, str, str, int], None]
"""``sink(logger_name, level, stamp_ns, message, file, function, line)``."""

_levels: Dict[str, LogLevel] = {}
_default_level = LogLevel.INFO
_lock = threading.Lock()


def set_logger_levels(levels: Dict[str, LogLevel]) -> None:
    """Apply ``--log-level`` rules ('' is the default level)."""
    global _default_level
    for name, level in levels.items():
        if name == '':
            _default_level = level
        else:
            _levels[name] = level


class RcutilsLogger:
    """A named logger with rclpy's methods (debug ... fatal, throttling, once).

    Args:
        name: logger name, usually the node name.
    """

    def __init__(self, name: str = ''):
        self.name = name
        self._last: Dict[Tuple[object, int], float] = {}
        self._seen: Dict[Tuple[object, int], int] = {}
        self._level: Optional[LogLevel] = None
        self._sink: Optional[LogSink] = None

    def get_child(self, name: str) -> 'RcutilsLogger':
        """Logger ``<this>.<name>`` (published on /rosout like its parent)."""
        child = RcutilsLogger(f'{self.name}.{name}' if self.name else name)
        child._sink = self._sink
        return child

    def set_sink(self, sink: Optional[LogSink]) -> None:
        """Also hand each written line to ``sink`` (None: stop)."""
        self._sink = sink

    def set_level(self, level) -> None:
        """Set this logger's threshold (a LogLevel or its name)."""
        self._level = LogLevel[level.upper()] if isinstance(level, str) else LogLevel(level)

    def get_effective_level(self) -> LogLevel:
        """Threshold in force: own, then --log-level for the name, then the default."""
        if self._level is not None:
            return self._level
        return _levels.get(self.name, _default_level)

    def is_enabled_for(self, level: LogLevel) -> bool:
        """Whether a message of ``level`` would be written."""
        return level >= self.get_effective_level()

    def log(self, message, level: LogLevel, *, throttle_duration_sec: Optional[float] = None,
            once: bool = False, skip_first: bool = False, **_ignored) -> bool:
        """Write ``message`` at ``level``; returns whether it was written."""
        if not self.is_enabled_for(level):
            return False
        if throttle_duration_sec is not None or once or skip_first:
            frame = sys._getframe(2)
            key = (frame.f_code, frame.f_lineno)
            with _lock:
                count = self._seen.get(key, 0)
                self._seen[key] = count + 1
                if once and count > 0:
                    return False
                if skip_first and count == 0:
                    return False
                if throttle_duration_sec is not None:
                    now = time.monotonic()
                    last = self._last.get(key)
                    if last is not None and now - last < throttle_duration_sec:
                        return False
                    self._last[key] = now
        stamp = time.time_ns()
        name = 'WARN' if level is LogLevel.WARN else level.name
        sys.stderr.write(f'[{name}] [{stamp // 1_000_000_000}.{stamp % 1_000_000_000:09d}] '
                         f'[{self.name}]: {message}\n')
        sys.stderr.flush()
        sink = self._sink
        if sink is not None:
            frame = sys._getframe(1)
            while frame is not None and frame.f_code.co_filename == __file__:
                frame = frame.f_back
            code = frame.f_code if frame is not None else None
            sink(self.name, level, stamp, str(message), code.co_filename if code else '',
                 code.co_name if code else '', frame.f_lineno if frame is not None else 0)
        return True

    def debug(self, message, **kwargs) -> bool:
        """Log at DEBUG."""
        return self.log(message, LogLevel.DEBUG, **kwargs)

    def info(self, message, **kwargs) -> bool:
        """Log at INFO."""
        return self.log(message, LogLevel.INFO, **kwargs)

    def warning(self, message, **kwargs) -> bool:
        """Log at WARN."""
        return self.log(message, LogLevel.WARN, **kwargs)

    warn = warning

    def error(self, message, **kwargs) -> bool:
        """Log at ERROR."""
        return self.log(message, LogLevel.ERROR, **kwargs)

    def fatal(self, message, **kwargs) -> bool:
        """Log at FATAL."""
        return self.log(message, LogLevel.FATAL, **kwargs)


def get_logger(name: str) -> RcutilsLogger:
    """A logger not tied to a node (rclpy.logging.get_logger)."""
    return RcutilsLogger(name)
