"""The test process as a participant of its module's domain, beside node processes.

One copy of what the wire and system tests share: joining the domain for a
module-scoped run (``ros_runtime`` initialised, os.environ restored after),
spinning a node until an event while the node processes are watched, and
:class:`Graph`, the ROS graph as a raw DDS participant reads it
(``ros_discovery_info`` plus the DDS built-in endpoint topics).
"""
from __future__ import annotations

import contextlib
import time

import pytest

from cyclonedds.builtin import (BuiltinDataReader, BuiltinTopicDcpsPublication,
                                BuiltinTopicDcpsSubscription)
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

import ros_runtime as rt
from ros_runtime import _idl_msgs

import node_processes


@contextlib.contextmanager
def joined_domain(domain_id: int, node_name: str):
    """``ros_runtime`` initialised in ``domain_id`` (no inherited DDS settings) for the
    block; shut down and os.environ restored after it.
    """
    with node_processes.domain_environ(domain_id):
        rt.init(args=[node_name])
        try:
            yield
        finally:
            rt.try_shutdown()


def spin_until(node, predicate, *, timeout_s: float, procs=(), each=None) -> bool:
    """Spin ``node`` (10 ms at a time) and call ``each()`` until ``predicate()`` holds or
    ``timeout_s`` [s] is over; predicate()'s last value.

    ``procs``: (Popen, log path) pairs of node processes that must stay up meanwhile;
    the test fails with the log of the first one that exits.
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        rt.spin_once(node, timeout_sec=0.01)
        if each is not None:
            each()
        if predicate():
            return True
        for proc, log in procs:
            if proc.poll() is not None:
                with open(log) as fh:
                    pytest.fail(f'{log}: process exited with {proc.returncode}: {fh.read()}')
    return predicate()


class Graph:
    """The ROS graph as a raw DDS participant sees it: ros_discovery_info + DCPS endpoints.

    Call :meth:`poll` while waiting; :meth:`node` then resolves a node's endpoint GIDs.
    """

    def __init__(self, domain_id: int):
        self.participant = DomainParticipant(domain_id)
        info = Topic(self.participant, 'ros_discovery_info', _idl_msgs.ParticipantEntitiesInfo)
        # The type has no key: one history for every participant, so keep them all (with
        # keep-last 1 one peer's update would overwrite another's before we take it).
        self._info = DataReader(self.participant, info, qos=Qos(
            Policy.Reliability.Reliable(max_blocking_time=0), Policy.Durability.TransientLocal,
            Policy.History.KeepAll))
        self._pubs = BuiltinDataReader(self.participant, BuiltinTopicDcpsPublication)
        self._subs = BuiltinDataReader(self.participant, BuiltinTopicDcpsSubscription)
        self.participants = {}        # participant GID bytes -> latest ParticipantEntitiesInfo
        self.endpoints = {}           # endpoint GUID bytes -> DcpsEndpoint

    def poll(self) -> None:
        """Take what discovery has announced since the last poll."""
        for sample in self._info.take(N=64):
            self.participants[bytes(sample.gid.data)] = sample
        for reader in (self._pubs, self._subs):
            for ep in reader.take(N=256):
                self.endpoints[ep.key.bytes] = ep

    def node(self, name: str, namespace: str = '/'):
        """{'participant', 'readers', 'writers'} with endpoints resolved by GID (None where
        not yet discovered), or None while the node is not listed.
        """
        for gid, info in self.participants.items():
            for n in info.node_entities_info_seq:
                if (n.node_namespace, n.node_name) == (namespace, name):
                    resolve = self.endpoints.get
                    return {'participant': gid,
                            'readers': [resolve(bytes(g.data)) for g in n.reader_gid_seq],
                            'writers': [resolve(bytes(g.data)) for g in n.writer_gid_seq]}
        return None

    def topics(self, name: str, namespace: str = '/') -> dict:
        """{'readers': [topic name], 'writers': [topic name]} of a complete node entry."""
        entry = self.node(name, namespace)
        return {kind: [ep.topic_name for ep in entry[kind]] for kind in ('readers', 'writers')}

    def complete(self, name: str, last_reader_topic: str, namespace: str = '/') -> bool:
        """The node is listed, every GID resolves, and its last-created reader is there."""
        entry = self.node(name, namespace)
        return (entry is not None and None not in entry['readers'] + entry['writers']
                and last_reader_topic in [ep.topic_name for ep in entry['readers']])

    def close(self) -> None:
        """Delete the participant."""
        self.participant.__del__()
