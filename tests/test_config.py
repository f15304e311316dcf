import dataclasses

import pytest

from drake_pns.config import ConfigError, EnvConfig, VecEnvConfig, dump_config, load_config


def test_unknown_key_is_an_error_naming_it(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("env:\n  task: striking\n  randomise_initial_state: true\n")
    with pytest.raises(ConfigError, match="unknown key 'randomise_initial_state'"):
        load_config(VecEnvConfig, p)


def test_bad_values_are_errors():
    with pytest.raises(ConfigError, match="unknown task"):
        EnvConfig(task="juggling")
    with pytest.raises(ConfigError, match="expected an integer"):
        load_config(VecEnvConfig, text="num_envs: 2.5")
    with pytest.raises(ConfigError, match="num_envs must be >= 1"):
        load_config(VecEnvConfig, text="num_envs: 0")


def test_roundtrip_and_frozen(tmp_path):
    cfg = load_config(VecEnvConfig, text="seed: 7\nenv: {task: edge_pushing, goal_conditioned: true}")
    assert cfg.seed == 7 and cfg.env.task == "edge_pushing" and cfg.env.goal_conditioned
    dump_config(cfg, tmp_path / "resolved.yaml")
    assert load_config(VecEnvConfig, tmp_path / "resolved.yaml") == cfg
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.seed = 3
