method: expert
seed: 1
preset: cpu
device: cpu
env:
  terrain: plane
  num_envs: 1024
  episode_length_s: 20.0
  height_scan: false
  height_scan_offset: 0.5
  height_scan_scale: 5.0
  max_roll: 0.8
  max_pitch: 1.0
  reset_xy_range: 1.0
  reset_base_vel_range: 0.5
  commands:
    resampling_time_s: 10.0
    heading_command: true
    lin_vel_x:
    - -1.0
    - 1.0
    lin_vel_y:
    - -1.0
    - 1.0
    ang_vel_yaw:
    - -1.0
    - 1.0
    heading:
    - -3.141592653589793
    - 3.141592653589793
    zero_below: 0.2
  noise:
    enabled: true
    level: 1.0
    lin_vel: 0.1
    ang_vel: 0.2
    gravity: 0.05
    dof_pos: 0.01
    dof_vel: 1.5
    height: 0.1
  domain_rand:
    randomize_friction: true
    friction_range:
    - 0.5
    - 1.25
    num_friction_models: 8
    push_robots: true
    push_interval_s: 15.0
    max_push_vel_xy: 1.0
  rewards:
    scales:
      tracking_lin_vel: 1.0
      tracking_ang_vel: 0.5
      lin_vel_z: -2.0
      ang_vel_xy: -0.05
      torques: -1.0e-05
      dof_acc: -2.5e-07
      collision: -1.0
      dof_pos_limits: -10.0
      feet_air_time: 1.0
      action_rate: -0.01
    tracking_sigma: 0.25
    soft_dof_pos_limit: 0.9
    only_positive_rewards: true
  physics:
    sim_dt: 0.005
    decimation: 4
    kp: 20.0
    kd: 0.5
    action_scale: 0.25
    clip_actions: 100.0
    clip_observations: 100.0
    solver_iterations: 4
    ls_iterations: 6
    noslip_iterations: 2
    num_threads: 2
    init_base_height: 0.42
    backend: mujoco
  terrain_grid:
    kind: plane
    num_rows: 10
    num_cols: 10
    tile_size: 8.0
    horizontal_scale: 0.1
    vertical_scale: 0.005
    border_size: 25.0
    num_waves: 1
  curriculum: true
  max_init_level: 5
train:
  num_steps_per_env: 24
  save_interval: 50
  obs_groups:
    actor:
    - policy
    critic:
    - critic
  logger: tensorboard
  check_for_nan: true
  algorithm:
    class_name: PPO
    clip_param: 0.2
    entropy_coef: 0.01
    desired_kl: 0.01
    schedule: adaptive
    num_learning_epochs: 5
    num_mini_batches: 4
    gamma: 0.99
    lam: 0.95
    learning_rate: 0.001
    max_grad_norm: 1.0
    value_loss_coef: 1.0
    use_clipped_value_loss: true
  actor:
    class_name: MLPModel
    hidden_dims:
    - 128
    - 128
    - 128
    activation: elu
    obs_normalization: false
    distribution_cfg:
      class_name: GaussianDistribution
      init_std: 1.0
  critic:
    class_name: MLPModel
    hidden_dims:
    - 128
    - 128
    - 128
    activation: elu
    obs_normalization: false
