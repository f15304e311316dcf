"""Stage 2: task sensitivity (paper, "Modeling task performance sensitivity").

Roll out the privileged task policy with ONE property's input replaced by a value at a given
error level (all others exact), for every property and every level, count successes, fit the
uni-modal curves and compute the thresholds (drake_pns.sensitivity). Errors are absolute, in
the property's normalised [-1, 1] units. The perturbed value is true + s * eps with the sign s
drawn at random among the signs that keep it inside [-1, 1] (levels <= 1 always have one), so
the policy is never fed a value outside the range it was trained on.
"""

from collections import deque

import numpy as np
import torch

from drake_pns.config import EnvConfig, PhysicsConfig, VecEnvConfig
from drake_pns.learning.networks import ObservationHistory
from drake_pns.properties import property_set
from drake_pns.sensitivity import DEFAULT_P, SensitivityData, sensitivity_thresholds

DEFAULT_LEVELS = (0.0, 0.1, 0.2, 0.3, 0.45, 0.6, 0.8, 1.0)  # normalised error units


class ControllerPolicy:
    """A numpy controller in the task policy's interface, for the sweep and the evaluation.

    `controller.actions(obs (N, D), properties (N, P) in physical units) -> (N, A)`; it reads the
    newest observation of the stack and the property input de-normalised. Deterministic by
    construction (act's `deterministic` is accepted and ignored), no memory."""

    recurrent = False

    def __init__(self, controller, task):
        self.controller, self.pset = controller, property_set(task)

    def act(self, stack, props, goal, deterministic=True):
        del goal, deterministic
        obs = stack[:, 0].detach().cpu().numpy().astype(float)
        phys = self.pset.denormalize(props.detach().cpu().numpy().astype(float))
        return torch.as_tensor(self.controller.actions(obs, phys), dtype=torch.float32), None


def perturbed_input(true_n, j, eps, rng):
    """Copy of the normalised property vector with entry j moved by eps inside [-1, 1]."""
    out = true_n.copy()
    signs = [s for s in (1.0, -1.0) if abs(true_n[j] + s * eps) <= 1.0 + 1e-12]
    s = signs[rng.integers(len(signs))] if signs else (1.0 if true_n[j] < 0 else -1.0)
    out[j] = np.clip(true_n[j] + s * eps, -1.0, 1.0)
    return out


class _Sweep:
    """The (property, level) episodes still to run, the one each environment runs and its
    perturbed property input (num_envs, P), and the counts per property and level."""

    def __init__(self, pset, levels, episodes_per_level, num_envs, rng):
        P, L = pset.dim, len(levels)
        self.pset, self.levels, self.rng = pset, levels, rng
        self.queue = deque((j, li) for _ in range(episodes_per_level) for j in range(P) for li in range(L))
        self.total, self.done = len(self.queue), 0
        self.successes, self.trials = np.zeros((P, L), int), np.zeros((P, L), int)
        self.assigned = [None] * num_envs
        self.inputs = np.zeros((num_envs, P))

    def assign(self, i, props):
        """Environment i starts the next queued episode (none when the queue is empty) with
        the physical properties `props` (P,): its input is perturbed accordingly."""
        self.assigned[i] = self.queue.popleft() if self.queue else None
        true_n = self.pset.normalize(props)
        if self.assigned[i] is None:
            self.inputs[i] = true_n
        else:
            j, li = self.assigned[i]
            self.inputs[i] = perturbed_input(true_n, j, self.levels[li], self.rng)

    def count(self, i, success):
        """Environment i's episode ended: count it if it was a queued one."""
        if self.assigned[i] is not None:
            j, li = self.assigned[i]
            self.trials[j, li] += 1
            self.successes[j, li] += int(success)
            self.done += 1


def collect_sensitivity(
    policy,
    task,
    *,
    levels=DEFAULT_LEVELS,
    episodes_per_level=60,
    seed=777,
    num_envs=64,
    num_workers=0,
    progress=None,
    step_counter=None,
    horizon_steps=0,
    physics=PhysicsConfig(),
):
    """Run len(properties) x len(levels) x episodes_per_level episodes; returns SensitivityData
    per property. Each environment takes the next (property, level) episode from a queue when
    its previous episode ends. step_counter: a one-element list that receives the env steps
    of the sweep's episodes;
    horizon_steps: episode length (0 = the task's 300)."""
    from drake_pns.envs.vec_env import VecEnv

    if max(levels) > 1.0 or min(levels) < 0.0:
        raise ValueError(f"error levels must lie in [0, 1] normalised units, got {levels}")
    pset = property_set(task)
    sweep = _Sweep(pset, levels, episodes_per_level, num_envs, np.random.default_rng(seed))
    cfg = VecEnvConfig(
        env=physics.apply(EnvConfig(task=task, horizon_steps=horizon_steps)),
        num_envs=num_envs,
        num_workers=num_workers,
        seed=seed,
    )
    with VecEnv(cfg) as env, torch.inference_mode():
        obs, extras = env.reset()
        props = extras["properties"].numpy().astype(float)
        for i in range(num_envs):
            sweep.assign(i, props[i])
        hist = ObservationHistory(num_envs, env.num_obs)
        stack = hist.reset(obs)
        while sweep.done < sweep.total:
            inputs = torch.as_tensor(sweep.inputs, dtype=torch.float32)
            action, _ = policy.act(stack, inputs, extras["goal"].float(), deterministic=True)
            # once the queue is empty, environments without an episode of the sweep are left out
            active = np.array([a is not None for a in sweep.assigned])
            obs, _, dones, extras = env.step(action, active=active)
            if step_counter is not None:
                step_counter[0] += int(active.sum())
            props = extras["properties"].numpy().astype(float)
            for i in torch.nonzero(dones).flatten().tolist():
                sweep.count(i, extras["success"][i])
                sweep.assign(i, props[i])
            stack = hist.push(obs, dones)
            if progress:
                progress(sweep.done, sweep.total)
    return [
        SensitivityData(name, np.array(levels, float), sweep.successes[j], sweep.trials[j])
        for j, name in enumerate(pset.names)
    ]


def run_sensitivity(policy, task, p=DEFAULT_P, **kwargs):
    """collect_sensitivity then the fits and thresholds (at p x max); returns a SensitivityResult."""
    data = collect_sensitivity(policy, task, **kwargs)
    meta = {
        "task": task,
        **{
            k: (list(v) if isinstance(v, tuple) else v)
            for k, v in kwargs.items()
            if k not in ("progress", "step_counter", "physics")
        },
        "physics": kwargs.get("physics", PhysicsConfig()).to_dict(),
    }
    return sensitivity_thresholds(data, p=p, meta=meta)
