"""Stage 1: the privileged task policy (PPO on the vectorised training environment).

Inputs per the paper: the last 5 observations, the ground-truth properties (normalised to
[-1, 1] by the task's PropertySet) and the goal. Rollouts of `rollout_steps` steps in all
environments, then a PPO update. The run folder holds the resolved config, `last.pt`
(written atomically every `checkpoint_every` updates and at the end), `best.pt` (highest
held-out success of the deterministic policy, evaluated every `eval_every` updates), `log.jsonl`
and `eval.jsonl`; `resume=True` continues from `last.pt`. Without a held-out evaluation
(`eval_every` 0, or too few updates) `best.pt` is the last one.

Expert warm start (ours, Striking; TaskPolicyConfig.warm_start_steps > 0): before the first
PPO update the actor is fitted by behaviour cloning to a privileged strike expert
(drake_pns.envs.expert) whose slide model is calibrated on Drake rollouts here; its held-out
evaluation is the first candidate for `best.pt`, and the run's `warm_start/` folder holds the
calibration (`slide_model.json`) and the warm start's report (`report.json`). With
TaskPolicyConfig.warm_start_teacher a privileged task-policy checkpoint plays the expert (any
task, no calibration): the comparisons distil the checkpoint our policy starts from this way.

Property inputs (TaskPolicyConfig.property_input; the baselines' variants, drake_pns.baselines):
a policy with its own estimator ("estimated") has it fitted by regression on the true
normalised properties of every update's rollout, after the PPO update (which it takes no part
in: the actor reads its estimate detached), and in the warm start on the demonstrations before
the actor is cloned, so the cloned actor reads the estimate it will act on. RMA's phase 1
("encoded") trains its encoder with the actor. A recurrent policy (TaskPolicyConfig.recurrent,
DR+LSTM) carries its LSTM state through the rollouts (reset where an episode ends) and PPO
takes minibatches of whole environment columns of the rollout, each from its state at the
rollout start (as the exploration stage); its warm start clones the actor on the
demonstrations as sequences (``clone_recurrent_actor``).

CartPole (paper, appendix "Training setup": "default training settings") has no goal: its
policy reads the last 5 of CartPoleEnv's 4-dim observations and the 4 normalised properties
(goal_dim 0); `cartpole_task_policy_config()` holds its PPO settings.
"""

import copy
import hashlib
import json
import math
import shutil
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import torch

from drake_pns.bundle import make_task_policy
from drake_pns.config import ConfigError, EnvConfig, PhysicsConfig, VecEnvConfig, dump_config
from drake_pns.learning.checkpoints import load_checkpoint, save_checkpoint
from drake_pns.learning.imitation import (
    LEARNING_RATE,
    clone_recurrent_actor,
    clone_task_actor,
    fit_history_module,
)
from drake_pns.learning.networks import (
    HISTORY_LENGTH,
    PROPERTY_INPUTS,
    ObservationHistory,
    TaskPolicyNet,
    reset_where,
)
from drake_pns.learning.ppo import PPOConfig, ppo_update
from drake_pns.learning.rollout import RolloutBuffer, normalized_properties, sample_action
from drake_pns.properties import property_set
from drake_pns.tasks import STRIKING, get_task
from drake_pns.training.logs import StageLog, prepare_run_dir, time_shares


@dataclass(frozen=True)
class TaskPolicyConfig:
    """Stage 1's settings (the module doc); why the non-paper values: docs/EXPERIMENTS.md."""

    vec: VecEnvConfig = VecEnvConfig(
        env=EnvConfig(
            task="striking",
            randomize_initial_state=True,
            object_xy_noise=0.06,
            object_x_extra=0.11,
            closeness_bonus=20.0,
            dense_progress=40.0,
            stall_truncate_steps=36,
        ),
        num_envs=256,
    )
    """The training environments, Striking's: the closeness bonus at episode ends plus the dense
    progress term, starts up to 0.11 m further ahead, and stalled episodes truncated after 1.5 s
    at rest. Edge Pushing replaces these in PipelineConfig.for_task."""
    ppo: PPOConfig = PPOConfig(minibatch_size=1024)
    """PPO settings: the adaptive-KL schedule (PPOConfig), minibatches of 1024 samples."""
    rollout_steps: int = 16
    """Steps per environment between updates (paper: 16 for the task policy)."""
    total_env_steps: int = 5_000_000
    """PPO's budget [env steps] (the warm start's steps come on top)."""
    checkpoint_every: int = 10
    """Updates between checkpoints."""
    success_window: int = 10
    """Updates over which the training success rate is averaged (logged). It over-weights short
    episodes (a window of time holds more of them), so best.pt is chosen by evaluation."""
    eval_every: int = 50
    """Updates between held-out evaluations (deterministic policy, fresh seed); best.pt keeps
    the checkpoint with the highest evaluated success rate. 0 disables."""
    eval_episodes: int = 100
    """Episodes per held-out evaluation."""
    eval_seed: int = 999_331
    """Seed of the held-out evaluations' episodes (the same at every evaluation)."""
    eval_starts: str = "nominal"
    """Where the held-out evaluations start: "nominal" (the object at its nominal pose, the
    pusher behind it) or "training" (the training environments' own start distribution:
    randomised, and the probed starts of vec.env.exploration_start_probability, the states a
    one-shot episode hands the task policy). The policy still acts deterministically."""
    init_std: float = 1.0
    """Initial action std (normalised units; actions are clipped to [-1, 1])."""
    tensorboard: bool = True
    """Also write the logged scalars as TensorBoard events (run folder's tb/)."""
    reward_scale: float = 0.1
    """PPO learns from reward * reward_scale (success +3, failure -1.5): the critic's targets
    then sit near unit scale, so its loss no longer dominates the shared gradient-norm clip.
    Success is still counted by the paper's criterion."""
    warm_start_steps: int = 0
    """Expert warm start (ours; 0 = off, the paper's cold start): before PPO, a privileged expert
    (drake_pns.envs.expert) runs this many env steps in the training environments and the
    actor's mean is fitted to its actions by behaviour cloning; PPO then fine-tunes from there
    (why: docs/DESIGN.md). Striking's strike expert is first calibrated on Drake rollouts; Edge
    Pushing's CoM-line push expert needs no calibration (not in its preset yet:
    docs/EXPERIMENTS.md, session 16); warm_start_teacher replaces either by a checkpoint."""
    warm_start_calibration_episodes: int = 600
    """Strikes per calibration round of the expert's slide model (two rounds: speeds scaled
    over a wide, then a narrow bracket around the model's)."""
    warm_start_action_noise: float = 0.1
    """Std of the Gaussian noise added to the expert's executed actions during the
    demonstrations (normalised units; the labels stay the expert's clean actions), so the
    demonstrations also cover states slightly off the expert's path."""
    warm_start_epochs: int = 30
    """Behaviour-cloning passes over the demonstrations (minibatches of ppo.minibatch_size)."""
    warm_start_init_std: float = 0.1
    """Action std PPO starts from after the warm start (normalised units; init_std is the
    cold start's)."""
    warm_start_teacher: str = ""
    """With warm_start_steps: a privileged task-policy checkpoint whose deterministic actions
    are the demonstrations, in place of the Striking expert (any task; no calibration). The
    comparisons use it where our task policy starts from an earlier run's checkpoint
    (Edge Pushing's planar policy): a baseline that cannot load those weights distils the same
    policy first (docs/DESIGN.md, "The comparisons"). A relative path is from the working
    directory."""
    critic_warmup_updates: int = 0
    """The first updates train only the critic (the actor and its std get no gradient): after
    a warm start the critic starts untrained, and its noise would otherwise move the cloned
    actor."""
    property_input: str = "privileged"
    """"privileged": the paper's task policy reads phi*; the baselines' (drake_pns.baselines):
    "none", it reads no property (`dr` / `dr_stack`); "estimated", its own estimator's estimate
    from the stacked states (`dr_stack_est`); "encoded", a latent of phi* (`rma`'s phase 1).
    Not "adapted" (RMA's deployed policy: its adaptation module is fitted, not trained by PPO)."""
    stack: int = 5
    """How many of the newest states the policy reads (the paper's 5; `dr` reads 1)."""
    init_checkpoint: str = ""
    """A task-policy checkpoint of an earlier run (same task and policy variant) whose actor,
    critic, normalisers and action std PPO starts from instead of a fresh policy (ours: Edge
    Pushing's policy of the planar scene, fine-tuned on the free box; docs/DESIGN.md). Its
    held-out evaluation is the first candidate for best.pt and is reported as the warm start's
    (warm_start_eval_success). Not with warm_start_steps. A relative path is from the working
    directory."""
    init_checkpoint_std: float = 0.0
    """With init_checkpoint: the action std PPO starts from (normalised units), in place of the
    checkpoint's; 0 keeps the checkpoint's. A smaller std makes the stochastic policy PPO
    improves closer to the deterministic one that is evaluated and deployed."""
    recurrent: bool = False
    """An LSTM policy on the newest observation and the goal (RecurrentTaskPolicyNet; the DR+LSTM
    baseline `dr_lstm`) in place of the stacked states: property_input "none", stack unused."""

    def __post_init__(self):
        trainable = [p for p in PROPERTY_INPUTS if p != "adapted"]
        if self.property_input not in trainable:
            raise ConfigError(
                f"TaskPolicyConfig.property_input: {self.property_input!r}; one of {', '.join(trainable)}"
            )
        if self.eval_starts not in ("nominal", "training"):
            raise ConfigError(f"TaskPolicyConfig.eval_starts: {self.eval_starts!r}; one of nominal, training")
        if self.init_checkpoint_std < 0:
            raise ConfigError(
                f"TaskPolicyConfig.init_checkpoint_std must be >= 0, got {self.init_checkpoint_std}"
            )
        if self.warm_start_teacher and not self.warm_start_steps:
            raise ConfigError(
                "TaskPolicyConfig.warm_start_teacher needs warm_start_steps > 0 (its demonstrations' length)"
            )
        if self.init_checkpoint and self.warm_start_steps:
            raise ConfigError(
                "TaskPolicyConfig.init_checkpoint and warm_start_steps: start from a checkpoint or "
                "from the expert, not both"
            )
        if self.ppo.anchor_kl_coef > 0 and not (self.warm_start_steps or self.init_checkpoint):
            raise ConfigError(
                "TaskPolicyConfig.ppo.anchor_kl_coef: the anchor is the policy PPO starts from; "
                "it needs warm_start_steps or init_checkpoint"
            )
        if self.recurrent and self.property_input != "none":
            raise ConfigError(
                f"TaskPolicyConfig.recurrent: a recurrent policy reads no property, not {self.property_input!r}"
            )
        if not 1 <= self.stack <= HISTORY_LENGTH:
            raise ConfigError(f"TaskPolicyConfig.stack must be in [1, {HISTORY_LENGTH}], got {self.stack}")


@dataclass
class _State:
    update: int = 0
    env_steps: int = 0
    wall_s: float = 0.0
    best_success: float = -1.0  # unused since best.pt is chosen by evaluation (kept for old checkpoints)
    best_eval: float = -1.0  # highest held-out success rate so far
    history: list = field(default_factory=list)
    warm_start: dict = None  # the expert warm start's report once it has run
    warm_start_env_steps: int = 0
    rollout_s: float = 0.0  # PPO's rollouts so far [s]
    update_s: float = 0.0  # PPO's updates so far [s]


def cartpole_task_policy_config(**overrides):
    """TaskPolicyConfig for CartPole: the paper's "default training settings" read as Isaac
    Lab's CartPole PPO defaults (rsl_rl runner: 16 rollout steps, lr 1e-3 with the adaptive-KL
    schedule at KL 0.01 between 1e-5 and 1e-2, 5 epochs of 4 minibatches, entropy 0.005,
    gamma 0.99, lambda 0.95, clip 0.2, initial std 1.0), scaled to one CPU worker: 128
    environments (2048 samples per update instead of Isaac Lab's 4096 x 16) and 1 M env steps.
    The network stays the 256-128-64 Tanh TaskPolicyNet of the other tasks. `overrides` replace
    top-level fields (e.g. total_env_steps)."""
    config = TaskPolicyConfig(
        vec=VecEnvConfig(env=EnvConfig(task="cartpole"), num_envs=128, num_workers=1),
        ppo=PPOConfig(
            learning_rate=1e-3,
            num_epochs=5,
            minibatch_size=512,
            entropy_coef=0.005,
            min_learning_rate=1e-5,
            max_learning_rate=1e-2,
        ),
        rollout_steps=16,
        total_env_steps=1_000_000,
        eval_every=50,
        eval_episodes=100,
        init_std=1.0,
    )
    return replace(config, **overrides)


@dataclass
class _Run:
    """What every step of the stage works on: its config and folder, the policy, its optimizer
    and the training state saved with them."""

    config: TaskPolicyConfig
    run_dir: Path
    policy: TaskPolicyNet
    optimizer: torch.optim.Optimizer
    state: _State = field(default_factory=_State)
    estimator_optimizer: torch.optim.Optimizer | None = None
    """The policy's own estimator's ("estimated" only)."""
    anchor: TaskPolicyNet | None = None
    """The frozen policy PPO started from (ppo.anchor_kl_coef > 0; run_dir/anchor.pt)."""

    @classmethod
    def build(cls, config, run_dir, policy):
        """PPO's Adam over the policy's PPO parameters, and the estimator's own Adam if it has one."""
        run = cls(
            config, run_dir, policy, torch.optim.Adam(policy.ppo_parameters(), lr=config.ppo.learning_rate)
        )
        if policy.property_input == "estimated":
            run.estimator_optimizer = torch.optim.Adam(policy.estimator.parameters(), lr=LEARNING_RATE)
        return run

    def optimizers(self):
        """{state_dict key: optimizer} of every optimizer the run holds."""
        opts = {"optimizer": self.optimizer, "estimator_optimizer": self.estimator_optimizer}
        return {k: v for k, v in opts.items() if v is not None}

    @property
    def pset(self):
        return property_set(self.config.vec.env.task)

    def save(self, name):
        """The policy, its optimizers, config and state as run_dir/name (written atomically)."""
        cfg = {"train": asdict(self.config), "policy": self.policy.hparams, "state": asdict(self.state)}
        save_checkpoint(
            self.run_dir / name,
            kind="task_policy",
            task=self.config.vec.env.task,
            property_names=list(self.pset.names),
            config=cfg,
            state_dict={
                "policy": self.policy.state_dict(),
                **{k: opt.state_dict() for k, opt in self.optimizers().items()},
            },
        )

    def resume(self, log):
        """Load the policy, its optimizers and state from run_dir/last.pt."""
        path = self.run_dir / "last.pt"
        ckpt = load_checkpoint(path, "task_policy", self.config.vec.env.task, self.pset.names)
        self.policy.load_state_dict(ckpt["state_dict"]["policy"])
        for key, opt in self.optimizers().items():
            opt.load_state_dict(ckpt["state_dict"][key])
        self.state = _State(**ckpt["config"]["state"])
        log(f"resumed from {path} at update {self.state.update}, {self.state.env_steps} env steps")


@dataclass
class _Carry:
    """The policy's inputs carried from step to step and across updates: the observation
    history, its stack (N, H, D), the newest observation (N, D), the normalised properties
    (N, P), the goal (N, G) and a recurrent policy's hidden state (else None)."""

    pset: object
    history: ObservationHistory
    stack: torch.Tensor = None
    obs: torch.Tensor = None
    props: torch.Tensor = None
    goal: torch.Tensor = None
    hidden: tuple = None
    _next_hidden: tuple = None

    @classmethod
    def start(cls, env, pset, policy):
        obs, extras = env.reset()
        carry = cls(pset, ObservationHistory(env.num_envs, env.num_obs), obs=obs)
        carry.stack = carry.history.reset(obs)
        carry.read(extras)
        if policy.recurrent:
            carry.hidden = policy.initial_hidden(env.num_envs)
        return carry

    def step(self, policy):
        """The policy's mean, std and value on the carried inputs, and those inputs under the
        names PPO re-evaluates them by (a recurrent policy's: its input x; its memory advances
        when the step is taken, ``advance``)."""
        if policy.recurrent:
            x = policy.inputs(self.obs, self.goal)
            mean, std, value, self._next_hidden = policy.step(x, self.hidden)
            return mean, std, value, {"obs": x}
        mean, std, value = policy(self.stack, self.props, self.goal)
        return mean, std, value, {"stack": self.stack, "props": self.props, "goal": self.goal}

    def value(self, policy):
        if policy.recurrent:
            return policy.value(policy.inputs(self.obs, self.goal), self.hidden)
        return policy.value(self.stack, self.props, self.goal)

    def advance(self, obs, dones, extras):
        self.stack, self.obs = self.history.push(obs, dones), obs
        self.read(extras)
        if self._next_hidden is not None:  # the memory after the step, zeroed where an episode ended
            self.hidden, self._next_hidden = tuple(reset_where(h, dones, 1) for h in self._next_hidden), None

    def read(self, extras):
        self.props, self.goal = normalized_properties(self.pset, extras["properties"]), extras["goal"].float()


def train_task_policy(
    config: TaskPolicyConfig, run_dir, *, resume=False, progress=None, log=print, demonstration_cache=None
):
    """Train (the optional expert warm start, then PPO) into run_dir; returns a summary dict.
    `progress(done_steps, total_steps, info)` is called per update; `demonstration_cache`: see
    warm_start_from_expert (the comparisons share one warm start's demonstrations this way)."""
    from drake_pns.envs.vec_env import VecEnv

    run_dir = prepare_run_dir(run_dir, "last.pt", resume)
    dump_config(config, run_dir / "config.yaml")
    torch.manual_seed(config.vec.seed)
    variant = (
        {"property_input": "none", "recurrent": True}
        if config.recurrent
        else {"stack": config.stack, "property_input": config.property_input}
    )
    policy = make_task_policy(config.vec.env.task, config.init_std, **variant)
    run = _Run.build(config, run_dir, policy)
    if resume and (run_dir / "last.pt").is_file():
        run.resume(log)
    # A resumed run continues with fresh episodes drawn from a seed derived from the update.
    vec_cfg = replace(config.vec, seed=config.vec.seed + 1_000_003 * run.state.update)
    if config.warm_start_steps and run.state.warm_start is None:
        _warm_start(run, vec_cfg.num_workers, log, demonstration_cache)
    if config.init_checkpoint and run.state.warm_start is None:
        _init_from_checkpoint(run, vec_cfg.num_workers, log)
    if config.ppo.anchor_kl_coef > 0:
        _set_anchor(run, log)
    with (
        VecEnv(vec_cfg) as env,
        StageLog(run_dir, config.tensorboard, resume_update=run.state.update) as logger,
    ):
        _train_ppo(env, run, logger, progress, log, vec_cfg.num_workers)
    if not (run_dir / "best.pt").is_file():  # evaluation disabled or never reached: keep the last
        shutil.copyfile(run_dir / "last.pt", run_dir / "best.pt")
    state = run.state
    return {
        "env_steps": state.env_steps + state.warm_start_env_steps,
        "ppo_env_steps": state.env_steps,
        "warm_start_env_steps": state.warm_start_env_steps,
        "warm_start": state.warm_start,
        "wall_s": state.wall_s,
        **time_shares(state),
        "updates": state.update,
        **eval_summary(state),
    }


def eval_summary(state):
    """What the held-out evaluations say (training_report.json keys): warm_start_eval_success
    (the expert warm start's or the init_checkpoint's held-out success, None without either), best_eval_success,
    best_update (the PPO update best.pt comes from: 0 = the warm start itself; None before any
    evaluation) and eval_curve ([update, env_steps, success_rate] per evaluation)."""
    best_update = None
    best = -1.0
    for h in state.history:  # best.pt is written when an evaluation strictly beats the best
        if h["success_rate"] > best:
            best, best_update = h["success_rate"], h["update"]
    return {
        "warm_start_eval_success": None
        if not state.warm_start
        else state.warm_start.get("held_out_success_rate"),
        "best_eval_success": state.best_eval,
        "best_update": best_update,
        "eval_curve": [[h["update"], h["env_steps"], h["success_rate"]] for h in state.history],
    }


def _warm_start(run, num_workers, log, demonstration_cache):
    """The expert warm start, its held-out evaluation, and last.pt (and best.pt if it is the best)."""
    t_warm = time.perf_counter()
    report, run.state.warm_start_env_steps = warm_start_from_expert(
        run.policy,
        run.config,
        run.run_dir,
        log=log,
        estimator_optimizer=run.estimator_optimizer,
        demonstration_cache=demonstration_cache,
    )
    _evaluate_start(run, num_workers, report, t_warm, log, "warm start")


def _set_anchor(run, log):
    """run.anchor: the policy PPO starts from, frozen; saved once as run_dir/anchor.pt (before
    the first update), so a resumed run pulls towards the same policy."""
    path = run.run_dir / "anchor.pt"
    if path.is_file():
        ckpt = load_checkpoint(path, "task_policy", run.config.vec.env.task, run.pset.names)
        state_dict = ckpt["state_dict"]["policy"]
    elif run.state.update == 0:
        state_dict = copy.deepcopy(run.policy.state_dict())
        save_checkpoint(
            path,
            kind="task_policy",
            task=run.config.vec.env.task,
            property_names=list(run.pset.names),
            config={"policy": run.policy.hparams},
            state_dict={"policy": state_dict},
        )
    else:
        raise ConfigError(
            f"TaskPolicyConfig.ppo.anchor_kl_coef: resuming at update {run.state.update} without {path}"
        )
    run.anchor = copy.deepcopy(run.policy)
    run.anchor.load_state_dict(state_dict)
    run.anchor.eval().requires_grad_(False)
    log(f"anchor: KL towards the starting policy x {run.config.ppo.anchor_kl_coef}")


def _init_from_checkpoint(run, num_workers, log):
    """TaskPolicyConfig.init_checkpoint: the policy's weights from that checkpoint (its variant
    checked against the config's), its held-out evaluation, and last.pt and best.pt."""
    from drake_pns.bundle import weights_id

    path, source = _checkpoint_policy("init_checkpoint", run.config)

    def variant(hparams):
        return {k: v for k, v in hparams.items() if k != "init_std"}

    if variant(source.hparams) != variant(run.policy.hparams):
        raise ConfigError(
            f"TaskPolicyConfig.init_checkpoint: {path} holds a {variant(source.hparams)} policy, "
            f"the config trains a {variant(run.policy.hparams)} one"
        )
    run.policy.load_state_dict(source.state_dict())
    report = {"init_checkpoint": str(path), "init_weights_id": weights_id(source)}
    if run.config.init_checkpoint_std > 0:
        with torch.no_grad():
            run.policy.log_std.fill_(math.log(run.config.init_checkpoint_std))
        report["init_std"] = run.config.init_checkpoint_std
    _evaluate_start(run, num_workers, report, time.perf_counter(), log, f"initial policy from {path}")


def _evaluate_start(run, num_workers, report, started, log, what):
    """The policy PPO starts from (the warm start's or the init_checkpoint's): its held-out
    evaluation, recorded as state.warm_start (`report` plus held_out_success_rate), the time
    since `started` [perf_counter s] added to the stage's, and last.pt (and best.pt if it is
    the best)."""
    result, better = _held_out(run, num_workers)
    run.state.warm_start = {**report, "held_out_success_rate": result["success_rate"]}
    log(f"{what}: held-out success {result['success_rate']:.3f}")
    run.state.wall_s += time.perf_counter() - started
    for name in ("best.pt", "last.pt") if better else ("last.pt",):
        run.save(name)


def _train_ppo(env, run, logger, progress, log, num_workers):
    """PPO updates until total_env_steps: rollout, update, log, evaluate, checkpoint."""
    config, state = run.config, run.state
    carry = _Carry.start(env, run.pset, run.policy)
    window = []  # (successes, episodes) of the last success_window updates
    start = time.perf_counter() - state.wall_s
    while state.env_steps < config.total_env_steps:
        h0 = carry.hidden  # a recurrent policy's memory before the rollout (None otherwise)
        t0 = time.perf_counter()
        rollout, (successes, episodes) = _rollout(env, run, carry)
        t1 = time.perf_counter()
        stats = _ppo_step(run, rollout, h0)
        rollout_s, update_s = t1 - t0, time.perf_counter() - t1
        state.rollout_s += rollout_s
        state.update_s += update_s
        state.update += 1
        state.env_steps += config.rollout_steps * env.num_envs
        state.wall_s = time.perf_counter() - start
        window = (window + [(successes, episodes)])[-config.success_window :]
        entry = {
            "update": state.update,
            "env_steps": state.env_steps,
            "wall_s": round(state.wall_s, 1),
            "rollout_s": round(rollout_s, 2),
            "update_s": round(update_s, 2),
            "episodes": episodes,
            "success_rate_window": sum(s for s, _ in window) / max(1, sum(e for _, e in window)),
            "mean_reward": float(rollout.data["rewards"].mean()),
            "action_std": float(run.policy.log_std.detach().exp().mean()),
            **stats,
            "worker_restarts": env.worker_restarts,  # dead environment workers replaced so far
        }
        logger.write(entry, state.env_steps)
        if progress:
            progress(state.env_steps, config.total_env_steps, entry)
        _evaluate_and_checkpoint(run, logger, log, num_workers)


def _rollout(env, run, carry):
    """rollout_steps steps of the stochastic policy in every environment -> (Rollout with
    rewards x reward_scale, (successes, episodes) that ended in it)."""
    policy, config = run.policy, run.config
    buffer = RolloutBuffer()
    successes = episodes = 0
    for _ in range(config.rollout_steps):
        with torch.no_grad():
            mean, std, value, inputs = carry.step(policy)
            action, log_prob = sample_action(mean, std)
        buffer.add(**inputs, actions=action)
        buffer.add(log_prob=log_prob, values=value, mean=mean, std=std.expand_as(mean))
        obs, rewards, dones, extras = env.step(action)
        buffer.add(rewards=rewards * config.reward_scale, dones=dones, time_outs=extras["time_outs"])
        episodes += int(dones.sum())
        successes += int((extras["success"] & dones).sum())
        carry.advance(obs, dones, extras)
    with torch.no_grad():
        last_value = carry.value(policy)
    return buffer.finish(last_value, config.ppo.gamma, config.ppo.lam), (successes, episodes)


def _ppo_step(run, rollout, h0=None):
    """One PPO update over the rollout's T x N samples (the actor frozen during the first
    critic_warmup_updates), then the policy's own estimator's regression on the same samples
    (ppo.num_epochs passes in minibatches of ppo.minibatch_size) -> their statistics (the
    estimator's MSE before and after: estimator_mse_before, estimator_mse). A recurrent
    policy's minibatches are ppo.minibatch_size // rollout_steps whole environment columns,
    each from its memory h0 at the rollout start."""
    policy, config, state = run.policy, run.config, run.state
    freeze_actor = state.update < config.critic_warmup_updates
    ppo = config.ppo
    if policy.recurrent:
        batch, data = rollout.columns(), rollout.data
        ppo = replace(ppo, minibatch_size=max(1, ppo.minibatch_size // config.rollout_steps))

        def evaluate(idx):
            hidden = tuple(h[:, idx] for h in h0)
            inputs = (data[k][:, idx] for k in ("obs", "dones", "actions"))
            terms = policy.evaluate(*inputs, hidden, freeze_actor=freeze_actor)
            return tuple(t.transpose(0, 1) for t in terms)  # env-major, as the batch

        if run.anchor is not None:  # the anchor's action distribution on the same sequences,
            # read from the policy's memory at the rollout start (the anchor keeps none of its own)
            with torch.no_grad():
                terms = run.anchor.evaluate(*(data[k] for k in ("obs", "dones", "actions")), h0)
            batch["anchor_mean"], batch["anchor_std"] = (t.transpose(0, 1) for t in terms[3:5])
    else:
        batch = rollout.samples()
        if run.anchor is not None:
            with torch.no_grad():
                batch["anchor_mean"], batch["anchor_std"], _ = run.anchor(
                    batch["stack"], batch["props"], batch["goal"]
                )

        def evaluate(idx):
            inputs = (batch[k][idx] for k in ("stack", "props", "goal", "actions"))
            return policy.evaluate(*inputs, freeze_actor=freeze_actor)

    params = policy.ppo_parameters()
    progress = state.env_steps / config.total_env_steps
    stats = ppo_update(
        evaluate, params, run.optimizer, batch, ppo, progress=progress, adapt_rate=not freeze_actor
    )
    if run.estimator_optimizer is not None:
        before, after = fit_history_module(
            policy,
            batch["stack"],
            batch["props"],
            run.estimator_optimizer,
            config.ppo.num_epochs,
            config.ppo.minibatch_size,
        )
        stats |= {"estimator_mse_before": before, "estimator_mse": after}
    return stats


def _evaluate_and_checkpoint(run, logger, log, num_workers):
    """Every eval_every updates the held-out evaluation (best.pt when it is the best so far);
    every checkpoint_every updates and at the end last.pt."""
    config, state = run.config, run.state
    if config.eval_every and state.update % config.eval_every == 0:
        result, better = _held_out(run, num_workers)
        logger.write(state.history[-1], state.env_steps, name="eval.jsonl")
        log(f"update {state.update}: held-out success {result['success_rate']:.3f}")
        if better:
            run.save("best.pt")
    if state.update % config.checkpoint_every == 0 or state.env_steps >= config.total_env_steps:
        run.save("last.pt")


def _held_out(run, num_workers):
    """The held-out evaluation of the deterministic policy (eval_episodes from eval_seed),
    appended to state.history; state.best_eval is raised when it beats it. Returns (result,
    whether it did: the caller then writes best.pt)."""
    config, state = run.config, run.state
    run.policy.eval()
    result = evaluate_task_policy(
        run.policy,
        config.vec.env.task,
        episodes=config.eval_episodes,
        seed=config.eval_seed,
        num_workers=num_workers,
        physics=PhysicsConfig.of(config.vec.env),
        env=config.vec.env if config.eval_starts == "training" else None,
    )
    run.policy.train()
    state.history.append({"update": state.update, "env_steps": state.env_steps, **result})
    better = result["success_rate"] > state.best_eval
    if better:
        state.best_eval = result["success_rate"]
    return result, better


def warm_start_from_expert(
    policy, config, run_dir, *, log=print, estimator_optimizer=None, demonstration_cache=None
):
    """The expert warm start (TaskPolicyConfig.warm_start_steps): calibrate the expert's slide
    model (saved as warm_start/slide_model.json), run it with action noise in the training
    environments, fit the actor's mean to its clean actions (MSE), and set the action std to
    warm_start_init_std. With warm_start_teacher the teacher policy's deterministic actions are
    the demonstrations instead (no calibration). A policy with its own estimator ("estimated")
    first has it fitted to the demonstrations' true properties (warm_start_epochs passes, with
    `estimator_optimizer`), so the actor is cloned on the estimate it will act on. Returns (report, env steps used); the
    demonstrations are seeded from config.vec.seed. The critic is left to PPO's critic-only
    updates. `demonstration_cache` (a folder, or None): the calibration and demonstrations are
    read from there when an earlier warm start made the same ones (demonstration_key), else made
    and stored there; the result is the same either way, and the env steps count in full."""
    from drake_pns.io import write_json_atomic

    task = config.vec.env.task
    t0 = time.perf_counter()
    out = run_dir / "warm_start"
    out.mkdir(exist_ok=True)
    gen = torch.Generator().manual_seed(config.vec.seed + 31)
    if config.warm_start_teacher:
        teacher, source = _teacher(config)
    else:  # the task's strike expert, its slide model calibrated below
        teacher, source = None, {"teacher": f"drake_pns.envs.expert.{_expert_class(task).__name__}"}
    key = demonstration_key(config, source)
    cached = _read_demonstrations(demonstration_cache, key)
    if cached is not None:
        data, demo, calib = cached["data"], cached["demo"], cached["calibration"]
        gen.set_state(cached["generator_state"])  # as if this run had drawn the demonstrations' noise
        log(f"warm start: calibration and demonstrations {key} from {demonstration_cache}")
    else:
        calib = None
        if teacher is None:
            model, calib = calibrate_expert(config, log)
            teacher = _ExpertLabels(_expert_class(task)(config.vec.num_envs, model, task=task))
        data, demo = _expert_demonstrations(config, teacher, gen)
        _write_demonstrations(demonstration_cache, key, data, demo, calib, gen.get_state())
    calib_rounds = calib["rounds"] if calib else []
    calib_steps = int(sum(r["env_steps"] for r in calib_rounds))
    if calib:
        write_json_atomic(out / "slide_model.json", calib)
    demo_s = time.perf_counter() - t0
    mse, held_out, fitted = _fit_to_demonstrations(policy, config, data, gen, estimator_optimizer, log)
    with torch.no_grad():
        policy.log_std.fill_(math.log(config.warm_start_init_std))
    report = {
        **source,
        "calibration": calib_rounds,
        "demonstration_env_steps": demo["env_steps"],
        "demonstration_episodes": demo["episodes"],
        "demonstration_success_rate": demo["successes"] / max(demo["episodes"], 1),
        "action_noise": config.warm_start_action_noise,
        "bc_train_mse": mse,
        "bc_held_out_mse": held_out,
        **fitted,
        "calibration_and_demonstration_s": round(demo_s, 1),
        "demonstrations_cached": cached is not None,
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    write_json_atomic(out / "report.json", report)
    log(
        f"warm start: {demo['episodes']} expert episodes (success {report['demonstration_success_rate']:.3f} "
        f"with action noise {config.warm_start_action_noise}), behaviour-cloning MSE {mse:.4f} "
        f"(held out {held_out:.4f})"
    )
    return report, calib_steps + demo["env_steps"]


def _fit_to_demonstrations(policy, config, data, generator, estimator_optimizer, log):
    """The warm start's fits (warm_start_epochs passes in minibatches of ppo.minibatch_size
    samples): a policy's own estimator to the true properties, then the actor's mean to the
    expert's actions (a recurrent actor's on sequences, chunks of rollout_steps). Returns
    (train MSE, held-out MSE, {estimator_mse_before, estimator_mse} or {})."""
    epochs, minibatch = config.warm_start_epochs, config.ppo.minibatch_size
    fitted = {}
    if policy.property_input == "estimated":
        optimizer = estimator_optimizer or torch.optim.Adam(policy.estimator.parameters(), lr=LEARNING_RATE)
        before, after = fit_history_module(
            policy, data["stack"], data["props"], optimizer, epochs, minibatch, generator
        )
        fitted = {"estimator_mse_before": before, "estimator_mse": after}
        log(f"warm start: the policy's estimator on the demonstrations, MSE {before:.4f} -> {after:.4f}")
    if policy.recurrent:
        sequences = _as_sequences(policy, data, config.vec.num_envs)
        mse, held_out = clone_recurrent_actor(
            policy, sequences, epochs, minibatch, config.rollout_steps, generator
        )
    else:
        mse, held_out = clone_task_actor(policy, data, epochs, minibatch, generator)
    return mse, held_out, fitted


def _as_sequences(policy, data, num_envs):
    """The demonstrations (step-major samples of num_envs environments) as a recurrent policy's
    sequences: obs (T, N, D + G) (its inputs: the newest observation and the goal), dones,
    actions."""

    def seq(v):
        return v.reshape(-1, num_envs, *v.shape[1:])

    return {
        "obs": policy.inputs(seq(data["stack"][:, 0]), seq(data["goal"])),
        "dones": seq(data["dones"]),
        "actions": seq(data["actions"]),
    }


def _expert_class(task):
    """The privileged expert the task policy is warm-started from: StrikeExpert (Striking) or
    EdgeStrikeExpert (Edge Pushing, the box released short of the target)."""
    from drake_pns.envs.expert import EdgeStrikeExpert, StrikeExpert

    return StrikeExpert if get_task(task) is STRIKING else EdgeStrikeExpert


def calibrate_expert(config, log=print):
    """The expert's slide model from two rounds of warm_start_calibration_episodes strikes in
    the training environment (speeds scaled over [0.5, 1.4], then [0.85, 1.15] of the model's)
    -> (model, calibration record)."""
    from drake_pns.envs.expert import calibrate_slide_model

    n = config.warm_start_calibration_episodes
    task = config.vec.env.task
    return calibrate_slide_model(
        config.vec.env,
        rounds=((n, 0.5, 1.4), (n, 0.85, 1.15)),
        seed=config.vec.seed + 17,
        progress=lambda r: log(f"expert calibration: {r}"),
        expert=lambda k, model: _expert_class(task)(k, model, task=task),
    )


class _ExpertLabels:
    """A scripted expert (envs.expert: StrikeExpert, EdgeStrikeExpert) as the demonstrations'
    teacher: labels from the newest observation, the true properties and the goal; its
    per-environment phase resets where episodes end."""

    def __init__(self, expert):
        self.expert = expert

    def __call__(self, obs, stack, props_n, extras):
        del stack, props_n
        actions = self.expert(obs.numpy(), extras["properties"].numpy(), extras["goal"].numpy())
        return torch.as_tensor(actions, dtype=torch.float32)

    def reset(self, dones):
        self.expert.reset(dones.numpy())


class _PolicyLabels:
    """A privileged task policy as the teacher: its deterministic action on the stacked states,
    the normalised true properties and the goal."""

    def __init__(self, policy):
        self.policy = policy.eval()

    @torch.no_grad()
    def __call__(self, obs, stack, props_n, extras):
        del obs
        return self.policy.act(stack, props_n, extras["goal"].float(), deterministic=True)[0]

    def reset(self, dones):
        del dones


def _checkpoint_policy(field, config):
    """(path, task policy) of the checkpoint that TaskPolicyConfig.`field` names; a
    ConfigError naming the field if there is no file."""
    from drake_pns.bundle import load_task_policy

    path = Path(getattr(config, field))
    if not path.is_file():
        raise ConfigError(f"TaskPolicyConfig.{field}: no checkpoint at {path}")
    return path, load_task_policy(path, config.vec.env.task)


def _teacher(config):
    """(labels, report entries) of TaskPolicyConfig.warm_start_teacher; ConfigError if the file
    is missing or holds a policy that does not read the true properties."""
    from drake_pns.bundle import weights_id

    path, policy = _checkpoint_policy("warm_start_teacher", config)
    if policy.recurrent or policy.property_input != "privileged":
        raise ConfigError(
            f"TaskPolicyConfig.warm_start_teacher: {path} is not a privileged task policy "
            f"(property_input {policy.property_input!r}, recurrent {policy.recurrent})"
        )
    return _PolicyLabels(policy), {"teacher": str(path), "teacher_weights_id": weights_id(policy)}


DEMONSTRATION_CACHE_VERSION = 1
"""Part of demonstration_key: raise it when the cache's contents change meaning."""


def _demonstration_sources():
    """The files whose contents make the demonstrations: the environments, scenes, tasks and
    property sets, the expert, and the model and calibration files under models/ (checkpoints
    excluded)."""
    package = Path(__file__).resolve().parents[1]
    models = package.parent / "models"
    files = [*package.glob("envs/*.py"), *package.glob("scene/*.py")]
    files += [package / n for n in ("config.py", "layout.py", "properties.py", "tasks.py")]
    files += [*models.glob("*.sdf"), *models.glob("calibration/*.json")]
    return sorted(files)


def demonstration_key(config, teacher):
    """Short hash of everything a warm start's calibration and demonstrations depend on: the
    training environments (config.vec, seed included), the warm start's steps, noise and
    calibration episodes, the teacher (`teacher`: its report entries, a checkpoint's weights id)
    and the source and model files that simulate them (_demonstration_sources)."""
    h = hashlib.sha256()
    spec = {
        "version": DEMONSTRATION_CACHE_VERSION,
        "vec": asdict(config.vec),
        "steps": config.warm_start_steps,
        "noise": config.warm_start_action_noise,
        "calibration_episodes": None if config.warm_start_teacher else config.warm_start_calibration_episodes,
        "teacher": teacher,
    }
    h.update(json.dumps(spec, sort_keys=True, default=str).encode())
    for path in _demonstration_sources():
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _read_demonstrations(folder, key):
    """The cache entry `key` of `folder` (a dict), or None (no folder, no entry)."""
    if folder is None or not (Path(folder) / f"{key}.pt").is_file():
        return None
    return torch.load(Path(folder) / f"{key}.pt", weights_only=False)


def _write_demonstrations(folder, key, data, demo, calibration, generator_state):
    """Store a warm start's demonstrations as `folder`/`key`.pt (atomically; nothing without a
    folder)."""
    from drake_pns.io import atomic_open

    if folder is None:
        return
    entry = {"data": data, "demo": demo, "calibration": calibration, "generator_state": generator_state}
    with atomic_open(Path(folder) / f"{key}.pt", "wb") as f:
        torch.save(entry, f)


def _expert_demonstrations(config, teacher, generator):
    """The teacher (`_ExpertLabels` or `_PolicyLabels`) in every training environment for
    warm_start_steps env steps (rounded up to whole steps), its executed actions perturbed by
    warm_start_action_noise (from `generator`). Returns ({stack, props, goal, actions: the clean
    labels, dones}, each (S, ...) step-major, and {env_steps, episodes, successes})."""
    from drake_pns.envs.vec_env import VecEnv

    vec_cfg = replace(config.vec, seed=config.vec.seed + 29)
    N = vec_cfg.num_envs
    steps = -(-config.warm_start_steps // N)
    data = {"stack": [], "props": [], "goal": [], "actions": [], "dones": []}
    successes = episodes = 0
    pset = property_set(config.vec.env.task)
    with VecEnv(vec_cfg) as env:
        obs, extras = env.reset()
        history = ObservationHistory(N, env.num_obs)
        stack = history.reset(obs)
        for _ in range(steps):
            props_n = normalized_properties(pset, extras["properties"])
            label = teacher(obs, stack, props_n, extras)
            data["stack"].append(stack)
            data["props"].append(props_n)
            data["goal"].append(extras["goal"].float())
            data["actions"].append(label)
            noise = config.warm_start_action_noise * torch.randn(label.shape, generator=generator)
            obs, _, dones, extras = env.step(label + noise)
            data["dones"].append(dones)
            episodes += int(dones.sum())
            successes += int((extras["success"] & dones).sum())
            teacher.reset(dones)
            stack = history.push(obs, dones)
    return {k: torch.cat(v) for k, v in data.items()}, {
        "env_steps": steps * N,
        "episodes": episodes,
        "successes": successes,
    }


def evaluate_task_policy(
    policy,
    task,
    *,
    episodes=100,
    seed=12345,
    num_envs=50,
    num_workers=0,
    randomize_initial_state=False,
    deterministic=True,
    physics=PhysicsConfig(),
    env=None,
):
    """Success rate of the privileged task policy (ground-truth properties) over `episodes`
    fresh episodes from `seed`, by the paper's criterion (no shaping bonus counted). A
    recurrent policy's memory starts with each episode. `env`: an EnvConfig of `task` to run
    as it is (its physics and its start distribution, e.g. the training environments' probed
    starts) in place of the nominal one that `physics` and `randomize_initial_state` make."""
    from drake_pns.envs.vec_env import VecEnv

    pset = property_set(task)
    if env is None:
        env = physics.apply(EnvConfig(task=task, randomize_initial_state=randomize_initial_state))
    elif env.task != task:
        raise ValueError(f"evaluate_task_policy: env is for {env.task!r}, not {task!r}")
    cfg = VecEnvConfig(
        env=replace(env, mode="task"),
        num_envs=min(num_envs, episodes),
        num_workers=num_workers,
        seed=seed,
    )
    # Each environment runs the same number of consecutive episodes and every one is counted:
    # counting "the next episode to end" would over-sample long episodes (inspection paradox).
    per_env = -(-episodes // cfg.num_envs)
    counted = torch.zeros(cfg.num_envs, dtype=torch.long)
    successes = 0
    with VecEnv(cfg) as env, torch.inference_mode():
        obs, extras = env.reset()
        hist = ObservationHistory(cfg.num_envs, env.num_obs)
        stack = hist.reset(obs)
        hidden = policy.initial_hidden(cfg.num_envs) if policy.recurrent else None
        while int(counted.clamp(max=per_env).sum()) < per_env * cfg.num_envs:
            props, goal = normalized_properties(pset, extras["properties"]), extras["goal"].float()
            if policy.recurrent:
                action, _, _, hidden = policy.act(
                    policy.inputs(obs, goal), hidden, deterministic=deterministic
                )
            else:
                action, _ = policy.act(stack, props, goal, deterministic=deterministic)
            # environments that have run their episodes are left out (their results unused)
            obs, _, dones, extras = env.step(action, active=counted < per_env)
            if policy.recurrent:
                hidden = policy.reset_hidden(hidden, dones)
            take = dones & (counted < per_env)
            successes += int((extras["success"] & take).sum())
            counted += take.long()
            stack = hist.push(obs, dones)
    episodes = per_env * cfg.num_envs
    return {"episodes": episodes, "success_rate": successes / episodes, "seed": seed}
