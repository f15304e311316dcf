"""Tutorials and analysis scripts run (tutorials with --quick) and measure what they say."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_tutorial_01_quick():
    out = subprocess.run(
        [sys.executable, str(ROOT / "tutorials" / "01_build_and_view_scene.py"), "--quick"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    x = float(out.stdout.split("puck at x = ")[1].split(" m")[0])
    assert x > 0.02  # the strike moved the puck forward


def run_tutorial(name):
    out = subprocess.run(
        [sys.executable, str(ROOT / "tutorials" / name), "--quick"],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_tutorial_02_quick_properties_do_what_they_say():
    lines = {
        (ln.split()[0], float(ln.split()[2])): float(ln.rsplit(":", 1)[1])
        for ln in run_tutorial("02_set_properties.py").splitlines()
        if "=" in ln and "reference" not in ln
    }
    assert lines[("dynamic_friction", 0.05)] > 5 * lines[("dynamic_friction", 0.3)]  # slides ~ 1 / mu
    assert lines[("static_friction", 0.05)] == lines[("static_friction", 0.3)]  # no effect in Drake
    # the sampled range's ends, [0, 0.16] (measured e 0.000 and 0.153 at 0.5 m/s, hydroelastic)
    assert lines[("restitution", 0.16)] > lines[("restitution", 0.0)] + 0.08
    assert lines[("com_y", 0.028)] > 45.0 and lines[("com_x", 0.028)] < 5.0  # off the strike line it turns


def test_tutorial_03_quick_prints_the_vecenv_shapes():
    out = run_tutorial("03_step_training_env.py")
    assert "obs (4, 5) torch.float32" in out and "rewards (4,)" in out and "dones (4,) torch.bool" in out
    assert int(out.split("environments: ")[1].split(" episodes")[0]) >= 4  # 12-step episodes ended


def tutorial(name):
    """The tutorial script as a module (its main() returns what it measured)."""
    spec = importlib.util.spec_from_file_location(f"tutorial_{name[:2]}", ROOT / "tutorials" / name)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_tutorial_04_quick_trains_two_ppo_updates_and_evaluates(tmp_path):
    from drake_pns.learning.checkpoints import load_checkpoint
    from drake_pns.properties import STRIKING

    result = tutorial("04_train_tiny_task_policy.py").main(quick=True, run_dir=tmp_path)
    log = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [(e["update"], e["env_steps"]) for e in log] == [(1, 128), (2, 256)]
    # each update moved the policy, by a small step (measured KL 2e-5 and 1.3e-4)
    assert all(0.0 < e["kl"] < 0.01 for e in log)
    state = load_checkpoint(tmp_path / "last.pt", "task_policy", "striking", STRIKING.names)["config"][
        "state"
    ]
    assert (state["update"], state["env_steps"]) == (2, 256)
    # 256 env steps teach nothing (the tutorial's point): 0 of the 2 held-out episodes succeed
    assert result == {"episodes": 2, "success_rate": 0.0, "seed": 12345}


def test_tutorial_05_quick_deployed_episode_on_seed_0():
    result = tutorial("05_deployed_poke_and_strike.py").main(quick=True)  # the shipped checkpoints
    dt = 1.0 / 24.0
    # measured (area-feet checkpoints with the Transformer estimator, 2026-12-21, session 11, no
    # floor): every gated uncertainty is under its threshold at step 11 (0.46 s), the uncertainty
    # rule switches; the strike through the deployed arm stops the puck at (0.436, -0.085) m, in the 20 cm target
    # square around (0.35, 0), which ends the episode at step 37 (1.54 s): a success
    assert result["switched"] and result["switch_reason"] == "uncertainty"
    assert result["switch_time_s"] == pytest.approx(11 * dt, abs=dt + 1e-9)
    assert result["terminated_by"] == "outcome" and result["success"] and not result["failure"]
    assert result["sim_time_s"] == pytest.approx(37 * dt, abs=dt + 1e-9)
    assert result["final_object_xy"] == pytest.approx([0.436, -0.085], abs=0.01)


def test_restitution_figure(tmp_path):
    png = tmp_path / "r.png"
    out = subprocess.run(
        [sys.executable, str(ROOT / "analysis" / "plot_restitution_calibration.py"), "--out", str(png)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert png.stat().st_size > 10_000
