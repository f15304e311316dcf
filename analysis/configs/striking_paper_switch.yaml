# Laid over drake_pns/configs/striking.yaml (pns train --task striking --config THIS): a task policy
# trained to take over wherever exploration leaves the puck (issue 13). The preset already has the
# paper's switch rule with no floor. Not yet the preset: the run that tests it is pending
# (docs/RESULTS.md).
task_policy:
  vec:
    env:
      # Half the task episodes start where the canonical probe leaves the scene after U[0, 2.5 s]
      # (EnvConfig.exploration_start_probability); the expert's slide model is calibrated on the
      # same starts (calibrated at rest only, its carry terms extrapolate and it succeeds 0.12 of
      # the time from probed starts; calibrated on them, 0.93; docs/EXPERIMENTS.md, session 5).
      exploration_start_probability: 0.5
