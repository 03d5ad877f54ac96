"""One simulator, two tools, two mock bridges.

``ros2 launch deformable_haptics bimanual.launch.py``

The simulator runs on ``simulator_params`` (default the installed config/simulator.yaml)
and then ``tools_params`` (default config/bimanual_simulator.yaml: tools ``left`` and
``right``, each with its own topic set ``<tool>/haptic/*``). One haptic bridge runs in
namespace ``/left`` and one in ``/right`` on ``bridge_params`` (default
config/bimanual_bridges.yaml), so each talks to its own tool's topics only.

Arguments: ``simulator_params``, ``tools_params``, ``bridge_params`` (parameter files),
``device`` (mock | openhaptics, both bridges), ``left_scenario`` and ``right_scenario``
(each bridge's ``mock.scenario``: press by default, or hold, poke, circle, replay),
``start_on_reply`` (true by default: each mock holds its start pose until the simulator's
first reply, so a press is not over before a cold simulator has compiled its kernels).

With the defaults both mocks press the default body (a 5 cm sphere at the device
origin, device_to_scene the identity): the left one from -x, the right one from +x two
seconds later; each press starts with the tool clear of the body and ends inside it
(test/deformable_haptics_ros/test_sim_tools_launch.py checks the geometry), and each
device feels only the force of its own contact.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

TOOLS = ('left', 'right')
"""The tools of config/bimanual_simulator.yaml; each bridge runs in the namespace of one."""


def generate_launch_description():
    share = get_package_share_directory('deformable_haptics')
    config = os.path.join(share, 'config')
    bridge_params = LaunchConfiguration('bridge_params')
    bridges = [Node(package='deformable_haptics', executable='haptic_bridge',
                    name='haptic_bridge', namespace=tool, output='screen',
                    parameters=[bridge_params, {
                        'device': LaunchConfiguration('device'),
                        'mock.scenario': LaunchConfiguration(f'{tool}_scenario'),
                        'mock.start_on_reply': LaunchConfiguration('start_on_reply')}])
               for tool in TOOLS]
    return LaunchDescription([
        DeclareLaunchArgument('simulator_params',
                              default_value=os.path.join(config, 'simulator.yaml')),
        DeclareLaunchArgument('tools_params',
                              default_value=os.path.join(config, 'bimanual_simulator.yaml'),
                              description='the tools (loaded after simulator_params)'),
        DeclareLaunchArgument('bridge_params',
                              default_value=os.path.join(config, 'bimanual_bridges.yaml'),
                              description='both bridges (sections /left/haptic_bridge, '
                                          '/right/haptic_bridge)'),
        DeclareLaunchArgument('device', default_value='mock'),
        DeclareLaunchArgument('left_scenario', default_value='press'),
        DeclareLaunchArgument('right_scenario', default_value='press'),
        DeclareLaunchArgument('start_on_reply', default_value='true', choices=['true', 'false'],
                              description="the mock bridge's mock.start_on_reply: hold the "
                                          "scenario's start pose until the simulator's first "
                                          'reply (a cold simulator compiles its kernels first)'),
        Node(package='deformable_haptics', executable='simulator', name='simulator',
             parameters=[LaunchConfiguration('simulator_params'),
                         LaunchConfiguration('tools_params')], output='screen'),
        *bridges,
    ])
