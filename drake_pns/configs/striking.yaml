# Striking's pipeline preset: PipelineConfig.for_task("striking") lays these keys over the dataclass
# defaults (drake_pns/training/pipeline.py), and each `pns train --config FILE` is laid over this.
# Only the keys that differ from the defaults, each with what it does and why; the measurements
# behind them: docs/DESIGN.md ("The pipeline").
task: striking
physics:
  # A free puck on 12 contact spheres: the table's loads follow the CoM, so friction acts under it (docs/PHYSICS.md).
  object_joint: free
  # 1/168 s [s]: slide within 3 % of v^2/(2 mu g) at 0.6-1.0 m/s (1/144 s: 3.4 %); 7 plant steps per control step.
  time_step: 0.005952380952380952
  # The training pusher answers as the deployed arm (models/calibration/arm_response.json, `pns calibrate arm`).
  arm_response: true
  # 36 contact spheres spread evenly under the puck and a mid-height pusher band: friction acts about the CoM
  # with the hydroelastic puck's lever arm (check-physics: CoM turn error 20.6 deg against 97.7, docs/PHYSICS.md).
  object_feet: area
task_policy:
  vec:
    env:
      # Half the task episodes start where the canonical probe leaves the scene after U[0, 2.5 s], the puck
      # possibly still moving (EnvConfig.exploration_start_probability): the task policy takes over wherever
      # exploration leaves it, and the expert's slide model is calibrated on the same starts (issue 13).
      exploration_start_probability: 0.5
  # Expert warm start [env steps]: the actor clones a privileged strike expert before PPO (faster, more precise).
  warm_start_steps: 256000
  # The first 20 PPO updates train only the critic: its untrained noise would move the cloned actor.
  critic_warmup_updates: 20
  # PPO fine-tuning budget after the warm start [env steps]: 90 updates, 70 of them moving the actor.
  total_env_steps: 368640
  # Held-out episodes per evaluation choosing best.pt: 200, so the warm start is compared more finely.
  eval_episodes: 200
  # A held-out evaluation every 10 updates: PPO's gains come within the first 30-50 actor updates.
  eval_every: 10
  ppo:
    # KL(clone || policy) x 3 in PPO's loss: without it PPO raised the stochastic policy's training success while
    # the deterministic one fell (0.765 -> 0.66); with it 0.765 -> 0.82-0.845 (docs/EXPERIMENTS.md, session 12).
    anchor_kl_coef: 3.0
exploration:
  vec:
    env:
      # Exploration box reaches 0.15 m towards the target [m]: room for the puck's free slide after a poke.
      exploration_max_forward: 0.15
  # The ensemble of causal Transformers (the paper's alternative to its LSTMs): on the same task policy it read
  # friction to 0.029 RMSE at the switch against 0.040, exploration success 0.760 against 0.602 (RESULTS, session 11).
  estimator_kind: transformer
  # Probe warm start [episodes]: scripted probes train the estimator, the actor imitates one (else: kept still).
  warm_start_episodes: 1024
  # Action std PPO starts from (normalised units, 0.06 m/s): it samples close to the imitated probe.
  init_std: 0.05
  # Exploration PPO budget after the warm start [env steps].
  total_env_steps: 400000
  # The first 10 PPO updates train only the critic: a fresh critic's noisy advantages would undo the imitation.
  critic_warmup_updates: 10
  # PPO learns from reward x 0.1: the critic's targets near unit scale.
  reward_scale: 0.1
  # Estimator refit [episodes] on the final deterministic explorer: its accuracy on that poke drifts during PPO.
  refit_episodes: 1024
  ppo:
    # Plain squared-error value loss: the clipped one (0.2 per update) cannot fit the fresh critic in time.
    clip_value_loss: false
    # Half the default KL target: smaller policy steps, so PPO refines the imitated poke instead of replacing it.
    desired_kl: 0.005
    # Learning-rate cap of the adaptive schedule, for the same reason.
    max_learning_rate: 0.0003
