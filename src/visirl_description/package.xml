<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>visirl_description</name>
  <version>0.1.0</version>
  <description>The Franka Panda and its cameras as the robot knows itself, without the simulator: joint names, limits, home and rest poses, the kinematic chain from the URDF with forward kinematics, and the cameras' calibration.</description>
  <maintainer email="dev@visirl.invalid">visirl developers</maintainer>
  <license>Apache-2.0</license>





  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
