<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dmarl_bringup</name>
  <version>0.1.0</version>
  <description>Brings a D-MARL team up: the parameterised launch file and its params file, `dmarl launch`'s processes on loopback or on one network host per robot, and the run's recording.</description>
  <maintainer email="dev@dmarl.invalid">D-MARL developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>dmarl_core</exec_depend>
  <exec_depend>dmarl_msgs_py</exec_depend>
  <exec_depend>dmarl_sim</exec_depend>
  <exec_depend>dmarl_agent</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- pip-only (no rosdep key; requirements/workstation.txt pins them): mcap==1.6.0 (recording); rosbags==0.11.9 (message definitions for recordings). `--hosts` needs Debian's iproute2 and nftables. The launch file needs ros2launch and launch_ros, which a ROS 2 install has. -->
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
