<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fcdl_planner</name>
  <version>0.1.0</version>
  <description>CEM model-predictive control, task rewards, the model-based RL loop and the CEM node.</description>
  <maintainer email="fcdl-maintainers@example.com">FCDL ROS maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>fcdl_msgs</exec_depend>
  <depend>diagnostic_msgs</depend>
  <exec_depend>fcdl_sim</exec_depend>
  <exec_depend>fcdl_model</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
