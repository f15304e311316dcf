"""Smoke run of every pipeline stage with tiny budgets, resume, the deploy folder and its checks,
the one-shot episode and `pns evaluate --json`."""

import json
from dataclasses import replace

import numpy as np
import pytest

from drake_pns.config import EnvConfig, VecEnvConfig
from drake_pns.learning.ppo import PPOConfig
from drake_pns.training.exploration_stage import ExplorationConfig
from drake_pns.training.pipeline import PipelineConfig, SensitivityConfig, ThresholdConfig
from drake_pns.training.task_policy import TaskPolicyConfig


def tiny_config(task_steps=128):
    return PipelineConfig(
        task="striking",
        seed=3,
        time_cap_s=0.5,
        task_policy=TaskPolicyConfig(
            vec=VecEnvConfig(
                env=EnvConfig(randomize_initial_state=True, horizon_steps=24, closeness_bonus=20.0),
                num_envs=8,
                num_workers=1,
            ),
            ppo=PPOConfig(minibatch_size=64, num_epochs=2),
            rollout_steps=8,
            total_env_steps=task_steps,
            checkpoint_every=1,
            eval_every=0,
            tensorboard=False,
        ),
        sensitivity=SensitivityConfig(levels=(0.0, 0.5, 1.0), episodes_per_level=2, num_envs=8),
        exploration=ExplorationConfig(
            vec=VecEnvConfig(env=EnvConfig(mode="exploration", horizon_steps=12), num_envs=8, num_workers=1),
            ppo=PPOConfig(minibatch_size=4, num_epochs=2),
            rollout_steps=8,
            total_env_steps=128,
            ensemble_size=2,
            estimator_minibatch_envs=4,
            checkpoint_every=1,
        ),
        thresholds=ThresholdConfig(episodes=6),
    )


def gate_dynamic_friction(deploy, threshold=0.5):
    """The tiny run's sensitivity stage saturates every property, so its thresholds gate none
    (a BundleError at load): give dynamic friction a finite threshold [normalised std]."""
    path = deploy / "uncertainty_thresholds.json"
    th = json.loads(path.read_text())
    th["thresholds"][1] = threshold
    path.write_text(json.dumps(th))


def test_every_stage_resume_and_deploy_folder(tmp_path, half_succeed):
    from drake_pns.bundle import BundleError, load_bundle
    from drake_pns.evaluation import evaluate_one_shot
    from drake_pns.training.pipeline import STAGES, run_pipeline

    cfg = tiny_config()
    report = run_pipeline(cfg, tmp_path, workers=1, log=lambda m: None)
    assert list(report) == list(STAGES)
    for stage in STAGES:
        assert (
            report[stage]["status"] == "done"
            and report[stage]["env_steps"] > 0
            and report[stage]["wall_s"] >= 0
        )
    assert report["task_policy"]["env_steps"] == 128 and report["exploration"]["env_steps"] == 128
    assert (
        report["exploration"]["refit_env_steps"] == 0 and report["task_policy"]["warm_start_env_steps"] == 0
    )
    tp = report["task_policy"]
    assert tp["warm_start_eval_success"] is None  # this tiny run has no warm start
    if tp["eval_curve"]:
        assert max(c[2] for c in tp["eval_curve"]) == tp["best_eval_success"]
        assert tp["best_update"] in [c[0] for c in tp["eval_curve"]]
    else:  # this tiny run evaluates nothing: best.pt is the last one
        assert tp["best_update"] is None and tp["best_eval_success"] == -1.0
    on_disk = json.loads((tmp_path / "training_report.json").read_text())
    assert on_disk["total_env_steps"] == sum(s["env_steps"] for s in report.values())
    assert half_succeed["n"] == 6
    with pytest.raises(BundleError, match="gates no property"):
        load_bundle(tmp_path / "deploy", "striking")
    gate_dynamic_friction(tmp_path / "deploy")
    # where each learning stage's time went: rollouts and updates within its wall-clock
    for stage in ("task_policy", "exploration"):
        r = report[stage]
        assert (
            0.0 < r["rollout_s"]
            and 0.0 < r["update_s"]
            and r["rollout_s"] + r["update_s"] <= r["wall_s"] + 0.2
        )
        # the report rounds wall_s to 0.1 s; update_share comes from the unrounded time
        assert (
            r["update_s"] / (r["wall_s"] + 0.05) - 1e-3
            <= r["update_share"]
            <= r["update_s"] / max(r["wall_s"] - 0.05, 1e-3) + 1e-3
        )
    # the training logs travel with the bundle, identical to the run's
    for stage, name in (("task_policy", "log.jsonl"), ("exploration", "log.jsonl")):
        shipped = tmp_path / "deploy" / "logs" / stage / name
        assert shipped.read_bytes() == (tmp_path / stage / name).read_bytes() and shipped.stat().st_size > 0
    bundle = load_bundle(tmp_path / "deploy", "striking")
    assert bundle.uncertainty_thresholds.shape == (6,) and np.all(bundle.uncertainty_thresholds > 0)
    assert bundle.time_cap_s == 0.5 and len(bundle.estimator.members) == 2
    summary, records = evaluate_one_shot(bundle, episodes=3, seed=1, workers=1, task_horizon_steps=24)
    for key in (
        "success_rate",
        "exploration_time_s_mean",
        "exploration_time_s_p90",
        "switched_rate",
        "per_property_rmse",
        "episodes",
        "sim",
    ):
        assert key in summary
    assert summary["episodes"] == 3 and summary["sim"] == "training"
    assert all(r.switch_time_s <= 0.5 + 1e-9 for r in records)
    # resume: every stage is reported done, nothing reruns, the report is unchanged
    again = run_pipeline(cfg, tmp_path, workers=1, resume=True, log=lambda m: None)
    assert again == report


def test_task_stage_interrupted_then_resumed(tmp_path):
    from drake_pns.config import ConfigError
    from drake_pns.training.pipeline import run_pipeline

    run_pipeline(tiny_config(64), tmp_path, stages=["task_policy"], workers=1, log=lambda m: None)
    # starting afresh over a run's checkpoint would mix two runs' logs: refused
    with pytest.raises(ConfigError, match="already holds a checkpoint"):
        run_pipeline(tiny_config(128), tmp_path, stages=["task_policy"], workers=1, log=lambda m: None)
    # a larger budget with resume continues the same stage from its last checkpoint
    rep = run_pipeline(
        tiny_config(128), tmp_path, stages=["task_policy"], workers=1, resume=True, log=lambda m: None
    )
    assert rep["task_policy"]["env_steps"] == 128
    lines = [json.loads(x) for x in (tmp_path / "task_policy" / "log.jsonl").read_text().splitlines()]
    assert [e["update"] for e in lines] == [1, 2]  # 64 steps per update of 8 envs x 8 steps


def test_exploration_stage_resumes_policy_and_estimator(tmp_path):
    import torch

    from drake_pns.training.pipeline import run_pipeline

    cfg = tiny_config(64)
    run_pipeline(
        cfg, tmp_path, stages=["task_policy", "sensitivity", "exploration"], workers=1, log=lambda m: None
    )
    est_before = torch.load(tmp_path / "exploration" / "estimator.pt", weights_only=True)
    longer = replace(cfg, exploration=replace(cfg.exploration, total_env_steps=192))
    rep = run_pipeline(longer, tmp_path, stages=["exploration"], workers=1, resume=True, log=lambda m: None)
    assert rep["exploration"]["env_steps"] == 192
    lines = [json.loads(x) for x in (tmp_path / "exploration" / "log.jsonl").read_text().splitlines()]
    assert [e["update"] for e in lines] == [1, 2, 3]  # continued, nothing redone
    est_after = torch.load(tmp_path / "exploration" / "estimator.pt", weights_only=True)
    assert est_after["config"]["state"]["update"] == 3 and est_before["config"]["state"]["update"] == 2
    key = next(k for k in est_after["state_dict"]["estimator"] if k.endswith("weight_ih_l0"))
    assert not torch.equal(
        est_after["state_dict"]["estimator"][key], est_before["state_dict"]["estimator"][key]
    )


def test_threshold_stage_without_any_success_says_why(tmp_path):
    from drake_pns.training.pipeline import run_pipeline

    cfg = tiny_config()
    with pytest.raises(RuntimeError, match="none of 6 one-shot episodes succeeded"):
        run_pipeline(cfg, tmp_path, workers=1, log=lambda m: None)
    report = json.loads((tmp_path / "training_report.json").read_text())["stages"]
    assert (
        report["exploration"]["status"] == "done" and report["uncertainty_thresholds"]["status"] == "running"
    )


def test_bundle_mismatches_name_the_file(tmp_path, half_succeed):
    from drake_pns.bundle import BundleError, load_bundle
    from drake_pns.training.pipeline import run_pipeline

    run_pipeline(tiny_config(), tmp_path, workers=1, log=lambda m: None)
    deploy = tmp_path / "deploy"
    with pytest.raises(BundleError, match="not 'edge_pushing'"):
        load_bundle(deploy, "edge_pushing")
    with pytest.raises(BundleError, match="no such folder"):
        load_bundle(tmp_path / "nowhere", "striking")
    # an estimator replaced by another one (other weights) after the thresholds were computed
    import torch

    est = deploy / "estimator.pt"
    data = est.read_bytes()
    ckpt = torch.load(est, weights_only=True)
    key = next(iter(ckpt["state_dict"]["estimator"]))
    ckpt["state_dict"]["estimator"][key] += 0.01
    torch.save(ckpt, est)
    with pytest.raises(BundleError, match="weights hash"):
        load_bundle(deploy, "striking")
    est.write_bytes(data)
    th = json.loads((deploy / "uncertainty_thresholds.json").read_text())
    th["estimator_id"] = "0123456789abcdef"
    (deploy / "uncertainty_thresholds.json").write_text(json.dumps(th))
    with pytest.raises(BundleError, match="uncertainty_thresholds.json.*computed for estimator"):
        load_bundle(deploy, "striking")
    (deploy / "uncertainty_thresholds.json").unlink()
    with pytest.raises(BundleError, match="missing uncertainty_thresholds.json"):
        load_bundle(deploy, "striking")


def test_cli_evaluate_json_and_bad_folder(tmp_path, half_succeed, capsys):
    from drake_pns.cli import main
    from drake_pns.training.pipeline import run_pipeline

    run_pipeline(tiny_config(), tmp_path, workers=1, log=lambda m: None)
    gate_dynamic_friction(tmp_path / "deploy")
    code = main(
        [
            "evaluate",
            "--task",
            "striking",
            "--checkpoints",
            str(tmp_path / "deploy"),
            "--episodes",
            "2",
            "--seed",
            "5",
            "--workers",
            "1",
            "--json",
        ]
    )
    assert code == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    summary = json.loads(last)
    assert (
        summary["episodes"] == 2
        and summary["sim"] == "training"
        and set(summary["per_property_rmse"])
        == {"static_friction", "dynamic_friction", "restitution", "mass", "com_x", "com_y"}
    )
    code = main(
        ["evaluate", "--task", "edge_pushing", "--checkpoints", str(tmp_path / "deploy"), "--episodes", "1"]
    )
    assert code == 2
    assert "not 'edge_pushing'" in capsys.readouterr().err


def test_unknown_stage_and_config_key(tmp_path, capsys):
    from drake_pns.cli import main

    assert main(["train", "--stage", "nonsense", "--run-dir", str(tmp_path)]) == 2
    assert "unknown stage 'nonsense'" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("exploration:\n  r_estimaton: 2.0\n")
    assert main(["train", "--config", str(bad), "--run-dir", str(tmp_path)]) == 2
    assert "r_estimaton" in capsys.readouterr().err


def test_one_shot_forced_switch_and_trace():
    from drake_pns.bundle import untrained_bundle
    from drake_pns.evaluation import run_episodes

    bundle = replace(untrained_bundle("striking"), time_cap_s=0.5)
    recs = run_episodes(
        bundle, episodes=2, seed=0, switch_steps=[3, 100], workers=1, record_trace=True, task_horizon_steps=6
    )
    assert recs[0].switch_time_s == pytest.approx(3 / 24) and len(recs[0].trace["t"]) == 4
    assert recs[1].switch_time_s == pytest.approx(12 / 24)  # capped at the time cap
    assert recs[0].steps == 3 + 6 and not recs[0].switched


def test_one_shot_online_estimate_from_step_zero():
    """online: no exploration phase; the task policy acts from step 0 and the estimate is the
    estimator's after the last step (the UP-OSI baseline's evaluation)."""
    import torch

    from drake_pns.bundle import untrained_bundle
    from drake_pns.envs.drake_env import ManipulationEnv
    from drake_pns.evaluation import episode_env_config, one_shot_episode

    bundle = untrained_bundle("striking")
    env = ManipulationEnv(episode_env_config("striking", bundle.time_cap_s, 6))
    rec = one_shot_episode(env, bundle, np.random.default_rng(0), online=True, task_horizon_steps=6)
    assert rec.steps == 6 and rec.switch_time_s == 0.0 and rec.switch_reason is None and not rec.switched
    # replay the episode's observations through the estimator: its last estimate is the record's
    env2 = ManipulationEnv(episode_env_config("striking", bundle.time_cap_s, 6))
    obs = env2.reset(np.random.default_rng(0))
    state = bundle.estimator.initial_state(1)
    with torch.inference_mode():
        est, state = bundle.estimator.step(torch.as_tensor(obs, dtype=torch.float32)[None], state)
    first = est.mean[0].numpy()
    assert np.any(np.asarray(rec.estimate_normalised) != 0.0) and not np.allclose(
        rec.estimate_normalised, first
    )
    with pytest.raises(ValueError, match="exclude"):
        one_shot_episode(env, bundle, np.random.default_rng(0), online=True, privileged=True)
