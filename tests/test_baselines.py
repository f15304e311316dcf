"""`pns baselines` (drake_pns.baselines): its config errors, the threshold ablation's uniform
thresholds, the property-blind task policy of the DR baselines, and one tiny end-to-end call
(a tiny pipeline run as the reference, nine methods, results.json and its resume)."""

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from test_pipeline import gate_dynamic_friction, tiny_config

from drake_pns.baselines import (
    METHODS,
    NOT_BUILT,
    BaselinesConfig,
    check_results,
    combine,
    run_baselines,
    uniform_sensitivity,
)
from drake_pns.bundle import load_task_policy, make_task_policy
from drake_pns.config import ConfigError
from drake_pns.learning.checkpoints import load_checkpoint
from drake_pns.properties import property_set
from drake_pns.sensitivity import (
    PropertySensitivity,
    SensitivityData,
    SensitivityResult,
    UnimodalFit,
    load_sensitivity,
    save_sensitivity,
)
from drake_pns.training.task_policy import TaskPolicyConfig


def test_config_names_what_is_wrong():
    with pytest.raises(ConfigError, match="run_dir"):
        BaselinesConfig()
    assert NOT_BUILT == ()
    order = METHODS.index  # the results table's: each DR variant after the last, rma after up_osi
    assert order("dr_stack") + 1 == order("dr_lstm") == order("dr_stack_est") - 1
    assert order("rma") == order("up_osi") + 1
    # the task-policy stage trains the DR variants and rma's phase 1, not rma's deployed policy
    with pytest.raises(ConfigError, match="reads no property"):
        TaskPolicyConfig(recurrent=True)
    with pytest.raises(ConfigError, match="'adapted'"):
        TaskPolicyConfig(property_input="adapted")
    with pytest.raises(ConfigError, match="unknown method"):
        BaselinesConfig(run_dir="x", methods=("drr",))
    with pytest.raises(ConfigError, match="distinct"):
        BaselinesConfig(run_dir="x", seeds=(1, 1))
    with pytest.raises(ConfigError, match="episodes"):
        BaselinesConfig(run_dir="x", episodes=0)
    assert BaselinesConfig(run_dir="r").methods == METHODS


def _sensitivity(thresholds, saturated):
    fit = UnimodalFit("gaussian", (1.0, 0.0, 0.5), 0.0)
    props = tuple(
        PropertySensitivity(SensitivityData(n, [0.0, 1.0], [5, 2], [5, 5]), fit, t, s)
        for n, t, s in zip(property_set("striking").names, thresholds, saturated)
    )
    return SensitivityResult(props, meta={"task": "striking"})


def test_uniform_thresholds_are_the_smallest_or_largest_task_informed_one():
    sens = _sensitivity([2.0, 0.26, 2.0, 2.0, 2.0, 0.56], [True, False, True, True, True, False])
    low, high = uniform_sensitivity(sens, "min"), uniform_sensitivity(sens, "max")
    assert np.allclose(low.thresholds, 0.26) and np.allclose(high.thresholds, 0.56)
    assert not any(ps.saturated for ps in low.properties + high.properties)
    assert high.meta["ablation"] == "task_agnostic_max" and high.meta["task"] == "striking"
    with pytest.raises(ConfigError, match="no property relevant"):
        uniform_sensitivity(_sensitivity([2.0] * 6, [True] * 6), "min")


def test_dr_policy_reads_no_property_and_only_the_newest_states(tmp_path):
    torch.manual_seed(0)
    obs, goal = torch.randn(4, 5, 5), torch.randn(4, 2)
    props, other = torch.rand(4, 6) * 2 - 1, torch.rand(4, 6) * 2 - 1
    older = obs.clone()
    older[:, 1:] = torch.randn(4, 4, 5)  # every state but the newest changed
    dr = make_task_policy("striking", stack=1, property_input="none")
    assert torch.equal(dr(obs, props, goal)[0], dr(older, other, goal)[0])
    stacked = make_task_policy("striking", stack=5, property_input="none")
    assert torch.equal(stacked(obs, props, goal)[0], stacked(obs, other, goal)[0])
    assert not torch.allclose(stacked(obs, props, goal)[2], stacked(older, props, goal)[2])
    ours = make_task_policy("striking")
    assert not torch.allclose(ours(obs, props, goal)[2], ours(obs, other, goal)[2])
    assert dr.actor[0].in_features == 5 + 2 and ours.actor[0].in_features == 25 + 6 + 2
    with pytest.raises(ValueError, match="property_input"):
        make_task_policy("striking", property_input="true")
    # the variant survives a checkpoint (its hparams)
    from drake_pns.learning.checkpoints import save_checkpoint

    save_checkpoint(
        tmp_path / "p.pt",
        kind="task_policy",
        task="striking",
        property_names=list(property_set("striking").names),
        config={"policy": dr.hparams},
        state_dict={"policy": dr.state_dict()},
    )
    back = load_task_policy(tmp_path / "p.pt", "striking")
    assert not back.privileged and back.hparams["stack"] == 1
    assert torch.equal(back(obs, props, goal)[0], dr(obs, props, goal)[0])


def test_combine_over_seeds():
    s = [
        {
            "success_rate": 0.5,
            "episodes": 10,
            "exploration_success_rate": 0.4,
            "exploration_time_s_mean": 0.6,
        },
        {
            "success_rate": 0.7,
            "episodes": 10,
            "exploration_success_rate": 0.6,
            "exploration_time_s_mean": 0.8,
        },
    ]
    e = combine(s, [100, 200], 12.0, (0, 1), explores=True)
    assert e["success_rate"] == pytest.approx(0.6) and e["success_rate_sd"] == pytest.approx(
        np.std([0.5, 0.7], ddof=1)
    )
    lo, hi = e["success_rate_ci95"]
    assert lo < 0.6 < hi and e["env_steps"] == 150 and e["seeds"] == [0, 1] and e["episodes"] == 10
    assert e["exploration_success_rate"] == pytest.approx(0.5)
    assert combine(s[:1], [1], 1.0, (0,), explores=False)["exploration_success_rate"] is None


def test_a_resumed_training_counts_the_wall_clock_of_every_sitting(monkeypatch):
    """over_seeds: a training that reports its own wall-clock (resumable ones count every sitting
    of a resumed run) is counted by it, not by this sitting's time; others are timed here."""
    import drake_pns.baselines as bl

    def evaluate(bundle, config, **kw):
        return {"success_rate": 0.5, "episodes": 4, "wall_s": 2.0}

    monkeypatch.setattr(bl, "evaluate_bundle", evaluate)
    resumed = bl.over_seeds(None, (0, 1), lambda s: ("bundle", 10, 500.0), explores=False)
    assert resumed["wall_s"] == pytest.approx(2 * (500.0 + 2.0)) and resumed["env_steps"] == 10
    timed = bl.over_seeds(None, (0,), lambda s: ("bundle", 10), explores=False)
    assert 2.0 <= timed["wall_s"] < 3.0


def _check_dr_stack_est(run, entry):
    """dr_stack_est: dr's budget, a policy that reads its own estimate and not the properties,
    the estimator's regression after each PPO update lowering its error over the run."""
    assert entry["env_steps"] == 256 and entry["exploration_success_rate"] is None
    policy = load_task_policy(run / "best.pt", "striking")
    assert not policy.privileged and policy.property_input == "estimated" and policy.hparams["stack"] == 5
    obs, goal, props = torch.randn(3, 5, 5), torch.randn(3, 2), torch.rand(3, 6) * 2 - 1
    assert torch.equal(policy(obs, props, goal)[0], policy(obs, -props, goal)[0])
    updates = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    # 64 samples and 2 gradient steps per update: one update may not improve, the run does
    assert len(updates) == 4
    assert sum(u["estimator_mse"] for u in updates) < sum(u["estimator_mse_before"] for u in updates)


def _check_rma(run, entry):
    """rma: phase 1 on the budget less RMA_ADAPTATION_FRACTION (180 of 200 -> 3 PPO updates of
    8 x 8 steps), phase 2 whole rollouts (96 x 8) until the rest is spent; the deployed policy
    is phase 1's actor on the adaptation module's latent, and the module's fit lowered its error."""
    phase1 = load_task_policy(run / "phase1" / "best.pt", "striking")
    deployed = load_task_policy(run / "best.pt", "striking")
    assert phase1.privileged and phase1.property_input == "encoded"
    assert not deployed.privileged and deployed.property_input == "adapted"
    assert all(torch.equal(a, b) for a, b in zip(phase1.actor.parameters(), deployed.actor.parameters()))
    record = load_checkpoint(run / "best.pt", "task_policy", "striking", property_set("striking").names)
    rma = record["config"]["rma"]
    assert rma["phase1_env_steps"] == 3 * 64 and rma["phase2_env_steps"] == 96 * 8
    assert entry["env_steps"] == 3 * 64 + 96 * 8
    assert len(rma["adaptation_mse"]) == 1 and rma["adaptation_mse"][0][1] < rma["adaptation_mse"][0][0]


def test_tiny_baselines_end_to_end_and_resume(tmp_path, half_succeed, monkeypatch):
    """A tiny pipeline run stands for ours; nine methods run on it (2 episodes each),
    results.json holds every entry, and a second call keeps them."""
    from drake_pns.training.pipeline import run_pipeline

    ref = tmp_path / "ref"
    run_pipeline(tiny_config(), ref, workers=1, log=lambda m: None)
    gate_dynamic_friction(ref / "deploy")
    # the tiny sensitivity stage saturates everything: give two properties task-informed thresholds
    path = ref / "sensitivity" / "sensitivity.json"
    names = property_set("striking").names
    sens = load_sensitivity(path, names=names)
    marked = tuple(
        replace(ps, threshold=t, saturated=False) if t else ps
        for ps, t in zip(sens.properties, [None, 0.3, None, None, None, 0.6])
    )
    save_sensitivity(path, replace(sens, properties=marked))

    methods = (
        "no_exploration",
        "dr",
        "dr_lstm",
        "dr_stack_est",
        "student",
        "up_osi",
        "rma",
        "task_agnostic_min",
        "ours_transformer",
    )
    config = BaselinesConfig(
        run_dir=str(ref),
        methods=methods,
        episodes=2,
        seed=5,
        budget_env_steps=200,
        workers=1,
    )
    out = tmp_path / "results.json"
    results = check_results(run_baselines(config, out, log=lambda m: None))
    on_disk = check_results(json.loads(out.read_text()))
    assert list(on_disk["methods"]) == list(methods)
    assert results["budget_env_steps"] == 200 and results["episodes"] == 2 and results["seed"] == 5
    m = on_disk["methods"]
    # whole PPO updates (8 steps x 8 environments) until the budget is reached
    assert m["dr"]["env_steps"] == 256 and m["dr"]["exploration_success_rate"] is None
    assert not load_task_policy(ref / "baselines" / "dr" / "seed0" / "best.pt", "striking").privileged
    assert not load_task_policy(ref / "baselines" / "student" / "seed0" / "best.pt", "striking").privileged
    # our 128 task-policy steps, then whole teacher rollouts (96 steps x 8 environments) past the budget
    assert m["up_osi"]["env_steps"] == 128 + 96 * 8 and m["student"]["env_steps"] == 128 + 4 * 96 * 8
    assert m["dr_lstm"]["env_steps"] == 256
    assert load_task_policy(ref / "baselines" / "dr_lstm" / "seed0" / "best.pt", "striking").recurrent
    _check_dr_stack_est(ref / "baselines" / "dr_stack_est" / "seed0", m["dr_stack_est"])
    _check_rma(ref / "baselines" / "rma" / "seed0", m["rma"])
    # the ablation's own sensitivity file: every property at the smallest informed threshold
    ablated = load_sensitivity(
        ref / "baselines" / "task_agnostic_min" / "seed0" / "sensitivity" / "sensitivity.json"
    )
    assert np.allclose(ablated.thresholds, 0.3)
    shared = sum(
        json.loads((ref / "training_report.json").read_text())["stages"][k]["env_steps"]
        for k in ("task_policy", "sensitivity")
    )
    assert m["task_agnostic_min"]["env_steps"] > shared
    assert m["task_agnostic_min"]["exploration_time_s_mean"] is not None
    from drake_pns.bundle import load_bundle
    from drake_pns.learning.estimator import TransformerEstimator

    tf = load_bundle(ref / "baselines" / "ours_transformer" / "seed0" / "deploy", "striking")
    assert all(isinstance(member, TransformerEstimator) for member in tf.estimator.members)
    for entry in m.values():
        assert entry["episodes"] == 2 and 0.0 <= entry["success_rate"] <= 1.0

    # a second call for the same episodes keeps every entry and trains nothing
    import drake_pns.baselines as bl

    monkeypatch.setattr(bl, "RUNNERS", {k: None for k in bl.RUNNERS})
    again = run_baselines(config, out, log=lambda m: None)
    assert again["methods"] == on_disk["methods"]

    # the reference given as the bundle shipped from that run (models/checkpoints/<task>/, a copy
    # of its deploy/): laid out as a run folder, recognised as the same checkpoints, entries kept
    from drake_pns.baselines import is_bundle, reference_id

    shipped = tmp_path / "shipped"
    shutil.copytree(ref / "deploy", shipped)
    assert is_bundle(shipped) and not is_bundle(ref)
    from_bundle = replace(config, run_dir=str(shipped), out_dir=str(tmp_path / "bl"))
    kept = run_baselines(from_bundle, out, log=lambda m: None)
    assert kept["methods"] == on_disk["methods"] and kept["reference_id"] == reference_id(ref)
    laid = tmp_path / "bl" / "reference"
    assert reference_id(laid) == reference_id(ref)
    assert (laid / "task_policy" / "best.pt").read_bytes() == (shipped / "task_policy.pt").read_bytes()
    assert (laid / "sensitivity" / "sensitivity.json").exists() and (laid / "config.yaml").exists()
    # other checkpoints under the same name: the old entries are not theirs
    thresholds = shipped / "uncertainty_thresholds.json"
    thresholds.write_bytes(thresholds.read_bytes() + b"\n")
    with pytest.raises(TypeError):  # RUNNERS are None here: a method had to run again
        run_baselines(from_bundle, out, log=lambda m: None)


def test_results_name_the_reference_relative_to_the_working_directory(tmp_path, monkeypatch):
    from drake_pns.baselines import _repo_relative

    (tmp_path / "models" / "checkpoints" / "striking").mkdir(parents=True)
    monkeypatch.chdir(tmp_path)
    inside = tmp_path / "models" / "checkpoints" / "striking"
    assert _repo_relative(inside) == str(Path("models") / "checkpoints" / "striking")
    assert _repo_relative("/elsewhere/run") == "/elsewhere/run"


def test_dr_baselines_distil_a_checkpoint_our_task_policy_starts_from():
    """A task policy that starts from a checkpoint (Edge Pushing's did until 2026-12-22: the
    planar run's), which a DR network cannot load: the DR baselines clone that checkpoint first
    (warm_start_teacher), the demonstrations counted in their budget; an expert warm start
    (Striking's, and Edge Pushing's since) is kept."""
    from drake_pns.baselines import TEACHER_DEMONSTRATION_STEPS, dr_config
    from drake_pns.config import load_config
    from drake_pns.training.pipeline import PipelineConfig

    root = Path(__file__).resolve().parents[1] / "models"
    edge = load_config(PipelineConfig, root / "checkpoints" / "edge_pushing" / "config.yaml")
    assert edge.task_policy.warm_start_steps > 0 and not edge.task_policy.init_checkpoint
    planar = str(root / "warm_starts" / "edge_pushing_planar_task_policy.pt")
    edge = replace(edge, task_policy=replace(edge.task_policy, warm_start_steps=0, init_checkpoint=planar))
    cfg = dr_config(edge, "dr", 3, 1_000_000, 0)
    assert cfg.init_checkpoint == "" and cfg.warm_start_teacher == edge.task_policy.init_checkpoint
    assert cfg.warm_start_steps == TEACHER_DEMONSTRATION_STEPS
    assert cfg.total_env_steps == 1_000_000 - TEACHER_DEMONSTRATION_STEPS
    assert (cfg.stack, cfg.property_input, cfg.vec.seed) == (1, "none", 3)
    striking = load_config(PipelineConfig, root / "checkpoints" / "striking" / "config.yaml")
    s = dr_config(striking, "dr_stack", 0, 1_000_000, 290_085)
    assert s.warm_start_teacher == "" and s.warm_start_steps == striking.task_policy.warm_start_steps
    assert s.total_env_steps == 1_000_000 - 290_085
    with pytest.raises(ConfigError, match="leaves nothing"):
        dr_config(edge, "dr", 0, TEACHER_DEMONSTRATION_STEPS, 0)
