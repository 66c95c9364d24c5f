"""What the D-MARL nodes share on top of rclpy: loopback-only start-up, topic names, QoS profiles, the grid contract
(numpy <-> OccupancyGrid), validation of incoming messages, ROS parameters from the world config, exit codes."""
