"""Simulator + haptic bridge: ``ros2 launch deformable_haptics teleop.launch.py``.

Arguments: ``device`` (mock | openhaptics), ``scenario`` (the bridge's
``mock.scenario``: hold, press, poke, circle, replay), ``simulator_params`` and
``bridge_params`` (parameter files; default the installed config/*.yaml),
``start_on_reply`` (true by default: the mock holds the scenario's start pose until the
simulator's first reply, so a press is not over before a cold simulator has compiled its
kernels; false: move at once),
``profile`` (default | transparent: the simulator and the bridge also load
config/transparent_simulator.yaml and config/transparent_bridge.yaml after their
parameter files: the transparency benchmark's best scheme, a stiff simulator coupling,
body-reaction replies, point contacts and no virtual-coupling damper),
``rviz`` (true: also open RViz2 with ``rviz_config``, default the installed
rviz/teleop.rviz: the surface coloured by displacement, the nodes, tool, proxy,
feedback force and TF, fixed frame ``world``; needs the rviz2 package).

With the default configs, ``scenario:=press`` starts 1 cm above the default
body (a 5 cm sphere at the device origin, device_to_scene the identity) and
presses 2.5 cm down, so the tool touches it from outside
(test/deformable_haptics_ros/test_launch_defaults.py checks the geometry).
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import EqualsSubstitution, LaunchConfiguration
from launch_ros.actions import Node

PROFILES = ('default', 'transparent')
"""The profiles: default (the parameter files alone) and the overlays config/<profile>_*.yaml."""


def _nodes(share, profile):
    """The simulator and the bridge, run when the ``profile`` argument is ``profile``."""
    def overlay(node):
        return [] if profile == 'default' else [
            os.path.join(share, 'config', f'{profile}_{node}.yaml')]
    condition = IfCondition(EqualsSubstitution(LaunchConfiguration('profile'), profile))
    return [
        Node(package='deformable_haptics', executable='simulator', name='simulator',
             parameters=[LaunchConfiguration('simulator_params'), *overlay('simulator')],
             output='screen', condition=condition),
        Node(package='deformable_haptics', executable='haptic_bridge', name='haptic_bridge',
             parameters=[LaunchConfiguration('bridge_params'), *overlay('bridge'),
                         {'device': LaunchConfiguration('device'),
                          'mock.scenario': LaunchConfiguration('scenario'),
                          'mock.start_on_reply': LaunchConfiguration('start_on_reply')}],
             output='screen', condition=condition),
    ]


def generate_launch_description():
    share = get_package_share_directory('deformable_haptics')
    return LaunchDescription([
        DeclareLaunchArgument('simulator_params',
                              default_value=os.path.join(share, 'config', 'simulator.yaml')),
        DeclareLaunchArgument('bridge_params',
                              default_value=os.path.join(share, 'config', 'haptic_bridge.yaml')),
        DeclareLaunchArgument('device', default_value='mock'),
        DeclareLaunchArgument('scenario', default_value='hold'),
        DeclareLaunchArgument('start_on_reply', default_value='true', choices=['true', 'false'],
                              description="the mock bridge's mock.start_on_reply: hold the "
                                          "scenario's start pose until the simulator's first "
                                          'reply (a cold simulator compiles its kernels first)'),
        DeclareLaunchArgument('profile', default_value='default', choices=list(PROFILES),
                              description='transparent: also load config/transparent_*.yaml '
                                          "(the transparency benchmark's best scheme)"),
        DeclareLaunchArgument('rviz', default_value='false', choices=['true', 'false'],
                              description='also open RViz2 with rviz_config'),
        DeclareLaunchArgument('rviz_config',
                              default_value=os.path.join(share, 'rviz', 'teleop.rviz')),
        *[node for profile in PROFILES for node in _nodes(share, profile)],
        Node(package='rviz2', executable='rviz2', name='rviz2', output='screen',
             arguments=['-d', LaunchConfiguration('rviz_config')],
             condition=IfCondition(LaunchConfiguration('rviz'))),
    ])
