<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flexjoint</name>
  <version>0.1.0</version>
  <description>
    Flexible-joint arm with unilateral constraints (Moreau-Jean time-stepping simulator) and the
    passivity-based switching controller of Morarescu and Brogliato, as ROS 2 nodes.
  </description>
  <maintainer email="maintainers@users.noreply.flexjoint.example">flexjoint maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- What the nodes and tools import at run time, by rosdep key (`rosdep install`). Not in
       rosdep, from pip (README, "In a ROS 2 Jazzy workspace"): mcap, mcap-ros2-support,
       rosbags (bags). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-numba</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
