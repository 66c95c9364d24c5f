<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dmarl_train</name>
  <version>0.1.0</version>
  <description>The D-MARL trainers (HAPPO over primitive actions, imitation + ES + HAPPO over frontier targets), their run plumbing and rollout workers (in process or Ray actors). A workstation install, never a robot's.</description>
  <maintainer email="dev@dmarl.invalid">D-MARL developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>dmarl_core</exec_depend>
  <exec_depend>dmarl_sim</exec_depend>
  <exec_depend>dmarl_agent</exec_depend>
  <exec_depend>dmarl_msgs_py</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- pip-only (no rosdep key; requirements/train.txt pins them): torch==2.13.0 (CPU build); ray==2.60.0 (the workers, imported only with workers); tensorboard==2.22.0 (training logs, optional) -->
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
