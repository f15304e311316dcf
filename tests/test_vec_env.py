"""The vectorised runner: rsl_rl-style shapes, determinism across worker counts, torch-free
workers, the reward hook, auto-reset."""

import numpy as np
import pytest
import torch

from drake_pns.config import EnvConfig, VecEnvConfig
from drake_pns.envs.vec_env import VecEnv


def _rollout(env, steps=30):
    obs, _ = env.reset()
    out = [obs.clone()]
    g = torch.Generator().manual_seed(0)
    for _ in range(steps):
        a = torch.rand((env.num_envs, 2), generator=g) * 2 - 1
        obs, r, d, extras = env.step(a)
        out.append(obs.clone())
    return torch.stack(out)


def test_shapes_and_determinism_across_worker_counts():
    # 8 environments as 2 plants of 4 copies: one in-process batch vs one plant per worker.
    cfg = VecEnvConfig(
        env=EnvConfig(task="striking", horizon_steps=12), num_envs=8, seed=11, envs_per_plant=4
    )
    with VecEnv(cfg, processes=False) as env:
        a = _rollout(env)
        assert a.shape == (31, 8, 5) and a.dtype == torch.float32
        obs, r, d, extras = env.step(torch.zeros(8, 2))
        assert extras["properties"].shape == (8, 6) and extras["goal"].shape == (8, 2)
        assert r.shape == (8,) and d.shape == (8,) and extras["time_outs"].shape == (8,)
    with VecEnv(VecEnvConfig(env=cfg.env, num_envs=8, num_workers=2, seed=11, envs_per_plant=4)) as env:
        assert env.ranges == [(0, 4), (4, 8)]
        b = _rollout(env)
        modules = env.worker_modules()
    torch.testing.assert_close(a, b)  # same seed, 1 in-process batch vs 2 worker processes
    assert not any(m == "torch" or m.startswith("torch.") for m in modules)


@pytest.mark.parametrize("copies", [4, 1])
def test_inactive_environments_are_left_out_and_change_no_active_one(copies):
    """VecEnv.step(active=...): a plant whose copies are all inactive is not stepped (their
    observations stay), a plant with one active copy steps all of them, and every active
    environment's trajectory equals the unmasked one, through automatic resets."""
    cfg = VecEnvConfig(
        env=EnvConfig(task="striking", horizon_steps=5),
        num_envs=8,
        num_workers=2,
        seed=3,
        envs_per_plant=copies,
    )
    active = torch.tensor([True, False, False, False, False, False, False, False])
    with VecEnv(cfg) as env:
        full = _rollout(env, 12)
    with VecEnv(cfg) as env:
        obs, _ = env.reset()
        masked = [obs.clone()]
        g = torch.Generator().manual_seed(0)
        for _ in range(12):
            a = torch.rand((8, 2), generator=g) * 2 - 1
            obs, r, d, _ = env.step(a, active=active)
            masked.append(obs.clone())
            assert not d[copies:].any() and torch.all(r[copies:] == 0)
        with pytest.raises(ValueError, match="active must have shape"):
            env.step(torch.zeros(8, 2), active=torch.ones(7, dtype=torch.bool))
    masked = torch.stack(masked)
    left = 8 - copies
    torch.testing.assert_close(masked[:, :copies], full[:, :copies])  # the active copy's plant, as before
    torch.testing.assert_close(masked[:, copies:], masked[:1, copies:].expand(13, left, 5))  # the rest: left
    assert not torch.equal(full[:, copies:], masked[:, copies:])


def test_auto_reset_and_reward_hook():
    seen = {}

    def hook(obs, rewards, dones, extras):
        seen["props"] = extras["stepped_properties"]
        return rewards + 1.0

    cfg = VecEnvConfig(env=EnvConfig(task="striking", horizon_steps=3), num_envs=2, seed=0)
    with VecEnv(cfg, processes=False, reward_hook=hook) as env:
        _, first = env.reset()
        for _ in range(3):
            obs, r, d, extras = env.step(torch.zeros(2, 2))
        assert d.all() and extras["time_outs"].all()
        torch.testing.assert_close(r, torch.ones(2))  # hook added 1 to reward 0
        torch.testing.assert_close(seen["props"].float(), first["properties"])
        assert not torch.equal(extras["properties"], first["properties"])  # new episodes drawn
        assert np.all(extras["episode_length"].numpy() == 3)


def test_cartpole_runs_in_the_vectorised_runner():
    cfg = VecEnvConfig(env=EnvConfig(task="cartpole"), num_envs=3, seed=0)
    with VecEnv(cfg, processes=False) as env:
        obs, extras = env.reset()
        assert obs.shape == (3, 4) and extras["properties"].shape == (3, 4)
        obs, r, d, extras = env.step(torch.zeros(3, 1))
        assert r.shape == (3,) and torch.all(r == 1.0)  # alive bonus on the first step


def test_rollout_chunks_run_the_policy_in_the_workers():
    from drake_pns.envs.scripted import ScriptedPolicy

    cfg = VecEnvConfig(env=EnvConfig(task="striking"), num_envs=4, num_workers=2, seed=0, envs_per_plant=2)
    with VecEnv(cfg) as env:
        env.reset()
        traj = env.rollout(ScriptedPolicy("striking"), 30)
    assert traj["obs"].shape == (30, 4, 5) and traj["actions"].shape == (30, 4, 2)
    # the scripted policy pokes the puck during its first 0.5 s: the puck moves
    assert np.abs(traj["obs"][-1, :, 0] - traj["obs"][0, :, 0]).max() > 0.01


def test_a_dead_worker_is_restarted_and_its_episodes_end_as_time_outs(caplog):
    cfg = VecEnvConfig(
        env=EnvConfig(task="striking", horizon_steps=12), num_envs=4, num_workers=2, seed=3, envs_per_plant=1
    )
    with VecEnv(cfg) as env:
        env.reset()
        zero = torch.zeros(4, 2)
        env.step(zero)
        old = env._workers[1].pid
        env._workers[1].kill()
        _, rewards, dones, extras = env.step(zero)
        start, stop = env.ranges[1]
        assert env.worker_restarts == 1 and env._workers[1].pid != old
        assert dones[start:stop].all() and extras["time_outs"][start:stop].all()
        assert not extras["failure"][start:stop].any() and (rewards[start:stop] == 0).all()
        assert not dones[:start].any()  # the other worker's episodes go on
        assert "died; restarted (1 restarts so far)" in caplog.text
        obs, _, dones, _ = env.step(zero)  # and the run goes on
        assert obs.shape == (4, 5) and not dones.any()
