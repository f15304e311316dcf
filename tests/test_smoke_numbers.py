"""analysis/smoke_numbers.py: the refactoring check's config and its comparison."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "analysis"))

import smoke_numbers  # noqa: E402


def test_tiny_config_keeps_the_presets_warm_starts_with_tiny_budgets(tmp_path):
    from drake_pns.config import dump_config, load_config
    from drake_pns.training.pipeline import PipelineConfig

    cfg = smoke_numbers.tiny_config("striking")
    assert cfg.task_policy.total_env_steps == 128 and cfg.exploration.total_env_steps == 128
    assert cfg.task_policy.warm_start_steps == 96 and cfg.exploration.refit_episodes == 8
    assert cfg.thresholds.min_exploration_time_s == 0.0  # the paper's rule, as in the preset
    assert cfg.physics.object_joint == "free"  # the preset's physics survives
    dump_config(cfg, tmp_path / "c.yaml")
    assert load_config(PipelineConfig, tmp_path / "c.yaml") == cfg
    assert smoke_numbers.tiny_config("edge_pushing").task_policy.warm_start_steps == 96  # as Striking


def test_differences_ignore_timings_and_run_folders_but_not_numbers():
    a = {"wall_s": 1.0, "time_cap_s": 0.5, "x": [1, 2], "out": "/tmp/a/deploy/bundle.json"}
    b = {"wall_s": 9.0, "time_cap_s": 0.5, "x": [1, 2], "out": "/tmp/b/deploy/bundle.json"}
    norm = smoke_numbers._normalise
    assert smoke_numbers.differences(norm(a), norm(b)) == []
    c = {**b, "x": [1, 3], "time_cap_s": 0.6, "extra": 0}
    assert smoke_numbers.differences(norm(a), norm(c)) == [
        "/extra: only in the second",
        "/time_cap_s: 0.5 != 0.6",
        "/x[1]: 2 != 3",
    ]
