"""A ROS 2 node runtime over Eclipse Cyclone DDS, without rclpy: the names the seam imports.

Endpoints follow the ROS 2 wire conventions: topic ``rt/<fully qualified
name>``, type ``pkg::msg::dds_::Name_``, plain CDR, USER_DATA
``typehash=RIHS01_...;`` on endpoints and ``enclave=/;`` on the participant,
and the participant publishes its nodes and their endpoint GIDs on
``ros_discovery_info`` so ``ros2 node list`` shows them.

The runtime is one module per job, each importing only those above it:

- :mod:`ros_runtime._cyclone_context`: the process-wide participant, topics,
  guard conditions, signals and shutdown (``init``, ``ok``, ``try_shutdown``);
- :mod:`ros_runtime._cyclone_endpoints`: Publisher, Subscription, Timer;
- :mod:`ros_runtime._cyclone_services`: Service, Client, Future;
- :mod:`ros_runtime._cyclone_node`: Node (names, entities, parameters, graph);
- :mod:`ros_runtime._cyclone_executor`: ``spin``, ``spin_once``,
  ``spin_until_future_complete`` over a DDS WaitSet.

Use it through ``ros_runtime`` (``rt.init``, ``rt.Node``, ``rt.spin``);
this module is the backend when rclpy is not importable.
"""
from ros_runtime._cyclone_context import (  # noqa: F401
    get_context, init, ok, remove_ros_args, shutdown, try_shutdown)
from ros_runtime._cyclone_endpoints import Publisher, Subscription, Timer  # noqa: F401
from ros_runtime._cyclone_executor import (  # noqa: F401
    spin, spin_once, spin_until_future_complete)
from ros_runtime._cyclone_node import Node  # noqa: F401
from ros_runtime._cyclone_services import Client, Future, Service  # noqa: F401

__all__ = ['init', 'shutdown', 'try_shutdown', 'ok', 'Node', 'spin', 'spin_once',
           'spin_until_future_complete', 'Publisher', 'Subscription', 'Timer', 'Service',
           'Client', 'Future', 'get_context', 'remove_ros_args']
