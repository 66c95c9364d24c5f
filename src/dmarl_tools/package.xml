<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dmarl_tools</name>
  <version>0.1.0</version>
  <description>D-MARL workstation tools (not needed on a robot): the dmarl command line (train, eval, launch, results, reliability, bench, maps)</description>
  <maintainer email="dev@dmarl.invalid">D-MARL developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>dmarl_msgs_py</exec_depend>
  <exec_depend>dmarl_sim</exec_depend>
  <exec_depend>dmarl_agent</exec_depend>
  <exec_depend>dmarl_train</exec_depend>
  <exec_depend>dmarl_bringup</exec_depend>
  <exec_depend>dmarl_core</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- pip-only (no rosdep key; requirements/workstation.txt pins them): torch==2.13.0 (CPU build: the
       benchmarks and training run it); mcap==1.6.0 (writing and reading recordings); mcap-ros2-support==0.6.0 (the
       tests decode recordings with it, as a user's tools would) -->
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
