"""ament_python / setuptools build for deformable_haptics."""
from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'deformable_haptics'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    # The Jazzy .msg texts a recorded bag's ros2msg schemas are made of (record.py).
    package_data={'deformable_haptics_ros': ['interfaces/README.md', 'interfaces/*/msg/*.msg']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'config'), glob('config/*.yaml')),
        (os.path.join('share', package_name, 'launch'), glob('launch/*.launch.py')),
        (os.path.join('share', package_name, 'rviz'), glob('rviz/*.rviz')),
    ],
    python_requires='>=3.10',
    install_requires=[
        'setuptools',
        'numpy>=1.26,<3',
        'scipy>=1.11',
        'trimesh>=4.0',
        'numba>=0.59',
        'cholespy>=2.0',
        'pyyaml>=6.0',
        # Repair.CLOSE: hole filling and non-manifold cuts (deformable_sim/mesh_repair.py).
        'pymeshfix>=0.18,<0.19',
    ],
    extras_require={
        # Without a sourced ROS 2 install the nodes run on Cyclone DDS.
        'dds': ['cyclonedds==11.0.1'],
        'test': [
            'cyclonedds==11.0.1',
            'pytest>=8',
            'hypothesis>=6.100',
            'mcap-ros2-support>=0.5',
            # The independent reader of recorded bags (test_record*.py).
            'rosbags>=0.10',
            'matplotlib>=3.7',
            'ruff>=0.6',
            # The browser view and its headless-Chromium test (test_view.py).
            'viser>=1.1.1,<2',
        ],
        'plots': ['matplotlib>=3.7'],
        # The browser view (deformable_haptics_ros.view, `make view`): viser serves its own
        # built web client, so it works offline.
        'view': ['viser>=1.1.1,<2'],
        # `record` and mock.replay_bag: rosbag2 MCAP bags.
        'bag': ['mcap>=1.1', 'mcap-ros2-support>=0.5'],
        # Peer simulators, only for the scaling benchmark.
        # mujoco 4.1 needs a mujoco-core the registry does not have yet.
        'peers': ['warp-lang>=1.5', 'newton>=1.0', 'mujoco>=3.3,<4.1'],
    },
    zip_safe=True,
    maintainer='deformable_haptics developers',
    maintainer_email='dev@deformable-haptics.invalid',
    description='Haptic teleoperation of irregular surface mass-spring soft bodies.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'simulator = deformable_haptics_ros.simulator_node:main',
            'haptic_bridge = deformable_haptics_ros.bridge_node:main',
            'record = deformable_haptics_ros.record:main',
        ],
    },
)
