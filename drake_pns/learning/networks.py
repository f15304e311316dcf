"""The two PPO policies of the paper (appendix "Training setup"), torch only.

Shapes at every seam (N = environments, T = time steps, H = history length, D = obs_dim,
P = properties, G = goal dim, A = action dim):

- ``TaskPolicyNet`` (privileged task policy pi_task): reads the last H = 5 observations stacked
  ``obs_stack`` (N, H, D) newest first, the *normalised* property vector ``props`` (N, P) in
  [-1, 1] (``PropertySet.normalize``; the estimator's mean lives in the same space, so the
  deployed diagram feeds the estimate straight in) and the goal (N, G) [m]. Observation and goal
  normalisation constants are buffers of the module (saved in its state_dict), so deployment
  cannot drift from training. Actor 256-128-64 Tanh + linear head -> Gaussian mean (N, A),
  unbounded: the environment clips actions to [-1, 1]. State-independent log-std (A,).
  Critic: same hidden sizes, output (N,). The baselines' variants read fewer states, or
  something else in place of phi* (PROPERTY_INPUTS): every variant takes the same arguments.
- ``ExplorationPolicyNet`` (pi_exp): obs (N, D) -> LSTM(128) -> 256-64 Tanh -> linear (A) for the
  actor; a *separate* LSTM(128) -> 256-64 Tanh -> linear (1) for the critic (as rsl_rl's
  ``ActorCriticRecurrent``): the value loss then never reshapes the actor's memory, and the two
  memories can be reset and truncated alike. The hidden state is passed explicitly (never kept
  in the module) so that a Drake LeafSystem can keep it in its Context and cloned contexts
  behave; ``reset_hidden`` zeroes it where an episode ended.
- ``RecurrentTaskPolicyNet`` (the DR+LSTM baseline's task policy): the explorer's two LSTMs on
  the newest observation and the goal, ``inputs(obs (N, D), goal (N, G))`` (N, D + G); no
  property input. Callers tell it from a TaskPolicyNet by ``recurrent``.

Done convention (as ``drake_pns.envs.vec_env``): ``dones[t]`` marks that the step taken at t
ended the episode, so ``obs[t + 1]`` is the first observation of a new one; recurrent state is
reset *after* step t, and the history stack is refilled with ``obs[t + 1]``.
"""

import math

import torch
from torch import nn

HISTORY_LENGTH = 5  # stacked observations of the task policy, s_t ... s_{t-4} (paper)
TASK_HIDDEN = (256, 128, 64)
EXPLORATION_LSTM = 128
EXPLORATION_HIDDEN = (256, 64)


# -- shared helpers (also used by the estimator) ------------------------------------------------
class Normalizer(nn.Module):
    """(x - mean) / std with constant buffers of shape (dim,); saved in the state_dict."""

    def __init__(self, dim, mean=None, std=None):
        super().__init__()
        mean = torch.zeros(dim) if mean is None else torch.as_tensor(mean, dtype=torch.float32)
        std = torch.ones(dim) if std is None else torch.as_tensor(std, dtype=torch.float32)
        if mean.shape != (dim,) or std.shape != (dim,):
            raise ValueError(
                f"normaliser expects mean/std of shape ({dim},), got {tuple(mean.shape)}, {tuple(std.shape)}"
            )
        if not torch.all(std > 0):
            raise ValueError(f"normaliser std must be > 0, got {std.tolist()}")
        self.register_buffer("mean", mean.clone().float())
        self.register_buffer("std", std.clone().float())

    def forward(self, x):
        return (x - self.mean) / self.std


def mlp(in_dim, hidden, out_dim, out_gain):
    """Linear-Tanh stack with orthogonal init (gain sqrt 2 hidden, `out_gain` for the head)."""
    layers, d = [], in_dim
    for h in hidden:
        lin = nn.Linear(d, h)
        nn.init.orthogonal_(lin.weight, math.sqrt(2.0))
        nn.init.zeros_(lin.bias)
        layers += [lin, nn.Tanh()]
        d = h
    head = nn.Linear(d, out_dim)
    nn.init.orthogonal_(head.weight, out_gain)
    nn.init.zeros_(head.bias)
    return nn.Sequential(*layers, head)


def reset_where(x, done, batch_dim):
    """Zero the entries of `x` whose batch index is done; `done` (N,) bool. Not in place."""
    shape = [1] * x.dim()
    shape[batch_dim] = done.shape[0]
    return x * (~done.bool()).to(x.dtype).reshape(shape)


def lstm_over_episodes(lstm, x, dones, hc):
    """Run `lstm` over a chunk x (T, N, F) whose columns contain episode ends, in ONE fused call.

    dones[t] (T, N) bool: the step at t ended the episode, so the state is zeroed before x[t + 1]
    (the convention of ``reset_where``); hc: the state before x[0], each (layers, N, H). The
    chunk is cut into episode segments, padded to the longest and run as a batch of segments
    (rsl_rl's split_and_pad_trajectories): each column's first segment starts from hc, the
    others from zeros. When the padded batch would be more than twice the chunk (many short
    episodes) it steps through time instead. Returns out (T, N, H), equal to stepping one step
    at a time."""
    T, N = dones.shape
    starts = torch.zeros(N, T, dtype=torch.bool, device=x.device)
    starts[:, 0] = True
    starts[:, 1:] = dones.T[:, :-1].bool()
    flat_starts = starts.reshape(-1)
    seg = flat_starts.long().cumsum(0) - 1  # segment index of every (env, t), env-major
    first = torch.nonzero(flat_starts).squeeze(1)  # flat index where each segment starts
    pos = torch.arange(N * T, device=x.device) - first[seg]
    num_seg = int(first.numel())
    length = int(pos.max()) + 1
    if num_seg * length > 2 * N * T:  # many short episodes: padding would cost more than a loop
        outs = []
        for t in range(T):
            out, hc = lstm(x[t : t + 1], hc)
            outs.append(out)
            hc = tuple(reset_where(s, dones[t], 1) for s in hc)
        return torch.cat(outs, 0)
    padded = x.new_zeros(length, num_seg, x.shape[-1])
    padded[pos, seg] = x.transpose(0, 1).reshape(N * T, -1)
    col_first = seg.reshape(N, T)[:, 0]  # the segment each column starts with
    init = []
    for s in hc:
        z = s.new_zeros(s.shape[0], num_seg, s.shape[2])
        z[:, col_first] = s
        init.append(z)
    out, _ = lstm(padded, tuple(init))
    return out[pos, seg].reshape(N, T, -1).transpose(0, 1)


def _gaussian(mean, log_std):
    return torch.distributions.Normal(mean, log_std.exp().expand_as(mean), validate_args=False)


def _ppo_terms(mean, std, value, actions, freeze_actor):
    """(mean, std, value) of a forward pass and the taken actions -> log_prob, entropy, value,
    mean, std; with freeze_actor the actor's outputs are detached."""
    if freeze_actor:
        mean, std = mean.detach(), std.detach()
    dist = torch.distributions.Normal(mean, std)
    return dist.log_prob(actions).sum(-1), dist.entropy().sum(-1), value, mean, std.expand_as(mean)


# -- observation history -----------------------------------------------------------------------
def push_history(history, obs, reset):
    """history (N, H, D) newest first, obs (N, D), reset (N,) bool -> new history (N, H, D).

    Where `reset`, every slot is filled with `obs` (the first observation of the new episode),
    so the policy never sees observations of the previous episode."""
    shifted = torch.cat([obs.unsqueeze(1), history[:, :-1]], dim=1)
    filled = obs.unsqueeze(1).expand_as(history)
    return torch.where(reset.bool()[:, None, None], filled, shifted)


class ObservationHistory:
    """Batched stack of the last `length` observations per environment, newest first.

    ``reset(obs)`` fills every slot of every environment; ``push(obs, dones)`` takes the
    (obs, dones) pair the vectorised env returned (obs is the new episode's first observation
    where done) and returns the stack (N, H, D)."""

    def __init__(self, num_envs, obs_dim, length=HISTORY_LENGTH, device=None):
        self.stack = torch.zeros(num_envs, length, obs_dim, device=device)

    def reset(self, obs):
        self.stack = obs.unsqueeze(1).expand_as(self.stack).clone()
        return self.stack

    def push(self, obs, dones):
        self.stack = push_history(self.stack, obs, dones)
        return self.stack


# -- privileged task policy --------------------------------------------------------------------
PROPERTY_INPUTS = ("privileged", "none", "estimated", "encoded", "adapted")
"""What a TaskPolicyNet reads of the properties: "privileged", phi* itself (the paper's task
policy); the baselines' variants (drake_pns.baselines): "none", nothing (domain randomisation);
"estimated", its own estimator's estimate of phi* from the stacked states (DR+Stack+Est);
"encoded", a latent z = encoder(phi*) (RMA's phase 1, privileged); "adapted", z from an
adaptation module on the stacked states (RMA as deployed)."""
LATENT_DIM = 8
"""Size of RMA's latent z (Kumar et al. 2021: 8)."""
PROPERTY_MODULE_HIDDEN = (256, 128)
"""Tanh hidden layers of the estimator, the encoder and the adaptation module."""
FROM_HISTORY = {"estimated": "estimator", "adapted": "adaptation"}
"""Variants that compute their property input from the stacked states -> that module's name.
Regression trains it (never PPO: its output reaches the actor and critic detached)."""


class TaskPolicyNet(nn.Module):
    """pi_task(a | s_t..s_{t-4}, phi*, g): Gaussian actor and value critic. Shapes in the module doc.

    It is always given the history (N, history, D) and the properties (N, P), so training,
    evaluation and the deployed diagram call every variant alike; `stack` (<= history) is how
    many of the newest states it reads, `property_input` what it reads of phi* (PROPERTY_INPUTS).
    The paper's task policy: stack = history = 5, property_input "privileged".

    The variants' own modules, each a PROPERTY_MODULE_HIDDEN Tanh MLP: "estimated" has
    ``estimator`` (S*D normalised stacked states -> P, the normalised properties' estimate),
    "encoded" ``encoder`` (P -> latent_dim), "adapted" ``adaptation`` (S*D -> latent_dim).
    ``history_estimate`` is the estimator's or the adaptation module's output with its graph,
    for their regression; the actor and critic read it detached. In "encoded" the encoder is
    trained with the actor (PPO, behaviour cloning) and the critic reads z detached, so the
    value loss (and critic-only updates) never move the actor's input."""

    recurrent = False  # no memory but the stacked states (RecurrentTaskPolicyNet has one)

    def __init__(
        self,
        *,
        obs_dim,
        num_props,
        action_dim=2,
        goal_dim=2,
        history=HISTORY_LENGTH,
        obs_mean=None,
        obs_std=None,
        goal_mean=None,
        goal_std=None,
        init_std=1.0,
        stack=None,
        property_input="privileged",
        latent_dim=LATENT_DIM,
    ):
        super().__init__()
        stack = history if stack is None else int(stack)
        if not 1 <= stack <= history:
            raise ValueError(f"stack must be in [1, history={history}], got {stack}")
        if property_input not in PROPERTY_INPUTS:
            raise ValueError(f"property_input must be one of {PROPERTY_INPUTS}, got {property_input!r}")
        self.hparams = dict(
            obs_dim=obs_dim,
            num_props=num_props,
            action_dim=action_dim,
            goal_dim=goal_dim,
            history=history,
            init_std=init_std,
            stack=stack,
            property_input=property_input,
        )
        if property_input in ("encoded", "adapted"):
            self.hparams["latent_dim"] = int(latent_dim)
        self.obs_norm = Normalizer(obs_dim, obs_mean, obs_std)
        self.goal_norm = Normalizer(goal_dim, goal_mean, goal_std)
        if property_input == "estimated":
            self.estimator = mlp(stack * obs_dim, PROPERTY_MODULE_HIDDEN, num_props, out_gain=1.0)
        elif property_input == "encoded":
            self.encoder = mlp(num_props, PROPERTY_MODULE_HIDDEN, latent_dim, out_gain=1.0)
        elif property_input == "adapted":
            self.adaptation = mlp(stack * obs_dim, PROPERTY_MODULE_HIDDEN, latent_dim, out_gain=1.0)
        prop_dim = {"none": 0, "privileged": num_props, "estimated": num_props}.get(
            property_input, latent_dim
        )
        in_dim = stack * obs_dim + prop_dim + goal_dim
        self.actor = mlp(in_dim, TASK_HIDDEN, action_dim, out_gain=0.01)
        self.critic = mlp(in_dim, TASK_HIDDEN, 1, out_gain=1.0)
        self.log_std = nn.Parameter(torch.full((action_dim,), math.log(init_std)))

    @property
    def property_input(self):
        return self.hparams.get("property_input", "privileged")

    @property
    def privileged(self):
        """Whether it reads the properties (the paper's task policy and RMA's phase 1 do)."""
        return self.property_input in ("privileged", "encoded")

    def _stacked(self, obs_stack):
        """(N, H, D) -> the normalised newest `stack` states, flat (N, S*D)."""
        h, d = self.hparams["history"], self.hparams["obs_dim"]
        if obs_stack.shape[-2:] != (h, d):
            raise ValueError(f"obs_stack must be (N, {h}, {d}), got {tuple(obs_stack.shape)}")
        return self.obs_norm(obs_stack[:, : self.hparams.get("stack", h)]).flatten(1)

    def history_estimate(self, obs_stack):
        """(N, H, D) -> the estimator's (N, P) or the adaptation module's (N, latent_dim) output,
        with its graph (what their regression fits); a ValueError for the other variants."""
        if self.property_input not in FROM_HISTORY:
            raise ValueError(f"a {self.property_input!r} task policy computes nothing from the history")
        return getattr(self, FROM_HISTORY[self.property_input])(self._stacked(obs_stack))

    def encode(self, props):
        """(N, P) normalised properties -> RMA's latent z (N, latent_dim) ("encoded" only)."""
        return self.encoder(props)

    def ppo_parameters(self):
        """The parameters PPO trains: all but those of a module fitted by regression (FROM_HISTORY)."""
        skip = FROM_HISTORY.get(self.property_input)
        return [p for name, p in self.named_parameters() if skip is None or not name.startswith(skip + ".")]

    def features(self, obs_stack, props, goal, *, critic=False):
        """(N, H, D), (N, P), (N, G) -> normalised flat input (N, S*D [+ K] + G), S = stack, K
        what it reads of the properties (PROPERTY_INPUTS; props is unused by "none", "estimated"
        and "adapted"). critic: the critic's input (z detached in "encoded")."""
        stacked = self._stacked(obs_stack)
        parts = [stacked]
        mode = self.property_input
        if mode == "privileged":
            parts.append(props)
        elif mode == "encoded":
            z = self.encoder(props)
            parts.append(z.detach() if critic else z)
        elif mode in FROM_HISTORY:
            parts.append(getattr(self, FROM_HISTORY[mode])(stacked).detach())
        if self.hparams["goal_dim"]:
            parts.append(self.goal_norm(goal))
        return torch.cat(parts, dim=-1)

    def distribution(self, obs_stack, props, goal):
        return _gaussian(self.actor(self.features(obs_stack, props, goal)), self.log_std)

    def act(self, obs_stack, props, goal, deterministic=False):
        """-> action (N, A) (unclipped), log_prob (N,) of that action."""
        dist = self.distribution(obs_stack, props, goal)
        action = dist.mean if deterministic else dist.sample()
        return action, dist.log_prob(action).sum(-1)

    def forward(self, obs_stack, props, goal):
        """-> action mean (N, A), std (N, A), value (N,) in one pass (PPO's adaptive-KL needs mean/std)."""
        x = self.features(obs_stack, props, goal)
        mean = self.actor(x)
        if self.property_input == "encoded":  # the critic's input differs (z detached)
            x = self.features(obs_stack, props, goal, critic=True)
        return mean, self.log_std.exp().expand_as(mean), self.critic(x).squeeze(-1)

    def evaluate(self, obs_stack, props, goal, actions, freeze_actor=False):
        """PPO's terms for `actions` (N, A): log_prob (N,), entropy (N,), value (N,), mean (N, A),
        std (N, A) (``ppo_update``'s ``evaluate`` contract). freeze_actor: no gradient reaches the
        actor or the action std (critic-only updates)."""
        return _ppo_terms(*self(obs_stack, props, goal), actions, freeze_actor)

    def value(self, obs_stack, props, goal):
        """-> value (N,)."""
        return self.critic(self.features(obs_stack, props, goal, critic=True)).squeeze(-1)

    def adapted(self):
        """RMA's deployed policy from an "encoded" one: a new "adapted" TaskPolicyNet with this
        one's actor, critic, action std and normalisers, and a fresh adaptation module (drawn
        from torch's global RNG) in place of the encoder."""
        if self.property_input != "encoded":
            raise ValueError(f"only an 'encoded' task policy has an adapted one, not {self.property_input!r}")
        net = TaskPolicyNet(**{**self.hparams, "property_input": "adapted"})
        shared = {k: v for k, v in self.state_dict().items() if not k.startswith("encoder.")}
        net.load_state_dict({**net.state_dict(), **shared})  # strict: every other key is the same
        return net.train(self.training)


# -- recurrent exploration policy --------------------------------------------------------------
class _RecurrentHead(nn.Module):
    """LSTM(1 layer) then a Tanh MLP; hidden state (h, c), each (1, N, hidden)."""

    def __init__(self, in_dim, lstm_size, hidden, out_dim, out_gain):
        super().__init__()
        self.lstm = nn.LSTM(in_dim, lstm_size)
        self.mlp = mlp(lstm_size, hidden, out_dim, out_gain)

    def step(self, x, hc):
        out, hc = self.lstm(x.unsqueeze(0), hc)
        return self.mlp(out.squeeze(0)), hc

    def sequence(self, x, dones, hc):
        """x (T, N, in), dones (T, N) -> out (T, N, out); state reset after each done step."""
        if not dones[:-1].any():  # no reset inside the chunk: one cuDNN/MKL call
            out, _ = self.lstm(x, hc)
            return self.mlp(out)
        return self.mlp(lstm_over_episodes(self.lstm, x, dones, hc))


class ExplorationPolicyNet(nn.Module):
    """pi_exp(a | s_<=t): LSTM actor and separate LSTM critic. Shapes in the module doc.

    hidden = (h_actor, c_actor, h_critic, c_critic), each (1, N, 128)."""

    def __init__(
        self,
        *,
        obs_dim,
        action_dim=2,
        obs_mean=None,
        obs_std=None,
        init_std=1.0,
        lstm_size=EXPLORATION_LSTM,
        hidden=EXPLORATION_HIDDEN,
    ):
        super().__init__()
        self.hparams = dict(
            obs_dim=obs_dim,
            action_dim=action_dim,
            init_std=init_std,
            lstm_size=lstm_size,
            hidden=list(hidden),
        )
        self.obs_norm = Normalizer(obs_dim, obs_mean, obs_std)
        self.actor = _RecurrentHead(obs_dim, lstm_size, hidden, action_dim, out_gain=0.01)
        self.critic = _RecurrentHead(obs_dim, lstm_size, hidden, 1, out_gain=1.0)
        self.log_std = nn.Parameter(torch.full((action_dim,), math.log(init_std)))

    def initial_hidden(self, num_envs):
        z = torch.zeros(1, num_envs, self.hparams["lstm_size"], device=self.log_std.device)
        return (z, z.clone(), z.clone(), z.clone())

    @staticmethod
    def reset_hidden(hidden, done_mask):
        """Zero the hidden state of environments whose episode ended; done_mask (N,) bool."""
        return tuple(reset_where(s, done_mask, 1) for s in hidden)

    @staticmethod
    def detach_hidden(hidden):
        """Cut the graph between PPO rollouts (truncated BPTT)."""
        return tuple(s.detach() for s in hidden)

    def step(self, obs, hidden):
        """obs (N, D) -> action mean (N, A), std (N, A), value (N,), new hidden (both memories)."""
        x = self.obs_norm(obs)
        mean, hc_a = self.actor.step(x, hidden[:2])
        value, hc_c = self.critic.step(x, hidden[2:])
        return mean, self.log_std.exp().expand_as(mean), value.squeeze(-1), (*hc_a, *hc_c)

    def act(self, obs, hidden, deterministic=False):
        """obs (N, D) -> action (N, A) (unclipped), log_prob (N,), value (N,), new hidden.

        Both memories advance, so the rollout stores one hidden state per step for PPO."""
        mean, _, value, hidden = self.step(obs, hidden)
        dist = _gaussian(mean, self.log_std)
        action = dist.mean if deterministic else dist.sample()
        return action, dist.log_prob(action).sum(-1), value, hidden

    def forward(self, obs, dones, hidden):
        """Sequence pass: obs (T, N, D), dones (T, N) bool (step t ended the episode), hidden = the
        state before obs[0] -> action mean (T, N, A), std (T, N, A), value (T, N)."""
        x = self.obs_norm(obs)
        mean = self.actor.sequence(x, dones, hidden[:2])
        value = self.critic.sequence(x, dones, hidden[2:])
        return mean, self.log_std.exp().expand_as(mean), value.squeeze(-1)

    def evaluate(self, obs, dones, actions, hidden, freeze_actor=False):
        """Sequence evaluation for PPO: as ``forward`` plus actions (T, N, A) -> log_prob (T, N),
        entropy (T, N), value (T, N), mean (T, N, A), std (T, N, A). freeze_actor: no gradient
        reaches the actor or the action std (critic-only updates)."""
        return _ppo_terms(*self(obs, dones, hidden), actions, freeze_actor)

    def value(self, obs, hidden):
        """obs (N, D) -> value (N,) without advancing the state (bootstrap at rollout end)."""
        value, _ = self.critic.step(self.obs_norm(obs), hidden[2:])
        return value.squeeze(-1)


class RecurrentTaskPolicyNet(ExplorationPolicyNet):
    """DR+LSTM's task policy (drake_pns.baselines ``dr_lstm``; Peng et al. 2018 with PPO): the
    explorer's LSTM actor and separate LSTM critic, reading per step x = ``inputs(obs, goal)``
    (N, D + G), the newest observation and the goal, normalised as TaskPolicyNet normalises
    them; no property input. Every method of ExplorationPolicyNet takes x for its obs, and the
    hidden state is passed the same way."""

    recurrent = True
    privileged = False
    property_input = "none"

    def __init__(
        self,
        *,
        obs_dim,
        num_props,
        action_dim=2,
        goal_dim=2,
        obs_mean=None,
        obs_std=None,
        goal_mean=None,
        goal_std=None,
        init_std=1.0,
        lstm_size=EXPLORATION_LSTM,
        hidden=EXPLORATION_HIDDEN,
    ):
        def joined(obs_part, goal_part, fill):
            parts = [torch.full((obs_dim,), fill) if obs_part is None else torch.as_tensor(obs_part).float()]
            parts.append(
                torch.full((goal_dim,), fill) if goal_part is None else torch.as_tensor(goal_part).float()
            )
            return torch.cat(parts)

        super().__init__(
            obs_dim=obs_dim + goal_dim,
            action_dim=action_dim,
            obs_mean=joined(obs_mean, goal_mean, 0.0),
            obs_std=joined(obs_std, goal_std, 1.0),
            init_std=init_std,
            lstm_size=lstm_size,
            hidden=hidden,
        )
        self.hparams = dict(
            obs_dim=obs_dim,
            num_props=num_props,
            action_dim=action_dim,
            goal_dim=goal_dim,
            init_std=init_std,
            lstm_size=lstm_size,
            hidden=list(hidden),
            recurrent=True,
        )

    @staticmethod
    def inputs(obs, goal):
        """obs (..., D), goal (..., G) -> the policy's input x (..., D + G) (unnormalised)."""
        return torch.cat([obs, goal], dim=-1)

    def ppo_parameters(self):
        """Every parameter (as TaskPolicyNet.ppo_parameters: PPO trains them all)."""
        return list(self.parameters())
