<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tf2_msgs</name>
  <version>0.36.0</version>
  <description>tf2_msgs/TFMessage, the message of /tf and /tf_static, built in the workspace: PyPI carries no
    ROS 2 Jazzy wheel of tf2_msgs. The definition is upstream's (ros2/geometry2, tf2_msgs/msg/TFMessage.msg), so
    the type and its hash are the ones every ROS 2 tool expects; only the message is built (not tf2's services
    and actions).</description>
  <maintainer email="dev@visirl.invalid">visirl developers</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>geometry_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
