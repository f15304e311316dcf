import dataclasses
from dataclasses import fields, is_dataclass, replace
from pathlib import Path

import pytest
import yaml

from drake_pns.config import (
    ConfigError,
    EnvConfig,
    PhysicsConfig,
    VecEnvConfig,
    config_yaml,
    dump_config,
    from_dict,
    load_config,
)
from drake_pns.training.pipeline import PRESET_TASKS, PipelineConfig, load_pipeline_config, preset_path
from drake_pns.training.task_policy import TaskPolicyConfig, cartpole_task_policy_config

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(__file__).resolve().parent / "data"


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


def test_a_nested_mapping_keeps_the_values_it_does_not_name():
    # TaskPolicyConfig's default environment is Striking's shaped one, not EnvConfig()'s.
    cfg = from_dict(TaskPolicyConfig, {"vec": {"env": {"horizon_steps": 24}}})
    assert cfg.vec.env == replace(TaskPolicyConfig().vec.env, horizon_steps=24)
    assert cfg.vec.num_envs == TaskPolicyConfig().vec.num_envs


@pytest.mark.parametrize("task", PRESET_TASKS)
def test_preset_resolves_to_the_replace_chain_it_replaced(task):
    # tests/data/for_task_<task>.yaml: PipelineConfig.for_task dumped before the presets were
    # files. Changed on purpose since: the physics section (checked below), envs_per_plant
    # (4 then, 0 = by the scene now) and, for Striking since its free-puck run, the PPO budget
    # (1.5 M then) and the switch floor (1.0 s then; the paper's rule now), and since session 6
    # the task episodes started from probed scenes (none then), and since session 12 (2026-12-21)
    # its anchored PPO with an evaluation every 10 updates (the area feet are physics), and since
    # session 11 its Transformer estimator (LSTM then); Edge
    # Pushing's since its free-box run (2026-12-21), since session 13 its anchored PPO, and since
    # the released box (2026-12-22) its expert warm start, below.
    old = load_config(PipelineConfig, DATA / f"for_task_{task}.yaml")
    preset = PipelineConfig.for_task(task)
    tp, ex = preset.task_policy, preset.exploration
    if task == "striking":
        tp = replace(
            tp,
            total_env_steps=1_500_000,
            vec=replace(tp.vec, env=replace(tp.vec.env, exploration_start_probability=0.0)),
            eval_every=50,
            ppo=replace(tp.ppo, anchor_kl_coef=0.0),
        )
        ex = replace(ex, estimator_kind="lstm")
        preset = replace(preset, thresholds=replace(preset.thresholds, min_exploration_time_s=1.0))
    if task == "edge_pushing":  # the free-box run of 2026-12-21: fine-tuned, Striking's exploration
        tp = replace(
            tp,
            vec=replace(tp.vec, env=replace(tp.vec.env, exploration_start_probability=0.0)),
            total_env_steps=5_000_000,
            eval_every=100,
            eval_episodes=100,
            critic_warmup_updates=0,
            warm_start_steps=0,
            ppo=replace(tp.ppo, anchor_kl_coef=0.0),
        )
        ex = replace(
            ex,
            vec=replace(ex.vec, env=replace(ex.vec.env, exploration_max_forward=0.0)),
            ppo=replace(ex.ppo, clip_value_loss=True, desired_kl=0.01, max_learning_rate=0.001),
            total_env_steps=600_000,
            init_std=0.5,
            warm_start_episodes=0,
            critic_warmup_updates=0,
            reward_scale=1.0,
            refit_episodes=0,
        )
    preset = replace(
        preset,
        physics=PhysicsConfig(),
        task_policy=replace(tp, vec=replace(tp.vec, envs_per_plant=4)),
        exploration=replace(ex, vec=replace(ex.vec, envs_per_plant=4)),
    )
    assert preset == old
    assert preset_path(task).is_file()


def test_striking_trains_on_the_free_puck_on_area_feet_at_1_168_s_with_the_arm_response():
    physics = PipelineConfig.for_task("striking").physics
    assert physics == PhysicsConfig(
        object_joint="free", time_step=1.0 / 168.0, arm_response=True, object_feet="area"
    )
    resolved = PipelineConfig.for_task("striking").resolved()
    assert PhysicsConfig.of(resolved.task_policy.vec.env) == physics
    assert PhysicsConfig.of(resolved.exploration.vec.env) == physics


def test_physics_set_in_a_stage_environment_is_an_error(tmp_path):
    # (a stage value equal to EnvConfig's default cannot be told from an unset one: 1/144 s here)
    path = _write(
        tmp_path, "p.yaml", "task_policy:\n  vec:\n    env:\n      time_step: 0.006944444444444444\n"
    )
    with pytest.raises(ConfigError, match="task_policy.vec.env.time_step.*set physics.time_step"):
        load_pipeline_config("edge_pushing", [path])


def test_the_probe_is_one_setting_for_both_stages(tmp_path):
    resolved = replace(PipelineConfig.for_task("striking"), probe="soft").resolved()
    assert resolved.task_policy.vec.env.probe == resolved.exploration.vec.env.probe == "soft"
    assert PipelineConfig.for_task("edge_pushing").resolved().exploration.vec.env.probe == "hit"
    path = _write(tmp_path, "p.yaml", "exploration:\n  vec:\n    env:\n      probe: soft\n")
    with pytest.raises(ConfigError, match="exploration.vec.env.probe.*set probe for the whole run"):
        load_pipeline_config("edge_pushing", [path])
    with pytest.raises(ConfigError, match="PipelineConfig.probe: 'gentle'; one of hit, soft"):
        load_pipeline_config("edge_pushing", [_write(tmp_path, "q.yaml", "probe: gentle\n")])


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_a_file_is_laid_over_the_task_preset(tmp_path):
    cfg = load_pipeline_config("striking", [_write(tmp_path, "seed.yaml", "seed: 3\n")])
    assert cfg.seed == 3
    assert cfg.task_policy.warm_start_steps == 256_000
    assert cfg.exploration.refit_episodes == 1024
    assert cfg.thresholds.min_exploration_time_s == 0.0  # the paper's switch rule, no floor
    assert cfg.task_policy.total_env_steps == 368_640
    assert cfg == replace(PipelineConfig.for_task("striking"), seed=3)


def test_later_file_wins_and_nested_keys_merge(tmp_path):
    first = _write(
        tmp_path, "a.yaml", "seed: 3\nexploration:\n  ppo: {desired_kl: 0.02}\n  vec: {num_envs: 8}\n"
    )
    second = _write(tmp_path, "b.yaml", "seed: 5\nexploration:\n  ppo: {max_learning_rate: 0.001}\n")
    cfg = load_pipeline_config("striking", [first, second])
    preset = PipelineConfig.for_task("striking").exploration
    assert cfg.seed == 5
    assert cfg.exploration.ppo == replace(preset.ppo, desired_kl=0.02, max_learning_rate=0.001)
    assert cfg.exploration.vec == replace(preset.vec, num_envs=8)  # mode, box and horizon kept


def _train(capsys, *argv):
    from drake_pns.cli import main

    code = main(["train", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def test_unknown_key_names_the_key_and_the_file(tmp_path, capsys):
    bad = _write(tmp_path, "bad.yaml", "task_policy:\n  vec:\n    env: {randomise_initial_state: true}\n")
    code, _, err = _train(capsys, "--config", bad, "--print-config")
    assert code == 2 and err.startswith("pns: error: ")
    assert f"{bad}: task_policy.vec.env: unknown key 'randomise_initial_state'" in err


def test_a_value_a_config_rejects_is_exit_2_naming_its_path(tmp_path, capsys):
    bad = _write(tmp_path, "cosine.yaml", "task_policy:\n  ppo: {schedule: cosine}\n")
    code, _, err = _train(capsys, "--config", bad, "--print-config")
    assert code == 2 and err.startswith("pns: error: ")
    assert f"{bad}: task_policy.ppo.schedule: " in err and "cosine" in err


@pytest.mark.parametrize(
    "name, text, expected",
    [
        ("syntax.yaml", "seed: [3\n", "invalid YAML at line 2"),
        ("list.yaml", "- seed\n", "expected a mapping"),
        ("type.yaml", "thresholds: {episodes: many}\n", "thresholds.episodes: expected an integer"),
        ("task.yaml", "task: edge_pushing\n", "task: 'edge_pushing', but the preset loaded is 'striking'"),
    ],
)
def test_bad_files_are_exit_2_naming_the_file(tmp_path, capsys, name, text, expected):
    code, _, err = _train(capsys, "--config", _write(tmp_path, name, text), "--print-config")
    assert code == 2 and err.startswith(f"pns: error: {tmp_path / name}: ") and expected in err


def test_a_missing_file_is_exit_2(tmp_path, capsys):
    code, _, err = _train(capsys, "--config", tmp_path / "absent.yaml", "--print-config")
    assert code == 2 and err == f"pns: error: {tmp_path / 'absent.yaml'}: no such config file\n"


def test_print_config_is_the_resolved_config_with_the_flags_last(tmp_path, capsys):
    layer = _write(tmp_path, "layer.yaml", "seed: 3\ntask_policy: {total_env_steps: 999}\n")
    code, out, _ = _train(
        capsys,
        "--task",
        "edge_pushing",
        "--config",
        layer,
        "--seed",
        4,
        "--exploration-steps",
        1234,
        "--print-config",
    )
    assert code == 0
    preset = PipelineConfig.for_task("edge_pushing")
    expected = replace(
        preset,
        seed=4,
        task_policy=replace(preset.task_policy, total_env_steps=999),
        exploration=replace(preset.exploration, total_env_steps=1234),
    ).resolved()
    printed = _write(tmp_path, "printed.yaml", out)
    assert load_config(PipelineConfig, printed) == expected
    dump_config(expected, tmp_path / "config.yaml")  # as run_pipeline writes it
    assert (tmp_path / "config.yaml").read_text() == out == config_yaml(expected)


# What each shipped run was configured with, built independently of its config.yaml. The
# CartPole run of 2026-12-14 asked for 4 copies per plant (envs_per_plant's default then).
def _striking_run():
    # the area-feet run of 2026-12-21 (session 12) is the preset itself
    return PipelineConfig.for_task("striking").resolved()


def _cartpole_run():
    cfg = cartpole_task_policy_config()
    return replace(cfg, vec=replace(cfg.vec, envs_per_plant=4))


def _edge_pushing_run():
    # the area-feet run of 2026-12-21 (session 13) is the preset itself
    return PipelineConfig.for_task("edge_pushing").resolved()


SHIPPED_RUNS = {
    "striking": (PipelineConfig, _striking_run),
    "cartpole": (TaskPolicyConfig, _cartpole_run),
    "edge_pushing": (PipelineConfig, _edge_pushing_run),
}
SHIPPED = [
    pytest.param(p, id=p.parent.name) for p in sorted((ROOT / "models" / "checkpoints").glob("*/config.yaml"))
]


@pytest.mark.parametrize("path", SHIPPED)
def test_shipped_config_reloads_to_its_run(path):
    cls, run = SHIPPED_RUNS[path.parent.name]
    assert load_config(cls, path) == run()


def _field_paths(cls, prefix=""):
    for f in fields(cls):
        t = f.type if is_dataclass(f.type) else None
        yield from _field_paths(t, f"{prefix}{f.name}.") if t else [prefix + f.name]


def _key_paths(data, prefix=""):
    for key, value in data.items():
        yield from _key_paths(value, f"{prefix}{key}.") if isinstance(value, dict) else [prefix + key]


@pytest.mark.parametrize("path", [p.values[0] for p in SHIPPED], ids=lambda p: p.parent.name)
def test_shipped_config_lists_every_field(path):
    # A key it omitted would take today's default, which may not be what the run had.
    cls, _ = SHIPPED_RUNS[path.parent.name]
    missing = set(_field_paths(cls)) - set(_key_paths(yaml.safe_load(path.read_text())))
    assert not missing
