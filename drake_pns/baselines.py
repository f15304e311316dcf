"""The paper's comparisons on our physics (`pns baselines`): each method trained on the training
simulator with our pipeline's environment-step budget, every one evaluated on the same one-shot
episodes (`run_episodes`: episode i of seed S draws its object from default_rng([S, i])).

Methods (METHODS; the names are the keys of results.json, a public interface):

- ``ours``: the full pipeline. Seed s is the pipeline run `<out>/ours/seed<s>`, except that the
  reference run (`run_dir`) stands for its own seed; a missing seed is trained
  (`run_pipeline`, resumable).
- ``no_exploration``: our bundle with the switch forced at step 0: the privileged task policy on
  the estimator's prior (nothing has been poked yet). No training.
- ``dr`` / ``dr_stack``: PPO on the current state (1 state) / 5 stacked states, no property
  input (TaskPolicyConfig.property_input "none"), trained exactly as our task-policy stage is
  (same environments, shaping, expert warm start and PPO settings: the same tuning effort),
  with the whole budget; evaluated from step 0 (no exploration).
- ``dr_lstm`` (the paper's DR+LSTM, after Peng et al. 2018 with PPO): no property input and
  no stack but a memory: RecurrentTaskPolicyNet, the explorer's LSTM actor and critic on the
  newest observation and the goal (TaskPolicyConfig.recurrent), trained and budgeted as dr
  (recurrent PPO on whole environment columns of each rollout, the expert's demonstrations
  cloned as sequences); evaluated from step 0, its memory starting with the episode. The
  deployed Drake diagram runs stacked-state policies only; like every method here, it is
  evaluated in the training simulator.
- ``dr_stack_est`` (the paper's DR+Stack+Est, "one head for action computation and another for
  property estimation"): dr_stack with an estimator (TaskPolicyConfig.property_input
  "estimated": an MLP on the 5 stacked states, normalised) whose estimate of the normalised
  properties the actor and critic read beside the states and the goal, detached, so PPO does
  not shape it. It is regressed (MSE) on the true properties of every PPO update's rollout, and
  in the warm start on the expert's demonstrations before the actor is cloned, so the cloned
  actor reads the estimate, not the truth. Trained and budgeted as dr_stack; the estimator
  costs no env steps of its own.
- ``task_agnostic_min`` / ``task_agnostic_max``: the paper's threshold ablation. Our task policy
  and sensitivity data, every property's error threshold set to the smallest / largest
  task-informed one (over the properties the analysis found relevant) and every property made
  relevant, then the exploration and uncertainty-threshold stages rerun with them, so both the
  exploration reward and the switch use them. Their exploration success is measured against
  those uniform thresholds, as in the paper.

- ``up_osi``: our privileged task policy fed, from step 0, with the every-step estimate of an
  online system-identification network (an estimator ensemble as ours, trained by the same
  NLL on rollouts of the privileged policy acting on the true properties, its actions
  perturbed by OSI_ACTION_NOISE), no exploration phase.
- ``student``: DAgger (Ross et al. 2011, as in Chen et al. 2020): a history policy (5 stacked
  states, no property input) regressed on the privileged policy's actions in the states it
  visits itself (`clone_task_actor`, as our expert warm start), the teacher acting with
  probability 0.5^iteration.
- ``rma`` (Kumar et al. 2021): phase 1, a privileged policy reading a latent z (LATENT_DIM 8) of
  the properties from an encoder (property_input "encoded"; the encoder trained with the actor,
  by the warm start and PPO that train dr's policy); phase 2, an
  adaptation module (an MLP on the 5 stacked states, our observation history, where RMA reads
  a longer one) regressed (MSE) on the phase-1 encoder's z of the true properties, in the states
  the deployed policy visits: whole rollouts (ROLLOUT_STEPS steps, every training environment)
  of phase 1's actor on the adaptation module's z, the module refitted on all the data after
  each (RMA_EPOCHS passes). Deployed: phase 1's actor on the adaptation module's z (property
  input "adapted"), from step 0. Budget: phase 1 (warm start and PPO) gets the budget less
  RMA_ADAPTATION_FRACTION of it (rounded up to whole PPO updates, as dr's), phase 2 whole
  rollouts until the rest of the budget is spent (at least one); env_steps counts both.

- ``ours_transformer``: ours with the Transformer estimator (the paper's alternative,
  ExplorationConfig.estimator_kind "transformer"): our task policy and sensitivity data, the
  exploration and uncertainty-threshold stages rerun with it.

Every comparison of the paper is built (NOT_BUILT is empty).

Budget: `budget_env_steps` (0 = the reference run's training_report.json total_env_steps). A
method that trains spends it on its own stages; the threshold ablation reuses our task policy
and sensitivity stages (their steps are counted in its env_steps) and trains the rest.

Each results.json entry: success_rate (mean over seeds), success_rate_sd (over seeds; 0 for one
seed), success_rate_ci95 (Wilson interval of all its episodes pooled), exploration_success_rate
and exploration_time_s_mean where the method explores (else null), episodes (per seed), seeds,
env_steps (per seed, mean), wall_s (training plus evaluation, all seeds).
"""

import hashlib
import json
import math
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from drake_pns.config import ConfigError, load_config
from drake_pns.io import write_json_atomic

METHODS = (
    "ours",
    "no_exploration",
    "dr",
    "dr_stack",
    "dr_lstm",
    "dr_stack_est",
    "student",
    "up_osi",
    "rma",
    "task_agnostic_min",
    "task_agnostic_max",
    "ours_transformer",
)
"""The methods built, in results-table order."""
NOT_BUILT = ()
"""The paper's comparisons not built yet (asking for one is a ConfigError)."""
DR_VARIANTS = {
    "dr": {"stack": 1, "property_input": "none"},
    "dr_stack": {"stack": 5, "property_input": "none"},
    "dr_lstm": {"property_input": "none", "recurrent": True},
    "dr_stack_est": {"stack": 5, "property_input": "estimated"},
    "rma": {"stack": 5, "property_input": "encoded"},
}
"""The methods whose policy our task-policy stage trains on domain randomisation (rma: its
phase 1) -> their TaskPolicyConfig fields (the states they read or a memory, what they read
of phi*)."""
RESULTS_SCHEMA = "drake_pns.baselines/1"
ROLLOUT_STEPS = 96
"""Steps per environment of one teacher rollout (4 s: every task episode of the privileged
policy ends well within it); each rollout starts from fresh episodes."""
OSI_ACTION_NOISE = 0.1
"""Std of the noise on the privileged policy's actions while collecting the OSI's data
(normalised units, as the expert's demonstrations): states slightly off its path too."""
OSI_EPOCHS = 10
"""NLL passes of the OSI over its data."""
DAGGER_ITERATIONS = 4
"""DAgger rounds; the budget is split evenly between them."""
DAGGER_EPOCHS = 10
"""Regression passes over the aggregated data after each round."""
RMA_ADAPTATION_FRACTION = 0.1
"""Share of rma's budget its phase 2 (the adaptation module's rollouts) is planned to spend
(our choice: a regression needs far less data than PPO)."""
RMA_EPOCHS = 10
"""Regression passes of rma's adaptation module over all its data after each rollout."""
PAPER_STRIKING = {
    "ours": {"success_rate": 0.901, "exploration_success_rate": 0.923},
    "dr": {"success_rate": 0.254},
    "dr_stack": {"success_rate": 0.354},
    "dr_lstm": {"success_rate": 0.233},
    "dr_stack_est": {"success_rate": 0.348},
    "student": {"success_rate": 0.230},
    "up_osi": {"success_rate": 0.337},
    "rma": {"success_rate": 0.310},
    "task_agnostic_min": {"success_rate": 0.029, "exploration_success_rate": 0.080},
    "task_agnostic_max": {"success_rate": 0.473, "exploration_success_rate": 0.917},
}
"""The paper's Striking numbers (its main comparison, mean of 3 seeds, and its ablation
table); it reports Edge Pushing only as a figure, so there is none for it here."""


@dataclass(frozen=True)
class BaselinesConfig:
    """One `pns baselines` call."""

    task: str = "striking"
    run_dir: str = ""
    """Our reference pipeline run (its config.yaml, training_report.json, stage outputs and
    deploy/ bundle); required."""
    methods: tuple = METHODS
    seeds: tuple = (0,)
    """Training seeds (PipelineConfig.seed) per method; methods without training evaluate once."""
    episodes: int = 500
    seed: int = 424242
    """Evaluation seed: the same one-shot episodes for every method."""
    budget_env_steps: int = 0
    """Training budget per method and seed [env steps]; 0 = the reference run's total."""
    out_dir: str = ""
    """Where the methods' runs go (default <run_dir>/baselines)."""
    workers: int = 0

    def __post_init__(self):
        if not self.run_dir:
            raise ConfigError("BaselinesConfig.run_dir: the reference pipeline run is required (--run-dir)")
        unknown = [m for m in self.methods if m not in METHODS]
        not_built = [m for m in unknown if m in NOT_BUILT]
        if not_built:
            raise ConfigError(f"method(s) {', '.join(not_built)} not built yet; built: {', '.join(METHODS)}")
        if unknown:
            raise ConfigError(f"unknown method(s) {', '.join(unknown)}; methods: {', '.join(METHODS)}")
        if not self.methods:
            raise ConfigError("BaselinesConfig.methods is empty")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ConfigError(f"BaselinesConfig.seeds must be distinct and non-empty, got {self.seeds}")
        if self.episodes < 1:
            raise ConfigError(f"BaselinesConfig.episodes must be >= 1, got {self.episodes}")
        if self.budget_env_steps < 0:
            raise ConfigError(f"BaselinesConfig.budget_env_steps must be >= 0, got {self.budget_env_steps}")

    @property
    def out(self):
        return Path(self.out_dir) if self.out_dir else Path(self.run_dir) / "baselines"


# -- the reference run ---------------------------------------------------------------------------
def is_bundle(folder):
    """Whether `folder` is a deploy bundle (bundle.json, as models/checkpoints/<task>/) rather
    than a pipeline run folder (config.yaml, training_report.json, deploy/, stage folders)."""
    folder = Path(folder)
    return (folder / "bundle.json").exists() and not (folder / "deploy").exists()


def reference_from_bundle(bundle_dir, dest):
    """Lays a shipped bundle (models/checkpoints/<task>/: the deploy files plus config.yaml,
    training_report.json and sensitivity.png of the run that made it) out in `dest` as the
    pipeline run folder the methods read: deploy/ (the bundle), task_policy/best.pt (its task
    policy, the run's best.pt), sensitivity/ (its analysis), config.yaml, training_report.json.
    A missing file is a ConfigError naming it. Returns `dest`."""
    from drake_pns.bundle import FILES

    bundle_dir, dest = Path(bundle_dir), Path(dest)
    need = [*FILES.values(), "config.yaml", "training_report.json", "sensitivity.png"]
    missing = [n for n in need if not (bundle_dir / n).exists()]
    if missing:
        raise ConfigError(f"{bundle_dir}: a bundle without {', '.join(missing)} cannot be the reference run")
    (dest / "deploy").mkdir(parents=True, exist_ok=True)
    for f in bundle_dir.iterdir():
        if f.is_file() and f.name != "results.json":
            shutil.copyfile(f, dest / "deploy" / f.name)
    for n in ("config.yaml", "training_report.json"):
        shutil.copyfile(bundle_dir / n, dest / n)
    (dest / "task_policy").mkdir(exist_ok=True)
    shutil.copyfile(bundle_dir / FILES["task_policy"], dest / "task_policy" / "best.pt")
    (dest / "sensitivity").mkdir(exist_ok=True)
    for n in ("sensitivity.json", "sensitivity.png"):
        shutil.copyfile(bundle_dir / n, dest / "sensitivity" / n)
    return dest


def reference_id(run_dir):
    """Short hash of the reference run's deployed files (its deploy/ bundle: task policy,
    explorer, estimator, thresholds, sensitivity): the same checkpoints give the same id
    wherever the run folder lies, so results.json entries made from a run folder and from the
    bundle shipped from it are kept together."""
    from drake_pns.bundle import FILES

    h = hashlib.sha256()
    for name in FILES.values():
        h.update((Path(run_dir) / "deploy" / name).read_bytes())
    return h.hexdigest()[:16]


def reference_run(run_dir, task):
    """(PipelineConfig, training report dict) of a finished pipeline run; a clear error if it
    is not one."""
    from drake_pns.training.pipeline import PipelineConfig

    run_dir = Path(run_dir)
    need = [run_dir / "config.yaml", run_dir / "training_report.json", run_dir / "deploy"]
    missing = [str(p) for p in need if not p.exists()]
    if missing:
        raise ConfigError(f"{run_dir} is not a finished pipeline run (missing {', '.join(missing)})")
    config = load_config(PipelineConfig, run_dir / "config.yaml")
    if config.task != task:
        raise ConfigError(f"{run_dir} is a {config.task} run, not {task}")
    return config, json.loads((run_dir / "training_report.json").read_text())


def budget_of(config: BaselinesConfig, report):
    return config.budget_env_steps or int(report["total_env_steps"])


# -- evaluation ------------------------------------------------------------------------------------
def evaluate_bundle(bundle, config: BaselinesConfig, *, explore=True, online=False):
    """The method's summary on the shared episodes: the rule-switched one-shot episodes; with
    explore=False the switch at step 0 (the task policy from the start); with online=True the
    task policy from the start on the bundle estimator's every-step estimate."""
    from drake_pns.evaluation import run_episodes, summarize_bundle

    t0 = time.perf_counter()
    records = run_episodes(
        bundle,
        episodes=config.episodes,
        seed=config.seed,
        switch_steps=None if explore or online else [0] * config.episodes,
        workers=config.workers,
        online=online,
    )
    return summarize_bundle(records, bundle, "training", time.perf_counter() - t0)


def combine(summaries, env_steps, wall_s, seeds, *, explores):
    """One results.json entry from per-seed summaries (module doc)."""
    from drake_pns.sensitivity import wilson_interval

    rates = np.array([s["success_rate"] for s in summaries])
    episodes = int(summaries[0]["episodes"])
    lo, hi = wilson_interval(int(round(rates.sum() * episodes)), episodes * len(rates))

    def mean_of(key):
        return float(np.mean([s[key] for s in summaries])) if explores else None

    return {
        "success_rate": float(rates.mean()),
        "success_rate_sd": float(rates.std(ddof=1)) if len(rates) > 1 else 0.0,
        "success_rate_ci95": [float(lo), float(hi)],
        "success_rate_per_seed": [float(r) for r in rates],
        "exploration_success_rate": mean_of("exploration_success_rate"),
        "exploration_time_s_mean": mean_of("exploration_time_s_mean"),
        "episodes": episodes,
        "seeds": [int(s) for s in seeds],
        "env_steps": int(np.mean(env_steps)) if env_steps else 0,
        "wall_s": round(float(wall_s), 1),
    }


def over_seeds(config, seeds, train, *, explores, **evaluate):
    """The results entry of a method: for each seed, `train(seed)` -> (bundle, env steps) or
    (bundle, env steps, training wall-clock [s]) (else timed here; a resumable training reports
    its own, counted across the sittings of a resumed run), then the bundle on the shared
    episodes (evaluate_bundle with `evaluate`)."""
    summaries, steps, wall = [], [], 0.0
    for s in seeds:
        t0 = time.perf_counter()
        bundle, env_steps, *trained_s = train(s)
        wall += trained_s[0] if trained_s else time.perf_counter() - t0
        summary = evaluate_bundle(bundle, config, **evaluate)
        wall += summary["wall_s"]
        summaries.append(summary)
        steps.append(env_steps)
    return combine(summaries, steps, wall, seeds, explores=explores)


# -- methods ---------------------------------------------------------------------------------------
def _ours(config, ref_config, ref_report, log):
    from drake_pns.bundle import load_bundle
    from drake_pns.training.pipeline import run_pipeline

    def train(s):
        if s == ref_config.seed:
            run, env_steps = Path(config.run_dir), int(ref_report["total_env_steps"])
        else:
            run = config.out / "ours" / f"seed{s}"
            log(f"ours: training seed {s} into {run}")
            stages = run_pipeline(
                replace(ref_config, seed=s), run, resume=True, log=log, workers=config.workers
            )
            env_steps = int(sum(st.get("env_steps", 0) for st in stages.values()))
        return load_bundle(run / "deploy", config.task), env_steps

    return over_seeds(config, config.seeds, train, explores=True)


def _no_exploration(config, ref_config, ref_report, log):
    from drake_pns.bundle import load_bundle

    # nothing is trained: the task policy and the estimator are ours
    def ours(s):
        return load_bundle(Path(config.run_dir) / "deploy", config.task), int(ref_report["total_env_steps"])

    return over_seeds(config, [ref_config.seed], ours, explores=False, explore=False)


TEACHER_DEMONSTRATION_STEPS = 256_000
"""Demonstration env steps of a baseline's distillation warm start where our task policy starts
from an earlier run's checkpoint (Edge Pushing): the Striking expert warm start's length."""


def dr_config(ref_config, method, seed, budget, warm_start_cost):
    """The task-policy stage config of a domain-randomisation baseline: ours with
    DR_VARIANTS[method]'s states and property input, the seed `seed`, PPO's budget `budget`
    less the warm start's cost (`warm_start_cost` [env steps]: the expert's calibration and
    demonstrations, as the reference run measured them).

    Where our task policy starts from an earlier run's checkpoint (TaskPolicyConfig.
    init_checkpoint: Edge Pushing's planar policy), whose weights another network cannot load,
    the baseline distils that policy instead: its warm start's demonstrations are the
    checkpoint's deterministic actions (warm_start_teacher, TEACHER_DEMONSTRATION_STEPS env
    steps, counted in the budget), so every method starts from the same knowledge."""
    tp = replace(ref_config, seed=seed).resolved().task_policy
    if tp.init_checkpoint:
        tp = replace(
            tp,
            init_checkpoint="",
            init_checkpoint_std=0.0,
            warm_start_teacher=tp.init_checkpoint,
            warm_start_steps=TEACHER_DEMONSTRATION_STEPS,
        )
        warm_start_cost = TEACHER_DEMONSTRATION_STEPS
    ppo_steps = budget - (warm_start_cost if tp.warm_start_steps else 0)
    if ppo_steps <= 0:
        raise ConfigError(
            f"{method}: budget {budget} env steps leaves nothing after the warm start's {warm_start_cost}"
        )
    return replace(tp, **DR_VARIANTS[method], total_env_steps=ppo_steps)


def demonstration_cache(config: BaselinesConfig):
    """Where the methods that start from the expert's (or a teacher's) demonstrations share
    them: the same seed makes the same calibration and demonstrations for every one of them
    (drake_pns.training.task_policy.demonstration_key), so they are simulated once. Each method
    still counts their env steps in its budget; its wall_s then excludes them."""
    return config.out / "demonstrations"


def _dr(method):
    def run(config, ref_config, ref_report, log):
        from drake_pns.bundle import load_bundle, load_task_policy
        from drake_pns.training.task_policy import train_task_policy

        budget = budget_of(config, ref_report)
        reference = load_bundle(Path(config.run_dir) / "deploy", config.task)
        warm_cost = int(ref_report["stages"]["task_policy"].get("warm_start_env_steps", 0))

        def train(s):
            run_dir = config.out / method / f"seed{s}"
            log(f"{method}: training seed {s} into {run_dir} ({budget} env steps)")
            summary = train_task_policy(
                dr_config(ref_config, method, s, budget, warm_cost),
                run_dir,
                resume=(run_dir / "last.pt").exists(),
                log=log,
                demonstration_cache=demonstration_cache(config),
            )
            policy = load_task_policy(run_dir / "best.pt", config.task)
            # the task policy acts from step 0; the bundle's other parts are never used
            return replace(reference, task_policy=policy), int(summary["env_steps"]), float(summary["wall_s"])

        return over_seeds(config, config.seeds, train, explores=False, explore=False)

    return run


def uniform_sensitivity(result, which):
    """The threshold ablation's sensitivity: every property's threshold the smallest ("min") or
    largest ("max") threshold of the properties `result` found relevant, and every property
    relevant (not saturated)."""
    relevant = [ps.threshold for ps in result.properties if not ps.saturated]
    if not relevant:
        raise ConfigError(
            "the reference sensitivity analysis found no property relevant: no task-informed threshold"
        )
    value = float(min(relevant) if which == "min" else max(relevant))
    props = tuple(replace(ps, threshold=value, saturated=False) for ps in result.properties)
    return replace(result, properties=props, meta={**result.meta, "ablation": f"task_agnostic_{which}"})


def _rerun_exploration(method, *, sensitivity=lambda sens: sens, exploration=lambda ex: ex):
    """A method that keeps our task policy and sensitivity data and reruns the exploration and
    uncertainty-threshold stages, with the sensitivity result passed through `sensitivity` and
    the exploration stage's config through `exploration`."""

    def run(config, ref_config, ref_report, log):
        from drake_pns.bundle import load_bundle
        from drake_pns.properties import property_set
        from drake_pns.sensitivity import load_sensitivity, save_sensitivity
        from drake_pns.training.pipeline import run_pipeline

        ref = Path(config.run_dir)
        names = property_set(config.task).names
        sens = sensitivity(load_sensitivity(ref / "sensitivity" / "sensitivity.json", names=names))
        variant = replace(ref_config, exploration=exploration(ref_config.exploration))
        shared_steps = sum(int(ref_report["stages"][k]["env_steps"]) for k in ("task_policy", "sensitivity"))

        def train(s):
            run_dir = config.out / method / f"seed{s}"
            _share_first_stages(ref, run_dir, ref_report)
            save_sensitivity(run_dir / "sensitivity" / "sensitivity.json", sens)
            log(f"{method}: exploration and switch thresholds, seed {s}, into {run_dir}")
            report = json.loads((run_dir / "training_report.json").read_text())["stages"]
            todo = [
                k
                for k in ("exploration", "uncertainty_thresholds")
                if report.get(k, {}).get("status") != "done"
            ]
            if todo:
                report = run_pipeline(
                    replace(variant, seed=s),
                    run_dir,
                    stages=todo,
                    resume=True,
                    log=log,
                    workers=config.workers,
                )
            trained = sum(int(report[k]["env_steps"]) for k in ("exploration", "uncertainty_thresholds"))
            return load_bundle(run_dir / "deploy", config.task), shared_steps + trained

        return over_seeds(config, config.seeds, train, explores=True)

    return run


def _share_first_stages(ref, run_dir, ref_report):
    """run_dir starts as a copy of the reference run's task-policy and sensitivity stages (their
    report entries, best.pt, the sensitivity figure); later stages are its own."""
    (run_dir / "task_policy").mkdir(parents=True, exist_ok=True)
    (run_dir / "sensitivity").mkdir(parents=True, exist_ok=True)
    shutil.copyfile(ref / "task_policy" / "best.pt", run_dir / "task_policy" / "best.pt")
    shutil.copyfile(ref / "sensitivity" / "sensitivity.png", run_dir / "sensitivity" / "sensitivity.png")
    report_path = run_dir / "training_report.json"
    if not report_path.exists():
        stages = {k: ref_report["stages"][k] for k in ("task_policy", "sensitivity")}
        write_json_atomic(report_path, {"stages": stages, "shared_from": str(ref)})


# -- rollouts of the privileged policy (up_osi, student, rma) -----------------------------------
def _left_after(config, ref_report, shared, method):
    """The budget left [env steps] once our task policy's steps (which the method reuses) are
    counted; none left is a ConfigError."""
    left = budget_of(config, ref_report) - shared
    if left <= 0:
        raise ConfigError(
            f"{method}: the budget {budget_of(config, ref_report)} env steps is spent by the privileged task policy's {shared}"
        )
    return left


def teacher_vec_config(ref_config, seed, num_workers):
    """The reference task-policy stage's training environments (its starts, shaping and
    physics), seeded with `seed`."""
    tp = replace(ref_config, seed=seed).resolved().task_policy
    return replace(tp.vec, num_workers=num_workers or tp.vec.num_workers)


def teacher_rollout(env, teacher, pset, *, student=None, beta=1.0, noise=0.0, generator=None):
    """One rollout of ROLLOUT_STEPS steps from fresh episodes in every environment of `env` (a
    VecEnv in task mode). The teacher (privileged TaskPolicyNet, deterministic) labels every
    step with its action on the true properties; the executed action is the teacher's with
    probability `beta` per step and environment, else the student's (deterministic), plus
    N(0, noise^2). Returns (T, N, ...) tensors: obs, dones, targets (normalised true
    properties), stack (T, N, H, D), goal, teacher_action."""
    import torch

    from drake_pns.learning.networks import ObservationHistory
    from drake_pns.learning.rollout import normalized_properties

    obs, extras = env.reset()
    hist = ObservationHistory(env.num_envs, env.num_obs)
    stack = hist.reset(obs)
    out = {k: [] for k in ("obs", "dones", "targets", "stack", "goal", "teacher_action")}
    with torch.no_grad():
        for _ in range(ROLLOUT_STEPS):
            props, goal = normalized_properties(pset, extras["properties"]), extras["goal"].float()
            label, _ = teacher.act(stack, props, goal, deterministic=True)
            action = label
            if student is not None and beta < 1.0:
                own, _ = student.act(stack, props, goal, deterministic=True)
                use_teacher = torch.rand(env.num_envs, 1, generator=generator) < beta
                action = torch.where(use_teacher, label, own)
            if noise:
                action = action + noise * torch.randn(action.shape, generator=generator)
            for k, v in (
                ("obs", obs),
                ("targets", props),
                ("stack", stack),
                ("goal", goal),
                ("teacher_action", label),
            ):
                out[k].append(v)
            obs, _, dones, extras = env.step(action)
            out["dones"].append(dones)
            stack = hist.push(obs, dones)
    return {k: torch.stack(v) for k, v in out.items()}


def _up_osi(config, ref_config, ref_report, log):
    import torch

    from drake_pns.bundle import load_bundle, make_estimator, weights_id
    from drake_pns.envs.vec_env import VecEnv
    from drake_pns.learning.estimator_training import fit_estimator
    from drake_pns.properties import property_set

    pset = property_set(config.task)
    reference = load_bundle(Path(config.run_dir) / "deploy", config.task)
    shared = int(ref_report["stages"]["task_policy"]["env_steps"])
    data_steps = _left_after(config, ref_report, shared, "up_osi")
    ex = ref_config.exploration

    def train(s):
        torch.manual_seed(s)
        generator = torch.Generator().manual_seed(s)
        rollouts, collected = [], 0
        with VecEnv(teacher_vec_config(ref_config, s, config.workers)) as env:
            while collected < data_steps:
                r = teacher_rollout(
                    env, reference.task_policy, pset, noise=OSI_ACTION_NOISE, generator=generator
                )
                rollouts.append({"obs": r["obs"], "dones": r["dones"], "targets": r["targets"]})
                collected += ROLLOUT_STEPS * env.num_envs
        log(f"up_osi: seed {s}, {collected} env steps of the privileged policy; fitting the OSI")
        osi = make_estimator(config.task, ex.estimator_kind, ex.ensemble_size, seed=s)
        optimizer = torch.optim.Adam(osi.parameters(), lr=ex.estimator_learning_rate)
        fit_estimator(osi, optimizer, rollouts, OSI_EPOCHS, ex.estimator_minibatch_envs)
        osi.eval()
        return replace(reference, estimator=osi, estimator_id=weights_id(osi)), shared + collected

    return over_seeds(config, config.seeds, train, explores=False, online=True)


def _student(config, ref_config, ref_report, log):
    import torch

    from drake_pns.bundle import load_bundle, make_task_policy
    from drake_pns.envs.vec_env import VecEnv
    from drake_pns.learning.imitation import clone_task_actor
    from drake_pns.properties import property_set

    pset = property_set(config.task)
    reference = load_bundle(Path(config.run_dir) / "deploy", config.task)
    shared = int(ref_report["stages"]["task_policy"]["env_steps"])
    per_round = -(-_left_after(config, ref_report, shared, "student") // DAGGER_ITERATIONS)
    batch = ref_config.task_policy.ppo.minibatch_size
    # teacher_rollout's keys -> clone_task_actor's (the student reads no properties)
    keys = {"stack": "stack", "props": "targets", "goal": "goal", "actions": "teacher_action"}

    def train(s):
        torch.manual_seed(s)
        generator = torch.Generator().manual_seed(s)
        student = make_task_policy(config.task, property_input="none")
        data, collected = {k: [] for k in keys}, 0
        with VecEnv(teacher_vec_config(ref_config, s, config.workers)) as env:
            for i in range(DAGGER_ITERATIONS):
                done = 0
                while done < per_round:
                    r = teacher_rollout(
                        env, reference.task_policy, pset, student=student, beta=0.5**i, generator=generator
                    )
                    for k, source in keys.items():
                        data[k].append(r[source].flatten(0, 1))
                    done += ROLLOUT_STEPS * env.num_envs
                collected += done
                x = {k: torch.cat(v) for k, v in data.items()}
                mse, held_out = clone_task_actor(student, x, DAGGER_EPOCHS, batch, generator)
                log(
                    f"student: seed {s}, DAgger round {i + 1}/{DAGGER_ITERATIONS}, {len(x['goal'])} labelled "
                    f"states, MSE {mse:.4f} (held out {held_out:.4f})"
                )
        student.eval()
        record = {"iterations": DAGGER_ITERATIONS, "env_steps": collected}
        save_checkpoint_of(config, "student", s, student, dagger=record)
        return replace(reference, task_policy=student), shared + collected

    return over_seeds(config, config.seeds, train, explores=False, explore=False)


def _rma(config, ref_config, ref_report, log):
    import torch

    from drake_pns.bundle import load_bundle, load_task_policy
    from drake_pns.envs.vec_env import VecEnv
    from drake_pns.properties import property_set
    from drake_pns.training.task_policy import train_task_policy

    pset = property_set(config.task)
    budget = budget_of(config, ref_report)
    reference = load_bundle(Path(config.run_dir) / "deploy", config.task)
    warm_cost = int(ref_report["stages"]["task_policy"].get("warm_start_env_steps", 0))
    phase1_budget = budget - math.ceil(RMA_ADAPTATION_FRACTION * budget)

    def train(s):
        run_dir = config.out / "rma" / f"seed{s}"
        log(f"rma: seed {s}, phase 1 into {run_dir / 'phase1'} ({phase1_budget} env steps)")
        phase1 = train_task_policy(
            dr_config(ref_config, "rma", s, phase1_budget, warm_cost),
            run_dir / "phase1",
            resume=(run_dir / "phase1" / "last.pt").exists(),
            log=log,
            demonstration_cache=demonstration_cache(config),
        )
        base = load_task_policy(run_dir / "phase1" / "best.pt", config.task)
        phase1_steps = int(phase1["env_steps"])
        t1 = time.perf_counter()  # phase 1 took phase1["wall_s"] over all its sittings
        torch.manual_seed(s)  # the adaptation module's initialisation
        with VecEnv(teacher_vec_config(ref_config, s, config.workers)) as env:
            policy, phase2_steps, fits = fit_adaptation(
                env,
                base,
                pset,
                budget - phase1_steps,
                ref_config.task_policy.ppo.minibatch_size,
                torch.Generator().manual_seed(s),
                log=lambda m: log(f"rma: seed {s}, {m}"),
            )
        record = {"phase1_env_steps": phase1_steps, "phase2_env_steps": phase2_steps, "adaptation_mse": fits}
        save_checkpoint_of(config, "rma", s, policy, rma=record)
        wall_s = float(phase1["wall_s"]) + time.perf_counter() - t1
        return replace(reference, task_policy=policy), phase1_steps + phase2_steps, wall_s

    return over_seeds(config, config.seeds, train, explores=False, explore=False)


def fit_adaptation(env, base, pset, env_steps, minibatch, generator, *, log=print):
    """RMA's phase 2 (module doc) on `env` (a VecEnv in task mode): `base`'s adapted policy
    (TaskPolicyNet.adapted, an "encoded" base) acts in whole teacher_rollouts until `env_steps`
    are spent (at least one); after each, its adaptation module is fitted (RMA_EPOCHS passes,
    minibatches of `minibatch`) to base's latent of the true properties on every stack so far.
    Returns (the adapted policy, env steps used, [MSE before, after] per fit)."""
    import torch

    from drake_pns.learning.imitation import LEARNING_RATE, fit_history_module

    policy = base.adapted()
    optimizer = torch.optim.Adam(policy.adaptation.parameters(), lr=LEARNING_RATE)
    stacks, latents, fits, collected = [], [], [], 0
    while not fits or collected < env_steps:
        r = teacher_rollout(env, base, pset, student=policy, beta=0.0, generator=generator)
        collected += ROLLOUT_STEPS * env.num_envs
        with torch.no_grad():
            stacks.append(r["stack"].flatten(0, 1))
            latents.append(base.encode(r["targets"].flatten(0, 1)))
        fit = fit_history_module(
            policy, torch.cat(stacks), torch.cat(latents), optimizer, RMA_EPOCHS, minibatch, generator
        )
        fits.append(list(fit))
        log(f"phase 2, {collected} env steps, adaptation MSE {fit[0]:.4f} -> {fit[1]:.4f}")
    return policy.eval(), collected, fits


def save_checkpoint_of(config, method, seed, policy, **record):
    """A trained task policy as `<out>/<method>/seed<seed>/best.pt` (kind "task_policy", loadable
    by load_task_policy), with `record` (how it was trained: plain values) in its config."""
    from drake_pns.learning.checkpoints import save_checkpoint
    from drake_pns.properties import property_set

    return save_checkpoint(
        config.out / method / f"seed{seed}" / "best.pt",
        kind="task_policy",
        task=config.task,
        property_names=list(property_set(config.task).names),
        config={"policy": policy.hparams, **record},
        state_dict={"policy": policy.state_dict()},
    )


RUNNERS = {
    "ours": _ours,
    "no_exploration": _no_exploration,
    "dr": _dr("dr"),
    "dr_stack": _dr("dr_stack"),
    "dr_lstm": _dr("dr_lstm"),
    "dr_stack_est": _dr("dr_stack_est"),
    "student": _student,
    "up_osi": _up_osi,
    "rma": _rma,
    "task_agnostic_min": _rerun_exploration(
        "task_agnostic_min", sensitivity=lambda r: uniform_sensitivity(r, "min")
    ),
    "task_agnostic_max": _rerun_exploration(
        "task_agnostic_max", sensitivity=lambda r: uniform_sensitivity(r, "max")
    ),
    "ours_transformer": _rerun_exploration(
        "ours_transformer", exploration=lambda ex: replace(ex, estimator_kind="transformer")
    ),
}


def _repo_relative(path):
    """`path` relative to the working directory when it lies below it (results.json names the
    reference as the repository does, models/checkpoints/<task>), else as given."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def run_baselines(config: BaselinesConfig, results_path, *, log=print):
    """Every method of `config` in turn; results_path (JSON) is rewritten after each one, and a
    method already in it for the same episodes, seed and seeds is kept (an interrupted call
    resumes). Returns the results dict."""
    reference = _repo_relative(config.run_dir)
    if is_bundle(config.run_dir):  # a shipped bundle: laid out as a run folder beside the methods' runs
        out = config.out_dir or str(Path("runs") / f"{config.task}_baselines")
        ref_dir = reference_from_bundle(config.run_dir, Path(out) / "reference")
        log(f"reference: the bundle {config.run_dir}, laid out as a run in {ref_dir}")
        config = replace(config, run_dir=str(ref_dir), out_dir=out)
    ref_config, ref_report = reference_run(config.run_dir, config.task)
    results_path = Path(results_path)
    header = {
        "schema": RESULTS_SCHEMA,
        "task": config.task,
        "reference_run": reference,
        "reference_id": reference_id(config.run_dir),
        "episodes": config.episodes,
        "seed": config.seed,
        "budget_env_steps": budget_of(config, ref_report),
    }
    results = {**header, "methods": {}}
    if results_path.exists():
        old = json.loads(results_path.read_text())
        # the same reference checkpoints (by id; by path for a file written before the id), episodes and budget
        same = ("reference_id",) if "reference_id" in old else ("reference_run",)
        if all(
            old.get(k) == header[k] for k in ("schema", "task", "episodes", "seed", "budget_env_steps", *same)
        ):
            results["methods"] = old.get("methods", {})
        elif old.get("methods"):
            log(
                f"{results_path}: made from other reference checkpoints, episodes or budget; its entries are replaced"
            )
    for method in config.methods:
        done = results["methods"].get(method)
        if done and (method == "no_exploration" or done["seeds"] == list(config.seeds)):
            log(f"{method}: in {results_path} already, kept")
            continue
        t0 = time.perf_counter()
        results["methods"][method] = RUNNERS[method](config, ref_config, ref_report, log)
        entry = results["methods"][method]
        log(
            f"{method}: success {entry['success_rate']:.3f} (CI {entry['success_rate_ci95'][0]:.3f}-"
            f"{entry['success_rate_ci95'][1]:.3f}) in {time.perf_counter() - t0:.0f} s"
        )
        results["date"] = time.strftime("%Y-%m-%d")
        write_json_atomic(results_path, results)
    return results


def check_results(results):
    """Raises ValueError for a results dict that is not one (schema, entries' keys)."""
    if results.get("schema") != RESULTS_SCHEMA:
        raise ValueError(f"not a baselines results file (schema {results.get('schema')!r})")
    need = {
        "success_rate",
        "success_rate_sd",
        "success_rate_ci95",
        "episodes",
        "seeds",
        "env_steps",
        "wall_s",
    }
    for name, entry in results.get("methods", {}).items():
        missing = need - set(entry)
        if missing:
            raise ValueError(f"method {name}: missing {', '.join(sorted(missing))}")
        if not (0.0 <= entry["success_rate"] <= 1.0) or math.isnan(entry["success_rate"]):
            raise ValueError(f"method {name}: success_rate {entry['success_rate']}")
    return results
