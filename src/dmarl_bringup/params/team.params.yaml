# The team's parameters for launch/team.launch.py (params_file:=...), written by
# `dmarl params-file`; `dmarl params-file --policy NAME` writes one for a model's own world.
/**:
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
      r_step: 0.1
    seed: 0
    listeners: 0
    exchange_timeout: 0.5
    drop_rate: 0.0
/dmarl_sim:
  ros__parameters:
    test_map: 0
    action_timeout: 5.0
    out: dmarl_run/metrics.json
