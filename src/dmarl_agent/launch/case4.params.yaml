/dmarl_sim:
  ros__parameters:
    use_sim_time: true
    grid_size: 50
    cell_size: 0.5
    detection_range: 1.0
    comm_range: 5.0
    num_agents: 4
    obstacle_density: 0.2
    map_family: rect
    start_placement: uniform
    reward_case: 4
    horizon: 1000
    coverage_target: 0.9
    comm_without_gain_is_stay: true
    rewards:
      r_rep: -1.0
      r_bou: -1.0
      r_col: -10.0
      r_ndi: 0.2
      r_exp: 0.3
    test_map: 0
    seed: 0
    action_timeout: 5.0
    policy_name: models/case4
    out: out/launch/metrics.json
    listeners: 0
/agent_0/agent:
  ros__parameters:
    use_sim_time: true
    agent_id: 0
    policy: models/case4
    grid_size: 50
    cell_size: 0.5
    detection_range: 1.0
    comm_range: 5.0
    num_agents: 4
    obstacle_density: 0.2
    map_family: rect
    start_placement: uniform
    reward_case: 4
    horizon: 1000
    coverage_target: 0.9
    comm_without_gain_is_stay: true
    rewards:
      r_rep: -1.0
      r_bou: -1.0
      r_col: -10.0
      r_ndi: 0.2
      r_exp: 0.3
    seed: 0
    drop_rate: 0.0
    exchange_timeout: 0.5
    out: out/launch/agent_0.json
    listeners: 0
/agent_1/agent:
  ros__parameters:
    use_sim_time: true
    agent_id: 1
    policy: models/case4
    grid_size: 50
    cell_size: 0.5
    detection_range: 1.0
    comm_range: 5.0
    num_agents: 4
    obstacle_density: 0.2
    map_family: rect
    start_placement: uniform
    reward_case: 4
    horizon: 1000
    coverage_target: 0.9
    comm_without_gain_is_stay: true
    rewards:
      r_rep: -1.0
      r_bou: -1.0
      r_col: -10.0
      r_ndi: 0.2
      r_exp: 0.3
    seed: 0
    drop_rate: 0.0
    exchange_timeout: 0.5
    out: out/launch/agent_1.json
    listeners: 0
/agent_2/agent:
  ros__parameters:
    use_sim_time: true
    agent_id: 2
    policy: models/case4
    grid_size: 50
    cell_size: 0.5
    detection_range: 1.0
    comm_range: 5.0
    num_agents: 4
    obstacle_density: 0.2
    map_family: rect
    start_placement: uniform
    reward_case: 4
    horizon: 1000
    coverage_target: 0.9
    comm_without_gain_is_stay: true
    rewards:
      r_rep: -1.0
      r_bou: -1.0
      r_col: -10.0
      r_ndi: 0.2
      r_exp: 0.3
    seed: 0
    drop_rate: 0.0
    exchange_timeout: 0.5
    out: out/launch/agent_2.json
    listeners: 0
/agent_3/agent:
  ros__parameters:
    use_sim_time: true
    agent_id: 3
    policy: models/case4
    grid_size: 50
    cell_size: 0.5
    detection_range: 1.0
    comm_range: 5.0
    num_agents: 4
    obstacle_density: 0.2
    map_family: rect
    start_placement: uniform
    reward_case: 4
    horizon: 1000
    coverage_target: 0.9
    comm_without_gain_is_stay: true
    rewards:
      r_rep: -1.0
      r_bou: -1.0
      r_col: -10.0
      r_ndi: 0.2
      r_exp: 0.3
    seed: 0
    drop_rate: 0.0
    exchange_timeout: 0.5
    out: out/launch/agent_3.json
    listeners: 0
