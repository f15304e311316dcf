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


def test_cli_names_what_to_do_for_an_unreachable_cluster(deploy_folders, capsys):
    from drake_pns.cli import main

    args = [
        "evaluate",
        "--checkpoints",
        str(deploy_folders["striking"]),
        "--episodes",
        "1",
        "--backend",
        "ray",
    ]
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
    args = [
        "evaluate",
        "--checkpoints",
        str(deploy_folders["striking"]),
        "--episodes",
        "1",
        "--backend",
        "ray",
    ]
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
