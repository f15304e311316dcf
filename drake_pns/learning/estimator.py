"""The online physical property and uncertainty estimator f_phi (paper, "Uncertainty estimator"
and appendix "Training the physical property and uncertainty estimator"), torch only.

All property values here are *normalised* to [-1, 1] with ``PropertySet.normalize``; variances
are in normalised units squared (``var_phys = var * (0.5 * (high - low))**2``).

Member interface (``LSTMEstimator``, ``TransformerEstimator``); N envs, T steps, D obs, P props:

- ``initial_state(N) -> state``; ``reset_state(state, dones (N,)) -> state`` (fresh where done)
- ``step(obs (N, D), state) -> (mean (N, P), log_var (N, P), new_state)``
- ``forward_sequence(obs (T, N, D), dones (T, N), state=None) -> (mean (T, N, P), log_var (T, N, P))``
  where ``dones[t]`` means the step taken at t ended the episode (``drake_pns.envs.vec_env``), so
  the state is reset *after* step t; ``state`` is the state before ``obs[0]`` (fresh if None).
  ``forward_sequence`` equals stepping one step at a time and resetting where done.

Outputs: the first P head units through Tanh = mean in [-1, 1]; the next P = log of the diagonal
covariance, soft-clamped to [LOG_VAR_MIN, LOG_VAR_MAX] = [-10, 2] (std 0.0067 .. 2.7 in
normalised units: below the observation noise floor, and wider than the whole [-1, 1] range).
The soft clamp (softplus at both ends) keeps a gradient everywhere, so a member whose log-variance
reached a bound can still move away from it; a hard clamp would freeze it there.

``EstimatorEnsemble``: M = 5 members that differ only by their random initialisation (the
paper's choice; every member sees the same data, no bootstrap). Its moments are those of the
equally weighted Gaussian mixture (paper, "Uncertainty estimator"), diagonal:
mean = 1/M sum_i mu_i; var = 1/M sum_i sigma_i^2 (aleatoric) + 1/M sum_i mu_i^2 - mean^2 (epistemic).
"""

import math
from typing import NamedTuple

import torch
from torch import nn

from drake_pns.learning.networks import Normalizer, lstm_over_episodes, reset_where

LOG_VAR_MIN = -10.0
LOG_VAR_MAX = 2.0
ENSEMBLE_SIZE = 5


def soft_clamp(x, low=LOG_VAR_MIN, high=LOG_VAR_MAX):
    """Smooth clamp to (low, high): ~identity well inside, softplus saturation at both ends."""
    x = high - nn.functional.softplus(high - x)
    return low + nn.functional.softplus(x - low)


def gaussian_nll(mean, log_var, target, mask=None):
    """Mean over valid entries of 0.5 * sum_p [log_var_p + (target_p - mean_p)^2 / exp(log_var_p)].

    The paper's L_est (appendix, eq. "estimator loss") up to the constant P/2 ln(2 pi), for a
    diagonal covariance. mean, log_var, target (..., P); mask (...) bool/float or None."""
    per = 0.5 * (log_var + (target - mean) ** 2 * torch.exp(-log_var)).sum(-1)
    if mask is None:
        return per.mean()
    mask = mask.to(per.dtype)
    return (per * mask).sum() / mask.sum().clamp_min(1.0)


class _Head(nn.Module):
    """features -> (tanh mean, soft-clamped log-variance), P each."""

    def __init__(self, in_dim, num_props):
        super().__init__()
        self.num_props = num_props
        self.linear = nn.Linear(in_dim, 2 * num_props)

    def forward(self, x):
        mean, log_var = self.linear(x).split(self.num_props, dim=-1)
        return torch.tanh(mean), soft_clamp(log_var)


# -- LSTM member (the paper's estimator) -------------------------------------------------------
class LSTMEstimator(nn.Module):
    """Two LSTM layers of 128 then a linear head to 2P. state = (h, c), each (layers, N, hidden)."""

    def __init__(self, *, obs_dim, num_props, hidden_size=128, num_layers=2, obs_mean=None, obs_std=None):
        super().__init__()
        self.hparams = dict(
            kind="lstm", obs_dim=obs_dim, num_props=num_props, hidden_size=hidden_size, num_layers=num_layers
        )
        self.obs_norm = Normalizer(obs_dim, obs_mean, obs_std)
        self.lstm = nn.LSTM(obs_dim, hidden_size, num_layers=num_layers)
        self.head = _Head(hidden_size, num_props)

    def initial_state(self, num_envs):
        p = self.head.linear.weight
        z = torch.zeros(self.hparams["num_layers"], num_envs, self.hparams["hidden_size"], device=p.device)
        return (z, z.clone())

    def reset_state(self, state, dones):
        return tuple(reset_where(s, dones, 1) for s in state)

    def step(self, obs, state):
        out, state = self.lstm(self.obs_norm(obs).unsqueeze(0), state)
        mean, log_var = self.head(out.squeeze(0))
        return mean, log_var, state

    def forward_sequence(self, obs, dones, state=None):
        state = self.initial_state(obs.shape[1]) if state is None else state
        x = self.obs_norm(obs)
        if not dones[:-1].any():  # no reset inside the chunk: one fused call
            out, _ = self.lstm(x, state)
        else:
            out = lstm_over_episodes(self.lstm, x, dones, state)
        return self.head(out)


# -- Transformer member (the paper's alternative, appendix "Exploration policy training") -----
def sinusoidal_encoding(pos, d_model):
    """pos (...) long, step index within the episode -> (..., d_model) (Vaswani et al.)."""
    i = torch.arange(0, d_model, 2, device=pos.device, dtype=torch.float32)
    angle = pos.unsqueeze(-1).float() * torch.exp(-math.log(10000.0) * i / d_model)
    return torch.stack([angle.sin(), angle.cos()], dim=-1).flatten(-2)[..., :d_model]


class _Block(nn.Module):
    """Pre-LN self-attention block; queries attend to keys taken from the same layer's input."""

    def __init__(self, d_model, heads, ff):
        super().__init__()
        self.heads = heads
        self.ln1 = nn.LayerNorm(d_model)
        self.attn = nn.MultiheadAttention(d_model, heads, batch_first=True)
        self.ln2 = nn.LayerNorm(d_model)
        self.ff = nn.Sequential(nn.Linear(d_model, ff), nn.GELU(), nn.Linear(ff, d_model))

    def forward(self, q, kv, blocked):
        """q (N, Tq, d), kv (N, Tk, d), blocked (N, Tq, Tk) bool (True = may not attend)."""
        mask = blocked.repeat_interleave(self.heads, dim=0)
        kv_n = self.ln1(kv)
        x = q + self.attn(self.ln1(q), kv_n, kv_n, attn_mask=mask, need_weights=False)[0]
        return x + self.ff(self.ln2(x))


class TransformerState(NamedTuple):
    """Online cache of a TransformerEstimator for N envs and a window of W steps.

    layers: one (N, L, d) tensor per block, that block's inputs at the last L steps (oldest
    first), so a step costs O(L) and sees exactly what forward_sequence sees; valid (N, L) bool
    (False for steps of a previous episode); pos (N,) long, the episode step index of the next
    observation. L <= W grows from 0 with the steps and keeps only the slots some environment
    may still attend to (a short episode never pays for a long window)."""

    layers: tuple
    valid: torch.Tensor
    pos: torch.Tensor


class TransformerEstimator(nn.Module):
    """Causal self-attention over the episode so far (a sliding window of `window` steps).

    Each step attends to itself and the previous window - 1 steps of the same episode.
    Positional information: sinusoidal encoding of the step index within the episode.
    d_model 64, 2 layers, 4 heads, feed-forward 128, no dropout (the ensemble is the regulariser)."""

    def __init__(
        self,
        *,
        obs_dim,
        num_props,
        d_model=64,
        num_layers=2,
        heads=4,
        ff=128,
        window=256,
        obs_mean=None,
        obs_std=None,
    ):
        super().__init__()
        self.hparams = dict(
            kind="transformer",
            obs_dim=obs_dim,
            num_props=num_props,
            d_model=d_model,
            num_layers=num_layers,
            heads=heads,
            ff=ff,
            window=window,
        )
        self.obs_norm = Normalizer(obs_dim, obs_mean, obs_std)
        self.embed = nn.Linear(obs_dim, d_model)
        self.blocks = nn.ModuleList(_Block(d_model, heads, ff) for _ in range(num_layers))
        self.ln_out = nn.LayerNorm(d_model)
        self.head = _Head(d_model, num_props)

    def _embed(self, obs, pos):
        return self.embed(self.obs_norm(obs)) + sinusoidal_encoding(pos, self.hparams["d_model"])

    def initial_state(self, num_envs):
        dev = self.embed.weight.device
        d = self.hparams["d_model"]
        layers = tuple(torch.zeros(num_envs, 0, d, device=dev) for _ in self.blocks)
        return TransformerState(
            layers,
            torch.zeros(num_envs, 0, dtype=torch.bool, device=dev),
            torch.zeros(num_envs, dtype=torch.long, device=dev),
        )

    def reset_state(self, state, dones):
        dones = dones.bool()
        return TransformerState(state.layers, state.valid & ~dones[:, None], torch.where(dones, 0, state.pos))

    def step(self, obs, state):
        x = self._embed(obs, state.pos).unsqueeze(1)  # (N, 1, d)
        valid = torch.cat([state.valid, torch.ones_like(state.pos, dtype=torch.bool)[:, None]], dim=1)
        # drop the slots beyond the window and the oldest ones that no environment may attend to
        first_seen = int(valid.any(0).float().argmax())  # the new step's column is always valid
        start = max(first_seen, valid.shape[1] - self.hparams["window"])
        valid = valid[:, start:]
        blocked = ~valid.unsqueeze(1)  # (N, 1, L)
        layers = []
        for block, cache in zip(self.blocks, state.layers):
            kv = torch.cat([cache, x], dim=1)[:, start:]
            layers.append(kv)
            x = block(x, kv, blocked)
        mean, log_var = self.head(self.ln_out(x.squeeze(1)))
        return mean, log_var, TransformerState(tuple(layers), valid, state.pos + 1)

    def forward_sequence(self, obs, dones, state=None):
        """Memory O(N * heads * T * (W + T)) for the mask: minibatch over envs for long windows."""
        t_len, n = obs.shape[:2]
        dev = obs.device
        dones = dones.bool()
        # Episode segment of each step (0 = the episode the prefix state belongs to) and its
        # step index within the episode.
        seg = torch.cat([torch.zeros(1, n, dtype=torch.long, device=dev), dones[:-1].long().cumsum(0)], 0)
        pos0 = torch.zeros(n, dtype=torch.long, device=dev) if state is None else state.pos
        pos, cur = [], pos0
        for t in range(t_len):
            pos.append(cur)
            cur = torch.where(dones[t], 0, cur + 1)
        pos = torch.stack(pos, 0)  # (T, N)

        time_q = torch.arange(t_len, device=dev)
        if state is None:
            w_pre, time_k, seg_k, valid_k = (
                0,
                time_q,
                seg.T,
                torch.ones(n, t_len, dtype=torch.bool, device=dev),
            )
        else:
            w_pre = state.valid.shape[1]  # the cached steps, the newest last
            time_k = torch.cat([torch.arange(-w_pre, 0, device=dev), time_q])
            seg_k = torch.cat([torch.zeros(n, w_pre, dtype=torch.long, device=dev), seg.T], 1)
            valid_k = torch.cat([state.valid, torch.ones(n, t_len, dtype=torch.bool, device=dev)], 1)
        lag = time_q[:, None] - time_k[None, :]  # (T, W_pre + T)
        visible = (lag >= 0) & (lag < self.hparams["window"])
        visible = visible[None] & (seg.T[:, :, None] == seg_k[:, None, :]) & valid_k[:, None, :]

        x = self._embed(obs, pos).transpose(0, 1)  # (N, T, d)
        for i, block in enumerate(self.blocks):
            kv = x if state is None else torch.cat([state.layers[i], x], dim=1)
            x = block(x, kv, ~visible)
        mean, log_var = self.head(self.ln_out(x))
        return mean.transpose(0, 1), log_var.transpose(0, 1)


MEMBERS = {"lstm": LSTMEstimator, "transformer": TransformerEstimator}


# -- ensemble ----------------------------------------------------------------------------------
class EnsembleEstimate(NamedTuple):
    """mean, var (..., P): mixture moments; member_mean, member_log_var (M, ..., P)."""

    mean: torch.Tensor
    var: torch.Tensor
    member_mean: torch.Tensor
    member_log_var: torch.Tensor


def mixture_moments(member_mean, member_log_var):
    """(M, ..., P) member outputs -> EnsembleEstimate with the paper's diagonal mixture moments."""
    mean = member_mean.mean(0)
    aleatoric = member_log_var.exp().mean(0)
    epistemic = (member_mean**2).mean(0) - mean**2  # = population variance of the means
    return EnsembleEstimate(mean, aleatoric + epistemic.clamp_min(0.0), member_mean, member_log_var)


class EstimatorEnsemble(nn.Module):
    """M members with the member interface; state = list of member states."""

    def __init__(self, members):
        super().__init__()
        if not members:
            raise ValueError("an ensemble needs at least one member")
        self.members = nn.ModuleList(members)

    @classmethod
    def build(cls, kind="lstm", size=ENSEMBLE_SIZE, seed=0, **kwargs):
        """`size` members of MEMBERS[kind](**kwargs), member i initialised from seed + i.

        The global torch RNG is left untouched (fork_rng)."""
        if kind not in MEMBERS:
            raise ValueError(f"unknown estimator kind {kind!r}; known: {', '.join(MEMBERS)}")
        members = []
        for i in range(size):
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed + i)
                members.append(MEMBERS[kind](**kwargs))
        return cls(members)

    @property
    def hparams(self):
        return dict(self.members[0].hparams, size=len(self.members))

    def initial_state(self, num_envs):
        return [m.initial_state(num_envs) for m in self.members]

    def reset_state(self, state, dones):
        return [m.reset_state(s, dones) for m, s in zip(self.members, state)]

    def step(self, obs, state):
        """obs (N, D) -> (EnsembleEstimate with (N, P) moments and (M, N, P) members, new state)."""
        outs = [m.step(obs, s) for m, s in zip(self.members, state)]
        est = mixture_moments(torch.stack([o[0] for o in outs]), torch.stack([o[1] for o in outs]))
        return est, [o[2] for o in outs]

    def forward_sequence(self, obs, dones, state=None):
        """obs (T, N, D), dones (T, N) -> EnsembleEstimate with (T, N, P) moments."""
        state = [None] * len(self.members) if state is None else state
        outs = [m.forward_sequence(obs, dones, s) for m, s in zip(self.members, state)]
        return mixture_moments(torch.stack([o[0] for o in outs]), torch.stack([o[1] for o in outs]))

    def loss(self, obs_seq, dones, targets_normalised, mask=None, state=None):
        """Sum over members of each member's mean Gaussian NLL (``gaussian_nll``).

        obs_seq (T, N, D), dones (T, N), targets_normalised (T, N, P), mask (T, N) (e.g. steps
        before the switch / not padding), state = states before obs_seq[0] (fresh if None)."""
        est = self.forward_sequence(obs_seq, dones, state)
        return sum(
            gaussian_nll(m, lv, targets_normalised, mask)
            for m, lv in zip(est.member_mean, est.member_log_var)
        )


# -- exploration reward ------------------------------------------------------------------------
def exploration_reward(
    estimate_normalised, truth_normalised, thresholds, r_estimation, r_failure, failed, partial=0.0
):
    """The paper's r_exp (Method, eq. "exploration reward function"), the one definition.

    r_exp = r_failure      where the step violated the workspace (`failed`, (N,) bool),
            r_estimation   else where for every property j |phi*_j - phi_hat_j| < eps_threshold,j,
            0              otherwise,
    plus, where not failed, ``partial`` x the fraction of properties whose error is under its
    threshold (our shaping, 0 = the paper's reward: with six thresholds the indicator stays 0
    until the estimator is good at everything, and the explorer then learns only to avoid
    failures, i.e. to keep still).
    The paper's case equation reads "r_failure otherwise", but its text gives r_failure for
    workspace violations only; a violation takes precedence over an accurate estimate.
    estimate_normalised, truth_normalised (N, P); thresholds (P,) in the same normalised units
    (``normalised_thresholds`` converts physical ones) -> reward (N,) float.
    """
    thresholds = torch.as_tensor(
        thresholds, dtype=estimate_normalised.dtype, device=estimate_normalised.device
    )
    under = (truth_normalised - estimate_normalised).abs() < thresholds
    accurate = under.all(-1)
    zero = torch.zeros_like(estimate_normalised[..., 0])
    reward = torch.where(accurate, zero + r_estimation, zero) + partial * under.to(zero.dtype).mean(-1)
    return torch.where(failed.bool(), zero + r_failure, reward)


def motion_bonus(obs, next_obs, dones, weight, scale=0.01):
    """Shaping on the observed motion: weight x min(|object displacement| / scale, 1) per step,
    from consecutive observations (object x, y are obs[:, :2]) [m]; 0 where the episode ended
    (next_obs then belongs to the next episode). obs, next_obs (N, D); dones (N,) bool -> (N,)."""
    step = (next_obs[:, :2] - obs[:, :2]).norm(dim=-1)
    return torch.where(dones.bool(), torch.zeros_like(step), weight * (step / scale).clamp(max=1.0))


def normalised_thresholds(thresholds, low, high):
    """Physical error thresholds (P,) -> the same errors in [-1, 1] units: 2 eps / (high - low)."""
    low, high = torch.as_tensor(low, dtype=torch.float32), torch.as_tensor(high, dtype=torch.float32)
    return 2.0 * torch.as_tensor(thresholds, dtype=torch.float32) / (high - low)
