"""The whole training pipeline of one task, stage by stage, into one run folder.

Stages (STAGES, in order), each in its own sub-folder of the run folder:

1. ``task_policy``: the privileged task policy (training/task_policy.py) -> task_policy/best.pt
2. ``sensitivity``: task sensitivity, fits and task-informed error thresholds
   (training/sensitivity_stage.py) -> sensitivity/sensitivity.json, sensitivity.png
3. ``exploration``: exploration policy and ensemble estimator trained together on the
   stage-2 thresholds (training/exploration_stage.py) -> exploration/*.pt
4. ``uncertainty_thresholds``: one-shot episodes with the switch forced at a uniformly drawn
   exploration step; the q-th percentile of the uncertainty at the switch over the successful
   ones (drake_pns.uncertainty) -> uncertainty_thresholds/uncertainty_thresholds.json and
   uncertainty_data.json; then the run's deploy/ folder is assembled (drake_pns.bundle
   layout), loadable with ``load_bundle`` and by ``pns evaluate --checkpoints``.

The run folder also holds the resolved config (config.yaml) and ``training_report.json``:
per stage its wall-clock [s], env steps, status and outputs, written atomically after every
stage. ``resume=True`` skips stages reported done and resumes an interrupted stage from its
last checkpoint (stages 1 and 3 checkpoint as they go; stages 2 and 4 are short and rerun).
A stage named explicitly (``stages=[...]``, ``pns train --stage``) is run even if done: with
``resume`` a trained stage continues from its checkpoint (e.g. to a larger budget).
"""

import importlib.resources
import json
import shutil
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from drake_pns.bundle import (
    DEFAULT_TIME_CAP_S,
    FILES,
    PolicyBundle,
    load_estimator,
    load_exploration_policy,
    load_task_policy,
    save_bundle_manifest,
    weights_id,
)
from drake_pns.config import (
    PROBES,
    ConfigError,
    EnvConfig,
    PhysicsConfig,
    check_plant_copies,
    dump_config,
    load_config,
)
from drake_pns.io import write_json_atomic
from drake_pns.properties import property_set
from drake_pns.sensitivity import DEFAULT_P
from drake_pns.tasks import get_task
from drake_pns.training import PipelineError
from drake_pns.training.exploration_stage import ExplorationConfig
from drake_pns.training.sensitivity_stage import DEFAULT_LEVELS
from drake_pns.training.task_policy import TaskPolicyConfig
from drake_pns.uncertainty import DEFAULT_Q

STAGES = ("task_policy", "sensitivity", "exploration", "uncertainty_thresholds")


PRESET_TASKS = ("striking", "edge_pushing")
"""Tasks the pipeline trains; each has its preset, drake_pns/configs/<task>.yaml."""


@dataclass(frozen=True)
class SensitivityConfig:
    """Stage 2: the task policy's success under perturbed property inputs (drake_pns.sensitivity)."""

    levels: tuple = DEFAULT_LEVELS
    """Error levels at which each property is perturbed [normalised units, 0-1 of the range]."""
    episodes_per_level: int = 60
    """Episodes per property and level (95 % Wilson interval half-width <= 0.13 at 60)."""
    seed: int = 777
    """Episode seed, offset by PipelineConfig.seed."""
    p: float = DEFAULT_P
    """A property's threshold is the error where its fitted success falls to p x the fit's
    maximum (dimensionless)."""
    num_envs: int = 64
    """Environments the episodes run in."""


@dataclass(frozen=True)
class ThresholdConfig:
    """Stage 4: the uncertainty thresholds of the switch rule, from one-shot episodes with the
    switch forced at a random exploration step (drake_pns.uncertainty)."""

    episodes: int = 300
    """One-shot episodes with a forced switch."""
    seed: int = 4_242
    """Seed of the episodes and of the forced switch steps, combined with PipelineConfig.seed
    (never the evaluation's seed)."""
    q: float = DEFAULT_Q
    """Percentile [%] of the uncertainty at the switch over the successful episodes."""
    min_switch_step: int = 0
    """Forced switch steps are drawn uniformly from [min_switch_step, time cap] [control steps]."""
    min_exploration_time_s: float = 0.0
    """The deployed switch rule's floor [s]: the switch by uncertainty fires no earlier
    (drake_pns.switching; 0 = the paper's rule). Written to the deploy folder's bundle.json.
    Why Striking uses 1.0 s: docs/DESIGN.md ("Minimum exploration time")."""

    def __post_init__(self):
        if self.min_exploration_time_s < 0:
            raise ConfigError(
                f"ThresholdConfig.min_exploration_time_s must be >= 0, got {self.min_exploration_time_s}"
            )


@dataclass(frozen=True)
class PipelineConfig:
    """The whole pipeline of one task. The bare defaults are no task's configuration: use
    `for_task` (the task's preset, drake_pns/configs/<task>.yaml) or `load_pipeline_config`."""

    task: str = "striking"
    """'striking' or 'edge_pushing'; `resolved()` writes it into every stage's environment."""
    seed: int = 0
    """The one seed: every stage's seeds are derived from it."""
    time_cap_s: float = DEFAULT_TIME_CAP_S
    """Exploration time cap [s]: the switch to the task policy happens at the latest here."""
    physics: PhysicsConfig = PhysicsConfig()
    """The training scene's physics (object joints, time step, arm response): `resolved()`
    writes it into every stage's environment; the deploy folder records it. Set it here, not
    in a stage's `vec.env`."""
    probe: str = "hit"
    """The canonical probe (EnvConfig.probe: 'hit' or 'soft'): the task policy's exploration
    starts and the exploration stage's warm start use it; `resolved()` writes it into both
    stages' environments. Set it here, not in a stage's `vec.env`."""
    task_policy: TaskPolicyConfig = TaskPolicyConfig()
    """Stage 1, the privileged task policy."""
    sensitivity: SensitivityConfig = SensitivityConfig()
    """Stage 2, task sensitivity and error thresholds."""
    exploration: ExplorationConfig = ExplorationConfig()
    """Stage 3, the exploration policy and the estimator ensemble."""
    thresholds: ThresholdConfig = ThresholdConfig()
    """Stage 4, the uncertainty thresholds of the switch rule."""

    def __post_init__(self):
        if self.task not in PRESET_TASKS:
            raise ConfigError(
                f"PipelineConfig.task: {self.task!r}; the pipeline trains striking or edge_pushing"
            )
        if self.time_cap_s <= 0:
            raise ConfigError(f"PipelineConfig.time_cap_s must be > 0, got {self.time_cap_s}")
        # the run-wide settings a stage's vec.env may leave at EnvConfig's default or repeat
        run_wide = {f"physics.{name}": (name, getattr(self.physics, name)) for name in PhysicsConfig.FIELDS}
        run_wide["probe"] = ("probe", self.probe)
        default = EnvConfig()
        for stage, env in (
            ("task_policy", self.task_policy.vec.env),
            ("exploration", self.exploration.vec.env),
        ):
            for key, (name, value) in run_wide.items():
                if getattr(env, name) not in (getattr(default, name), value):
                    raise ConfigError(
                        f"{stage}.vec.env.{name}: {getattr(env, name)!r} differs from {key} "
                        f"({value!r}); set {key} for the whole run"
                    )
        if self.probe not in PROBES:
            raise ConfigError(f"PipelineConfig.probe: {self.probe!r}; one of {', '.join(PROBES)}")
        for stage, cfg in zip(("task_policy", "exploration"), self._resolved_stages()):
            check_plant_copies(cfg.vec, f"{stage}.vec")

    @classmethod
    def for_task(cls, task):
        """The default configuration of `task`: its preset file, drake_pns/configs/<task>.yaml,
        laid over the bare defaults (the file lists the overrides, each with its reason)."""
        if task not in PRESET_TASKS:
            raise ConfigError(f"no pipeline preset for task {task!r}; presets: {', '.join(PRESET_TASKS)}")
        return load_config(cls, preset_path(task))

    def resolved(self):
        """A copy with the task, the physics, the probe and the derived seeds written into every
        stage's config."""
        tp, ex = self._resolved_stages()
        return replace(self, task_policy=tp, exploration=ex)

    def _resolved_stages(self):
        def env(stage_env):
            return self.physics.apply(replace(stage_env, task=self.task, probe=self.probe))

        tp, ex = self.task_policy, self.exploration
        tp = replace(tp, vec=replace(tp.vec, env=env(tp.vec.env), seed=self.seed))
        ex = replace(ex, vec=replace(ex.vec, env=env(ex.vec.env), seed=self.seed + 1))
        return tp, ex


def preset_path(task):
    """The preset file of `task` (package data of drake_pns)."""
    return Path(str(importlib.resources.files("drake_pns").joinpath("configs", f"{task}.yaml")))


def load_pipeline_config(task, config_files=()):
    """The configuration of a run: the task's preset (PipelineConfig.for_task), then each YAML
    file of `config_files` laid over it in order (a later file's keys win). A file that sets
    another task than `task` is a ConfigError."""
    config = PipelineConfig.for_task(task)
    for path in config_files:
        config = load_config(PipelineConfig, path, base=config)
        if config.task != task:
            raise ConfigError(
                f"{path}: task: {config.task!r}, but the preset loaded is {task!r}'s (pns train --task {config.task})"
            )
    return config


@dataclass
class _Report:
    path: Path
    stages: dict = field(default_factory=dict)

    def load(self):
        if self.path.is_file():
            self.stages = json.loads(self.path.read_text()).get("stages", {})
        return self

    def done(self, stage):
        return self.stages.get(stage, {}).get("status") == "done"

    def record(self, stage, **info):
        self.stages[stage] = {**self.stages.get(stage, {}), **info}
        total_wall = sum(s.get("wall_s", 0.0) for s in self.stages.values())
        total_steps = sum(s.get("env_steps", 0) for s in self.stages.values())
        write_json_atomic(
            self.path,
            {
                "stages": self.stages,
                "total_wall_s": round(total_wall, 1),
                "total_env_steps": int(total_steps),
                "stage_order": list(STAGES),
            },
        )


def run_pipeline(
    config: PipelineConfig, run_dir, *, stages=None, resume=False, progress=None, log=print, workers=0
):
    """Run `stages` (default all, in order) into run_dir. progress(stage, done, total, info) is
    called as a stage advances. Returns the report dict."""
    cfg = config.resolved()
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    dump_config(cfg, run_dir / "config.yaml")
    explicit = stages is not None
    stages = list(stages or STAGES)
    for s in stages:
        if s not in STAGES:
            raise ConfigError(f"unknown stage {s!r}; stages: {', '.join(STAGES)}")
    report = _Report(run_dir / "training_report.json").load()
    for stage in stages:
        if resume and report.done(stage) and not explicit:
            log(f"stage {stage}: done already (training_report.json), skipped")
            continue
        log(f"stage {stage}: started")
        report.record(stage, status="running")
        t0 = time.perf_counter()
        info = STAGE_FUNCS[stage](
            cfg,
            run_dir,
            resume=resume,
            log=log,
            workers=workers,
            progress=(lambda d, t, i=None, s=stage: progress(s, d, t, i)) if progress else None,
        )
        wall = time.perf_counter() - t0
        if "wall_s" in info:  # stages 1 and 3 count their own wall time across resumes
            wall = info.pop("wall_s")
        report.record(stage, status="done", wall_s=round(float(wall), 1), **info)
        log(f"stage {stage}: done in {wall:.0f} s")
        if (run_dir / "deploy").is_dir():
            shutil.copyfile(report.path, run_dir / "deploy" / "training_report.json")
    return report.stages


# -- stages ------------------------------------------------------------------------------------
def _stage_task_policy(cfg, run_dir, *, resume, log, workers, progress):
    from drake_pns.training.task_policy import train_task_policy

    tp = cfg.task_policy
    if workers:
        tp = replace(tp, vec=replace(tp.vec, num_workers=workers))
    out = run_dir / "task_policy"
    summary = train_task_policy(tp, out, resume=resume, log=log, progress=progress)
    return {
        "env_steps": int(summary["env_steps"]),
        "ppo_env_steps": int(summary["ppo_env_steps"]),
        "warm_start_env_steps": int(summary["warm_start_env_steps"]),
        "warm_start": summary["warm_start"],
        "wall_s": summary["wall_s"],
        **{
            k: summary[k]
            for k in (
                "rollout_s",
                "update_s",
                "update_share",
                "warm_start_eval_success",
                "best_eval_success",
                "best_update",
                "eval_curve",
            )
        },
        "outputs": [str(out / "best.pt")],
    }


def _stage_sensitivity(cfg, run_dir, *, resume, log, workers, progress):
    from drake_pns.plotting import plot_sensitivity
    from drake_pns.sensitivity import save_sensitivity
    from drake_pns.training.sensitivity_stage import run_sensitivity

    sc = cfg.sensitivity
    policy = load_task_policy(run_dir / "task_policy" / "best.pt", cfg.task)
    out = run_dir / "sensitivity"
    out.mkdir(parents=True, exist_ok=True)
    steps = [0]
    result = run_sensitivity(
        policy,
        cfg.task,
        levels=tuple(sc.levels),
        episodes_per_level=sc.episodes_per_level,
        seed=sc.seed + cfg.seed,
        num_envs=sc.num_envs,
        num_workers=workers,
        progress=progress,
        p=sc.p,
        step_counter=steps,
        horizon_steps=cfg.task_policy.vec.env.horizon_steps,
        physics=cfg.physics,
    )
    save_sensitivity(out / "sensitivity.json", result)
    plot_sensitivity(result, out / "sensitivity.png")
    log(
        "sensitivity thresholds [normalised]: "
        + ", ".join(
            f"{n} {t:.3f}{' (saturated)' if ps.saturated else ''}"
            for n, t, ps in zip(result.names, result.thresholds, result.properties)
        )
    )
    return {
        "env_steps": int(steps[0]),
        "thresholds": dict(zip(result.names, map(float, result.thresholds))),
        "outputs": [str(out / "sensitivity.json"), str(out / "sensitivity.png")],
    }


def _stage_exploration(cfg, run_dir, *, resume, log, workers, progress):
    from drake_pns.sensitivity import load_sensitivity
    from drake_pns.training.exploration_stage import train_exploration

    pset = property_set(cfg.task)
    sens = load_sensitivity(run_dir / "sensitivity" / "sensitivity.json", names=pset.names)
    ex = cfg.exploration
    if workers:
        ex = replace(ex, vec=replace(ex.vec, num_workers=workers))
    out = run_dir / "exploration"
    summary = train_exploration(ex, out, sens.thresholds, resume=resume, log=log, progress=progress)
    return {
        "env_steps": int(summary["env_steps"]),
        "wall_s": summary["wall_s"],
        "ppo_env_steps": int(summary["ppo_env_steps"]),
        "warm_start_env_steps": int(summary["warm_start_env_steps"]),
        "warm_start": summary["warm_start"],
        "refit_env_steps": int(summary["refit_env_steps"]),
        "refit": summary["refit"],
        **{k: summary[k] for k in ("rollout_s", "update_s", "update_share")},
        "outputs": [str(out / "exploration_policy.pt"), str(out / "estimator.pt")],
    }


def _stage_thresholds(cfg, run_dir, *, resume, log, workers, progress):
    from drake_pns.evaluation import records_to_jsonable
    from drake_pns.uncertainty import save_thresholds

    pset = property_set(cfg.task)
    bundle = _trained_bundle(cfg, run_dir)
    switch_steps, records = forced_switch_episodes(cfg, bundle, workers, progress)
    success = np.array([r.success for r in records])
    if not success.any():
        raise PipelineError(
            f"uncertainty-threshold stage: none of {len(records)} one-shot episodes succeeded; "
            "no threshold can be computed (train the task policy longer)"
        )
    th = _uncertainty_thresholds(cfg, run_dir, bundle, records, success)
    out = run_dir / "uncertainty_thresholds"
    out.mkdir(parents=True, exist_ok=True)
    save_thresholds(out / FILES["uncertainty_thresholds"], th)
    write_json_atomic(
        out / "uncertainty_data.json",
        {
            "property_names": list(pset.names),
            "switch_steps": switch_steps.tolist(),
            "records": records_to_jsonable(records),
        },
    )
    deploy = assemble_deploy(cfg, run_dir)
    shown = (
        f"{n} {t:.3f}" if np.isfinite(t) else f"{n} none (task-insensitive)"
        for n, t in zip(pset.names, th.thresholds)
    )
    log(
        f"uncertainty thresholds [normalised std]: {', '.join(shown)} ({int(success.sum())}/{len(records)} succeeded)"
    )
    return {
        "env_steps": int(sum(r.steps for r in records)),
        "thresholds": {n: (float(t) if np.isfinite(t) else None) for n, t in zip(pset.names, th.thresholds)},
        "success_rate_forced_switch": float(success.mean()),
        "outputs": [str(deploy)],
    }


def _trained_bundle(cfg, run_dir):
    """The PolicyBundle of stages 1 and 3 (best task policy, explorer, estimator), its
    uncertainty thresholds still zero."""
    estimator = load_estimator(run_dir / "exploration" / "estimator.pt", cfg.task)
    return PolicyBundle(
        cfg.task,
        load_task_policy(run_dir / "task_policy" / "best.pt", cfg.task),
        load_exploration_policy(run_dir / "exploration" / "exploration_policy.pt", cfg.task),
        estimator,
        np.zeros(property_set(cfg.task).dim),
        cfg.time_cap_s,
        weights_id(estimator),
        physics=cfg.physics,
    )


def forced_switch_episodes(cfg, bundle, workers, progress=None):
    """ThresholdConfig.episodes one-shot episodes, each switching at a step drawn uniformly from
    [min_switch_step, time cap] -> (switch steps, episode records)."""
    from drake_pns.evaluation import run_episodes

    tc = cfg.thresholds
    cap_steps = get_task(cfg.task).control_steps(cfg.time_cap_s)
    rng = np.random.default_rng([tc.seed, cfg.seed])
    switch_steps = rng.integers(tc.min_switch_step, cap_steps + 1, size=tc.episodes)
    records = run_episodes(
        bundle,
        episodes=tc.episodes,
        seed=tc.seed + cfg.seed,
        switch_steps=switch_steps,
        workers=workers,
        progress=progress,
        task_horizon_steps=cfg.task_policy.vec.env.horizon_steps,
    )
    return switch_steps, records


def _uncertainty_thresholds(cfg, run_dir, bundle, records, success):
    """The q-th percentile of the uncertainty at the switch over the successful episodes, for
    the properties the task is sensitive to (stage 2's unsaturated ones)."""
    from drake_pns.sensitivity import load_sensitivity
    from drake_pns.uncertainty import compute_thresholds

    names = property_set(cfg.task).names
    unc = np.array([r.uncertainty_normalised for r in records])
    sens = load_sensitivity(run_dir / "sensitivity" / "sensitivity.json", names=names)
    relevant = np.array([not ps.saturated for ps in sens.properties])
    return compute_thresholds(names, unc, success, bundle.estimator_id, q=cfg.thresholds.q, relevant=relevant)


DEPLOY_LOGS = (("task_policy", "log.jsonl"), ("task_policy", "eval.jsonl"), ("exploration", "log.jsonl"))
"""(stage folder, file) of the training logs assemble_deploy copies to deploy/logs/<stage>/."""


def assemble_deploy(cfg, run_dir):
    """Copy the chosen checkpoints and files into run_dir/deploy (drake_pns.bundle layout)."""
    deploy = Path(run_dir) / "deploy"
    deploy.mkdir(parents=True, exist_ok=True)
    sources = {
        "task_policy": run_dir / "task_policy" / "best.pt",
        "exploration_policy": run_dir / "exploration" / "exploration_policy.pt",
        "estimator": run_dir / "exploration" / "estimator.pt",
        "uncertainty_thresholds": run_dir / "uncertainty_thresholds" / FILES["uncertainty_thresholds"],
        "sensitivity": run_dir / "sensitivity" / "sensitivity.json",
    }
    for key, src in sources.items():
        if src.suffix == ".pt":
            copy_weights_only(src, deploy / FILES[key])
        else:
            shutil.copyfile(src, deploy / FILES[key])
    shutil.copyfile(run_dir / "sensitivity" / "sensitivity.png", deploy / "sensitivity.png")
    # The training logs travel with the bundle (small JSON lines), so its training curves can
    # be drawn after the run folder is gone (analysis/plot_training_curves.py reads a bundle).
    for stage, name in DEPLOY_LOGS:
        src = run_dir / stage / name
        if src.is_file():
            (deploy / "logs" / stage).mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, deploy / "logs" / stage / name)
    dump_config(cfg, deploy / "config.yaml")
    save_bundle_manifest(
        deploy, cfg.task, cfg.time_cap_s, cfg.thresholds.min_exploration_time_s, physics=cfg.physics
    )
    return deploy


def copy_weights_only(src, dst):
    """Re-save a checkpoint without its optimizer state (the shipped files stay small)."""
    import torch

    from drake_pns.learning.checkpoints import save_checkpoint

    ckpt = torch.load(src, map_location="cpu", weights_only=True)
    weights = {k: v for k, v in ckpt["state_dict"].items() if k != "optimizer"}
    save_checkpoint(
        dst,
        kind=ckpt["kind"],
        task=ckpt["task"],
        property_names=ckpt["property_names"],
        config=ckpt["config"],
        state_dict=weights,
    )


STAGE_FUNCS = {
    "task_policy": _stage_task_policy,
    "sensitivity": _stage_sensitivity,
    "exploration": _stage_exploration,
    "uncertainty_thresholds": _stage_thresholds,
}
