"""drake_pns.parallel: the backends give the same results; bad backends are clear errors."""

import json

import pytest

from drake_pns.parallel import Backend, BackendError, check_address


def test_bad_backends_are_errors():
    with pytest.raises(BackendError, match="unknown backend"):
        Backend("dask")
    with pytest.raises(BackendError, match="needs the ray backend"):
        Backend("local", "127.0.0.1:6379")
    with pytest.raises(BackendError, match="expected host:port"):
        check_address("nonsense")
    with pytest.raises(BackendError, match="cannot reach the Ray cluster at 127.0.0.1:1"):
        check_address("127.0.0.1:1", timeout_s=1.0)


def _ray_evaluate(deploy_folders):
    """`pns evaluate` of one episode of the untrained Striking bundle on the ray backend."""
    return [
        "evaluate",
        "--checkpoints",
        str(deploy_folders["striking"]),
        "--episodes",
        "1",
        "--backend",
        "ray",
    ]


def test_cli_names_what_to_do_for_an_unreachable_cluster(deploy_folders, capsys):
    from drake_pns.cli import main

    args = _ray_evaluate(deploy_folders)
    assert main([*args, "--ray-address", "127.0.0.1:1"]) == 2
    assert "ray start --head" in capsys.readouterr().err


def test_cli_without_ray_installed_says_how_to_install_it(deploy_folders, capsys, monkeypatch):
    import builtins

    from drake_pns.cli import main

    real_import = builtins.__import__

    def no_ray(name, *a, **k):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    args = _ray_evaluate(deploy_folders)
    assert main(args) == 2
    assert 'pip install -e ".[ray]"' in capsys.readouterr().err


def test_ray_and_local_give_the_same_episodes(deploy_folders):
    pytest.importorskip("ray")
    from drake_pns.bundle import load_bundle
    from drake_pns.evaluation import evaluate_one_shot

    bundle = load_bundle(deploy_folders["striking"], "striking")
    kw = dict(episodes=3, seed=7, task_horizon_steps=3)
    local, local_records = evaluate_one_shot(bundle, workers=1, **kw)
    ray_, ray_records = evaluate_one_shot(bundle, workers=2, backend=Backend("ray"), **kw)
    assert local_records == ray_records  # every field of every episode
    for key in ("success_rate", "per_property_rmse", "per_property_bias", "exploration_time_s_mean"):
        assert json.dumps(local[key]) == json.dumps(ray_[key])


def test_rollout_workers_on_ray_step_the_same_environments():
    pytest.importorskip("ray")
    import torch

    from drake_pns.config import EnvConfig, VecEnvConfig
    from drake_pns.envs.vec_env import VecEnv
    from drake_pns.parallel import use_backend

    cfg = VecEnvConfig(
        env=EnvConfig(task="striking", horizon_steps=6), num_envs=4, num_workers=2, seed=5, envs_per_plant=1
    )
    actions = torch.linspace(-1.0, 1.0, 8).reshape(4, 2)

    def run(env):
        obs, _ = env.reset()
        out = [obs]
        for _ in range(8):  # crosses an episode end (horizon 6)
            obs, rewards, dones, _ = env.step(actions)
            out += [obs, rewards, dones.float()]
        return torch.cat([o.reshape(-1) for o in out])

    with VecEnv(cfg) as env:
        local = run(env)
    import ray

    with use_backend(Backend("ray")):
        with VecEnv(cfg) as env:
            assert env.backend.kind == "ray" and len(env.ranges) == 2
            on_ray = run(env)
        assert ray.is_initialized()  # the block's connection outlives each VecEnv
    assert not ray.is_initialized()  # and ends with the block
    assert torch.equal(local, on_ray)
