"""Fixtures of the node tests that build nodes in this process.

- ``make_simulator``: ``make_simulator(**overrides)`` builds a SimulatorNode in the test
  module's domain with those parameter overrides (names as declared, e.g.
  ``**{'tools.names': [...]}``); every one it made is destroyed, and ros_runtime shut
  down, when the test ends.
"""
import pytest


@pytest.fixture
def make_simulator(ros_domain):
    import ros_runtime as rt           # the simulator's import (numba kernels) only where used
    from deformable_haptics_ros.simulator_node import SimulatorNode

    rt.init(args=['test'])
    made = []

    def make(**overrides):
        made.append(SimulatorNode(parameter_overrides=[
            rt.Parameter(n, value=v) for n, v in overrides.items()]))
        return made[-1]
    yield make
    for node in made:
        node.destroy_node()
    rt.try_shutdown()
