<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dmarl_msgs_py</name>
  <version>0.1.0</version>
  <description>ROS 2 wire-compatible messages, grid conversion, QoS, topics and a small node runtime over Cyclone DDS</description>
  <maintainer email="dev@dmarl.invalid">D-MARL developers</maintainer>
  <license>Apache-2.0</license>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
