"""deformable_haptics_ros: the ROS 2 wing, the only package whose modules are nodes.

It holds the simulator node and the haptic bridge node (parameters, subscriptions,
timers, publishing), the conversions between ROS messages and the core's arrays,
the input gate both nodes put every message through, and the two-process demo.
All ROS traffic goes through :mod:`ros_runtime` (rclpy when a ROS 2 install is
sourced, Cyclone DDS otherwise); the physics lives in :mod:`deformable_sim` and the
device side in :mod:`haptic_bridge`, neither of which imports ROS.
"""
