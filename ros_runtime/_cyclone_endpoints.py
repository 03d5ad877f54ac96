"""Topic endpoints and timers of a Cyclone DDS node: Publisher, Subscription, Timer.

A Publisher is a DDS DataWriter and a Subscription a DataReader on
``rt/<fully qualified topic>``, of the type ``pkg::msg::dds_::Name_``, with
the type's REP-2011 hash in USER_DATA. Nodes create them
(``node.create_publisher`` ...); the executor takes a subscription's samples
and runs due timers on the spinning thread.

A Subscription takes raw samples and decodes them itself
(:mod:`ros_runtime._cdr_decode`), so a malformed sample is dropped and
counted (``subscription.drop_counts``) instead of raising inside the take:
nothing a peer sends can end the executor.

No Python runs on a DDS thread for a subscription: it has no listener (the
executor waits on its read condition). A Python listener would deadlock a
process that writes to a topic it reads while another process writes there
too: ``dds_write`` holds the GIL while local delivery waits for the reader's
listener to finish, and the listener, on a DDS receive thread, waits for the
GIL (``dds_delete`` of the reader waits for it the same way). So a keep-last
reader counts what its history may have lost without counting arrivals:

- ``queue_full``: takes that found the history of an instance full (as many
  samples as the keep-last depth): at least one sample may have been
  overwritten before the executor took them. It counts events, not samples;
  a flood over the depth makes it grow, a reader that keeps up leaves it 0.
- ``queue_overflow``: samples overwritten exactly (arrivals minus takes),
  only with ``count_arrivals=True`` (opt-in, see :class:`Subscription`).
"""
import time
from typing import Any, Callable, Dict, List, Optional

from cyclonedds._clayer import ddspy_take
from cyclonedds.core import (DDSException, InstanceState, Listener, ReadCondition, SampleState,
                             ViewState)
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader

from deformable_haptics_common.validation import check_real
from ros_runtime import rosargs
from ros_runtime._cdr_decode import DecodeError, DropReason, deserialize
from ros_runtime._cyclone_context import TAKE_BATCH, dds_qos, gid_of
from ros_runtime.input_health import (QUEUE_FULL, QUEUE_OVERFLOW, SAMPLE_LOST,
                                      SAMPLE_REJECTED, InputHealth)
from ros_runtime.qos import HistoryPolicy, QoSProfile
from ros_runtime.typehash import type_hash

__all__ = ['Publisher', 'Subscription', 'Timer', 'MAX_STRING_BYTES']

MAX_STRING_BYTES = 65536
"""Default longest string a subscription accepts [bytes] (``subscription.max_string_bytes``)."""
STATUS_POLL_S = 1.0
"""How often a subscription reads its DDS sample-lost / rejected statuses [s]."""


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


class _ArrivalCounter(Listener):
    """Counts every sample the reader receives (on a DDS thread): ``count_arrivals`` only."""

    def __init__(self):
        super().__init__()
        self.arrived = 0

    def on_data_available(self, reader) -> None:
        self.arrived += 1


class Subscription:
    """A ROS 2 subscription (DDS DataReader on ``rt/<topic>``).

    Args:
        node: the node that owns it (``node.create_subscription`` makes it).
        msg_type: a ros_runtime.msgs class.
        topic_name: fully qualified topic name.
        callback: ``callback(msg)``, run by the executor for each sample.
        qos: the QoS profile of the reader.
        count_arrivals: also count ``queue_overflow`` exactly, with a DDS
            data-available listener that runs Python on a DDS thread for
            every sample that arrives (a GIL round trip per sample, which
            slows the whole process under a flood). Never on a topic this
            process also writes while another process writes there: the
            writer and the listener deadlock on the GIL. For tests and
            benchmarks; default off.

    Attributes:
        max_string_bytes: longest string a sample may hold [bytes]; longer ones
            are dropped as ``string_size`` (None: no limit). Default
            :data:`MAX_STRING_BYTES`.
        health: its :class:`ros_runtime.input_health.InputHealth`.
    """

    def __init__(self, node, msg_type: type, topic_name: str,
                 callback: Callable[[Any], None], qos: QoSProfile, *,
                 count_arrivals: bool = False):
        self.node = node
        self.msg_type = msg_type
        self.topic_name = topic_name
        self.callback = callback
        self.qos_profile = qos
        self.max_string_bytes: Optional[int] = MAX_STRING_BYTES
        self.health = self._rt_health = InputHealth(topic_name, node.get_logger())
        topic = node.context.topic(rosargs.dds_topic_name(topic_name), msg_type)
        self._arrivals = _ArrivalCounter() if count_arrivals else None
        self._taken = 0
        self._overwritten = 0
        self._next_status_poll = 0.0
        keep_last = qos.history is HistoryPolicy.KEEP_LAST
        self._full_depth = qos.depth if keep_last and qos.depth > 0 else None
        # One take can see a whole history, so a full one shows as `depth` samples.
        self._batch = max(TAKE_BATCH, self._full_depth or 0)
        self._reader = DataReader(node.context.dds_subscriber, topic,
                                  qos=dds_qos(qos, type_hash_text=type_hash(msg_type)),
                                  listener=self._arrivals)
        self.condition = ReadCondition(
            self._reader, SampleState.NotRead | ViewState.Any | InstanceState.Any)
        self.gid = gid_of(self._reader)

    @property
    def drop_counts(self) -> Dict[str, int]:
        """{reason: samples dropped or lost} since creation (see :mod:`.input_health`)."""
        self._poll_statuses()
        return self.health.counts

    def get_publisher_count(self) -> int:
        """Number of matched publications (DDS writers) right now."""
        if self._reader is None:
            return 0
        return int(self._reader.get_subscription_matched_status().current_count)

    def take(self) -> List[Any]:
        """Take up to a batch of new samples: the valid, decodable ones.

        A sample that does not decode is dropped and counted by reason; this
        never raises for what a peer sent.
        """
        reader = self._reader
        if reader is None:
            return []
        arrived = None if self._arrivals is None else self._arrivals.arrived
        raw = ddspy_take(reader._ref, self.condition.mask, self._batch)
        if isinstance(raw, int):  # a DDS error code: the reader is going away
            return []
        self._taken += len(raw)
        samples = []
        for data, info in raw:
            if not info.valid_data:
                continue
            try:
                msg = deserialize(self.msg_type, data, max_string_bytes=self.max_string_bytes)
            except DecodeError as exc:
                self.health.drop(exc.reason, str(exc))
                continue
            except Exception as exc:  # noqa: BLE001 - a decoder bug must not end spin
                self.health.drop(DropReason.MALFORMED, f'{type(exc).__name__}: {exc}')
                continue
            msg.sample_info = info
            samples.append(msg)
        if self._full_depth is not None and len(raw) >= self._full_depth:
            self._count_full(raw)
        if arrived is not None and len(raw) < self._batch:
            self._count_overwritten(arrived)  # drained: arrivals are taken or overwritten
        if time.monotonic() >= self._next_status_poll:
            self._poll_statuses()
        return samples

    def _count_full(self, raw) -> None:
        """Count a ``queue_full`` per instance whose whole keep-last history this take got."""
        per_instance: Dict[int, int] = {}
        for _, info in raw:
            handle = info.instance_handle
            per_instance[handle] = per_instance.get(handle, 0) + 1
        full = sum(1 for n in per_instance.values() if n >= self._full_depth)
        self.health.drop(QUEUE_FULL, f'a take found the keep-last {self._full_depth} reader '
                         'queue full: samples may have been overwritten before the executor '
                         'took them', full)

    def _count_overwritten(self, arrived: int) -> None:
        overwritten = arrived - self._taken
        if overwritten > self._overwritten:
            depth = self.qos_profile.depth
            self.health.drop(QUEUE_OVERFLOW, f'samples overwritten in the keep-last {depth} '
                             'reader queue before the executor took them',
                             overwritten - self._overwritten)
            self._overwritten = overwritten

    def _poll_statuses(self) -> None:
        reader = self._reader
        if reader is None:
            return
        self._next_status_poll = time.monotonic() + STATUS_POLL_S
        try:
            lost = reader.get_sample_lost_status().total_count
            rejected = reader.get_sample_rejected_status().total_count
        except DDSException:
            return
        self.health.set_total(SAMPLE_LOST, lost, 'DDS reported samples lost on the way')
        self.health.set_total(SAMPLE_REJECTED, rejected,
                              'DDS rejected samples (reader resource limits)')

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
