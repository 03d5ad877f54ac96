<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>deformable_haptics</name>
  <version>0.1.0</version>
  <description>
    Haptic teleoperation of soft volumetric objects modelled as irregular surface
    mass-spring meshes (Arnab and Raja 2007): a simulator node, a haptic bridge
    node for OpenHaptics devices or a mock device, and the physics library.
  </description>
  <maintainer email="dev@deformable-haptics.invalid">deformable_haptics developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>shape_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-trimesh-pip</exec_depend>
  <exec_depend>python3-numba</exec_depend>

  <!-- Lint (what ament_flake8 / ament_pep257 check) runs through ruff (ruff.toml,
       test/test_lint.py), which needs no ROS install. -->
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
