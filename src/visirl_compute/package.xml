<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>visirl_compute</name>
  <version>0.1.0</version>
  <description>Compute helpers every stage shares (no rclpy): config dataclasses and their YAML / CLI flags, checkpoints and atomic files, threads, precision, worker pools, statistics, code versions.</description>
  <maintainer email="dev@visirl.invalid">visirl developers</maintainer>
  <license>Apache-2.0</license>





  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
