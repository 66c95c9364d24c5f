<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dmarl_sim</name>
  <version>0.1.0</version>
  <description>The D-MARL world: config, maps and map_server files, dynamics, sensing, clusters, rewards, metrics, PettingZoo and batch envs, baselines, evaluation, and the simulator node</description>
  <maintainer email="dev@dmarl.invalid">D-MARL developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>dmarl_core</exec_depend>
  <exec_depend>dmarl_msgs_py</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <!-- pip-only (no rosdep key; requirements/workstation.txt pins them): gymnasium==1.4.0; pettingzoo==1.28.0 -->
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
