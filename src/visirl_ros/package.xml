<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>visirl_ros</name>
  <version>0.1.0</version>
  <description>The ROS core of visirl: the network rule, message types and conversions, rosbag2 IO, node main() and QoS helpers, config dataclasses as parameters, exact-time sync, starting nodes as processes and their --ros-args.</description>
  <maintainer email="dev@visirl.invalid">visirl developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>

  <exec_depend>visirl_msgs</exec_depend>
  <exec_depend>visirl_compute</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
