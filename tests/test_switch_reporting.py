"""What decided each switch, reported honestly: the `pns evaluate` summary keys, the demo's
message, and the bundles whose switch rule cannot work (a clear BundleError at load)."""

import json
import shutil

import numpy as np
import pytest

from drake_pns import switching
from drake_pns.evaluation import EpisodeRecord, summarize
from drake_pns.properties import property_set

PSET = property_set("striking")
MID = 0.5 * (PSET.low + PSET.high)


def record(t, reason, true=MID, error_normalised=0.0, dynamic_friction=None):
    """A hand-made EpisodeRecord: exploration t [s], switch reason, the estimate off the truth by
    `error_normalised` in every property (normalised units)."""
    true = np.array(true, dtype=float)
    if dynamic_friction is not None:
        true[1] = dynamic_friction
    est = PSET.denormalize(PSET.normalize(true) + error_normalised)
    return EpisodeRecord(
        success=True,
        failure=False,
        diverged=False,
        switched=reason == switching.BY_UNCERTAINTY,
        switch_time_s=t,
        true_properties=true.tolist(),
        estimated_properties=est.tolist(),
        uncertainties=[0.0] * PSET.dim,
        estimate_normalised=PSET.normalize(est).tolist(),
        uncertainty_normalised=[0.0] * PSET.dim,
        final_object_xy=[0.0, 0.0],
        steps=10,
        switch_reason=reason,
    )


RECORDS = [
    record(0.5, "uncertainty", error_normalised=0.1, dynamic_friction=0.06),  # bin 0 of 0.05-0.3
    record(1.0, "min_time", error_normalised=0.1, dynamic_friction=0.07),  # bin 0
    record(1.0, "min_time", error_normalised=0.3, dynamic_friction=0.29),  # bin 4
    record(2.5, "time_cap", error_normalised=0.1, dynamic_friction=0.3),  # the top edge: bin 4
    record(2.0, None, error_normalised=0.1, dynamic_friction=0.29),  # ended while exploring
]
ERROR_TH = np.array([np.inf, 0.2, np.inf, np.inf, np.inf, np.inf])  # only dynamic friction


def test_switch_decided_by_and_switched_rate_count_what_decided():
    s = summarize(RECORDS, "striking", error_thresholds=ERROR_TH, min_time_s=1.0)
    assert s["switch_decided_by"] == {"uncertainty": 1, "time_cap": 1, "min_time": 2}
    assert s["switched_rate"] == pytest.approx(1 / 5)  # the floor's switches are not the uncertainty's
    # no floor: no min_time key
    no_floor = [r for r in RECORDS if r.switch_reason != "min_time"]
    assert summarize(no_floor, "striking")["switch_decided_by"] == {"uncertainty": 1, "time_cap": 1}


def test_switch_decided_by_on_hand_made_uncertainty_traces():
    t = np.arange(60) / 24.0
    th = np.array([0.5, np.inf])
    reasons = []
    for first_below in (30, 6, 12, 60):  # after the floor, twice before it, never
        u = np.full((60, 2), [0.9, 5.0])
        u[first_below:, 0] = 0.1
        reasons.append(switching.trace_switch(u, th, t, 2.0, min_time=1.0)[1])
    recs = [record(1.0, r) for r in reasons]
    assert summarize(recs, "striking", min_time_s=1.0)["switch_decided_by"] == {
        "uncertainty": 1,
        "time_cap": 1,
        "min_time": 2,
    }


def test_exploration_success_rate_in_normalised_units_with_saturated_properties_met():
    s = summarize(RECORDS, "striking", error_thresholds=ERROR_TH)
    # errors 0.1, 0.1, 0.3, 0.1, 0.1 normalised against 0.2 for dynamic friction; the 0.3 of
    # the other properties in record 2 is against +inf (saturated: met)
    assert s["exploration_success_rate"] == pytest.approx(4 / 5)
    tight = np.full(PSET.dim, 0.2)
    assert summarize(RECORDS, "striking", error_thresholds=tight)[
        "exploration_success_rate"
    ] == pytest.approx(4 / 5)
    assert summarize(RECORDS, "striking", error_thresholds=np.full(PSET.dim, 0.05))[
        "exploration_success_rate"
    ] == pytest.approx(0.0)
    assert np.isnan(summarize(RECORDS, "striking")["exploration_success_rate"])  # no thresholds


def test_exploration_time_percentiles_and_per_property_bins():
    s = summarize(RECORDS, "striking")
    times = [0.5, 1.0, 1.0, 2.5, 2.0]
    for q in (10, 50, 90):
        assert s[f"exploration_time_s_p{q}"] == pytest.approx(np.percentile(times, q))
    df = s["exploration_time_s_by_property"]["dynamic_friction"]
    assert df["bin_edges"] == pytest.approx([0.05, 0.1, 0.15, 0.2, 0.25, 0.3])
    assert df["count"] == [2, 0, 0, 0, 3]
    assert df["mean_s"][0] == pytest.approx(0.75) and df["mean_s"][4] == pytest.approx(5.5 / 3)
    assert df["mean_s"][1] is None
    assert sum(s["exploration_time_s_by_property"]["mass"]["count"]) == 5
    json.dumps(s)  # JSON-able as `pns evaluate --json` prints it


# -- the demo's and the evaluation's words -----------------------------------------------------
def demo_lines(reason):
    from drake_pns.demo import summary_lines

    names = PSET.names
    summary = {
        "true_properties": dict(zip(names, MID)),
        "estimated_properties": dict(zip(names, MID)),
        "uncertainties": dict(zip(names, np.zeros(PSET.dim))),
        "switch_time_s": 1.0,
        "switched": reason == "uncertainty",
        "switch_reason": reason,
        "time_cap_s": 2.5,
        "min_exploration_time_s": 1.0,
        "object_final_xy_m": [0.0, 0.0],
        "target_xy_m": [0.5, 0.0],
        "success": True,
        "terminated_by": "outcome",
        "sim_time_s": 2.0,
        "realtime_factor": 1.0,
    }
    return "\n".join(summary_lines(summary, PSET))


def test_demo_says_what_decided_its_switch():
    floor = demo_lines("min_time")
    assert "decided by the minimum exploration time 1 s" in floor
    assert "every uncertainty under its threshold" not in floor and "every gated uncertainty" not in floor
    assert "decided by the uncertainty rule" in demo_lines("uncertainty")
    assert "decided by the time cap 2.5 s" in demo_lines("time_cap")


def test_evaluate_prints_the_reason_per_episode(deploy_folders, monkeypatch, capsys):
    import drake_pns.evaluation as ev
    from drake_pns.cli import main

    def fake(bundle, **kw):
        return summarize(RECORDS, "striking", min_time_s=1.0), RECORDS

    monkeypatch.setattr(ev, "evaluate_one_shot", fake)
    args = ["evaluate", "--task", "striking", "--checkpoints", str(deploy_folders["striking"])]
    assert main([*args, "--episodes", "5"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "decided by uncertainty" in lines[0] and "decided by minimum time" in lines[1]
    assert "decided by time cap" in lines[3] and "decided by no switch" in lines[4]
    assert "minimum time 2" in lines[-1]


# -- bundles whose switch rule cannot work -----------------------------------------------------
@pytest.fixture
def folder(deploy_folders, tmp_path):
    return shutil.copytree(deploy_folders["striking"], tmp_path / "striking")


def test_a_loaded_bundle_carries_the_error_thresholds(folder):
    from drake_pns.bundle import load_bundle
    from drake_pns.sensitivity import load_sensitivity

    sens = load_sensitivity(folder / "sensitivity.json")
    expected = [np.inf if ps.saturated else ps.threshold for ps in sens.properties]
    np.testing.assert_array_equal(load_bundle(folder, "striking").error_thresholds, expected)


def test_thresholds_that_gate_no_property_are_a_bundle_error(folder):
    from drake_pns.bundle import BundleError, load_bundle

    path = folder / "uncertainty_thresholds.json"
    th = json.loads(path.read_text())
    th["thresholds"] = [None] * PSET.dim
    path.write_text(json.dumps(th))
    with pytest.raises(BundleError, match="uncertainty_thresholds.json.*gates no property"):
        load_bundle(folder, "striking")
    th["thresholds"][1] = 0.3  # one gated property is enough
    path.write_text(json.dumps(th))
    assert load_bundle(folder, "striking").uncertainty_thresholds[1] == 0.3


@pytest.mark.parametrize("cap", [0.0, 0.04, -1.0])
def test_a_time_cap_shorter_than_one_control_step_is_a_bundle_error(folder, cap):
    from drake_pns.bundle import BundleError, load_bundle

    path = folder / "bundle.json"
    manifest = json.loads(path.read_text())
    manifest["time_cap_s"] = cap
    path.write_text(json.dumps(manifest))
    with pytest.raises(BundleError, match=r"bundle.json: time_cap_s .* shorter than one control step"):
        load_bundle(folder, "striking")
    manifest["time_cap_s"] = 1 / 24
    path.write_text(json.dumps(manifest))
    assert load_bundle(folder, "striking").time_cap_s == pytest.approx(1 / 24)


def test_per_property_bias_is_the_signed_mean_error_at_the_switch():
    recs = [record(1.0, switching.BY_UNCERTAINTY, error_normalised=e) for e in (0.1, 0.1, -0.05)]
    s = summarize(recs, "striking")
    half = 0.5 * (PSET.high - PSET.low)  # physical units per normalised unit
    for j, name in enumerate(PSET.names):
        assert s["per_property_bias"][name] == pytest.approx((0.1 + 0.1 - 0.05) / 3 * half[j])
        assert s["per_property_rmse"][name] > abs(s["per_property_bias"][name])


def test_privileged_evaluation_runs_the_task_policy_on_the_truth(deploy_folders, capsys):
    from drake_pns.bundle import load_bundle
    from drake_pns.cli import main
    from drake_pns.evaluation import evaluate_one_shot, run_episodes

    bundle = load_bundle(deploy_folders["striking"], "striking")
    summary, recs = evaluate_one_shot(
        bundle, episodes=2, seed=3, workers=1, task_horizon_steps=3, privileged=True
    )
    normal = run_episodes(bundle, episodes=2, seed=3, workers=1, task_horizon_steps=3)
    assert summary["privileged"] is True and sum(summary["switch_decided_by"].values()) == 0
    for r, n in zip(recs, normal):
        assert r.true_properties == n.true_properties  # the same objects
        assert r.estimated_properties == pytest.approx(r.true_properties)
        assert r.switch_time_s == 0.0 and r.switch_reason is None and r.steps == 3
        assert n.steps > 3  # the normal episode explored first (cap 0.5 s)
    assert all(abs(v) < 1e-9 for v in summary["per_property_bias"].values())
    args = ["evaluate", "--checkpoints", str(deploy_folders["striking"]), "--episodes", "1"]
    assert main([*args, "--privileged", "--sim", "iiwa"]) == 2
    assert "--privileged runs in the training or hifi world" in capsys.readouterr().err
