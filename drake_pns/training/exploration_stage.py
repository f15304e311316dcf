"""Stage 3: the exploration policy and the ensemble estimator, trained together (paper, Method
"Learning of Exploration and Property Estimation").

Per update: roll out the current exploration policy for `rollout_steps` steps in every
environment (EnvConfig.mode = "exploration": episodes of `horizon_steps`, failure when the
pusher leaves its workspace or the object leaves the exploration box), stepping the estimator
ensemble online on every observation; the reward of a step is
``drake_pns.learning.estimator.exploration_reward`` (r_estimation when every property's error,
in normalised units, is under its task-informed threshold from stage 2; r_failure on a
violation). Then one PPO update of the policy (recurrent: minibatches of whole environment
columns, the LSTM state at the rollout start carried in) and `estimator_epochs` passes of the
Gaussian NLL over the same rollout for every ensemble member (the paper trains the estimator on
the newest policy's data at every update).

The estimator sees exactly the observation the policy sees (the noisy 5-vector of
``drake_pns.envs.observation``), one step at a time. Reward timing: the reward of step t is
computed from the estimate after the observation that step produced; at an episode end (the
next observation belongs to the new episode) from the last estimate of the ending episode.

Optional warm start (ExplorationConfig.warm_start_episodes, ours): before the first update,
scripted probe episodes train the estimator and the actor imitates the canonical probe; the pair
is also kept in warm_start/ (with the probe episodes, probe_episodes.pt).

Run folder: config.yaml, exploration_policy.pt and estimator.pt (the latest update, written
atomically every `checkpoint_every` updates and at the end), log.jsonl; `resume=True`
continues from them.
"""

import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from drake_pns.bundle import make_estimator, make_exploration_policy
from drake_pns.config import ConfigError, EnvConfig, VecEnvConfig, dump_config
from drake_pns.io import atomic_open
from drake_pns.learning.checkpoints import CheckpointError, load_checkpoint, save_checkpoint
from drake_pns.learning.estimator import EstimatorEnsemble, exploration_reward, motion_bonus
from drake_pns.learning.estimator_training import estimation_rmse, fit_estimator, train_estimator_on_rollout
from drake_pns.learning.imitation import clone_exploration_actor
from drake_pns.learning.networks import ExplorationPolicyNet
from drake_pns.learning.ppo import PPOConfig, ppo_update
from drake_pns.learning.rollout import RolloutBuffer, normalized_properties, sample_action
from drake_pns.properties import property_set
from drake_pns.tasks import EXPLORATION_STEPS, get_task
from drake_pns.training.logs import StageLog, prepare_run_dir, time_shares


@dataclass(frozen=True)
class ExplorationConfig:
    """Stage 3's settings (the module doc); why the non-paper values: docs/EXPERIMENTS.md."""

    vec: VecEnvConfig = VecEnvConfig(
        env=EnvConfig(task="striking", mode="exploration", horizon_steps=EXPLORATION_STEPS), num_envs=128
    )
    """The exploration environments: episodes of EXPLORATION_STEPS control steps."""
    ppo: PPOConfig = PPOConfig(minibatch_size=64, num_epochs=4)
    """minibatch_size counts environment columns of `rollout_steps` steps (64 x 64 = the
    paper's batch of 4096 samples)."""
    rollout_steps: int = 64
    """Steps per environment between updates (paper: 64 for the exploration policy)."""
    total_env_steps: int = 600_000
    """PPO's budget [env steps] (the warm start's and the refit's episodes come on top)."""
    r_estimation: float = 1.0
    """Reward per step while every property's error is under its threshold (value: ours)."""
    r_failure: float = -5.0
    """Reward of a step that violates the workspace or exploration box (ends the episode; ours)."""
    r_slide: float = 0.5
    """Shaping: + r_slide x the environment's free-slide signal per step (task_rules.free_slide:
    min(object speed / 0.1 m/s, 1) while the object slides clear of the pusher, computed from
    the true state, so observation noise does not pay it; 0 = none)."""
    r_motion: float = 0.0
    """Shaping on the observed motion: + r_motion x min(observed object displacement per step
    / 1 cm, 1) (estimator.motion_bonus; 0 = none). The observation noise pays it at rest, so
    r_slide replaced it; it stays for the configuration of the shipped Edge Pushing run (0.5)."""
    r_partial: float = 0.5
    """Shaping: + r_partial x the fraction of properties under their threshold, per step
    (exploration_reward's `partial`; 0 = the paper's reward only)."""
    estimator_kind: str = "lstm"
    """'lstm' (paper) or 'transformer' (the paper's alternative)."""
    ensemble_size: int = 5
    """Ensemble members (paper: 5)."""
    estimator_learning_rate: float = 1e-3
    """Adam learning rate of the estimator."""
    estimator_epochs: int = 3
    """Passes of the NLL over each update's rollout, in minibatches of estimator_minibatch_envs
    environment columns (defaults: 3 x 128 / 32 = 12 gradient steps per update)."""
    estimator_minibatch_envs: int = 32
    """Environment columns per estimator minibatch."""
    checkpoint_every: int = 5
    """Updates between checkpoints."""
    init_std: float = 0.5
    """Initial action std (normalised units): random pushes at 1.0 end most first episodes by a
    violation."""
    warm_start_episodes: int = 0
    """Warm start (ours; 0 = off, the paper's cold start): before PPO, this many scripted probe
    episodes (envs/scripted.ProbePolicy of the kind `vec.env.probe`, PipelineConfig.probe: one
    poke at a speed drawn from `probe_speed_range`, direction within +-`probe_angle_range` of
    the object centre, then the pusher stops dead, the
    object slides free, and the pusher backs off to its start) train the estimator for
    `warm_start_epochs` passes of the NLL, and the explorer's actor imitates the canonical probe
    (PROBE_SPEED, straight at the centre) for `warm_start_imitation_steps` steps. Why:
    docs/DESIGN.md."""
    critic_warmup_updates: int = 0
    """PPO updates at the start (after a warm start) that train only the critic, the actor
    frozen: the warm-started actor meets a fresh critic whose advantages are noise."""
    reward_scale: float = 1.0
    """PPO learns from reward x reward_scale (as TaskPolicyConfig.reward_scale); logs show the
    unscaled reward."""
    probe_replay_chunks: int = 0
    """Warm-start probe chunks (num_envs episodes each) replayed in one NLL pass per PPO update,
    after the rollout's own passes (0 = none), so the estimator keeps its accuracy on the
    deterministic poke. The chunks are kept in warm_start/probe_episodes.pt for resume."""
    warm_start_epochs: int = 10
    """NLL passes over the warm start's probe episodes."""
    warm_start_imitation_steps: int = 300
    """Full-batch behaviour-cloning steps of the explorer's actor on the canonical probe."""
    probe_speed_range: tuple = (0.3, 0.3)
    """Speeds of the warm start's probes [m/s], drawn uniformly. The default is the canonical
    speed alone, the probe the explorer imitates and deploys: the slide distance then maps to
    the friction alone."""
    probe_angle_range: float = 0.05
    """Half-width of the probes' direction range around the object centre [rad]."""
    refit_episodes: int = 0
    """Estimator refit (ours; 0 = off): after PPO, this many episodes of the final explorer
    acting deterministically, as it does in evaluation and in the deployed diagram, train the
    estimator for `refit_epochs` more passes of the NLL (one further chunk held out measures it
    before and after). Why: during PPO the estimator learns from the stochastic rollouts, not
    from the deterministic poke it meets in deployment (docs/DESIGN.md)."""
    refit_epochs: int = 10
    """NLL passes of the refit."""
    tensorboard: bool = True
    """Also write the logged scalars as TensorBoard events (run folder's tb/)."""
    error_from_step: int = 24
    """Per-property RMSE is logged over episode steps >= this (1 s), when exploration had time."""

    def __post_init__(self):
        if self.ppo.anchor_kl_coef > 0:
            raise ConfigError(
                "ExplorationConfig.ppo.anchor_kl_coef: the anchor exists for the task policy only"
            )


@dataclass
class _State:
    update: int = 0
    env_steps: int = 0
    wall_s: float = 0.0
    history: list = field(default_factory=list)
    warm_start_env_steps: int = 0
    """Env steps of the warm start's probe episodes (0 = none or not yet done)."""
    warm_start: dict = field(default_factory=dict)
    """The warm start's measurements (estimator NLL, held-out RMSE, imitation MSE)."""
    refit_env_steps: int = 0
    refit: dict = field(default_factory=dict)
    """The estimator refit's measurements (held-out RMSE before and after), once done."""
    rollout_s: float = 0.0
    """PPO's rollouts so far [s]."""
    update_s: float = 0.0
    """PPO's updates, the estimator's passes over each rollout and the probe replay so far [s]."""


@dataclass
class _Run:
    """What every step of the stage works on: its config and folder, the error thresholds (P,)
    [normalised], the explorer and the estimator with their optimizers, and the training state
    saved with them."""

    config: ExplorationConfig
    run_dir: Path
    thresholds: torch.Tensor
    policy: ExplorationPolicyNet
    estimator: EstimatorEnsemble
    opt_pi: torch.optim.Optimizer
    opt_est: torch.optim.Optimizer
    state: _State = field(default_factory=_State)

    @property
    def pset(self):
        return property_set(self.config.vec.env.task)

    def save(self, folder=None):
        """estimator.pt and exploration_policy.pt (weights, optimizer, config, state) in `folder`
        (default run_dir), each written atomically."""
        folder = self.run_dir if folder is None else folder
        task, names = self.config.vec.env.task, list(self.pset.names)
        common = {
            "train": asdict(self.config),
            "state": asdict(self.state),
            "thresholds": [float(t) for t in self.thresholds.tolist()],
        }
        save_checkpoint(
            folder / "estimator.pt",
            kind="estimator",
            task=task,
            property_names=names,
            config={**common, "estimator": self.estimator.hparams},
            state_dict={"estimator": self.estimator.state_dict(), "optimizer": self.opt_est.state_dict()},
        )
        save_checkpoint(
            folder / "exploration_policy.pt",
            kind="exploration_policy",
            task=task,
            property_names=names,
            config={**common, "policy": self.policy.hparams},
            state_dict={"policy": self.policy.state_dict(), "optimizer": self.opt_pi.state_dict()},
        )

    def resume(self, log):
        """Load both networks, their optimizers and the state from run_dir."""
        task, names = self.config.vec.env.task, self.pset.names
        cp = load_checkpoint(self.run_dir / "exploration_policy.pt", "exploration_policy", task, names)
        ce = load_checkpoint(self.run_dir / "estimator.pt", "estimator", task, names)
        self.policy.load_state_dict(cp["state_dict"]["policy"])
        self.opt_pi.load_state_dict(cp["state_dict"]["optimizer"])
        self.estimator.load_state_dict(ce["state_dict"]["estimator"])
        self.opt_est.load_state_dict(ce["state_dict"]["optimizer"])
        self.state = _State(**cp["config"]["state"])
        log(f"resumed from {self.run_dir} at update {self.state.update}, {self.state.env_steps} env steps")


@dataclass
class _Online:
    """What the PPO rollouts carry from step to step and across updates: each environment's
    last observation (N, D) and extras, the explorer's hidden state, the estimator members'
    states before (est_pre) and after (est_post) that observation, the estimate it gave
    (est_cur), and each environment's step in its episode (N,)."""

    obs: torch.Tensor
    extras: dict
    hidden: tuple
    est_pre: list
    est_cur: object
    est_post: list
    ep_step: torch.Tensor

    @classmethod
    def start(cls, env, policy, estimator):
        obs, extras = env.reset()
        hidden = policy.initial_hidden(env.num_envs)
        est_pre = estimator.initial_state(env.num_envs)
        ep_step = torch.zeros(env.num_envs, dtype=torch.long)
        with torch.no_grad():
            est_cur, est_post = estimator.step(obs, est_pre)
        return cls(obs, extras, hidden, est_pre, est_cur, est_post, ep_step)


@dataclass
class _RolloutStats:
    """Counts over one rollout: the summed squared estimation errors (P,) over episode steps
    >= error_from_step and their number, the episodes that ended, those ended by a violation,
    and those that ended without one with every error under its threshold."""

    sq_err: torch.Tensor
    n_err: int = 0
    episodes: int = 0
    failures: int = 0
    accurate_end: int = 0

    def record(self, err, ep_step, dones, failed, thresholds, from_step):
        late = ep_step + 1 >= from_step
        self.sq_err += (err[late] ** 2).sum(0)
        self.n_err += int(late.sum())
        accurate = (err.abs() < thresholds).all(-1)
        self.episodes += int(dones.sum())
        self.failures += int((dones & failed).sum())
        self.accurate_end += int((dones & ~failed & accurate).sum())


def train_exploration(
    config: ExplorationConfig, run_dir, thresholds, *, resume=False, progress=None, log=print
):
    """Train the explorer and the estimator (the optional warm start, PPO, the optional refit)
    into run_dir; `thresholds` (P,) are the task-informed error thresholds in normalised units
    (stage 2). Returns a summary dict."""
    from drake_pns.envs.vec_env import VecEnv

    task = config.vec.env.task
    thresholds = _checked_thresholds(thresholds, property_set(task))
    run_dir = prepare_run_dir(run_dir, "exploration_policy.pt", resume)
    dump_config(config, run_dir / "config.yaml")
    torch.manual_seed(config.vec.seed)
    policy = make_exploration_policy(task, config.init_std)
    estimator = make_estimator(task, config.estimator_kind, config.ensemble_size, seed=config.vec.seed + 17)
    opt_pi = torch.optim.Adam(policy.parameters(), lr=config.ppo.learning_rate)
    opt_est = torch.optim.Adam(estimator.parameters(), lr=config.estimator_learning_rate)
    run = _Run(config, run_dir, thresholds, policy, estimator, opt_pi, opt_est)
    if resume and (run_dir / "exploration_policy.pt").is_file() and (run_dir / "estimator.pt").is_file():
        run.resume(log)
    vec_cfg = replace(config.vec, seed=config.vec.seed + 1_000_003 * run.state.update)
    with (
        VecEnv(vec_cfg) as env,
        StageLog(run_dir, config.tensorboard, resume_update=run.state.update) as logger,
    ):
        if config.warm_start_episodes and not run.state.warm_start_env_steps:
            _warm_start(env, run, logger, log)
        _train_ppo(env, run, logger, progress)
        if config.refit_episodes and not run.state.refit_env_steps:
            _refit(env, run, logger, log)
    state = run.state
    return {
        "env_steps": state.env_steps + state.warm_start_env_steps + state.refit_env_steps,
        "ppo_env_steps": state.env_steps,
        "warm_start_env_steps": state.warm_start_env_steps,
        "warm_start": state.warm_start,
        "refit_env_steps": state.refit_env_steps,
        "refit": state.refit,
        "wall_s": state.wall_s,
        **time_shares(state),
        "updates": state.update,
    }


def _checked_thresholds(thresholds, pset):
    thresholds = torch.as_tensor(np.asarray(thresholds, dtype=float), dtype=torch.float32)
    if thresholds.shape != (pset.dim,):
        raise ValueError(
            f"need {pset.dim} error thresholds for {list(pset.names)}, got shape {tuple(thresholds.shape)}"
        )
    return thresholds


def _warm_start(env, run, logger, log):
    """The probe warm start; its probe episodes kept for replay and resume, the warm-started
    pair saved in run_dir and, for comparison, in run_dir/warm_start."""
    state = run.state
    t_ws = time.perf_counter()
    state.warm_start, probe_chunks = _probe_warm_start(
        env, run.policy, run.estimator, run.opt_est, run.config, run.pset, log
    )
    state.warm_start_env_steps = state.warm_start.pop("env_steps")
    with atomic_open(run.run_dir / "warm_start" / PROBE_FILE, "wb") as f:
        torch.save(probe_chunks, f)
    state.wall_s += time.perf_counter() - t_ws
    entry = {"update": 0, "env_steps": 0, "wall_s": round(state.wall_s, 1), "warm_start": state.warm_start}
    logger.write(entry, 0)
    run.save()
    run.save(run.run_dir / "warm_start")


def _refit(env, run, logger, log):
    """The estimator refit after PPO, logged and saved."""
    state = run.state
    t_rf = time.perf_counter()
    state.refit = refit_estimator(env, run.policy, run.estimator, run.opt_est, run.config, run.pset, log)
    state.refit_env_steps = state.refit.pop("env_steps")
    state.wall_s += time.perf_counter() - t_rf
    entry = {
        "update": state.update,
        "env_steps": state.env_steps,
        "wall_s": round(state.wall_s, 1),
        "refit": state.refit,
    }
    logger.write(entry, state.env_steps)
    run.save()


def _train_ppo(env, run, logger, progress):
    """PPO updates until total_env_steps; each: rollout, PPO update, estimator passes over the
    rollout, probe replay, log, checkpoint."""
    config, state = run.config, run.state
    probe_chunks = _load_probe_chunks(run.run_dir, config) if config.probe_replay_chunks else []
    online = _Online.start(env, run.policy, run.estimator)
    start = time.perf_counter() - state.wall_s
    while state.env_steps < config.total_env_steps:
        t0 = time.perf_counter()
        h0, e0 = run.policy.detach_hidden(online.hidden), online.est_pre  # the states before the rollout
        rollout, counts = _rollout(env, run, online)
        rollout_s = time.perf_counter() - t0
        t1 = time.perf_counter()
        stats = _ppo_step(run, rollout, h0)
        est_loss = train_estimator_on_rollout(
            run.estimator,
            run.opt_est,
            rollout.data,
            e0,
            config.estimator_epochs,
            config.estimator_minibatch_envs,
        )
        _replay_probes(run, probe_chunks)
        update_s = time.perf_counter() - t1
        state.rollout_s += rollout_s
        state.update_s += update_s
        state.update += 1
        state.env_steps += config.rollout_steps * env.num_envs
        state.wall_s = time.perf_counter() - start
        rmse = (counts.sq_err / max(counts.n_err, 1)).sqrt()
        entry = {
            "update": state.update,
            "env_steps": state.env_steps,
            "wall_s": round(state.wall_s, 1),
            "rollout_s": round(rollout_s, 2),
            "update_s": round(update_s, 2),
            "episodes": counts.episodes,
            "failure_rate": counts.failures / max(counts.episodes, 1),
            "accurate_at_end_rate": counts.accurate_end / max(counts.episodes, 1),
            "mean_reward": float(rollout.data["rewards"].mean()),
            "estimator_nll": est_loss,
            "rmse_normalised": _rmse_dict(run.pset, rmse),
            "action_std": float(run.policy.log_std.detach().exp().mean()),
            **stats,
            "worker_restarts": env.worker_restarts,  # dead environment workers replaced so far
        }
        logger.write(entry, state.env_steps)
        if progress:
            progress(state.env_steps, config.total_env_steps, entry)
        if state.update % config.checkpoint_every == 0 or state.env_steps >= config.total_env_steps:
            run.save()


def _rollout(env, run, online):
    """rollout_steps steps of the stochastic explorer in every environment, the estimator
    stepped online -> (Rollout with rewards x reward_scale for GAE, _RolloutStats)."""
    config = run.config
    buffer, counts = RolloutBuffer(), _RolloutStats(torch.zeros(run.pset.dim))
    for _ in range(config.rollout_steps):
        _explore_step(env, run, online, buffer, counts)
    with torch.no_grad():
        last_value = run.policy.value(online.obs, online.hidden)
    return buffer.finish(last_value, config.ppo.gamma, config.ppo.lam, config.reward_scale), counts


def _explore_step(env, run, o, buffer, counts):
    """One environment step: act, step, feed the estimator the new observation, reward the
    step (the module doc's timing), advance the carried state `o`."""
    config, pset = run.config, run.pset
    with torch.no_grad():
        mean, std, value, hidden_next = run.policy.step(o.obs, o.hidden)
        action, log_prob = sample_action(mean, std)
    targets = normalized_properties(pset, o.extras["properties"])
    buffer.add(
        obs=o.obs, targets=targets, actions=action, log_prob=log_prob, values=value, mean=mean, std=std
    )
    prev_obs = o.obs
    o.obs, slide, dones, o.extras = env.step(action)
    with torch.no_grad():
        est_pre_next = run.estimator.reset_state(o.est_post, dones)
        est_next, o.est_post = run.estimator.step(o.obs, est_pre_next)
    stepped = normalized_properties(pset, o.extras["stepped_properties"])
    estimate = torch.where(dones[:, None], o.est_cur.mean, est_next.mean)
    failed = o.extras["failure"]
    reward = exploration_reward(
        estimate, stepped, run.thresholds, config.r_estimation, config.r_failure, failed, config.r_partial
    )
    if config.r_slide:
        reward = reward + config.r_slide * slide
    if config.r_motion:
        reward = reward + motion_bonus(prev_obs, o.obs, dones, config.r_motion)
    buffer.add(rewards=reward, dones=dones, time_outs=o.extras["time_outs"])
    counts.record(estimate - stepped, o.ep_step, dones, failed, run.thresholds, config.error_from_step)
    o.ep_step = torch.where(dones, 0, o.ep_step + 1)
    o.hidden = run.policy.reset_hidden(hidden_next, dones)
    o.est_pre, o.est_cur = est_pre_next, est_next


def _ppo_step(run, rollout, h0):
    """One recurrent PPO update: minibatches of whole environment columns, each from the
    explorer's hidden state h0 at the rollout start (the actor frozen during the first
    critic_warmup_updates) -> its statistics."""
    policy, data = run.policy, rollout.data
    freeze_actor = run.state.update < run.config.critic_warmup_updates

    def evaluate(idx):
        hidden = tuple(h[:, idx] for h in h0)
        inputs = (data[k][:, idx] for k in ("obs", "dones", "actions"))
        terms = policy.evaluate(*inputs, hidden, freeze_actor=freeze_actor)
        return tuple(t.transpose(0, 1) for t in terms)  # env-major, as the batch

    return ppo_update(
        evaluate,
        list(policy.parameters()),
        run.opt_pi,
        rollout.columns(),
        run.config.ppo,
        adapt_rate=not freeze_actor,
    )


def _replay_probes(run, probe_chunks):
    """ExplorationConfig.probe_replay_chunks: one NLL pass over as many warm-start probe
    chunks, taken round robin by update (deterministic)."""
    n = run.config.probe_replay_chunks if probe_chunks else 0
    for j in range(n):
        chunk = probe_chunks[(run.state.update * n + j) % len(probe_chunks)]
        fit_estimator(run.estimator, run.opt_est, [chunk], 1, run.config.estimator_minibatch_envs)


PROBE_FILE = "probe_episodes.pt"


def _load_probe_chunks(run_dir, config):
    """The warm start's probe chunks for ExplorationConfig.probe_replay_chunks (a clear error
    when a run with replay has lost them, or never had a warm start)."""
    path = run_dir / "warm_start" / PROBE_FILE
    if not config.warm_start_episodes:
        raise ValueError(
            "ExplorationConfig.probe_replay_chunks needs warm_start_episodes > 0 (the probe episodes)"
        )
    if not path.is_file():
        raise CheckpointError(
            f"{path}: missing; it holds the warm start's probe episodes that "
            "probe_replay_chunks replays (start the stage afresh)"
        )
    try:
        return torch.load(path, weights_only=True)
    except Exception as err:  # truncated or not a tensor file
        raise CheckpointError(f"{path}: unreadable ({err})") from err


def _probe_warm_start(env, policy, estimator, opt_est, config, pset, log):
    """ExplorationConfig.warm_start_episodes: probe episodes train the estimator, the canonical
    probe is imitated by the actor. One held-out chunk of probe episodes measures the estimator.
    Returns the measurements and the env steps used."""
    from drake_pns.envs.scripted import ProbePolicy

    N, T = env.num_envs, EXPLORATION_STEPS
    rng = np.random.default_rng(np.random.SeedSequence([config.vec.seed, 4242]))
    dt = get_task(pset.task).control_dt
    kind = config.vec.env.probe
    probe = ProbePolicy(pset.task, N, dt, config.probe_speed_range, config.probe_angle_range, kind)
    n_chunks = max(1, -(-config.warm_start_episodes // N))
    log(
        f"warm start: {n_chunks * N} {kind} probe episodes of {T} steps, then {config.warm_start_epochs} estimator epochs"
    )
    chunks = [collect_probe_rollouts(env, probe, rng, T, pset) for _ in range(n_chunks)]
    held_out = collect_probe_rollouts(env, probe, rng, T, pset)
    canonical = collect_probe_rollouts(env, ProbePolicy(pset.task, N, dt, kind=kind), rng, T, pset)
    nll, prior, rmse = _train_and_measure(
        estimator, opt_est, chunks, held_out, config.warm_start_epochs, config, log, "estimator warm start"
    )
    mse = clone_exploration_actor(policy, canonical, config.warm_start_imitation_steps)
    log(f"warm start: held-out RMSE (normalised) {_rmse_change(pset, prior, rmse)}; imitation MSE {mse:.2e}")
    return {
        "env_steps": (n_chunks + 2) * N * T,
        "episodes": n_chunks * N,
        "estimator_nll": nll,
        "imitation_mse": mse,
        "rmse_prior": _rmse_dict(pset, prior),
        "rmse_after": _rmse_dict(pset, rmse),
    }, chunks


def refit_estimator(env, policy, estimator, opt_est, config, pset, log):
    """ExplorationConfig.refit_episodes: rollouts of the deterministic explorer train the
    estimator for refit_epochs passes; one more chunk, held out, measures it before and after.
    Returns the measurements and the env steps used."""
    N, T = env.num_envs, EXPLORATION_STEPS
    n_chunks = max(1, -(-config.refit_episodes // N))
    log(
        f"estimator refit: {n_chunks * N} episodes of the deterministic explorer, then {config.refit_epochs} epochs"
    )
    chunks = [collect_policy_rollouts(env, policy, T, pset) for _ in range(n_chunks)]
    held_out = collect_policy_rollouts(env, policy, T, pset)
    nll, before, after = _train_and_measure(
        estimator, opt_est, chunks, held_out, config.refit_epochs, config, log, "estimator refit"
    )
    log(f"estimator refit: held-out RMSE (normalised) {_rmse_change(pset, before, after)}")
    return {
        "env_steps": (n_chunks + 1) * N * T,
        "episodes": n_chunks * N,
        "estimator_nll": nll,
        "rmse_before": _rmse_dict(pset, before),
        "rmse_after": _rmse_dict(pset, after),
    }


def _train_and_measure(estimator, optimizer, chunks, held_out, epochs, config, log, label):
    """`epochs` NLL passes over `chunks`, with the held-out RMSE before and after ->
    (last NLL, RMSE before (P,), RMSE after (P,)). The warm start's and the refit's core; each
    pass is logged as "  <label>: epoch e/n, NLL x"."""
    before = estimation_rmse(estimator, held_out, config.error_from_step)
    nll = fit_estimator(
        estimator,
        optimizer,
        chunks,
        epochs,
        config.estimator_minibatch_envs,
        progress=lambda e, n, nll: log(f"  {label}: epoch {e}/{n}, NLL {nll:.3f}"),
    )
    return nll, before, estimation_rmse(estimator, held_out, config.error_from_step)


def _rmse_dict(pset, rmse):
    return {n: round(float(v), 4) for n, v in zip(pset.names, rmse)}


def _rmse_change(pset, before, after):
    return ", ".join(
        f"{n} {a:.3f} -> {b:.3f}" for n, a, b in zip(pset.names, before.tolist(), after.tolist())
    )


def collect_policy_rollouts(env, policy, steps, pset):
    """Reset every environment and run the explorer's deterministic action for `steps` steps
    (episodes restart automatically, the recurrent state reset with them). Returns (T, N, ...)
    tensors like collect_probe_rollouts: obs, dones, targets, actions."""
    hidden = [policy.initial_hidden(env.num_envs)]

    def act(obs):
        with torch.no_grad():
            action, _, _, hidden[0] = policy.act(obs, hidden[0], deterministic=True)
        return action

    def restarted(obs, dones):
        hidden[0] = policy.reset_hidden(hidden[0], dones)

    return _collect_rollouts(env, steps, pset, act, restarted)


def collect_probe_rollouts(env, probe, rng, steps, pset):
    """Reset every environment and run the probe policy for `steps` steps (episodes restart
    automatically, each with a new probe). Returns (T, N, ...) tensors: obs, dones, targets
    (normalised properties of the episode each observation belongs to), actions."""
    return _collect_rollouts(
        env,
        steps,
        pset,
        lambda obs: torch.as_tensor(probe(), dtype=torch.float32),
        lambda obs, dones: probe.resample(rng, obs.numpy(), dones.numpy()),
    )


def _collect_rollouts(env, steps, pset, act, restarted):
    """The rollout loop of collect_*_rollouts: reset every environment, call
    `restarted(obs, all-True)`, then per step action = act(obs), step, `restarted(obs, dones)`."""
    obs, extras = env.reset()
    restarted(obs, torch.ones(env.num_envs, dtype=torch.bool))
    out = {k: [] for k in ("obs", "dones", "targets", "actions")}
    for _ in range(steps):
        action = act(obs)
        out["obs"].append(obs)
        out["targets"].append(normalized_properties(pset, extras["properties"]))
        out["actions"].append(action)
        obs, _, dones, extras = env.step(action)
        out["dones"].append(dones)
        restarted(obs, dones)
    return {k: torch.stack(v) for k, v in out.items()}
