<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>visirl_perception</name>
  <version>0.1.0</version>
  <description>Unsupervised keypoint detector (autoencoder with a keypoint bottleneck), its training, and the keypoint node.</description>
  <maintainer email="dev@visirl.invalid">visirl developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>

  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>visirl_msgs</exec_depend>
  <exec_depend>visirl_compute</exec_depend>
  <exec_depend>visirl_ros</exec_depend>
  <exec_depend>visirl_description</exec_depend>
  <exec_depend>visirl_sim</exec_depend>

  <test_depend>visirl_testing</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
