"""What the D-MARL world and a robot share: cells, actions, action masks, the world config, the map loader
(map_server YAML), random streams, atomic file writes. No ROS, no torch."""
