<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>visirl_dynamics</name>
  <version>0.1.0</version>
  <description>Learned dynamics in keypoint space: f(z_t, q_t, q_t-1, u_t) -> (z_t+1, q_t+1).</description>
  <maintainer email="dev@visirl.invalid">visirl developers</maintainer>
  <license>Apache-2.0</license>



  <exec_depend>visirl_compute</exec_depend>
  <exec_depend>visirl_ros</exec_depend>
  <exec_depend>visirl_description</exec_depend>
  <exec_depend>visirl_sim</exec_depend>
  <exec_depend>visirl_perception</exec_depend>

  <test_depend>visirl_testing</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
