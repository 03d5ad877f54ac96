"""Skip a test module without a sourced ROS 2 Jazzy, or fail it under ``make test-ros``.

``make test`` runs everywhere, so modules that need rclpy (or the ros2/colcon
CLI) skip without them, saying why. ``make test-ros`` sets
``DEFORMABLE_HAPTICS_REQUIRE_ROS=1``: there a missing ROS 2 is an error, so
the ROS suite can never pass by skipping.
"""
import importlib.util
import os
import shutil

import pytest

REQUIRE_VAR = 'DEFORMABLE_HAPTICS_REQUIRE_ROS'


def missing_ros(*, need_cli: bool = False) -> str:
    """Why ROS 2 is not usable here, or '' when it is."""
    if importlib.util.find_spec('rclpy') is None:
        return 'rclpy not importable (no sourced ROS 2 Jazzy)'
    if need_cli:
        for tool in ('ros2', 'colcon'):
            if shutil.which(tool) is None:
                return f'{tool} not on PATH (source a ROS 2 Jazzy env.sh or setup.bash)'
    return ''


def require_ros(module: str, *, need_cli: bool = False) -> None:
    """Call at the top of a test module that needs ROS 2."""
    why = missing_ros(need_cli=need_cli)
    if not why:
        return
    if os.environ.get(REQUIRE_VAR, '') not in ('', '0'):
        raise RuntimeError(f'{module}: {why}, but {REQUIRE_VAR} is set (make test-ros): '
                           'source /opt/ros/jazzy/env.sh or set ROS_SETUP')
    pytest.skip(why, allow_module_level=True)
