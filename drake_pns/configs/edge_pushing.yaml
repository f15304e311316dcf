# Edge Pushing's pipeline preset: PipelineConfig.for_task("edge_pushing") lays these keys over the
# dataclass defaults (drake_pns/training/pipeline.py), and each `pns train --config FILE` is laid
# over this. Only the keys that differ from the defaults, each with what it does and why; the
# measurements behind them: docs/DESIGN.md ("The pipeline").
task: edge_pushing
physics:
  # A free box on contact spheres: the table's loads follow the CoM, so friction acts under it (docs/PHYSICS.md).
  object_joint: free
  # Area-uniform contact feet (6 x 6 cell centres) and a mid-height pusher band: the table's friction acts about an
  # off-centre CoM within 6 % of a rigid box's lever arm (docs/PHYSICS.md, the last two sections).
  object_feet: area
  # 1/168 s [s], as Striking: 7 plant steps per control step.
  time_step: 0.005952380952380952
  # The training pusher answers as the deployed arm (models/calibration/arm_response_edge_pushing.json).
  arm_response: true
task_policy:
  vec:
    env:
      # No closeness bonus: with it the task policy learned to stand still.
      closeness_bonus: 0.0
      # End-of-episode bonus, 40 x the distance gained towards the target [m]: pays only for moving the box.
      progress_bonus: 40.0
      # No per-step progress term (Striking's shaping; not in the planar run).
      dense_progress: 0.0
      # Starts about the nominal pose, none further ahead [m] (Striking's; not in the planar run).
      object_x_extra: 0.0
      # No stall truncation: training episodes run the full horizon.
      stall_truncate_steps: 0
      # Half the task episodes start where the canonical probe leaves the scene after U[0, 2.5 s] (issue 13).
      exploration_start_probability: 0.5
  # Expert warm start [env steps]: the actor clones the privileged Edge strike expert (envs/expert.py
  # EdgeStrikeExpert: the box pushed along the line through its CoM and released short of the workspace
  # edge at the speed its slide model gives) before PPO, as Striking. PPO from scratch collapsed to leaving
  # the box alone (held-out 0.01 at update 100, the free box before 2026-12-22).
  warm_start_steps: 256000
  # The first 20 PPO updates train only the critic: its untrained noise would move the cloned actor.
  critic_warmup_updates: 20
  # PPO fine-tuning budget after the warm start [env steps]: 90 updates, 70 of them moving the actor.
  total_env_steps: 368640
  # Held-out evaluation choosing best.pt every 10 PPO updates, over 200 episodes.
  eval_every: 10
  eval_episodes: 200
  ppo:
    # KL(starting policy || policy) x 3 in PPO's loss, as Striking: without it PPO drifted from the warm start
    # (held-out 0.900 -> 0.905 at update 40 -> 0.855 at 70 on the area-feet box; docs/EXPERIMENTS.md session 13).
    anchor_kl_coef: 3.0
exploration:
  vec:
    env:
      # Exploration box reaches 0.15 m towards the target [m], as Striking.
      exploration_max_forward: 0.15
  # Probe warm start [episodes]: scripted probes train the estimator, the actor imitates one (else: kept still).
  warm_start_episodes: 1024
  # Action std PPO starts from (normalised units): it samples close to the imitated probe.
  init_std: 0.05
  # Exploration PPO budget after the warm start [env steps].
  total_env_steps: 400000
  # The first 10 PPO updates train only the critic.
  critic_warmup_updates: 10
  # PPO learns from reward x 0.1: the critic's targets near unit scale.
  reward_scale: 0.1
  # Estimator refit [episodes] on the final deterministic explorer.
  refit_episodes: 1024
  ppo:
    # Plain squared-error value loss: the clipped one cannot fit the fresh critic in time.
    clip_value_loss: false
    # Half the default KL target: PPO refines the imitated poke instead of replacing it.
    desired_kl: 0.005
    # Learning-rate cap of the adaptive schedule, for the same reason.
    max_learning_rate: 0.0003
