"""The single-environment contract shared by every task (Drake + numpy, never torch).

A single environment owns one small Drake diagram and one Simulator. It is stepped by a worker
process of ``drake_pns.envs.vec_env`` and must therefore be picklable by construction arguments
only (workers build their own environments from a config).

Contract (shapes for one environment):

- ``reset(rng, properties=None, initial_state=None) -> obs``: ``obs`` float64 (obs_dim,). With
  ``properties=None`` the environment draws them from ``rng``; otherwise they are checked
  against the task's range and applied. Episode-level noise is drawn here.
- ``step(action) -> StepResult``: ``action`` float (action_dim,), clipped to the action bounds.
- ``properties``: the ground-truth property vector of the episode (property_set.dim,).
"""

from dataclasses import dataclass, field

import numpy as np


@dataclass
class StepResult:
    obs: np.ndarray  # (obs_dim,) noisy observation after the step
    reward: float
    terminated: bool  # success, failure or divergence ended the episode
    truncated: bool  # the horizon ended the episode
    success: bool  # the paper's success criterion, at the end of the episode
    failure: bool  # left the workspace / table, pole fell, or the simulation diverged
    diverged: bool = False  # Drake raised or produced a non-finite state
    info: dict = field(default_factory=dict)


class Env:
    """Base class: subclasses set the attributes below and implement reset/step."""

    task: str
    obs_dim: int
    action_dim: int
    control_dt: float  # [s]
    horizon_steps: int

    def reset(self, rng, properties=None, initial_state=None):
        raise NotImplementedError

    def step(self, action):
        raise NotImplementedError

    @property
    def properties(self):
        raise NotImplementedError


def gaussian_noise(rng, sigmas):
    """Zero-mean Gaussian noise with per-component standard deviations `sigmas`."""
    sigmas = np.asarray(sigmas, dtype=float)
    return rng.standard_normal(sigmas.shape) * sigmas
