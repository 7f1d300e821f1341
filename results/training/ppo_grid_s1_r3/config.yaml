variant: ppo
env:
  num_envs: 4096
  seed: 1
  episode_length_s: 20.0
  eval_mode: false
  eval_command_interval: 25
  sim:
    decimation: 4
    nconmax: 24
    njmax: 160
    leg_collisions: true
    guard_hfield_contacts: true
    project_hfield_collision: true
    compile_workers: null
  terrain:
    kind: grid
    grid:
      rows: 10
      cols: 20
      tile_size:
      - 8.0
      - 8.0
      border: 25.0
      resolution: 0.05
      proportions:
        slope_up: 0.05
        slope_down: 0.05
        rough_slope: 0.2
        stairs_up: 0.3
        stairs_down: 0.3
        discrete: 0.1
      seed: 0
      types:
        flat: {}
        slope:
          slope_easy: 0.0
          slope_hard: 0.4
          platform: 3.0
        rough_slope:
          slope:
            slope_easy: 0.0
            slope_hard: 0.4
            platform: 3.0
          down: false
          noise_easy: 0.01
          noise_hard: 0.08
          lattice: 0.1
        stairs:
          step_easy: 0.05
          step_hard: 0.23
          tread: 0.3
          platform: 3.0
        discrete:
          count: 20
          size_min: 1.0
          size_max: 2.0
          height_easy: 0.05
          height_hard: 0.15
          snap: 0.1
          platform: 3.0
        stepping_stones:
          size_easy: 1.5
          size_hard: 0.3
          gap_easy: 0.05
          gap_hard: 0.2
          depth: 1.0
          snap: 0.05
          platform: 3.0
        gaps:
          gap_easy: 0.1
          gap_hard: 1.0
          depth: 1.0
          snap: 0.05
          platform: 3.0
        mesh_path: null
    curriculum: true
    max_init_level: 5
    fixed_level: null
    friction: 1.0
  control:
    action_scale: 0.25
    kp: 20.0
    kd: 0.5
    clip_actions: 100.0
  commands:
    resampling_time_s: 10.0
    heading_command: true
    heading_stiffness: 0.5
    wz_limit: 2.0
    lin_vel_x:
    - -1.0
    - 1.0
    lin_vel_y:
    - -1.0
    - 1.0
    ang_vel_z:
    - -1.0
    - 1.0
    small_command_threshold: 0.2
    curriculum: true
    curriculum_step: 0.2
    max_lin_vel_x: 2.0
    curriculum_threshold: 0.8
    curriculum_min_iterations: 200
    wide_fraction: 0.2
  observations:
    lin_vel_scale: 2.0
    ang_vel_scale: 0.25
    dof_pos_scale: 1.0
    dof_vel_scale: 0.05
    command_scale:
    - 2.0
    - 2.0
    - 0.25
    height_scale: 5.0
    force_scale: 0.1
    add_noise: true
    noise_level: 1.0
    noise_ang_vel: 0.05
    noise_gravity: 0.05
    noise_dof_pos: 0.01
    noise_dof_vel: 0.075
    clip: 100.0
    history_length: 6
    gim_dim: 10
    gim_eigenvalue: -0.3
    gim_window: 6
    gim_dt: 1.0
    gim_reset_mode: hold
  rewards:
    weights:
      tracking_lin_vel: 1.0
      tracking_ang_vel: 0.5
      lin_vel_z: -2.0
      ang_vel_xy: -0.05
      orientation: -0.2
      dof_acc: -2.5e-07
      joint_power: -2.0e-05
      base_height: -1.0
      foot_clearance: -0.01
      action_rate: -0.01
      smoothness: -0.01
      collision: 0.0
      dof_pos_limits: -10.0
    tracking_sigma: 0.25
    base_height_target: 0.265
    clearance_target: -0.18
    only_positive_rewards: true
    soft_dof_pos_limit: 0.9
  domain_rand:
    friction:
    - 0.2
    - 1.25
    payload:
    - -1.0
    - 2.0
    com_offset:
    - -0.05
    - 0.05
    kp_factor:
    - 0.9
    - 1.1
    kd_factor:
    - 0.9
    - 1.1
    motor_strength:
    - 0.9
    - 1.1
    max_delay_substeps: 3
    push_interval_s: 16.0
    push_max_vel: 1.0
    force_max: 30.0
    force_interval_steps: 8
  init:
    joint_pos_scale:
    - 0.5
    - 1.5
    xy_range: 1.0
    random_yaw: true
    vel_range: 0.5
    spawn_clearance: 0.02
    random_episode_start: true
  termination:
    base_contact: true
    max_tilt: 1.0
    min_base_height: 0.1
    diverged_speed: 100.0
    diverged_lin_speed: 5.0
ppo:
  clip_param: 0.2
  value_loss_coef: 1.0
  use_clipped_value_loss: true
  entropy_coef: 0.01
  learning_rate: 0.001
  schedule: adaptive
  desired_kl: 0.01
  gamma: 0.99
  lam: 0.95
  num_learning_epochs: 5
  num_mini_batches: 4
  max_grad_norm: 1.0
  estimator_after_ppo: false
  cuda_graph: true
policy:
  actor_hidden_dims:
  - 512
  - 256
  - 128
  critic_hidden_dims:
  - 512
  - 256
  - 128
  one_step_branch_dims:
  - 128
  gim_branch_dims:
  - 256
  - 128
  activation: elu
  init_std: 1.0
estimator:
  latent_dim: 16
  num_prototypes: 32
  hidden_dims:
  - 128
  - 64
  temperature: 3.0
  sinkhorn_eps: 0.05
  sinkhorn_iters: 3
  max_grad_norm: 10.0
  learning_rate: null
  learning_rate_scale: 0.01
num_steps_per_env: 24
max_iterations: 9000
save_interval: 25
logger: tensorboard
log_project: gimwarp
tf32_matmul: true
