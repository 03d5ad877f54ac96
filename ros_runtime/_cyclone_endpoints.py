"""Topic endpoints and timers of a Cyclone DDS node: Publisher, Subscription, Timer.

A Publisher is a DDS DataWriter and a Subscription a DataReader on
``rt/<fully qualified topic>``, of the type ``pkg::msg::dds_::Name_``, with
the type's REP-2011 hash in USER_DATA. Nodes create them
(``node.create_publisher`` ...); the executor takes a subscription's samples
and runs due timers on the spinning thread.
"""
import time
from typing import Any, Callable, List, Optional

from cyclonedds.core import DDSException, InstanceState, ReadCondition, SampleState, ViewState
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader

from deformable_haptics_common.validation import check_real
from ros_runtime import rosargs
from ros_runtime._cyclone_context import TAKE_BATCH, dds_qos, gid_of
from ros_runtime.qos import QoSProfile
from ros_runtime.typehash import type_hash

__all__ = ['Publisher', 'Subscription', 'Timer']


class Publisher:
    """A ROS 2 publisher (DDS DataWriter on ``rt/<topic>``).

    Args:
        node: the node that owns it (``node.create_publisher`` makes it).
        msg_type: a ros_runtime.msgs class.
        topic_name: fully qualified topic name.
        qos: the QoS profile of the writer.
    """

    def __init__(self, node, msg_type: type, topic_name: str, qos: QoSProfile):
        self.node = node
        self.msg_type = msg_type
        self.topic_name = topic_name
        self.qos_profile = qos
        topic = node.context.topic(rosargs.dds_topic_name(topic_name), msg_type)
        self._writer = DataWriter(node.context.dds_publisher, topic,
                                  qos=dds_qos(qos, type_hash_text=type_hash(msg_type)))
        self.gid = gid_of(self._writer)

    def publish(self, msg) -> None:
        """Send ``msg`` (an instance of the publisher's message type).

        Raises:
            TypeError: wrong message type.
            RuntimeError: the publisher was destroyed.
        """
        if self._writer is None:
            raise RuntimeError(f'publisher on {self.topic_name} was destroyed')
        if type(msg) is not self.msg_type:
            raise TypeError(f'publish on {self.topic_name}: expected {self.msg_type.__name__}, '
                            f'got {type(msg).__name__}')
        try:
            self._writer.write(msg)
        except DDSException as exc:
            # A reliable write blocks at most RELIABLE_BLOCKING when a reader lags.
            if exc.code == DDSException.DDS_RETCODE_TIMEOUT:
                self.node.get_logger().warning(
                    f'publish on {self.topic_name}: a reliable reader is not keeping up; '
                    'sample dropped', throttle_duration_sec=1.0)
                return
            raise

    def get_subscription_count(self) -> int:
        """Number of matched subscriptions (DDS readers) right now."""
        if self._writer is None:
            return 0
        return int(self._writer.get_publication_matched_status().current_count)

    def wait_for_subscriptions(self, count: int = 1, timeout_sec: float = 5.0) -> bool:
        """Block (without polling DDS hard) until ``count`` readers matched; True on success."""
        deadline = time.monotonic() + timeout_sec
        while self.get_subscription_count() < count:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True

    def destroy(self) -> None:
        """Delete the DataWriter (also done by node.destroy_publisher)."""
        self.node.destroy_publisher(self)

    def _delete(self) -> None:
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.__del__()


class Subscription:
    """A ROS 2 subscription (DDS DataReader on ``rt/<topic>``).

    Args:
        node: the node that owns it (``node.create_subscription`` makes it).
        msg_type: a ros_runtime.msgs class.
        topic_name: fully qualified topic name.
        callback: ``callback(msg)``, run by the executor for each sample.
        qos: the QoS profile of the reader.
    """

    def __init__(self, node, msg_type: type, topic_name: str,
                 callback: Callable[[Any], None], qos: QoSProfile):
        self.node = node
        self.msg_type = msg_type
        self.topic_name = topic_name
        self.callback = callback
        self.qos_profile = qos
        topic = node.context.topic(rosargs.dds_topic_name(topic_name), msg_type)
        self._reader = DataReader(node.context.dds_subscriber, topic,
                                  qos=dds_qos(qos, type_hash_text=type_hash(msg_type)))
        self.condition = ReadCondition(
            self._reader, SampleState.NotRead | ViewState.Any | InstanceState.Any)
        self.gid = gid_of(self._reader)

    def get_publisher_count(self) -> int:
        """Number of matched publications (DDS writers) right now."""
        if self._reader is None:
            return 0
        return int(self._reader.get_subscription_matched_status().current_count)

    def take(self) -> List[Any]:
        """Take up to a batch of new samples (valid data only)."""
        if self._reader is None:
            return []
        samples = self._reader.take(N=TAKE_BATCH, condition=self.condition)
        return [s for s in samples if getattr(s, 'sample_info', None) is None
                or s.sample_info.valid_data]

    def destroy(self) -> None:
        """Delete the DataReader (also done by node.destroy_subscription)."""
        self.node.destroy_subscription(self)

    def _delete(self) -> None:
        reader, self._reader = self._reader, None
        if reader is not None:
            self.condition.__del__()
            reader.__del__()


class Timer:
    """A periodic callback run by spin; the first call is one period after creation.

    Args:
        node: the node that owns it (``node.create_timer`` makes it).
        period_sec: period [s], > 0.
        callback: ``callback()``.
        autostart: start now; False: canceled until ``reset()``.

    Raises:
        ValueError: a period that is not a positive finite number (the message
            names ``timer_period_sec``).
    """

    def __init__(self, node, period_sec: float, callback: Callable[[], None],
                 autostart: bool = True):
        period_sec = check_real('timer_period_sec', period_sec, lo=0.0, lo_open=True)
        self.node = node
        self.callback = callback
        self.timer_period_ns = max(1, int(round(period_sec * 1e9)))
        self._canceled = not autostart
        self._next_ns = time.monotonic_ns() + self.timer_period_ns

    def is_canceled(self) -> bool:
        """Whether cancel() was called (and not reset())."""
        return self._canceled

    def cancel(self) -> None:
        """Stop calling the callback."""
        self._canceled = True

    def reset(self) -> None:
        """Restart: next call one period from now."""
        self._canceled = False
        self._next_ns = time.monotonic_ns() + self.timer_period_ns
        self.node._rt_wake()

    def is_ready(self, now_ns: Optional[int] = None) -> bool:
        """Whether a call is due."""
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        return not self._canceled and now_ns >= self._next_ns

    def time_until_next_call(self) -> Optional[int]:
        """Nanoseconds until the next call (None when canceled)."""
        if self._canceled:
            return None
        return max(0, self._next_ns - time.monotonic_ns())

    def _advance(self, now_ns: int) -> None:
        # Like rclpy: missed periods are skipped, the phase is kept.
        self._next_ns += self.timer_period_ns
        if self._next_ns <= now_ns:
            missed = (now_ns - self._next_ns) // self.timer_period_ns + 1
            self._next_ns += missed * self.timer_period_ns

    def destroy(self) -> None:
        """Remove the timer from its node."""
        self.node.destroy_timer(self)

    def _delete(self) -> None:
        self._canceled = True
