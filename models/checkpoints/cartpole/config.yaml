# The resolved TaskPolicyConfig of the CartPole run that produced task_policy.pt
# (analysis/cartpole_sensitivity.py, commit 48a9190). Keys the config gained after that run are
# filled in with the value that reproduces the run's code (the feature off), so the file reloads
# to the run's configuration whatever the defaults become (tests/test_config.py).
vec:
  env:
    task: cartpole
    randomize_initial_state: false
    object_xy_noise: 0.03
    object_x_extra: 0.0
    object_yaw_range: 3.141592653589793
    pusher_xy_noise: 0.05
    goal_conditioned: false
    observation_noise: true
    horizon_steps: 0
    closeness_bonus: 0.0
    progress_bonus: 0.0
    dense_progress: 0.0
    stall_truncate_steps: 0
    mode: task
    exploration_max_displacement: 0.06
    exploration_max_forward: 0.0
    exploration_start_probability: 0.0
    exploration_start_max_s: 2.5
    probe: hit
    object_joint: planar
    object_feet: rings
    arm_response: false
    time_step: 0.0
  num_envs: 128
  num_workers: 1
  seed: 0
  envs_per_plant: 4
ppo:
  learning_rate: 0.001
  num_epochs: 5
  minibatch_size: 512
  gamma: 0.99
  lam: 0.95
  clip: 0.2
  entropy_coef: 0.005
  value_coef: 1.0
  clip_value_loss: true
  max_grad_norm: 1.0
  desired_kl: 0.01
  min_learning_rate: 1.0e-05
  max_learning_rate: 0.01
  schedule: adaptive
  final_fraction: 0.1
  anchor_kl_coef: 0.0
rollout_steps: 16
total_env_steps: 1000000
checkpoint_every: 10
success_window: 10
eval_every: 50
eval_episodes: 100
eval_seed: 999331
eval_starts: nominal
init_std: 1.0
tensorboard: true
reward_scale: 0.1
warm_start_steps: 0
warm_start_calibration_episodes: 600
warm_start_action_noise: 0.1
warm_start_epochs: 30
warm_start_init_std: 0.1
warm_start_teacher: ''
critic_warmup_updates: 0
property_input: privileged
stack: 5
init_checkpoint: ''
init_checkpoint_std: 0.0
recurrent: false
