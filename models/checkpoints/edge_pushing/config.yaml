# The resolved PipelineConfig of the Edge Pushing run that produced these checkpoints (shipped
# in commit c016647; task policy 1.72 M PPO steps). Keys the config gained after that run are
# filled in with the value that reproduces the run's code (the feature off), so the file reloads
# to the run's configuration whatever the defaults become (tests/test_config.py).
# exploration.r_motion is that run's exploration shaping, the observed-displacement bonus
# (ExplorationConfig.r_motion, default 0 since commit cb387aa); r_slide, the free-slide shaping
# that replaced it, did not exist then: 0.0.
task: edge_pushing
seed: 0
time_cap_s: 2.5
physics:
  object_joint: planar
  time_step: 0.0
  arm_response: false
task_policy:
  vec:
    env:
      task: edge_pushing
      randomize_initial_state: true
      object_xy_noise: 0.06
      object_x_extra: 0.0
      object_yaw_range: 3.141592653589793
      pusher_xy_noise: 0.05
      goal_conditioned: false
      observation_noise: true
      horizon_steps: 0
      closeness_bonus: 0.0
      progress_bonus: 40.0
      dense_progress: 0.0
      stall_truncate_steps: 0
      mode: task
      exploration_max_displacement: 0.06
      exploration_max_forward: 0.0
      exploration_start_probability: 0.0
      exploration_start_max_s: 2.5
      object_joint: planar
      arm_response: false
      time_step: 0.0
    num_envs: 256
    num_workers: 0
    seed: 0
    envs_per_plant: 4
  ppo:
    learning_rate: 0.0003
    num_epochs: 8
    minibatch_size: 1024
    gamma: 0.99
    lam: 0.95
    clip: 0.2
    entropy_coef: 0.0
    value_coef: 1.0
    clip_value_loss: true
    max_grad_norm: 1.0
    desired_kl: 0.01
    min_learning_rate: 5.0e-05
    max_learning_rate: 0.001
    schedule: adaptive
    final_fraction: 0.1
  rollout_steps: 16
  total_env_steps: 1720000
  checkpoint_every: 10
  success_window: 10
  eval_every: 100
  eval_episodes: 100
  eval_seed: 999331
  init_std: 1.0
  tensorboard: true
  reward_scale: 0.1
  warm_start_steps: 0
  warm_start_calibration_episodes: 600
  warm_start_action_noise: 0.1
  warm_start_epochs: 30
  warm_start_init_std: 0.1
  critic_warmup_updates: 0
  property_input: privileged
  stack: 5
  init_checkpoint: ''
  init_checkpoint_std: 0.0
  recurrent: false
sensitivity:
  levels:
  - 0.0
  - 0.1
  - 0.2
  - 0.3
  - 0.45
  - 0.6
  - 0.8
  - 1.0
  episodes_per_level: 60
  seed: 777
  p: 0.9
  num_envs: 64
exploration:
  vec:
    env:
      task: edge_pushing
      randomize_initial_state: false
      object_xy_noise: 0.03
      object_x_extra: 0.0
      object_yaw_range: 3.141592653589793
      pusher_xy_noise: 0.05
      goal_conditioned: false
      observation_noise: true
      horizon_steps: 60
      closeness_bonus: 0.0
      progress_bonus: 0.0
      dense_progress: 0.0
      stall_truncate_steps: 0
      mode: exploration
      exploration_max_displacement: 0.06
      exploration_max_forward: 0.0
      exploration_start_probability: 0.0
      exploration_start_max_s: 2.5
      object_joint: planar
      arm_response: false
      time_step: 0.0
    num_envs: 128
    num_workers: 0
    seed: 1
    envs_per_plant: 4
  ppo:
    learning_rate: 0.0003
    num_epochs: 4
    minibatch_size: 64
    gamma: 0.99
    lam: 0.95
    clip: 0.2
    entropy_coef: 0.0
    value_coef: 1.0
    clip_value_loss: true
    max_grad_norm: 1.0
    desired_kl: 0.01
    min_learning_rate: 5.0e-05
    max_learning_rate: 0.001
    schedule: adaptive
    final_fraction: 0.1
  rollout_steps: 64
  total_env_steps: 600000
  r_estimation: 1.0
  r_failure: -5.0
  r_motion: 0.5
  r_slide: 0.0
  r_partial: 0.5
  estimator_kind: lstm
  ensemble_size: 5
  estimator_learning_rate: 0.001
  estimator_epochs: 1
  estimator_minibatch_envs: 64
  checkpoint_every: 5
  init_std: 0.5
  warm_start_episodes: 0
  critic_warmup_updates: 0
  reward_scale: 1.0
  probe_replay_chunks: 0
  warm_start_epochs: 10
  warm_start_imitation_steps: 300
  probe_speed_range:
  - 0.3
  - 0.3
  probe_angle_range: 0.05
  refit_episodes: 0
  refit_epochs: 10
  tensorboard: true
  error_from_step: 24
thresholds:
  episodes: 300
  seed: 4242
  q: 90.0
  min_switch_step: 0
  min_exploration_time_s: 0.0
