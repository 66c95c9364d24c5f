"""ROS 2 wire-compatible messages and a small node runtime over Cyclone DDS."""
