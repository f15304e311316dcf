"""Behaviour cloning of a policy's actor mean, torch only (the warm starts of both PPO stages).

Both fit the actor's Gaussian mean to demonstrated actions by mean squared error with Adam
(learning rate 1e-3) over the actor's parameters alone: the critic and the action std are left
to PPO. They differ in how the data is batched, so they are two functions:

- ``clone_task_actor``: the task policy reads one step's inputs, so its demonstrations are
  independent samples: shuffled minibatches, epochs under a cosine learning-rate decay, the last
  10 % of the samples held out.
- ``clone_exploration_actor``: the recurrent explorer reads whole episodes, so every step is one
  full-batch pass over the demonstration rollout from a fresh hidden state.
- ``clone_recurrent_actor``: a recurrent policy on long demonstrations (DR+LSTM's task policy on
  the expert's): chunks of the sequences in shuffled minibatches, each from the memory the actor
  has at its start, as PPO trains it on rollouts (truncated backpropagation through time).

``fit_history_module`` is the same regression for a task policy's module on the stacked states
(TaskPolicyNet.history_estimate: the baselines' property estimator and RMA's adaptation module).
"""

import torch

from drake_pns.learning.networks import reset_where

LEARNING_RATE = 1e-3
"""Adam's rate of every fit here."""


def actor_parameters(policy):
    """The parameters of the mean's network, in registration order: `policy.actor` and, in RMA's
    phase 1 (TaskPolicyNet "encoded"), the encoder in front of it."""
    return [p for name, p in policy.named_parameters() if name.startswith(("actor.", "encoder."))]


def clone_task_actor(policy, data, epochs, minibatch, generator):
    """Fit a TaskPolicyNet's mean to `data`: stack (S, H, D), props (S, P), goal (S, G) ->
    actions (S, A), for `epochs` passes of minibatches of `minibatch` samples drawn with
    `generator`; the last 10 % of the samples (the latest demonstration steps) are held out.
    Returns (train MSE of the last epoch, held-out MSE; nan where there is none)."""
    S = data["actions"].shape[0]
    split = int(0.9 * S)
    opt = torch.optim.Adam(actor_parameters(policy), lr=LEARNING_RATE)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(epochs, 1))

    def loss_of(idx):
        feats = policy.features(data["stack"][idx], data["props"][idx], data["goal"][idx])
        return ((policy.actor(feats) - data["actions"][idx]) ** 2).mean()

    train = float("nan")
    for _ in range(epochs):
        train = _fit_pass(loss_of, torch.randperm(split, generator=generator).split(minibatch), opt)
        sched.step()
    with torch.no_grad():
        held_out = loss_of(torch.arange(split, S)).item() if S > split else float("nan")
    return train, held_out


def clone_exploration_actor(policy, data, steps, learning_rate=LEARNING_RATE):
    """Fit an ExplorationPolicyNet's mean to a rollout from fresh episodes: obs (T, N, D),
    dones (T, N) -> actions (T, N, A), `steps` full-batch gradient steps. Returns the MSE of
    the last step (nan for steps = 0)."""
    opt = torch.optim.Adam(actor_parameters(policy), lr=learning_rate)
    hidden = policy.initial_hidden(data["obs"].shape[1])
    loss = torch.tensor(float("nan"))
    for _ in range(steps):
        mean, _, _ = policy(data["obs"], data["dones"], hidden)
        loss = ((mean - data["actions"]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return loss.item()


def clone_recurrent_actor(policy, data, epochs, minibatch, chunk, generator):
    """Fit a recurrent policy's mean (ExplorationPolicyNet or RecurrentTaskPolicyNet: its actor
    on ``policy.obs_norm(obs)``) to demonstrations as sequences: obs (T, N, D), dones (T, N)
    -> actions (T, N, A). The sequences are cut into chunks of `chunk` steps (a last partial
    chunk is left out); at the start of every epoch the actor's memory is run over the whole
    sequence (no gradient; reset where an episode ended) for each chunk's initial state, then
    shuffled minibatches of max(1, minibatch // chunk) chunks take a step each, under a cosine
    learning-rate decay. The last 10 % of the environments are held out. Returns (train MSE of
    the last epoch, held-out MSE; nan where there is none)."""
    T, N = data["dones"].shape
    chunk = min(chunk, T)
    K = T // chunk
    x, dones = policy.obs_norm(data["obs"]), data["dones"].bool()

    def chunks(v):  # (T, N, ...) -> (chunk, K * N, ...): chunk k of environment n at k * N + n
        v = v[: K * chunk].reshape(K, chunk, N, *v.shape[2:]).transpose(0, 1)
        return v.reshape(chunk, K * N, *v.shape[3:])

    xs, ds, targets = chunks(x), chunks(dones), chunks(data["actions"])
    env_of = torch.arange(K * N) % N
    split = int(0.9 * N)
    train_idx, held_idx = torch.nonzero(env_of < split).squeeze(1), torch.nonzero(env_of >= split).squeeze(1)
    opt = torch.optim.Adam(actor_parameters(policy), lr=LEARNING_RATE)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(epochs, 1))

    def memory():  # the actor's (h, c) at every chunk start, each (1, K * N, H)
        size = policy.actor.lstm.hidden_size
        hc, starts = (x.new_zeros(1, N, size), x.new_zeros(1, N, size)), []
        with torch.no_grad():
            for t in range(K * chunk):
                if t % chunk == 0:
                    starts.append(hc)
                _, hc = policy.actor.lstm(x[t : t + 1], hc)
                hc = tuple(reset_where(s, dones[t], 1) for s in hc)
        return tuple(torch.cat([s[i] for s in starts], dim=1) for i in range(2))

    def loss_of(idx, hc):
        mean = policy.actor.sequence(xs[:, idx], ds[:, idx], tuple(s[:, idx] for s in hc))
        return ((mean - targets[:, idx]) ** 2).mean()

    train = float("nan")
    for _ in range(epochs):
        hc = memory()
        parts = torch.randperm(len(train_idx), generator=generator).split(max(1, minibatch // chunk))
        train = _fit_pass(lambda part, hc=hc: loss_of(train_idx[part], hc), parts, opt)
        sched.step()
    with torch.no_grad():
        held_out = loss_of(held_idx, memory()).item() if len(held_idx) else float("nan")
    return train, held_out


def fit_history_module(policy, stack, targets, optimizer, epochs, minibatch, generator=None):
    """Fit ``policy.history_estimate(stack)`` (S, K) to `targets` (S, K) by mean squared error:
    `epochs` passes of shuffled minibatches of `minibatch` samples, `optimizer` holding the
    module's parameters. Returns (MSE over all samples before, after)."""

    def loss_of(idx):
        return ((policy.history_estimate(stack[idx]) - targets[idx]) ** 2).mean()

    def mse():  # in chunks: the whole data set in one pass would hold all its activations
        with torch.no_grad():
            chunks = torch.arange(len(targets)).split(65536)
            return sum(loss_of(idx).item() * len(idx) for idx in chunks) / max(len(targets), 1)

    before = mse()
    for _ in range(epochs):
        _fit_pass(loss_of, torch.randperm(len(targets), generator=generator).split(minibatch), optimizer)
    return before, mse()


def _fit_pass(loss_of, batches, optimizer):
    """One pass of the fits here: a gradient step on loss_of(b) for each index batch b ->
    the mean of those losses (0 for no batch)."""
    total, count = 0.0, 0
    for idx in batches:
        loss = loss_of(idx)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        total, count = total + loss.item(), count + 1
    return total / max(count, 1)
