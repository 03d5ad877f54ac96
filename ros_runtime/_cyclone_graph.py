"""The DDS endpoints of the whole domain, for count_publishers / count_subscribers.

rclpy counts a topic's publishers and subscriptions over the whole graph,
whether or not the asking node reads or writes the topic. Here the context
keeps two DDS builtin-topic readers (DCPSPublication, DCPSSubscription);
each count takes what they hold into a dict keyed by endpoint GUID (a
disposed or unregistered endpoint leaves it) and counts the entries of one
DDS topic name (``rt/<fully qualified name>``). The readers have no
listener: nothing runs on a DDS thread, the takes happen on the asking
thread only.
"""
import threading
import uuid
from typing import Dict

from cyclonedds.builtin import (BuiltinDataReader, BuiltinTopicDcpsPublication,
                                BuiltinTopicDcpsSubscription)
from cyclonedds.core import DDSException, InstanceState

__all__ = ['EndpointGraph', 'GRAPH_TAKE_BATCH']

GRAPH_TAKE_BATCH = 256
"""Discovery samples taken per call (repeated until drained)."""


class _EndpointTable:
    """The live endpoints of one builtin topic: {endpoint GUID: DDS topic name}."""

    def __init__(self, participant, builtin_topic):
        self._reader = BuiltinDataReader(participant, builtin_topic)
        self.topics: Dict[uuid.UUID, str] = {}

    def refresh(self) -> None:
        """Take every new discovery sample; keep the alive endpoints only."""
        while True:
            try:
                samples = self._reader.take(N=GRAPH_TAKE_BATCH)
            except DDSException:
                return  # the participant is going away
            for sample in samples:
                key = getattr(sample, 'key', None)
                if key is None:
                    continue
                if sample.sample_info.instance_state == InstanceState.Alive:
                    self.topics[key] = sample.topic_name
                else:  # disposed (deleted) or unregistered (its participant is gone)
                    self.topics.pop(key, None)
            if len(samples) < GRAPH_TAKE_BATCH:
                return

    def count(self, dds_topic: str) -> int:
        """Endpoints on ``dds_topic`` (a DDS topic name)."""
        return sum(1 for name in self.topics.values() if name == dds_topic)


class EndpointGraph:
    """Readers and writers of the domain, polled on demand (``context.graph``).

    Args:
        participant: the process's DDS participant (the readers' parent).
    """

    def __init__(self, participant):
        self._lock = threading.Lock()
        self._writers = _EndpointTable(participant, BuiltinTopicDcpsPublication)
        self._readers = _EndpointTable(participant, BuiltinTopicDcpsSubscription)

    def count_writers(self, dds_topic: str) -> int:
        """DDS writers on ``dds_topic`` in the domain (this process's included)."""
        with self._lock:
            self._writers.refresh()
            return self._writers.count(dds_topic)

    def count_readers(self, dds_topic: str) -> int:
        """DDS readers on ``dds_topic`` in the domain (this process's included)."""
        with self._lock:
            self._readers.refresh()
            return self._readers.count(dds_topic)
