"""PPO for the task and exploration policies (torch only).

Why our own PPO and not rsl_rl's runner: our policies read inputs rsl_rl's models do not
assemble (a 5-step observation history plus privileged properties and goal; an LSTM explorer
whose reward comes from an estimator trained on the same rollouts), and rsl_rl 5 pulls
tensordict, onnx and GitPython. The algorithm follows rsl_rl's `algorithms/ppo.py`: clipped
surrogate, clipped value loss, global gradient-norm clipping and an adaptive-KL learning-rate
schedule.

One deliberate difference from rsl_rl: the rate is adapted once per *epoch* from the epoch's
mean KL, not after every minibatch. The KL of late epochs against the rollout policy is larger
whatever the rate, so adapting per minibatch (8 epochs x 4 minibatches = 32 multiplicative moves
per update) drives the rate down to its floor (measured on Striking: docs/EXPERIMENTS.md).

Shapes: T rollout steps, N environments. Tensors are float32 on the CPU.
"""

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class PPOConfig:
    """The paper's Table of PPO hyperparameters where it gives them."""

    learning_rate: float = 3e-4
    """Initial Adam learning rate (paper)."""
    num_epochs: int = 8
    """Passes over each rollout (paper)."""
    minibatch_size: int = 4096
    """Samples per gradient step (paper: batch size 4096)."""
    gamma: float = 0.99
    lam: float = 0.95
    clip: float = 0.2
    entropy_coef: float = 0.0
    value_coef: float = 1.0
    clip_value_loss: bool = True
    """rsl_rl's clipped value loss (the value may move by at most `clip` per update from the
    rollout's); False = plain squared error."""
    max_grad_norm: float = 1.0
    desired_kl: float = 0.01
    """Adaptive schedule: after each epoch the rate is divided by 1.5 if the epoch's mean KL is
    above 2x this value and multiplied by 1.5 below half of it; 0 keeps the rate fixed."""
    min_learning_rate: float = 5e-5
    max_learning_rate: float = 1e-3
    schedule: str = "adaptive"
    """'adaptive' (the KL rule above) or 'linear': the rate falls linearly from learning_rate to
    final_fraction x learning_rate over the run (the caller passes the progress), KL unused."""
    final_fraction: float = 0.1
    anchor_kl_coef: float = 0.0
    """Ours, not the paper's (0 = off): the loss adds this weight times KL(anchor || policy) per
    sample, the anchor being the policy PPO started from (a warm start or an init checkpoint,
    frozen): a behaviour-cloning pull towards it that keeps PPO's steps near it, so that what PPO
    improves is also the deterministic policy that is deployed (without it, PPO raised the
    stochastic policy's success while the deterministic one fell: docs/EXPERIMENTS.md, session
    12). The batch then carries 'anchor_mean' and 'anchor_std'."""

    def __post_init__(self):
        if self.schedule not in ("adaptive", "linear"):
            raise ValueError(f"PPOConfig.schedule must be 'adaptive' or 'linear', got {self.schedule!r}")
        if self.anchor_kl_coef < 0:
            raise ValueError(f"PPOConfig.anchor_kl_coef must be >= 0, got {self.anchor_kl_coef}")

    def scheduled_rate(self, progress):
        """The 'linear' schedule's rate at progress in [0, 1] (fraction of the budget done)."""
        p = min(max(float(progress), 0.0), 1.0)
        return self.learning_rate * (1.0 - (1.0 - self.final_fraction) * p)


def compute_gae(rewards, values, dones, time_outs, last_values, gamma, lam):
    """Generalised advantage estimation.

    rewards, values, dones, time_outs: (T, N); last_values: (N,) the value of the observation
    after the last step. A time-out is not a real termination: its reward is bootstrapped with
    gamma * V(s_T) (approximated by the value of the state that timed out, as rsl_rl does) and
    the trace is cut there like any episode end. Returns (advantages, returns), each (T, N).
    """
    T = rewards.shape[0]
    rewards = rewards + gamma * values * time_outs.float()
    advantages = torch.zeros_like(rewards)
    next_adv = torch.zeros_like(last_values)
    next_value = last_values
    for t in reversed(range(T)):
        not_done = 1.0 - dones[t].float()
        delta = rewards[t] + gamma * next_value * not_done - values[t]
        next_adv = delta + gamma * lam * not_done * next_adv
        advantages[t] = next_adv
        next_value = values[t]
    return advantages, advantages + values


def ppo_update(
    evaluate, parameters, optimizer, batch, config: PPOConfig, generator=None, progress=None, adapt_rate=True
):
    """One PPO update over a flattened rollout.

    evaluate(indices) -> (log_prob (B,), entropy (B,), value (B,), mean (B, A), std (B, A)) for the
    samples at `indices` (the caller holds the inputs). batch: dict with 'actions', 'log_prob',
    'values', 'returns', 'advantages', 'mean', 'std' over S samples (and 'anchor_mean',
    'anchor_std' with config.anchor_kl_coef > 0). Returns mean statistics and
    the (possibly adapted) learning rate. progress: fraction of the run done, for the 'linear'
    schedule (which sets the rate before the update). adapt_rate=False leaves the adaptive
    schedule's rate as it is: for a critic-only update (the actor frozen) the KL is 0, and the
    rule would raise the rate to max_learning_rate for the first update that moves the actor.
    """
    S = batch["advantages"].shape[0]
    adv = batch["advantages"]
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    stats = {"surrogate": 0.0, "value": 0.0, "entropy": 0.0, "kl": 0.0}
    anchored = config.anchor_kl_coef > 0
    if anchored:
        missing = [k for k in ("anchor_mean", "anchor_std") if k not in batch]
        if missing:
            raise ValueError(f"PPOConfig.anchor_kl_coef > 0 needs the batch's {missing}")
        stats["anchor_kl"] = 0.0
    updates = 0
    lr = optimizer.param_groups[0]["lr"]
    if config.schedule == "linear" and progress is not None:
        lr = config.scheduled_rate(progress)
        for group in optimizer.param_groups:
            group["lr"] = lr
    for _ in range(config.num_epochs):
        order = torch.randperm(S, generator=generator)
        epoch_kl, epoch_steps = 0.0, 0
        for start in range(0, S, config.minibatch_size):
            idx = order[start : start + config.minibatch_size]
            log_prob, entropy, value, mean, std = evaluate(idx)
            with torch.no_grad():
                kl = _gaussian_kl(batch["mean"][idx], batch["std"][idx], mean, std).mean()
            ratio = torch.exp(log_prob - batch["log_prob"][idx])
            a = adv[idx]
            surrogate = torch.max(-a * ratio, -a * ratio.clamp(1 - config.clip, 1 + config.clip)).mean()
            v_old, ret = batch["values"][idx], batch["returns"][idx]
            v_clipped = v_old + (value - v_old).clamp(-config.clip, config.clip)
            if config.clip_value_loss:
                value_loss = torch.max((value - ret) ** 2, (v_clipped - ret) ** 2).mean()
            else:
                value_loss = ((value - ret) ** 2).mean()
            loss = surrogate + config.value_coef * value_loss - config.entropy_coef * entropy.mean()
            if anchored:
                anchor_kl = _gaussian_kl(
                    batch["anchor_mean"][idx], batch["anchor_std"][idx], mean, std
                ).mean()
                loss = loss + config.anchor_kl_coef * anchor_kl
                stats["anchor_kl"] += anchor_kl.item()
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(parameters, config.max_grad_norm)
            optimizer.step()
            stats["surrogate"] += surrogate.item()
            stats["value"] += value_loss.item()
            stats["entropy"] += entropy.mean().item()
            stats["kl"] += kl.item()
            epoch_kl += kl.item()
            epoch_steps += 1
            updates += 1
        if config.schedule == "adaptive" and config.desired_kl > 0 and adapt_rate:
            epoch_kl /= max(epoch_steps, 1)
            if epoch_kl > 2.0 * config.desired_kl:
                lr = max(config.min_learning_rate, lr / 1.5)
            elif epoch_kl < 0.5 * config.desired_kl:
                lr = min(config.max_learning_rate, lr * 1.5)
            for group in optimizer.param_groups:
                group["lr"] = lr
    return {k: v / max(updates, 1) for k, v in stats.items()} | {"learning_rate": lr}


def _gaussian_kl(mu0, std0, mu1, std1):
    """KL(N0 || N1) of diagonal Gaussians, summed over the last axis."""
    return (torch.log(std1 / std0) + (std0**2 + (mu0 - mu1) ** 2) / (2.0 * std1**2) - 0.5).sum(-1)
