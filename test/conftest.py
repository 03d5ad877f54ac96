"""Suite-wide isolation: every test talks DDS on loopback only.

Tests pick their own ROS_DOMAIN_ID; with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
on top, no test sees another machine's nodes. Under rclpy it also keeps one
discovery configuration per process: rmw_cyclonedds refuses a second node in
a domain whose discovery parameters differ from the first one's.
"""
import pytest


@pytest.fixture(autouse=True)
def _loopback_discovery(monkeypatch):
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.delenv('ROS_LOCALHOST_ONLY', raising=False)
    monkeypatch.delenv('ROS_STATIC_PEERS', raising=False)
