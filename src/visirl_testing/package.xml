<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>visirl_testing</name>
  <version>0.1.0</version>
  <description>Test support for every package's tests: the pytest plugin (own rclpy.Context per test, executors, spin_until), a Foxglove WebSocket client, and process helpers (SIGKILL during a run, waits).</description>
  <maintainer email="dev@visirl.invalid">visirl developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>

  <exec_depend>visirl_compute</exec_depend>
  <exec_depend>visirl_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
