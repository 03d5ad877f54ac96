"""ROS 2 services and clients over Cyclone DDS, mapped as rmw_cyclonedds_cpp 2.2.2 does.

A service ``/simulator/get_parameters`` of type ``rcl_interfaces/srv/GetParameters``
is two DDS topics (rmw_node.cpp, ``rmw_init_cs``):

- ``rq/simulator/get_parametersRequest``, type
  ``rcl_interfaces::srv::dds_::GetParameters_Request_``: the client writes,
  the service reads;
- ``rr/simulator/get_parametersReply``, type
  ``rcl_interfaces::srv::dds_::GetParameters_Response_``: the service writes,
  every client reads and keeps the replies whose header names it.

Every sample starts with ``cdds_request_header_t`` (serdata.hpp): after the
4-byte XCDR1 encapsulation, ``uint64 guid`` and ``int64 seq`` in the host's
(little-endian) byte order, then the request or response struct. The client
puts the instance handle of its request writer in ``guid`` and a sequence
number in ``seq``; the service copies both into the reply (Serialization.cpp,
``serialize_top_level`` of a ``cdds_request_wrapper_t``). Being 16 bytes, the
header keeps the payload's 8-byte alignment, so the struct bytes are those of
the message alone.

Each reader and writer carries USER_DATA ``clientid=<id>;typehash=RIHS01_...;``
(or ``serviceid=``), with one id per client or service: the participant GUID
prefix (12 bytes) and a big-endian counter, printed in hex as rmw's
``csid_to_string``. A service replies only once it has matched the reply
reader whose ``clientid`` equals that of the request's writer (rmw blocks up
to 100 ms for it; here the reply waits, without blocking the executor, and
the executor retries it every :data:`PENDING_RETRY_S` until that reader has
matched or the wait is over). Both endpoints are
listed under the node in ``ros_discovery_info`` (request reader and reply
writer for a service; request writer and reply reader for a client), which
is what ``ros2 service list`` reads.

Requests and replies are taken on the thread that spins the node, which
waits on the endpoints' read conditions in its WaitSet. No DDS listener:
Python on a DDS thread deadlocks against a thread of this process that holds
the GIL in ``dds_write`` to a local reader (a client of a service in the same
process, replies every client of the service reads) or in ``dds_delete``,
both of which wait for the reader's listener to finish.
"""
import functools
import struct
import threading
import time
import types
import typing
from dataclasses import dataclass
from typing import Any, Callable, Dict, List, Optional, Tuple

from cyclonedds.core import (DDSException, InstanceState, Policy, ReadCondition, SampleState,
                             ViewState, WaitSet)
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.annotations import final
import cyclonedds.idl.types as idl_types
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader

from ros_runtime._codec import deserialize, serialize
from ros_runtime._cyclone_context import TAKE_BATCH, dds_qos, gid_of
from ros_runtime.qos import QoSProfile
from ros_runtime.typehash import type_hash

__all__ = ['REQUEST_HEADER', 'encode_with_header', 'decode_with_header', 'client_service_id',
           'client_service_id_text', 'user_data_value', 'request_topic_name',
           'reply_topic_name', 'QOS_SERVICES_DEFAULT', 'PENDING_RETRY_S', 'Future', 'Service',
           'Client']

REQUEST_HEADER = struct.Struct('<Qq')
"""cdds_request_header_t: uint64 guid (the client's request writer), int64 seq."""

QOS_SERVICES_DEFAULT = QoSProfile(depth=10)
"""rmw_qos_profile_services_default: keep-last 10, reliable, volatile."""

PENDING_RETRY_S = 0.01
"""How often the executor retries a reply that waits for the client's reply reader [s]."""

_CDR_LE = b'\x00\x01'
_REPLY_MATCH_WAIT_S = 2.0  # how long a reply waits for the client's reply reader
_PENDING_MAX = 256


def request_topic_name(service_name: str) -> str:
    """DDS topic of the requests of ``service_name`` (fully qualified)."""
    return 'rq' + service_name + 'Request'


def reply_topic_name(service_name: str) -> str:
    """DDS topic of the replies of ``service_name`` (fully qualified)."""
    return 'rr' + service_name + 'Reply'


def encode_with_header(guid: int, sequence_number: int, msg) -> bytes:
    """CDR of ``msg`` with the rmw_cyclonedds request header in front.

    Args:
        guid: the client's id (instance handle of its request writer), uint64.
        sequence_number: request sequence number, int64.
        msg: the request or response message.
    """
    body = serialize(msg)
    return body[:4] + REQUEST_HEADER.pack(guid, sequence_number) + body[4:]


def decode_with_header(cls: type, data: bytes) -> Tuple[int, int, Any]:
    """(guid, sequence number, message of ``cls``) from a request or reply sample.

    Raises:
        ValueError: not little-endian plain CDR, or too short for the header.
    """
    view = memoryview(data)
    if len(view) < 4 + REQUEST_HEADER.size or bytes(view[:2]) != _CDR_LE:
        raise ValueError(f'data: not a little-endian request/reply sample '
                         f'({bytes(view[:4]).hex()}, {len(view)} bytes)')
    guid, seq = REQUEST_HEADER.unpack_from(view, 4)
    body = bytes(view[:4]) + bytes(view[4 + REQUEST_HEADER.size:])
    return guid, seq, deserialize(cls, body)


def client_service_id(participant_guid: bytes, counter: int) -> bytes:
    """rmw_cyclonedds' client/service id: GUID prefix (12 bytes) + big-endian counter."""
    return bytes(participant_guid[:12]) + struct.pack('>I', counter & 0xFFFFFFFF)


def client_service_id_text(csid: bytes) -> str:
    """The id as rmw's csid_to_string prints it: hex, first byte width 2, dot-separated."""
    return f'{csid[0]:2x}' + ''.join(f'.{b:x}' for b in csid[1:])


def user_data_value(user_data: Optional[bytes], key: str) -> Optional[str]:
    """Value of ``key`` in a ``k=v;k2=v2;`` USER_DATA string (None if absent)."""
    if not user_data:
        return None
    for item in bytes(user_data).decode('utf-8', 'replace').split(';'):
        name, sep, value = item.partition('=')
        if sep and name == key:
            return value
    return None


def _endpoint_user_data(endpoint) -> Optional[bytes]:
    if endpoint is None:
        return None
    try:
        policy = endpoint.qos[Policy.Userdata]
    except (KeyError, TypeError):
        return None
    return None if policy is None else policy.data


@functools.lru_cache(maxsize=None)
def _wire_type(body_cls: type) -> type:
    """IdlStruct of the DDS sample: request header + the fields of ``body_cls``.

    cyclonedds-python derives the type information it sends in discovery
    from the annotations (header members, then the message's); the bytes
    come from :func:`encode_with_header`. The DDS type name is the message's.
    """
    annotations = {'request_header_guid': idl_types.uint64,
                   'request_header_seq': idl_types.int64}
    annotations.update(typing.get_type_hints(body_cls, include_extras=True))

    def body(namespace):
        namespace['__annotations__'] = annotations
        namespace['__module__'] = __name__
    cls = types.new_class(body_cls.__name__ + '_Wire', (IdlStruct,),
                          {'typename': body_cls.__idl_typename__}, body)
    cls = final(dataclass(cls))

    def _serialize(self, buffer=None, endianness=None, use_version_2=None) -> bytes:
        return encode_with_header(self.request_header_guid, self.request_header_seq, self.body)

    def _deserialize(klass, data, has_header=True, use_version_2=None):
        sample = klass.__new__(klass)
        try:
            sample.request_header_guid, sample.request_header_seq, sample.body = \
                decode_with_header(body_cls, data)
            sample.error = None
        except (ValueError, TypeError, IndexError, struct.error, UnicodeDecodeError) as exc:
            sample.request_header_guid = sample.request_header_seq = 0
            sample.body, sample.error = None, exc
        return sample

    cls.serialize = _serialize
    cls.deserialize = classmethod(_deserialize)
    return cls


def _wire_sample(wire_cls: type, guid: int, seq: int, msg):
    sample = wire_cls.__new__(wire_cls)
    sample.request_header_guid, sample.request_header_seq, sample.body = guid, seq, msg
    return sample


class Future:
    """Result of Client.call_async (the rclpy.task.Future subset: done, result, callbacks)."""

    def __init__(self):
        self._done = threading.Event()
        self._result = None
        self._exception: Optional[BaseException] = None
        self._cancelled = False
        self._callbacks: List[Callable[['Future'], None]] = []
        self._lock = threading.Lock()

    def done(self) -> bool:
        """Whether a result (or an exception, or cancel) is in."""
        return self._done.is_set()

    def cancelled(self) -> bool:
        """Whether cancel() was called before a result arrived."""
        return self._cancelled

    def result(self):
        """The response, or None while not done.

        Raises:
            BaseException: the exception set on the future.
        """
        if self._exception is not None:
            raise self._exception
        return self._result

    def exception(self) -> Optional[BaseException]:
        """The exception set on the future, if any."""
        return self._exception

    def cancel(self) -> None:
        """Stop waiting for the response."""
        self._settle(cancelled=True)

    def set_result(self, result) -> None:
        """Complete with ``result`` (ignored once done)."""
        self._settle(result=result)

    def set_exception(self, exception: BaseException) -> None:
        """Complete with ``exception`` (ignored once done)."""
        self._settle(exception=exception)

    def add_done_callback(self, callback: Callable[['Future'], None]) -> None:
        """Call ``callback(future)`` when done (now, if already done)."""
        with self._lock:
            if not self._done.is_set():
                self._callbacks.append(callback)
                return
        callback(self)

    def wait(self, timeout_sec: Optional[float] = None) -> bool:
        """Block until done or ``timeout_sec`` [s] passed; True if done."""
        return self._done.wait(timeout_sec)

    def _settle(self, *, result=None, exception=None, cancelled=False) -> None:
        with self._lock:
            if self._done.is_set():
                return
            self._result, self._exception, self._cancelled = result, exception, cancelled
            self._done.set()
            callbacks, self._callbacks = self._callbacks, []
        for callback in callbacks:
            callback(self)


class _Endpoint:
    """Common part of Service and Client: one reader and one writer with a shared id."""

    is_service = False

    def __init__(self, node, srv_type: type, service_name: str, qos: QoSProfile,
                 reader_body: type, writer_body: type, reader_topic: str, writer_topic: str):
        if not (hasattr(srv_type, 'Request') and hasattr(srv_type, 'Response')):
            raise TypeError(f'srv_type: {srv_type!r} is not a service type '
                            '(with .Request and .Response)')
        self.node = node
        self.srv_type = srv_type
        self.srv_name = service_name
        self.qos_profile = qos
        context = node.context
        self.csid = client_service_id(context.participant.guid.bytes,
                                      context.next_client_service_number())
        key = 'serviceid' if self.is_service else 'clientid'
        self.csid_text = client_service_id_text(self.csid)
        extra = f'{key}={self.csid_text};'
        self._reader_type = _wire_type(reader_body)
        self._writer_type = _wire_type(writer_body)
        self._reader = DataReader(
            context.dds_subscriber, context.topic(reader_topic, self._reader_type),
            qos=dds_qos(qos, type_hash_text=type_hash(reader_body), extra_user_data=extra))
        self._writer = DataWriter(
            context.dds_publisher, context.topic(writer_topic, self._writer_type),
            qos=dds_qos(qos, type_hash_text=type_hash(writer_body), extra_user_data=extra))
        self._condition = ReadCondition(
            self._reader, SampleState.NotRead | ViewState.Any | InstanceState.Any)
        self.reader_gid = gid_of(self._reader)
        self.writer_gid = gid_of(self._writer)
        self._lock = threading.Lock()

    @property
    def condition(self) -> ReadCondition:
        """The read condition of the endpoint's reader (new samples), for a WaitSet."""
        return self._condition

    @property
    def waits_for_match(self) -> bool:
        """Whether replies wait for a client's reply reader (the executor retries them)."""
        return False

    def has_work(self) -> bool:
        """Whether ``_process`` has something to do (new samples, or replies to retry)."""
        if self._reader is None:
            return False
        try:
            return self.waits_for_match or bool(self._condition.is_triggered())
        except DDSException:
            return False

    def _take(self) -> List[Any]:
        reader = self._reader
        if reader is None:
            return []
        try:
            samples = reader.take(N=TAKE_BATCH, condition=self._condition)
        except DDSException:
            return []
        return [s for s in samples if getattr(s, 'sample_info', None) is not None
                and s.sample_info.valid_data]

    def _warn(self, text: str) -> None:
        self.node.get_logger().warning(f'{self.srv_name}: {text}', throttle_duration_sec=5.0)

    def _delete(self) -> None:
        reader, writer = self._reader, self._writer
        self._reader = self._writer = None
        if reader is not None:
            self._condition.__del__()
            reader.__del__()
        if writer is not None:
            writer.__del__()


class Service(_Endpoint):
    """A ROS 2 service server: ``callback(request, response) -> response`` on the spin thread.

    Create with ``node.create_service(srv_type, name, callback)``.
    """

    is_service = True

    def __init__(self, node, srv_type: type, service_name: str,
                 callback: Callable[[Any, Any], Any], qos: QoSProfile):
        super().__init__(node, srv_type, service_name, qos, srv_type.Request, srv_type.Response,
                         request_topic_name(service_name), reply_topic_name(service_name))
        self.callback = callback
        # Replies waiting for the client's reply reader: (deadline, writer handle, sample).
        self._pending: List[Tuple[float, int, Any]] = []

    @property
    def waits_for_match(self) -> bool:
        """Whether replies wait for a client's reply reader (the executor retries them)."""
        return bool(self._pending)

    def _process(self) -> bool:
        """Answer what arrived and retry held replies; True if a callback ran."""
        ran = False
        if self._pending:
            self._flush_pending()
        for sample in self._take():
            if sample.error is not None:
                self._warn(f'dropped a malformed request: {sample.error}')
                continue
            try:
                response = self.callback(sample.body, self.srv_type.Response())
            except Exception as exc:  # noqa: BLE001 - a callback error must not end spin
                self._warn(f'service callback raised {type(exc).__name__}: {exc}; no reply sent')
                continue
            ran = True
            if type(response) is not self.srv_type.Response:
                self._warn(f'service callback returned {type(response).__name__}, expected '
                           f'{self.srv_type.Response.__name__}; no reply sent')
                continue
            reply = _wire_sample(self._writer_type, sample.request_header_guid,
                                 sample.request_header_seq, response)
            self._send(reply, sample.sample_info.publication_handle,
                       time.monotonic() + _REPLY_MATCH_WAIT_S)
        return ran

    def _client_state(self, request_writer: int) -> str:
        """'yes', 'maybe' or 'gone' as rmw's check_for_response_reader."""
        try:
            writer_data = self._reader.get_matched_publication_data(request_writer)
        except DDSException:
            writer_data = None
        if writer_data is None:
            return 'gone'
        clientid = user_data_value(_endpoint_user_data(writer_data), 'clientid')
        if clientid is None:
            return 'yes'  # a client without an id: assume all is well, as rmw does
        try:
            handles = self._writer.get_matched_subscriptions()
        except DDSException:
            return 'maybe'
        for handle in handles:
            try:
                reader_data = self._writer.get_matched_subscription_data(handle)
            except DDSException:
                continue
            if user_data_value(_endpoint_user_data(reader_data), 'clientid') == clientid:
                return 'yes'
        return 'maybe'

    def _send(self, reply, request_writer: int, deadline: float) -> None:
        state = self._client_state(request_writer)
        if state == 'yes':
            try:
                self._writer.write(reply)
            except DDSException as exc:
                self._warn(f'reply not sent: {exc}')
        elif state == 'maybe':
            if len(self._pending) >= _PENDING_MAX:
                self._warn('too many replies wait for their clients; dropped the oldest')
                self._pending.pop(0)
            self._pending.append((deadline, request_writer, reply))

    def _flush_pending(self) -> None:
        pending, self._pending = self._pending, []
        now = time.monotonic()
        for deadline, request_writer, reply in pending:
            if now > deadline:
                self._warn("a reply was dropped: the client's reply reader never matched")
                continue
            self._send(reply, request_writer, deadline)

    def destroy(self) -> None:
        """Remove the service from its node."""
        self.node.destroy_service(self)


class Client(_Endpoint):
    """A ROS 2 service client (rclpy's shape: wait_for_service, call_async, call).

    Create with ``node.create_client(srv_type, name)``. Replies are taken by
    the executor spinning the node, or by ``call`` itself.
    """

    def __init__(self, node, srv_type: type, service_name: str, qos: QoSProfile):
        super().__init__(node, srv_type, service_name, qos, srv_type.Response, srv_type.Request,
                         reply_topic_name(service_name), request_topic_name(service_name))
        self._guid = self._writer.get_instance_handle() & 0xFFFFFFFFFFFFFFFF
        self._sequence_number = 0
        self._futures: Dict[int, Future] = {}

    def service_is_ready(self) -> bool:
        """Whether a server is matched both ways (rmw's check_for_service_reader_writer)."""
        if self._writer is None:
            return False
        try:
            readers = self._writer.get_matched_subscriptions()
            writers = self._reader.get_matched_publications()
        except DDSException:
            return False
        service_ids = set()
        for handle in readers:
            value = user_data_value(_endpoint_user_data(
                self._writer.get_matched_subscription_data(handle)), 'serviceid')
            if value is not None:
                service_ids.add(value)
        if not service_ids:
            return bool(readers) and bool(writers)
        return any(user_data_value(_endpoint_user_data(
            self._reader.get_matched_publication_data(handle)), 'serviceid') in service_ids
            for handle in writers)

    def wait_for_service(self, timeout_sec: Optional[float] = None) -> bool:
        """Block until the service is available or ``timeout_sec`` [s] passed (None: forever)."""
        deadline = None if timeout_sec is None else time.monotonic() + timeout_sec
        while not self.service_is_ready():
            if self.node.context.is_shutdown:
                return False
            if deadline is not None and time.monotonic() >= deadline:
                return False
            time.sleep(0.01)  # discovery is slow; rclpy polls at 0.1 s
        return True

    def call_async(self, request) -> Future:
        """Send ``request``; the returned future completes when the reply is taken.

        Raises:
            TypeError: ``request`` is not of the service's Request type.
            RuntimeError: the client was destroyed.
        """
        if type(request) is not self.srv_type.Request:
            raise TypeError(f'request: expected {self.srv_type.Request.__name__}, '
                            f'got {type(request).__name__}')
        if self._writer is None:
            raise RuntimeError(f'client of {self.srv_name} was destroyed')
        future = Future()
        with self._lock:
            self._sequence_number += 1
            seq = self._sequence_number
            self._futures[seq] = future
        future.add_done_callback(lambda f, seq=seq: self._forget(seq))
        self._writer.write(_wire_sample(self._writer_type, self._guid, seq, request))
        return future

    def call(self, request, timeout_sec: Optional[float] = None):
        """Send ``request`` and wait for the reply [s]; None on timeout.

        Works whether or not another thread spins the node: this thread
        waits on the reply reader itself.
        """
        future = self.call_async(request)
        deadline = None if timeout_sec is None else time.monotonic() + timeout_sec
        waitset = WaitSet(self.node.context.participant)
        waitset.attach(self._condition)
        try:
            while not future.done():
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    future.cancel()
                    return None
                self._process()
                if future.done():
                    break
                waitset.wait(int(min(remaining if remaining is not None else 0.1, 0.1) * 1e9))
        finally:
            waitset.detach(self._condition)
            waitset.__del__()
        return future.result()

    def remove_pending_request(self, future: Future) -> None:
        """Stop waiting for the reply of ``future``."""
        future.cancel()

    def _forget(self, seq: int) -> None:
        with self._lock:
            self._futures.pop(seq, None)

    def _process(self) -> bool:
        """Complete the futures of the replies addressed to this client."""
        ran = False
        for sample in self._take():
            if sample.error is not None:
                self._warn(f'dropped a malformed reply: {sample.error}')
                continue
            if sample.request_header_guid != self._guid:
                continue  # another client's reply
            with self._lock:
                future = self._futures.get(sample.request_header_seq)
            if future is not None:
                future.set_result(sample.body)
                ran = True
        return ran

    def destroy(self) -> None:
        """Remove the client from its node."""
        self.node.destroy_client(self)
