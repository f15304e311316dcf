"""The task-policy stage: a tiny run, its resume after an interruption, the shipped policy's
held-out success, and the sensitivity stage's counts."""

import json
from dataclasses import replace
from pathlib import Path

import pytest
from test_logs import scalar_steps, updates  # tests/ is on sys.path (pytest's rootdir conftest)

from drake_pns.config import EnvConfig, VecEnvConfig
from drake_pns.learning.checkpoints import load_checkpoint
from drake_pns.learning.ppo import PPOConfig
from drake_pns.properties import STRIKING
from drake_pns.training.task_policy import TaskPolicyConfig, train_task_policy

SHIPPED = Path(__file__).resolve().parents[1] / "models" / "checkpoints" / "striking" / "task_policy.pt"


def tiny(total):
    return TaskPolicyConfig(
        vec=VecEnvConfig(env=EnvConfig(task="striking", closeness_bonus=20.0), num_envs=8, num_workers=1),
        ppo=PPOConfig(minibatch_size=64, num_epochs=2),
        rollout_steps=8,
        total_env_steps=total,
        checkpoint_every=1,
        success_window=1,
        eval_every=2,
        eval_episodes=2,
    )


class Interrupt(Exception):
    pass


def test_resume_after_an_interruption_logs_each_update_once(tmp_path):
    # 64 env steps per update; last.pt every 2 updates, a held-out evaluation every 2
    cfg = replace(tiny(3 * 64), checkpoint_every=2, eval_every=2, eval_episodes=1)

    def kill_at_update_3(done, total, info):
        if info["update"] == 3:
            raise Interrupt

    with pytest.raises(Interrupt):  # update 3 is logged after the last checkpoint
        train_task_policy(cfg, tmp_path, progress=kill_at_update_3, log=lambda m: None)
    ckpt = load_checkpoint(tmp_path / "last.pt", "task_policy", "striking", STRIKING.names)
    assert ckpt["config"]["state"]["update"] == 2 and updates(tmp_path / "log.jsonl") == [1, 2, 3]
    out = train_task_policy(cfg, tmp_path, resume=True, log=lambda m: None)
    assert out["updates"] == 3 and out["env_steps"] == 192
    ckpt = load_checkpoint(tmp_path / "last.pt", "task_policy", "striking", STRIKING.names)
    assert ckpt["config"]["state"]["update"] == 3
    assert updates(tmp_path / "log.jsonl") == [1, 2, 3]  # as an uninterrupted run logs them
    assert "success_rate_window" in json.loads((tmp_path / "log.jsonl").read_text().splitlines()[-1])
    assert updates(tmp_path / "eval.jsonl") == [2]
    assert scalar_steps(tmp_path, "mean_reward") == [64, 128, 192]
    assert scalar_steps(tmp_path, "eval/success_rate") == [128]
    assert (tmp_path / "config.yaml").is_file() and (tmp_path / "best.pt").is_file()


def test_shipped_privileged_policy_succeeds_on_a_fixed_episode_set():
    from drake_pns.bundle import load_task_policy
    from drake_pns.training.pipeline import PipelineConfig
    from drake_pns.training.task_policy import evaluate_task_policy

    policy = load_task_policy(SHIPPED, "striking")
    physics = PipelineConfig.for_task("striking").physics  # the scene it was trained in
    out = evaluate_task_policy(
        policy, "striking", episodes=8, num_envs=8, seed=0, num_workers=1, physics=physics
    )
    # measured (area-feet checkpoint of 2026-12-21): 6 of these 8 episodes succeed (0.80
    # over 500 privileged episodes, README); an untrained policy succeeds in none
    assert out["episodes"] == 8 and out["success_rate"] >= 4 / 8


def test_sensitivity_stage_counts_every_property_and_level(tmp_path):
    import numpy as np

    from drake_pns.bundle import load_task_policy
    from drake_pns.training.sensitivity_stage import collect_sensitivity, perturbed_input

    rng = np.random.default_rng(0)
    true = np.array([0.9, -1.0, 0.0, 0.5, 0.2, -0.3])
    for eps in (0.0, 0.3, 1.0):
        out = perturbed_input(true, 1, eps, rng)
        assert abs(abs(out[1] - true[1]) - eps) < 1e-12 and np.all(np.abs(out) <= 1.0)
        np.testing.assert_array_equal(np.delete(out, 1), np.delete(true, 1))
    train_task_policy(tiny(64), tmp_path)
    policy = load_task_policy(tmp_path / "last.pt", "striking")
    data = collect_sensitivity(
        policy, "striking", levels=(0.0, 0.5), episodes_per_level=1, num_envs=6, num_workers=1
    )
    assert [d.name for d in data] == list(STRIKING.names)
    assert all(list(d.trials) == [1, 1] for d in data)


def test_eval_summary_names_the_update_best_pt_comes_from():
    from drake_pns.training.task_policy import _State, eval_summary

    state = _State(best_eval=0.6, warm_start={"held_out_success_rate": 0.5})
    for update, rate in ((0, 0.5), (5, 0.6), (10, 0.6), (15, 0.55)):
        state.history.append({"update": update, "env_steps": 100 * update, "success_rate": rate})
    s = eval_summary(state)
    assert s["warm_start_eval_success"] == 0.5 and s["best_eval_success"] == 0.6
    assert s["best_update"] == 5  # the first to reach 0.6: a tie does not rewrite best.pt
    assert s["eval_curve"][1] == [5, 500, 0.6] and len(s["eval_curve"]) == 4
    only_warm = _State(best_eval=0.5, warm_start={"held_out_success_rate": 0.5})
    only_warm.history.append({"update": 0, "env_steps": 0, "success_rate": 0.5})
    assert eval_summary(only_warm)["best_update"] == 0  # PPO never beat the warm start
    assert eval_summary(_State())["warm_start_eval_success"] is None


def test_ppo_starts_from_an_earlier_runs_checkpoint(tmp_path):
    """init_checkpoint: the policy starts as the checkpoint (best.pt at update 0 is its weights),
    reported as the warm start; a checkpoint of another variant or no file is a ConfigError."""
    import torch

    from drake_pns.bundle import load_task_policy
    from drake_pns.config import ConfigError

    train_task_policy(tiny(64), tmp_path / "first", log=lambda m: None)
    source = tmp_path / "first" / "best.pt"
    # no PPO update: best.pt is the evaluated initial policy
    cfg = replace(tiny(0), init_checkpoint=str(source), init_std=0.3)
    out = train_task_policy(cfg, tmp_path / "second", log=lambda m: None)
    a, b = load_task_policy(source, "striking"), load_task_policy(tmp_path / "second" / "best.pt", "striking")
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))
    assert out["warm_start"]["init_checkpoint"] == str(source) and out["best_update"] == 0
    assert out["warm_start_eval_success"] == out["best_eval_success"]
    with pytest.raises(ConfigError, match="holds a .* policy, the config trains"):
        train_task_policy(replace(cfg, property_input="none"), tmp_path / "third", log=lambda m: None)
    with pytest.raises(ConfigError, match="no checkpoint at"):
        train_task_policy(replace(cfg, init_checkpoint=str(tmp_path / "absent.pt")), tmp_path / "fourth")
    with pytest.raises(ConfigError, match="not both"):
        replace(cfg, warm_start_steps=64)
    # init_checkpoint_std: the same weights but the action std PPO starts from
    out = train_task_policy(replace(cfg, init_checkpoint_std=0.05), tmp_path / "fifth", log=lambda m: None)
    c = load_task_policy(tmp_path / "fifth" / "best.pt", "striking")
    assert torch.allclose(c.log_std.exp(), torch.full_like(c.log_std, 0.05))
    assert not torch.allclose(a.log_std.exp(), c.log_std.exp())
    sa, sc = a.state_dict(), c.state_dict()
    assert all(torch.equal(sa[k], sc[k]) for k in sa if k != "log_std")
    assert out["warm_start"]["init_std"] == 0.05
    with pytest.raises(ConfigError, match="init_checkpoint_std"):
        replace(cfg, init_checkpoint_std=-0.1)


def test_an_anchored_run_saves_its_anchor_and_resumes_from_it(tmp_path):
    """ppo.anchor_kl_coef: anchor.pt is the policy PPO starts from (the init checkpoint's
    weights), the updates log the KL to it, and a resumed run pulls towards the same anchor;
    the coefficient without a starting policy, or a resume without
    anchor.pt is a ConfigError. eval_starts: 'training' evaluates on the training starts."""
    import torch

    from drake_pns.bundle import load_task_policy
    from drake_pns.config import ConfigError

    train_task_policy(tiny(64), tmp_path / "first", log=lambda m: None)
    source = tmp_path / "first" / "best.pt"
    cfg = replace(
        tiny(128),
        init_checkpoint=str(source),
        ppo=replace(tiny(0).ppo, anchor_kl_coef=1.0),
        eval_starts="training",
        vec=replace(tiny(0).vec, env=replace(tiny(0).vec.env, randomize_initial_state=True)),
    )
    out = train_task_policy(cfg, tmp_path / "anchored", log=lambda m: None)
    anchor = load_checkpoint(tmp_path / "anchored" / "anchor.pt", "task_policy", "striking", STRIKING.names)
    start = load_task_policy(source, "striking").state_dict()
    assert all(torch.equal(start[k], v) for k, v in anchor["state_dict"]["policy"].items())
    lines = [json.loads(x) for x in (tmp_path / "anchored" / "log.jsonl").read_text().splitlines()]
    assert all(x["anchor_kl"] >= 0.0 for x in lines) and any(x["anchor_kl"] > 0.0 for x in lines)
    assert out["updates"] == 2  # 8 environments x 8 steps per update
    more = replace(cfg, total_env_steps=192)
    assert train_task_policy(more, tmp_path / "anchored", resume=True, log=lambda m: None)["updates"] == 3
    (tmp_path / "anchored" / "anchor.pt").unlink()
    with pytest.raises(ConfigError, match="without"):
        train_task_policy(replace(more, total_env_steps=256), tmp_path / "anchored", resume=True)
    with pytest.raises(ConfigError, match="needs warm_start_steps or init_checkpoint"):
        replace(cfg, init_checkpoint="")
    with pytest.raises(ConfigError, match="eval_starts"):
        replace(cfg, eval_starts="random")
