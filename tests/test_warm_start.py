"""The exploration stage's warm start: the forward exploration box, the scripted probe (what it
does to the puck, measured in the training scene), estimator pre-training and imitation, and that
a resumed stage does not redo it."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from drake_pns.bundle import make_exploration_policy
from drake_pns.config import EnvConfig, VecEnvConfig, dump_config, load_config
from drake_pns.envs import task_rules
from drake_pns.envs.scripted import PROBE_PUSH, ProbePolicy
from drake_pns.learning.imitation import clone_exploration_actor
from drake_pns.learning.ppo import PPOConfig
from drake_pns.properties import property_set
from drake_pns.training.exploration_stage import ExplorationConfig, train_exploration

STRIKING = property_set("striking")


def test_exploration_box_forward_allowance():
    def failed(dx, dy=0.0, forward=0.0):
        out = task_rules.evaluate_exploration_step(
            "striking", (0.0, 0.0), (dx, dy), (-0.12, 0.0), (dx, dy), 0.06, forward
        )
        return out.failure

    assert not failed(0.05) and failed(0.07) and failed(-0.07)  # symmetric box by default
    assert not failed(0.14, forward=0.15) and failed(0.16, forward=0.15)
    assert failed(-0.07, forward=0.15) and failed(0.1, 0.07, forward=0.15)  # backwards and sideways unchanged


def _probe_episode(mu_d, speed=0.3):
    from drake_pns.envs.drake_env import ManipulationEnv

    env = ManipulationEnv(
        EnvConfig(
            task="striking",
            mode="exploration",
            horizon_steps=60,
            observation_noise=False,
            exploration_max_forward=0.15,
        )
    )
    props = STRIKING.nominal().copy()
    props[STRIKING.index("dynamic_friction")] = mu_d
    props[STRIKING.index("static_friction")] = mu_d
    obs = env.reset(np.random.default_rng(0), properties=props)
    probe = ProbePolicy("striking", 1, env.control_dt, (speed, speed))
    probe.resample(np.random.default_rng(1), obs[None], np.array([True]))
    actions, xs = [], []
    for _ in range(60):
        a = probe()[0]
        r = env.step(a)
        actions.append(a)
        xs.append(r.obs[0])
        assert not r.failure
    return np.array(actions), np.array(xs), probe.push_steps[0]


def test_probe_pushes_stops_and_the_puck_slides_by_its_dynamic_friction():
    actions, x_low, steps = _probe_episode(0.08)
    speed = np.linalg.norm(actions, axis=1) * 1.2  # Striking's max pusher speed [m/s]
    gap = 0.12 - 0.04 - 0.015  # nominal centre distance minus the radii [m]
    assert steps == int(np.ceil((gap + PROBE_PUSH) / (0.3 / 24)))
    assert np.allclose(speed[:steps], 0.3) and np.all(speed[steps : steps + 2] == 0.0)
    assert np.allclose(actions[:steps, 1], 0.0, atol=1e-9)  # straight at the centre
    # then back at 0.2 m/s to the start: as many metres back as were driven forward
    back = np.flatnonzero(actions[:, 0] < 0)
    assert back[0] == steps + 2 and np.allclose(speed[back], 0.2) and np.all(speed[back[-1] + 1 :] == 0.0)
    assert len(back) * 0.2 == pytest.approx(steps * 0.3, abs=0.2 / 2 + 1e-9)
    _, x_high, _ = _probe_episode(0.28)
    # the puck is at rest at the end, further for the lower friction; slide after the pusher
    # stopped ~ v^2 / (2 mu g): 5.7 cm at mu 0.08, 1.6 cm at 0.28 (plus the 2 cm carried)
    assert abs(x_low[-1] - x_low[-5]) < 1e-3 and abs(x_high[-1] - x_high[-5]) < 1e-3
    assert x_low[-1] - x_high[-1] > 0.02
    assert 0.02 < x_high[-1] < x_low[-1] < 0.15


def _slide(kind, mu_d, restitution):
    """The puck's travel [m] under one probe of `kind` in Striking's training scene (its preset's
    physics: the free puck on area feet at 1/168 s, the arm's response), from rest to rest."""
    from drake_pns.envs.drake_env import ManipulationEnv
    from drake_pns.training.pipeline import PipelineConfig

    env_cfg = PipelineConfig.for_task("striking").resolved().exploration.vec.env
    env = ManipulationEnv(
        replace(
            env_cfg, observation_noise=False, object_xy_noise=0.0, pusher_xy_noise=0.0, object_yaw_range=0.0
        )
    )
    props = STRIKING.nominal().copy()
    for name, value in (("dynamic_friction", mu_d), ("static_friction", mu_d), ("restitution", restitution)):
        props[STRIKING.index(name)] = value
    props[STRIKING.index("mass")] = 0.2
    rng = np.random.default_rng(0)
    obs = env.reset(rng, properties=props)
    probe = ProbePolicy("striking", 1, env.control_dt, kind=kind)
    probe.resample(rng, obs[None], np.array([True]))
    x0 = env.sim.object_pose()[0]
    for _ in range(40):
        env.apply_action(probe()[0])
        env.sim.advance(env.control_dt)
    return env.sim.object_pose()[0] - x0


def test_the_soft_probe_reads_friction_without_the_restitution():
    # A hit at 0.3 m/s launches the puck at up to (1 + e) x the pusher's speed: measured, a mu_d
    # 0.1 puck travels 6.2 cm at e = 0 and 9.1 cm at e = 0.16. The soft probe touches at 0.1 m/s
    # and speeds up in contact, so the puck leaves at the pusher's speed: 7.19 cm at both.
    assert _slide("hit", 0.1, 0.16) - _slide("hit", 0.1, 0.0) > 0.02
    soft = [_slide("soft", 0.1, e) for e in (0.0, 0.16)] + [_slide("soft", 0.25, e) for e in (0.0, 0.16)]
    assert abs(soft[0] - soft[1]) < 1e-3 and abs(soft[2] - soft[3]) < 1e-3
    assert soft[0] - soft[2] > 0.02  # and friction still shows: v^2 / (2 mu g), 4.6 cm against 1.8 cm
    assert soft[0] < 0.15  # inside Striking's exploration box
    with pytest.raises(ValueError, match="kind: 'tap'"):
        ProbePolicy("striking", 1, 1 / 24, kind="tap")


def test_imitation_fits_the_probe_actions():
    torch.manual_seed(0)
    T, N = 20, 6
    actions = torch.zeros(T, N, 2)
    actions[:8, :, 0] = 0.25
    data = {
        "obs": torch.randn(T, N, 5) * 0.01,
        "dones": torch.zeros(T, N, dtype=torch.bool),
        "actions": actions,
    }
    policy = make_exploration_policy("striking", 0.2)
    with torch.no_grad():
        before = float(
            ((policy(data["obs"], data["dones"], policy.initial_hidden(N))[0] - actions) ** 2).mean()
        )
    std_before = policy.log_std.detach().clone()
    after = clone_exploration_actor(policy, data, 150)
    assert after < 0.1 * before
    assert torch.equal(policy.log_std.detach(), std_before)  # the action std is left alone


def test_warm_start_runs_once_and_is_reported(tmp_path):
    cfg = ExplorationConfig(
        vec=VecEnvConfig(
            env=EnvConfig(mode="exploration", horizon_steps=12, exploration_max_forward=0.15),
            num_envs=8,
            num_workers=1,
        ),
        ppo=PPOConfig(minibatch_size=4, num_epochs=1),
        rollout_steps=8,
        total_env_steps=64,
        ensemble_size=2,
        estimator_minibatch_envs=4,
        checkpoint_every=1,
        tensorboard=False,
        warm_start_episodes=10,
        warm_start_epochs=2,
        warm_start_imitation_steps=3,
        probe_replay_chunks=1,
    )
    logs = []
    out = train_exploration(cfg, tmp_path, [0.3] * 6, log=logs.append)
    # 10 episodes round up to 2 chunks of 8 environments, + a held-out and a canonical chunk, 60 steps each
    assert out["warm_start_env_steps"] == 4 * 8 * 60 and out["ppo_env_steps"] == 64
    assert out["env_steps"] == 64 + 4 * 8 * 60
    ws = out["warm_start"]
    assert (
        ws["episodes"] == 16
        and set(ws["rmse_after"]) == set(STRIKING.names)
        and np.isfinite(ws["estimator_nll"])
    )
    assert sum("estimator warm start: epoch" in m for m in logs) == 2
    first = json.loads((tmp_path / "log.jsonl").read_text().splitlines()[0])
    assert first["update"] == 0 and first["warm_start"]["episodes"] == 16
    logs.clear()
    again = train_exploration(
        replace(cfg, total_env_steps=128), tmp_path, [0.3] * 6, resume=True, log=logs.append
    )
    assert not any("warm start" in m for m in logs)
    assert again["warm_start_env_steps"] == out["warm_start_env_steps"] and again["ppo_env_steps"] == 128
    # the replayed probe episodes are kept for resume; without them a resume says which file is missing
    probes = torch.load(tmp_path / "warm_start" / "probe_episodes.pt", weights_only=True)
    assert len(probes) == 2 and probes[0]["obs"].shape == (60, 8, 5)
    (tmp_path / "warm_start" / "probe_episodes.pt").unlink()
    from drake_pns.learning.checkpoints import CheckpointError

    with pytest.raises(CheckpointError, match="probe_episodes.pt: missing"):
        train_exploration(
            replace(cfg, total_env_steps=192), tmp_path, [0.3] * 6, resume=True, log=logs.append
        )


def test_tuple_fields_survive_yaml(tmp_path):
    cfg = ExplorationConfig(probe_speed_range=(0.2, 0.35))
    dump_config(cfg, tmp_path / "c.yaml")
    back = load_config(ExplorationConfig, tmp_path / "c.yaml")
    assert back == cfg and back.probe_speed_range == (0.2, 0.35)
    from drake_pns.config import ConfigError

    with pytest.raises(ConfigError, match="expected a list"):
        load_config(ExplorationConfig, text="probe_speed_range: 0.3\n")


def test_critic_warmup_leaves_the_actor_alone(tmp_path):
    cfg = ExplorationConfig(
        vec=VecEnvConfig(env=EnvConfig(mode="exploration", horizon_steps=12), num_envs=8, num_workers=1),
        ppo=PPOConfig(minibatch_size=4, num_epochs=2, clip_value_loss=False),
        rollout_steps=8,
        total_env_steps=128,
        ensemble_size=2,
        estimator_minibatch_envs=4,
        checkpoint_every=1,
        tensorboard=False,
        critic_warmup_updates=2,
        reward_scale=0.1,
    )  # 64 env steps per update
    train_exploration(cfg, tmp_path / "a", [0.3] * 6, log=lambda m: None)
    torch.manual_seed(cfg.vec.seed)
    fresh = make_exploration_policy("striking", cfg.init_std)  # the stage's initial weights
    after = torch.load(tmp_path / "a" / "exploration_policy.pt", weights_only=True)["state_dict"]["policy"]
    for name, value in fresh.state_dict().items():
        if name.startswith("actor.") or name == "log_std":
            assert torch.equal(after[name], value), name  # 2 warm-up updates: actor untouched
    assert any(not torch.equal(after[n], v) for n, v in fresh.state_dict().items() if n.startswith("critic."))
    train_exploration(
        replace(cfg, total_env_steps=256), tmp_path / "a", [0.3] * 6, resume=True, log=lambda m: None
    )
    later = torch.load(tmp_path / "a" / "exploration_policy.pt", weights_only=True)["state_dict"]["policy"]
    assert any(not torch.equal(later[n], v) for n, v in fresh.state_dict().items() if n.startswith("actor."))


def test_estimator_refit_on_the_deterministic_explorer_runs_once(tmp_path):
    cfg = ExplorationConfig(
        vec=VecEnvConfig(env=EnvConfig(mode="exploration", horizon_steps=12), num_envs=8, num_workers=1),
        ppo=PPOConfig(minibatch_size=4, num_epochs=1),
        rollout_steps=8,
        total_env_steps=64,
        ensemble_size=2,
        estimator_minibatch_envs=4,
        checkpoint_every=1,
        tensorboard=False,
        refit_episodes=9,
        refit_epochs=2,
    )
    logs = []
    out = train_exploration(cfg, tmp_path, [0.3] * 6, log=logs.append)
    # 9 episodes round up to 2 chunks of 8 environments, + one held-out chunk, 60 steps each
    assert out["refit_env_steps"] == 3 * 8 * 60 and out["env_steps"] == 64 + 3 * 8 * 60
    rf = out["refit"]
    assert rf["episodes"] == 16 and set(rf["rmse_before"]) == set(rf["rmse_after"]) == set(STRIKING.names)
    assert np.isfinite(rf["estimator_nll"]) and sum("estimator refit: epoch" in m for m in logs) == 2
    last = json.loads((tmp_path / "log.jsonl").read_text().splitlines()[-1])
    assert last["refit"]["episodes"] == 16
    from drake_pns.learning.checkpoints import load_checkpoint

    saved = load_checkpoint(tmp_path / "estimator.pt", "estimator", "striking", STRIKING.names)
    logs.clear()
    again = train_exploration(cfg, tmp_path, [0.3] * 6, resume=True, log=logs.append)
    assert (
        not any("estimator refit:" in m for m in logs) and again["refit"] == rf
    )  # done once, kept on resume
    resaved = load_checkpoint(tmp_path / "estimator.pt", "estimator", "striking", STRIKING.names)
    assert all(
        torch.equal(a, b)
        for a, b in zip(
            saved["state_dict"]["estimator"].values(), resaved["state_dict"]["estimator"].values()
        )
    )


def test_policy_rollouts_are_deterministic_and_reset_with_episodes():
    from drake_pns.envs.vec_env import VecEnv
    from drake_pns.training.exploration_stage import collect_policy_rollouts

    policy = make_exploration_policy("striking", init_std=0.5)
    cfg = VecEnvConfig(env=EnvConfig(mode="exploration", horizon_steps=5), num_envs=2, num_workers=1, seed=3)
    runs = []
    for _ in range(2):
        with VecEnv(cfg, processes=False) as env:
            runs.append(collect_policy_rollouts(env, policy, 12, STRIKING))
    a, b = runs
    assert a["obs"].shape == (12, 2, 5) and a["targets"].shape == (12, 2, 6)
    assert torch.equal(a["actions"], b["actions"])  # the mean action: no sampling
    assert a["dones"][4].all() and not a["dones"][3].any()  # 5-step episodes restart
    # after a reset the recurrent state starts afresh: the first action of each episode is the same
    # function of its first observation (same initial state), so it depends on obs only
    first, again = a["actions"][0], a["actions"][5]
    with torch.no_grad():
        h = policy.initial_hidden(2)
        expect, _, _, _ = policy.act(a["obs"][5], h, deterministic=True)
    assert torch.allclose(again, expect, atol=1e-6) and first.shape == (2, 2)
