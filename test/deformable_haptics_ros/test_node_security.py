"""Security requested and not available: both nodes refuse under Enforce, in one line.

On the Cyclone path the PyPI Cyclone DDS build has no DDS Security plugins, so a node
asked for Enforce must not start unsecured (ros_runtime.SecurityError), and the
executables say so in one line and exit 3 (EXIT_SECURITY_REFUSED), never a traceback.
"""
import subprocess
import sys

import pytest

from deformable_haptics_ros.node_parameters import EXIT_SECURITY_REFUSED
from repo_paths import ROOT


@pytest.mark.parametrize('module', ['deformable_haptics_ros.simulator_node',
                                    'deformable_haptics_ros.bridge_node'])
def test_enforce_without_security_refuses_in_one_line(module, node_env, tmp_path):
    env = dict(node_env, DEFORMABLE_HAPTICS_BACKEND='cyclonedds', ROS_SECURITY_ENABLE='true',
               ROS_SECURITY_STRATEGY='Enforce', ROS_SECURITY_KEYSTORE=str(tmp_path / 'none'))
    out = subprocess.run([sys.executable, '-m', module], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == EXIT_SECURITY_REFUSED, out.stdout + out.stderr
    assert 'Traceback' not in out.stderr
    lines = [line for line in out.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and 'ROS_SECURITY' in lines[0], out.stderr
