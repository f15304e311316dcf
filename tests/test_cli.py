"""The command line: expected errors exit with code 2 and a message, and the demo runs."""

import json
import subprocess
import sys

import pytest

from drake_pns.scene import models


def pns(*args):
    return subprocess.run(
        [sys.executable, "-m", "drake_pns.cli", *args], capture_output=True, text=True, timeout=300
    )


def test_demo_headless_json_and_html(tmp_path):
    html = tmp_path / "replay.html"
    out = pns("demo", "--scripted", "--headless", "--json", "--seed", "3", "--html", str(html))
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert set(summary["true_properties"]) == {
        "static_friction",
        "dynamic_friction",
        "restitution",
        "mass",
        "com_x",
        "com_y",
    }
    # seed 3's scripted poke and strike, measured (restitution sampled in [0, 0.16] since
    # 2026-12-15): the puck comes to rest in the target at (0.382, 0.092) m after 49 control
    # steps (2.04 s): a success
    assert summary["success"] and not summary["failure"]
    assert summary["object_final_xy_m"] == pytest.approx([0.382, 0.092], abs=0.01)
    assert summary["sim_time_s"] == pytest.approx(49 / 24, abs=1.5 / 24)
    assert html.stat().st_size > 100_000 and "<html" in html.read_text()[:2000].lower()


def test_unknown_subcommand_is_a_usage_error():
    assert pns("juggle").returncode == 2


def test_missing_model_file_is_a_clear_error(monkeypatch, tmp_path):
    monkeypatch.setattr(models, "MODELS_DIR", tmp_path)
    with pytest.raises(models.ModelFileError, match="puck.sdf is missing"):
        models.model_path(models.PUCK)


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    out = pns("sensitivity", "--checkpoint", str(tmp_path / "none.pt"), "--out", str(tmp_path))
    assert out.returncode == 2 and "no such file" in out.stderr and "Traceback" not in out.stderr


def test_profile_env_step_shares_sum_to_one():
    from drake_pns.bench import profile_env_step
    from drake_pns.config import PhysicsConfig

    p = profile_env_step("striking", PhysicsConfig(object_joint="free", arm_response=True), steps=48)
    shares = p["shares"]
    assert set(shares) == {"drake_advance", "arm_response", "reset", "policy", "env_python", "other"}
    assert sum(shares.values()) == pytest.approx(1.0, abs=0.01)
    assert shares["drake_advance"] > 0.1 and shares["arm_response"] > 0.0 and p["one_env_steps_per_s"] > 0
    assert profile_env_step("striking", PhysicsConfig(), steps=24)["shares"]["arm_response"] == 0.0
