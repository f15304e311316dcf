"""The analysis scripts draw their figures from small synthetic artefacts in the pipeline's
formats (no training): each main(argv) returns 0 and writes a non-empty PNG."""

import importlib
import json
from pathlib import Path

import numpy as np
import pytest

from drake_pns.properties import STRIKING
from drake_pns.sensitivity import SensitivityData, save_sensitivity, sensitivity_thresholds
from drake_pns.uncertainty import UncertaintyThresholds, save_thresholds

ANALYSIS = Path(__file__).resolve().parent.parent / "analysis"
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def script(monkeypatch):
    monkeypatch.syspath_prepend(str(ANALYSIS))
    return importlib.import_module


def is_png(path):
    return path.is_file() and path.stat().st_size > 1000 and path.read_bytes()[:8] == PNG


def write_jsonl(path, entries):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(e) + "\n" for e in entries))


def record(rng, success, trace_steps=0):
    """An EpisodeRecord dict (the fields the scripts read, plus the rest at plausible values)."""
    truth = STRIKING.nominal()
    est_n = STRIKING.normalize(truth) + rng.normal(0, 0.1, STRIKING.dim)
    std_n = rng.uniform(0.05, 0.3, STRIKING.dim)
    trace = None
    if trace_steps:
        t = np.arange(trace_steps) / 24.0
        shrink = np.exp(-t)[:, None]
        trace = {
            "t": t.tolist(),
            "estimate": (
                STRIKING.normalize(truth) + 0.5 * shrink * rng.normal(size=(trace_steps, STRIKING.dim))
            ).tolist(),
            "std": np.repeat(0.4 * shrink + 0.05, STRIKING.dim, axis=1).tolist(),
        }
    return {
        "success": success,
        "failure": not success,
        "diverged": False,
        "switched": True,
        "switch_time_s": trace_steps / 24.0,
        "true_properties": truth.tolist(),
        "estimated_properties": STRIKING.denormalize(est_n).tolist(),
        "uncertainties": std_n.tolist(),
        "estimate_normalised": est_n.tolist(),
        "uncertainty_normalised": std_n.tolist(),
        "final_object_xy": [0.5, 0.0],
        "steps": 100,
        "trace": trace,
    }


def test_training_curves_from_task_and_exploration_logs(tmp_path, script):
    run = tmp_path / "run"
    write_jsonl(
        run / "task_policy" / "log.jsonl",
        [
            {
                "update": u,
                "env_steps": 4096 * u,
                "wall_s": 2.0 * u,
                "success_rate_window": 0.1 * u,
                "mean_reward": 0.0,
                "action_std": 1.0,
                "learning_rate": 3e-4,
            }
            for u in range(1, 6)
        ],
    )
    write_jsonl(
        run / "task_policy" / "eval.jsonl",
        [
            {"update": u, "env_steps": 4096 * u, "episodes": 100, "success_rate": 0.12 * u, "seed": 1}
            for u in (2, 4)
        ],
    )
    write_jsonl(
        run / "exploration" / "log.jsonl",
        [
            {
                "update": u,
                "env_steps": 8192 * u,
                "wall_s": 3.0 * u,
                "failure_rate": 0.1,
                "accurate_at_end_rate": 0.2 * u,
                "mean_reward": 0.0,
                "estimator_nll": -u,
                "rmse_normalised": {n: 0.5 / u for n in STRIKING.names},
            }
            for u in range(1, 4)
        ],
    )
    mod = script("plot_training_curves")
    assert mod.load_run(run)["warm_start"] is None
    (run / "training_report.json").write_text(
        json.dumps({"stages": {"task_policy": {"warm_start": {"held_out_success_rate": 0.91}}}})
    )
    assert mod.load_run(run)["warm_start"] == 0.91  # drawn as a star at 0 PPO steps
    out = tmp_path / "curves.png"
    assert mod.main([str(run), "--out", str(out), "--smooth", "2"]) == 0
    assert is_png(out)
    # a stage folder alone (here: only a task-policy log) also draws
    out2 = tmp_path / "task_only.png"
    assert mod.main([str(run / "task_policy"), str(run), "--out", str(out2)]) == 0 and is_png(out2)
    assert mod.main([str(tmp_path / "empty"), "--out", str(tmp_path / "none.png")]) == 2


def test_training_curves_draw_thresholds_and_read_a_bundles_logs(tmp_path, script):
    """The RMSE panel's dashed lines are the run's task-informed thresholds (unsaturated
    properties only); a shipped bundle's logs/ and sensitivity.json stand for the run folder's."""
    import shutil

    from drake_pns.sensitivity import load_sensitivity

    mod = script("plot_training_curves")
    sens_dir = _sensitivity_folder(tmp_path / "sensitivity", ("mass", "com_y", "restitution"), 1)
    expected = {ps.name: ps.threshold for ps in load_sensitivity(sens_dir / "sensitivity.json").properties}
    expected = {k: v for k, v in expected.items() if v < 1.0}
    assert expected  # some property has a threshold, so the comparison below says something
    log = [
        {
            "update": u,
            "env_steps": 8192 * u,
            "failure_rate": 0.1,
            "accurate_at_end_rate": 0.2,
            "estimator_nll": -u,
        }
        for u in range(1, 4)
    ]
    run = tmp_path / "run"
    write_jsonl(run / "exploration" / "log.jsonl", log)
    shutil.copytree(sens_dir, run / "sensitivity")
    assert mod.load_run(run)["thresholds"] == pytest.approx(expected)
    bundle = tmp_path / "bundle"
    write_jsonl(bundle / "logs" / "exploration" / "log.jsonl", log)
    shutil.copyfile(sens_dir / "sensitivity.json", bundle / "sensitivity.json")
    (bundle / "bundle.json").write_text("{}")
    loaded = mod.load_run(bundle)
    assert loaded["exploration"] == log and loaded["thresholds"] == pytest.approx(expected)
    out = tmp_path / "bundle.png"
    assert mod.main([str(bundle), "--out", str(out)]) == 0 and is_png(out)


def test_smoothing_is_a_trailing_mean(script):
    mod = script("plot_training_curves")
    np.testing.assert_allclose(mod.smooth([1.0, 3.0, 5.0, 7.0], 2), [1.0, 2.0, 4.0, 6.0])


def test_uncertainty_at_switch_with_the_threshold_line(tmp_path, script):
    rng = np.random.default_rng(0)
    folder = tmp_path / "uncertainty_thresholds"
    folder.mkdir()
    records = [record(rng, success=bool(i % 3)) for i in range(30)]
    data = folder / "uncertainty_data.json"
    data.write_text(
        json.dumps({"property_names": list(STRIKING.names), "switch_steps": [10] * 30, "records": records})
    )
    save_thresholds(
        folder / "uncertainty_thresholds.json",
        UncertaintyThresholds(STRIKING.names, np.full(STRIKING.dim, 0.2), 90.0, "abc", 20, 30),
    )
    mod = script("plot_uncertainty_at_switch")
    out = tmp_path / "switch.png"
    assert mod.main([str(data), "--out", str(out)]) == 0 and is_png(out)
    # a pns evaluate --records file, without thresholds
    rec = tmp_path / "records.json"
    rec.write_text(json.dumps({"summary": {"task": "striking"}, "episodes": records}))
    out2 = tmp_path / "switch2.png"
    assert mod.main([str(rec), "--out", str(out2)]) == 0 and is_png(out2)


def test_estimation_over_time_from_traced_records(tmp_path, script):
    rng = np.random.default_rng(1)
    rec = tmp_path / "records.json"
    episodes = [record(rng, True, trace_steps=n) for n in (24, 36, 48)] + [record(rng, False)]
    rec.write_text(json.dumps({"summary": {"task": "striking"}, "episodes": episodes}))
    mod = script("plot_estimation_over_time")
    out = tmp_path / "over_time.png"
    assert mod.main([str(rec), "--out", str(out)]) == 0 and is_png(out)
    t, err, std = mod.traces_by_time("striking", episodes)
    assert err.shape == (48, 3, STRIKING.dim) and np.isnan(err[30, 0]).all() and np.isfinite(err[30, 2]).all()
    untraced = tmp_path / "untraced.json"
    untraced.write_text(json.dumps({"summary": {"task": "striking"}, "episodes": [record(rng, True)]}))
    assert mod.main([str(untraced), "--out", str(tmp_path / "none.png")]) == 2


def test_estimation_over_time_generates_traces_from_checkpoints(tmp_path, script, deploy_folders):
    mod = script("plot_estimation_over_time")
    out, saved = tmp_path / "gen.png", tmp_path / "gen.json"
    argv = [
        "--checkpoints",
        str(deploy_folders["striking"]),
        "--task",
        "striking",
        "--episodes",
        "1",
        "--workers",
        "1",
        "--save-records",
        str(saved),
        "--out",
        str(out),
    ]
    assert mod.main(argv) == 0 and is_png(out)
    ep = json.loads(saved.read_text())["episodes"][0]
    assert len(ep["trace"]["t"]) == 13  # 0.5 s cap at 24 Hz: steps 0..12 explore


def _sensitivity_folder(folder, names, seed):
    rng = np.random.default_rng(seed)
    levels = np.linspace(0.0, 1.0, 6)
    data = [
        SensitivityData(
            n, levels, rng.binomial(40, np.exp(-((levels / (0.3 + 0.3 * j)) ** 2))), np.full(6, 40)
        )
        for j, n in enumerate(names)
    ]
    folder.mkdir(parents=True)
    save_sensitivity(folder / "sensitivity.json", sensitivity_thresholds(data, meta={"task": folder.name}))
    return folder


def test_sensitivity_from_a_folder_and_several_tasks(tmp_path, script):
    a = _sensitivity_folder(tmp_path / "cartpole", ("cart_mass", "pole_mass"), 0)
    b = _sensitivity_folder(tmp_path / "striking", ("mass", "com_y", "restitution"), 1)
    mod = script("plot_sensitivity")
    one, both = tmp_path / "one.png", tmp_path / "both.png"
    assert mod.main([str(a), "--out", str(one)]) == 0 and is_png(one)
    assert mod.main([str(a), str(b / "sensitivity.json"), "--out", str(both)]) == 0 and is_png(both)
    assert mod.main([str(tmp_path / "nowhere"), "--out", str(tmp_path / "x.png")]) == 2


def test_sensitivity_families_figure_fits_every_family_with_its_own_threshold(tmp_path, script):
    """--families: each of Gaussian / Beta / Gamma fitted to each property's data; a property
    the file found saturated gets no threshold from any family, a declining one gets one from
    every family that fits, near the file's own."""
    from drake_pns import sensitivity as sens

    folder = _sensitivity_folder(tmp_path / "striking", ("mass", "com_y", "restitution"), 1)
    mod = script("plot_sensitivity")
    result = sens.load_sensitivity(folder / "sensitivity.json")
    fits = mod.family_fits(result)
    assert list(fits) == list(sens.FAMILIES)
    for family, rows in fits.items():
        for ps, fit, th in rows:
            if ps.saturated:
                assert th is None
            elif fit is not None and th is not None:
                assert th == pytest.approx(ps.threshold, abs=0.25), (family, ps.name)
        chosen = [fit for ps, fit, _ in rows if ps.fit.family == family]
        assert all(f is not None for f in chosen)
    assert any(not ps.saturated for ps in result.properties)  # the check above is not vacuous
    out = tmp_path / "families.png"
    assert mod.main([str(folder), "--families", "--out", str(out)]) == 0 and is_png(out)


def test_task_policy_failure_classes(script, capsys):
    mod = script("task_policy_failures")
    from drake_pns.layout import STRIKING as L

    assert mod.classify(True, False, 20, (0.35, 0.0)) == "success"
    assert mod.classify(False, True, 20, (0.9, 0.0)) == "failure"
    assert mod.classify(False, False, L.horizon_steps, (0.1, 0.0)) == "stuck within reach"
    assert mod.classify(False, False, 30, (0.40, 0.15)) == "off in y"
    assert mod.classify(False, False, 30, (0.22, 0.0)) == "short"
    assert mod.classify(False, False, 30, (0.50, 0.0)) == "long"
    # two real episodes with the shipped policy: every episode gets exactly one class
    shipped = ANALYSIS.parent / "models" / "checkpoints" / "striking" / "task_policy.pt"
    assert mod.main([str(shipped), "--episodes", "2", "--seed", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (
        out["episodes"] == 2 and sum(out["counts"].values()) == 2 and set(out["counts"]) == set(mod.CLASSES)
    )


def test_baselines_of_the_shipped_striking_bundle(deploy_folders, script, capsys):
    mod = script("baselines")
    shipped = ANALYSIS.parent / "models" / "checkpoints" / "striking"
    assert mod.main(["--checkpoints", str(shipped), "--episodes", "8", "--seed", "1", "--workers", "1"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    none, fixed, privileged = out["no_exploration"], out["fixed_time"], out["privileged"]
    assert none["switch_step"] == 0 and fixed["switch_step"] == 24  # 1.0 s: the bundle has no floor
    # measured on these 8 episodes (free-puck checkpoints of 2026-12-15): success 5/8 without
    # exploration, 6/8 after 1 s of it, 5/8 for the privileged policy (README, over 500: 0.72
    # with the uncertainty switch, 0.69 privileged); exploring cuts the dynamic friction's RMSE
    # from 0.081 to 0.031
    assert (
        fixed["per_property_rmse"]["dynamic_friction"] < 0.5 * none["per_property_rmse"]["dynamic_friction"]
    )
    assert fixed["success_rate"] >= 5 / 8 and none["success_rate"] <= fixed["success_rate"]
    assert privileged["episodes"] == 8 and privileged["success_rate"] >= 4 / 8
    assert (
        mod.main(
            ["--checkpoints", str(deploy_folders["striking"]), "--task", "edge_pushing", "--episodes", "1"]
        )
        == 2
    )  # a folder for another task: a clear error


def test_iiwa_failure_classes(script):
    mod = script("iiwa_failures")
    log = {"pusher_xy": np.array([[0.0, 0.0], [0.16, 0.0]]), "object_xy": np.array([[0.0, 0.0], [0.2, 0.0]])}
    assert mod.classify("striking", {"success": False, "failure": True, "log": log}) == "pusher_out"
    log_in = {"pusher_xy": np.array([[0.1, 0.0]]), "object_xy": np.array([[0.9, 0.0]])}
    assert mod.classify("striking", {"success": False, "failure": True, "log": log_in}) == "object_out"
    assert mod.classify("striking", {"success": True, "failure": False, "log": log_in}) == "success"
    assert mod.classify("striking", {"success": False, "failure": False, "log": log_in}) == "other"


def test_plot_baselines_figure_and_table(tmp_path, script, capsys):
    mod = script("plot_baselines")
    entry = {
        "success_rate": 0.6,
        "success_rate_sd": 0.05,
        "success_rate_ci95": [0.55, 0.65],
        "success_rate_per_seed": [0.55, 0.65],
        "exploration_success_rate": 0.5,
        "exploration_time_s_mean": 0.4,
        "episodes": 500,
        "seeds": [0, 1],
        "env_steps": 1000,
        "wall_s": 10.0,
    }
    results = {
        "schema": "drake_pns.baselines/1",
        "task": "striking",
        "episodes": 500,
        "seed": 1,
        "budget_env_steps": 1000,
        "methods": {
            "ours": entry,
            "dr": {
                **entry,
                "success_rate": 0.2,
                "success_rate_ci95": [0.17, 0.24],
                "success_rate_per_seed": [0.2],
                "seeds": [0],
                "exploration_success_rate": None,
            },
        },
    }
    path = tmp_path / "results.json"
    path.write_text(json.dumps(results))
    assert mod.main([str(path), "--out", str(tmp_path / "b.png"), "--table"]) == 0
    assert is_png(tmp_path / "b.png")
    table = capsys.readouterr().out
    # ours beside the paper's 90.1 / 92.3; dr beside 25.4; the paper's rma, which we did not run
    assert "| ours | 60.0 | 55.0-65.0 | 2 | 50.0 | 90.1 | 92.3 |" in table
    assert "| dr | 20.0 |" in table and "| 25.4 |" in table
    assert "| rma | not run | - | - | - | 31.0 | - |" in table
    path.write_text(json.dumps({**results, "schema": "x"}))
    assert mod.main([str(path)]) == 2


def test_strike_feasibility_counts_every_object_once(tmp_path, script, capsys):
    mod = script("strike_feasibility")
    from drake_pns.envs.expert import SlideModel

    model = tmp_path / "slide_model.json"
    model.write_text(json.dumps({"model": SlideModel().to_dict()}))
    argv = ["--slide-model", str(model), "--objects", "2", "--scales", "1.0,1.3", "--json"]
    assert mod.main(argv) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    a = out["all"]
    assert out["scales"] == [1.0, 1.3] and a["objects"] == 2
    assert 0.0 <= a["expert"] <= a["best_of_grid"] <= 1.0  # the grid contains scale 1
    assert sum(b["objects"] for b in out["by_dynamic_friction"].values()) == 2
    edge = ANALYSIS.parent / "models" / "checkpoints" / "edge_pushing" / "config.yaml"
    assert mod.main(["--config", str(edge), "--slide-model", str(model)]) == 2


def test_threshold_percentile_sweep_on_the_shipped_bundle(script):
    """A lower percentile gives thresholds no larger for every gated property, and each q's
    one-shot summary carries the switch's reasons; bad --q values are refused."""
    mod = script("threshold_percentile")
    folder = ANALYSIS.parent / "models" / "checkpoints" / "striking"
    out = mod.sweep(
        folder,
        "striking",
        [90.0, 40.0],
        episodes=3,
        seed=5,
        workers=1,
        forced_episodes=12,
        min_switch_steps=(0, 30),
        log=lambda m: None,
    )
    assert set(out["by_q"]) == {"90.0", "40.0", "90.0@30", "40.0@30"}
    late = out["by_q"]["90.0@30"]["successful_forced_switches"]
    assert late <= out["by_q"]["90.0"]["successful_forced_switches"]
    high, low = out["by_q"]["90.0"], out["by_q"]["40.0"]
    assert set(high["thresholds"]) == set(out["shipped_thresholds"]) == {"dynamic_friction", "com_y"}
    assert all(low["thresholds"][n] <= high["thresholds"][n] for n in high["thresholds"])
    assert any(low["thresholds"][n] < high["thresholds"][n] for n in high["thresholds"])
    for row in (high, low):
        assert sum(row["switch_decided_by"].values()) == 3 and 0.0 <= row["success_rate"] <= 1.0
    with pytest.raises(SystemExit):
        mod.main(["--q", "90,abc"])
    with pytest.raises(SystemExit):
        mod.main(["--q", "0"])
    with pytest.raises(SystemExit):
        mod.main(["--min-switch-step", "8,x"])


def test_threshold_percentile_reads_a_runs_forced_switch_file(script, tmp_path):
    """The stage-4 file gives the uncertainties, outcomes and forced steps back in order; a file
    of another property set is refused, naming it."""
    mod = script("threshold_percentile")
    names = ["dynamic_friction", "com_y"]
    records = [
        {"uncertainty_normalised": [0.5, 0.2], "success": True},
        {"uncertainty_normalised": [0.3, 0.1], "success": False},
    ]
    path = tmp_path / "uncertainty_data.json"
    path.write_text(json.dumps({"property_names": names, "switch_steps": [3, 41], "records": records}))
    unc, ok, steps = mod.read_forced_switch_data(path, names)
    np.testing.assert_allclose(unc, [[0.5, 0.2], [0.3, 0.1]])
    assert ok.tolist() == [True, False] and steps.tolist() == [3, 41]
    with pytest.raises(ValueError, match="uncertainty_data.json"):
        mod.read_forced_switch_data(path, ["mass", "com_y"])


def test_poke_contact_speed_ratio(script):
    """About 1 when the tip carries the object, above 1 when the contact launches it, nan when
    the object never moves."""
    mod = script("poke_compare")
    tip = np.stack([np.arange(8) * 0.01, np.zeros(8)], axis=1)
    carried = tip.copy()
    carried[:4] = carried[3]  # at rest until the tip reaches it at step 3, then moves with it
    np.testing.assert_allclose(mod.contact_speed_ratio(tip, carried), 1.0)
    launched = carried.copy()
    launched[4:, 0] = carried[3, 0] + 0.015 * np.arange(1, 5)
    assert mod.contact_speed_ratio(tip, launched) == pytest.approx(1.5)
    assert np.isnan(mod.contact_speed_ratio(tip, np.zeros_like(tip)))


def test_cartpole_lqr_probe_compares_every_design_on_the_same_objects(script, capsys):
    mod = script("cartpole_lqr_probe")
    assert mod.main(["--episodes", "2", "--designs", "true,nominal,cart_mass_wrong", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    (setting,) = out["settings"]
    assert setting["start_angle_rad"] == 0.25 and setting["max_force_n"] == 100.0
    assert set(setting["success_rate"]) == {"true", "nominal", "cart_mass_wrong"}
    assert all(v in (0.0, 0.5, 1.0) for v in setting["success_rate"].values())


def test_cartpole_sensitivity_of_the_lqr_controller(tmp_path, script, capsys):
    mod = script("cartpole_sensitivity")
    argv = ["--policy", "lqr", "--out", str(tmp_path), "--episodes-per-level", "1", "--eval-episodes", "2"]
    assert mod.main(argv) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["task_policy"]["controller"].startswith("drake_pns.envs.cartpole_lqr")
    assert report["task_policy"]["held_out"]["episodes"] == 2
    assert set(report["task_policy"]["held_out_all_properties_replaced"]) == {"mid_range", "mirrored"}
    assert sorted(report["files"]) == ["report.json", "sensitivity.json", "sensitivity.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(report["files"])


def test_cartpole_coulomb_probe_stiction_and_designs(script, capsys):
    # the rail's coefficient means Coulomb friction on the rail's normal force: a push below
    # mu (M + m) g leaves the cart (nearly) where it was, one above accelerates it at about
    # (F - mu (M + m) g) / (M + m)
    mod = script("cartpole_coulomb_probe")
    env = mod.RailCartPole()
    rows = mod.stiction(env, cases=((0.5, 2.0, 1.0),), fractions=(0.9, 1.5))
    (_, _, _, _, stuck, _), (_, _, _, _, slid, expected) = rows
    assert abs(stuck) < 0.002
    assert expected > 1.0 and slid == pytest.approx(expected, rel=0.08)
    assert (
        mod.main(
            ["--episodes", "1", "--designs", "true,cart_friction_wrong", "--compensation", "sign", "--json"]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(out["success_rate"]["sign"]) == {"true", "cart_friction_wrong"}
    assert len(out["stiction"]) == 15


def test_hydro_friction_radius_refines_towards_the_rigid_body(script):
    # A rigid disc on a uniform layer resists a spin about its centre at 2R/3, a square at about
    # 0.765 of its half side; an off-centre CoM gathers the load and shrinks the lever arm
    mod = script("hydro_friction_radius")
    from drake_pns.tasks import get_task

    puck, box = get_task("striking").object, get_task("edge_pushing").object
    assert mod.winkler_radius(puck, 0.0) == pytest.approx(2 * puck.half_extent / 3, rel=0.01)
    assert mod.winkler_radius(box, 0.0) == pytest.approx(0.7652 * box.half_extent, rel=0.01)
    rigid = mod.rigid_radii("edge_pushing")
    assert rigid["0mm"] > rigid["17mm"] > rigid["35mm"] > 0.02
    pts, tets = mod.layered_mesh(box, 0.02)
    p = pts[tets]
    volumes = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0]) / 6
    assert (volumes > 0).all() and volumes.sum() == pytest.approx(np.prod(box.size), rel=1e-9)
    # measured (docs/PHYSICS.md): the shipped hydroelastic box lets the CoM's load gather far
    # more than a rigid box does (12 mm against 28 mm at the full offset); a 1 cm tetrahedral
    # mesh of the same box, same pressure model, comes out at about 23 mm
    shipped = mod.radii("edge_pushing", "shipped")["35mm"]
    meshed = mod.radii("edge_pushing", "vtk:0.01")["35mm"]
    assert shipped < 0.6 * rigid["35mm"] and abs(meshed - rigid["35mm"]) < 0.5 * abs(shipped - rigid["35mm"])


def test_probe_speed_reports_the_friction_error_per_speed(script, capsys):
    mod = script("probe_speed")
    argv = ["--speeds", "0.3", "--envs", "4", "--chunks", "1", "--epochs", "1", "--workers", "1", "--json"]
    assert mod.main(argv) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    row = out["speeds_m_s"]["0.3"]
    assert len(row["t_s"]) == len(row["abs_error"]) == len(row["share_above_threshold"]) == 5
    assert all(0.0 <= e <= 2.0 for e in row["abs_error"]) and all(
        0.0 <= s <= 1.0 for s in row["share_above_threshold"]
    )
    assert mod.main(["--speeds", "2.0"]) == 2


def test_threshold_bootstrap_narrows_with_more_episodes(tmp_path, script, capsys):
    # a clear decline: success 0.9 to 0.3 over the errors, 60 episodes per level
    levels = np.array([0.0, 0.1, 0.2, 0.3, 0.45, 0.6, 0.8, 1.0])
    rates = np.clip(0.9 - 0.6 * levels, 0, 1)
    data = [SensitivityData("dynamic_friction", levels, np.round(60 * rates).astype(int), np.full(8, 60))]
    path = tmp_path / "sensitivity.json"
    save_sensitivity(path, sensitivity_thresholds(data))
    mod = script("threshold_bootstrap")
    few = mod.bootstrap(path, draws=40, seed=1)["dynamic_friction"]
    many = mod.bootstrap(path, draws=40, trials_scale=10, seed=1)["dynamic_friction"]
    assert few["trials_per_level"] == 60 and many["trials_per_level"] == 600
    assert few["p05"] <= few["median"] <= few["p95"]
    assert many["p95"] - many["p05"] < 0.6 * (few["p95"] - few["p05"])
    assert abs(many["median"] - few["threshold"]) < 0.05
    assert mod.main([str(path), "--draws", "5", "--json"]) == 0
    assert "dynamic_friction" in json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert mod.main([str(tmp_path / "missing.json")]) == 2


def test_a_push_through_the_com_keeps_an_off_centre_box_straight(script):
    """In the training scene a 30 cm push at the centre of a box whose CoM is 35 mm across it
    turns the box (88 deg) and stops it short; the same push on the line through the CoM carries
    it straight the whole way (the reason the Edge expert aims at the CoM)."""
    mod = script("edge_push_expert")
    out = mod.line_probe(com_ys=(0.035,), fidelities=("training",))
    centre, com = out["training/35mm/centre"], out["training/35mm/com"]
    assert abs(centre[0]) > 45.0 and centre[1] < 0.2
    assert abs(com[0]) < 5.0 and com[1] > 0.29 and abs(com[2]) < 0.005


def test_edge_slide_probe_releases_the_box_short_of_the_target(script):
    """The "same setup as Striking" reading of Edge Pushing (analysis/edge_slide_feasibility.py):
    the pusher stops short of the release x and the box slides on by itself, further the faster
    it was pushed; bad arguments are refused."""
    mod = script("edge_slide_feasibility")
    out = mod.feasibility((0.55,), objects=2, seed=9090, speeds=(0.2, 0.6))["0.550"]
    slow, fast = out["final_x_mean_by_speed_m"]
    assert 0.55 < slow < fast - 0.03  # the box left the pusher and a faster push slid it further
    assert out["objects"] == 2 and 0.0 <= out["best_single_speed"] <= out["oracle"] <= 1.0
    for argv in (["--release-x", "0.9"], ["--speeds", "0.8"], ["--objects", "0"], ["--speeds", "a"]):
        with pytest.raises(SystemExit):
            mod.main(argv)
