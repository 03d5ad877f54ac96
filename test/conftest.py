"""Suite-wide isolation and the fixtures the process tests share.

Every test talks DDS on loopback only: with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
no test sees another machine's nodes. Under rclpy it also keeps one discovery
configuration per process: rmw_cyclonedds refuses a second node in a domain whose
discovery parameters differ from the first one's.

Fixtures (helpers in node_processes.py):
- ``domain_id``: a ROS_DOMAIN_ID of the test module's own (int);
- ``ros_domain``: this process joins that domain for one test (nodes made in the test);
- ``node_env``: the environment for a node process in that domain;
- ``spawn_node``: ``spawn_node(module, log_path, *ros_args, env=None)`` starts a node
  process; every process it started is stopped (SIGINT, then kill) at teardown.
"""
import pytest

import node_processes


@pytest.fixture(autouse=True)
def _loopback_discovery(monkeypatch):
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.delenv('ROS_LOCALHOST_ONLY', raising=False)
    monkeypatch.delenv('ROS_STATIC_PEERS', raising=False)


@pytest.fixture(scope='module')
def domain_id(request) -> int:
    """A ROS_DOMAIN_ID that only this test module (in this pytest process) uses."""
    return node_processes.domain_for(request.module.__name__)


@pytest.fixture
def ros_domain(monkeypatch, domain_id) -> int:
    """This process in the module's domain for one test, without an inherited
    CYCLONEDDS_URI; the domain id.
    """
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
    monkeypatch.delenv('CYCLONEDDS_URI', raising=False)
    return domain_id


@pytest.fixture(scope='module')
def node_env(domain_id) -> dict:
    """Environment of a node process in the module's domain."""
    return node_processes.child_env(domain_id)


@pytest.fixture
def spawn_node(node_env):
    """Factory starting node processes; all of them are stopped when the test ends."""
    procs = []

    def spawn(module, log_path, *ros_args, env=None):
        proc = node_processes.spawn_module(module, log_path, *ros_args, env=env or node_env)
        procs.append(proc)
        return proc

    yield spawn
    for proc in procs:
        node_processes.stop(proc)
