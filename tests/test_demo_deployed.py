"""`pns demo` on the deployed diagram, `pns evaluate --sim iiwa` and `pns sim2sim`: their JSON
keys, the pairing of episodes across simulators, and the expected errors (exit 2, a message,
no traceback). Checkpoints: the untrained folders of conftest's ``deploy_folders``
(exploration capped at 0.5 s), runs capped at about 1 s of simulated time."""

import base64
import json
import re
import socket
import struct
import subprocess
import sys

import numpy as np
import pytest

from drake_pns import cli
from drake_pns.deploy import evaluate as deploy_eval
from drake_pns.properties import property_set
from drake_pns.scene.visualization import CAMERA_POSES

SUMMARY_KEYS = {
    "success_rate",
    "success_rate_ci95",
    "exploration_time_s_mean",
    "exploration_time_s_p90",
    "switched_rate",
    "per_property_rmse",
    "per_property_units",
    "failure_rate",
    "diverged",
    "episodes",
    "sim",
    "task",
}


def pns(*args, timeout=240):
    return subprocess.run(
        [sys.executable, "-m", "drake_pns.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def last_json(out):
    return json.loads(out.stdout.strip().splitlines()[-1])


def main_error(capsys, *args):
    """Run `pns ARGS` in this process (no start-up cost); it must exit 2 with a message. An
    unexpected exception (what would print a traceback) fails the test by propagating."""
    assert cli.main([str(a) for a in args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("pns: error: ")
    return err


def test_demo_headless_json_switches_and_writes_the_plot(deploy_folders, tmp_path):
    png = tmp_path / "estimates.png"
    out = pns(
        "demo",
        "--headless",
        "--json",
        "--checkpoints",
        deploy_folders["striking"],
        "--seed",
        3,
        "--max-time",
        1.0,
        "--plot",
        png,
        "--properties",
        "dynamic_friction=0.1",
    )
    assert out.returncode == 0, out.stderr
    s = last_json(out)
    for key in (
        "success",
        "switch_time_s",
        "true_properties",
        "estimated_properties",
        "uncertainties",
        "realtime_factor",
        "object_final_xy_m",
    ):
        assert key in s
    names = set(property_set("striking").names)
    assert set(s["true_properties"]) == set(s["estimated_properties"]) == set(s["uncertainties"]) == names
    assert s["true_properties"]["dynamic_friction"] == 0.1  # the override; the rest from seed 3
    expected = dict(zip(property_set("striking").names, deploy_eval.episode_draw("striking", 3, 0)[0]))
    assert s["true_properties"]["mass"] == pytest.approx(expected["mass"])
    # untrained stds (~0.95 normalised) never pass the 0.1 thresholds: the 0.5 s cap switches
    assert s["switch_time_s"] == pytest.approx(0.5) and not s["switched"] and s["switch_reason"] == "time_cap"
    assert s["sim_time_s"] == pytest.approx(1.0) and s["realtime_factor"] > 0
    assert "switched to the task policy at t = 0.500 s" in out.stdout and "kg" in out.stdout
    assert png.stat().st_size > 20_000


def replay_camera(html):
    """(p_WC, p_WT) [m] of the camera a meshcat StaticHtml replay opens with: the last
    set_property "position" of /Cameras/default/rotated/<object> and the last set_target, read
    from the embedded msgpack commands (each ends with its value, an array of 3 float64) and
    turned from three.js's y-up frame into Drake's z-up W."""
    found = {}
    for payload in re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html):
        cmd = base64.b64decode(payload)
        for key, marker in (("camera", b"/Cameras/default/rotated/<object>"), ("target", b"set_target")):
            if marker in cmd and (key == "target" or b"position" in cmd):
                assert cmd[-28] == 0x93  # a 3-element array
                x, y, z = struct.unpack(">xdxdxd", cmd[-27:])
                found[key] = (x, -z, y)
    return found.get("camera"), found.get("target")


@pytest.mark.parametrize("task", ["striking", "edge_pushing"])
def test_demo_replay_opens_framed_on_the_table_and_arm(deploy_folders, tmp_path, task, capsys):
    html = tmp_path / "replay.html"
    args = ["demo", "--task", task, "--headless", "--checkpoints", deploy_folders[task]]
    assert cli.main([str(a) for a in [*args, "--max-time", 0.1, "--html", html]]) == 0
    p_WC, p_WT = replay_camera(html.read_text())
    assert p_WC == pytest.approx(CAMERA_POSES[task][0]) and p_WT == pytest.approx(CAMERA_POSES[task][1])


def test_demo_property_out_of_range_is_a_clear_error(deploy_folders, capsys):
    folder = deploy_folders["striking"]
    err = main_error(capsys, "demo", "--headless", "--checkpoints", folder, "--properties", "mass=2")
    assert "mass=2 kg is outside its range [0.02, 0.5] kg" in err
    err = main_error(
        capsys, "demo", "--headless", "--checkpoints", folder, "--properties", "com_x=0.028,com_y=0.028"
    )
    assert "CoM distance" in err
    assert "expected name=value" in main_error(
        capsys, "demo", "--headless", "--checkpoints", folder, "--properties", "mass"
    )
    assert "unknown property 'density'" in main_error(
        capsys, "demo", "--headless", "--checkpoints", folder, "--properties", "density=3"
    )


def test_demo_folder_of_another_task_is_a_clear_error(deploy_folders, capsys):
    err = main_error(capsys, "demo", "--headless", "--checkpoints", deploy_folders["edge_pushing"])
    assert "checkpoints are for task 'edge_pushing', not 'striking'" in err


def test_demo_missing_checkpoints_and_busy_port_are_clear_errors(deploy_folders, tmp_path, capsys):
    assert "no such folder" in main_error(capsys, "demo", "--headless", "--checkpoints", tmp_path / "none")
    with socket.socket() as busy:
        busy.bind(("localhost", 0))
        busy.listen()
        port = busy.getsockname()[1]
        err = main_error(capsys, "demo", "--checkpoints", deploy_folders["striking"], "--port", port)
    assert f"meshcat could not listen on port {port}" in err and "--port" in err


def test_shipped_checkpoints_missing_is_a_clear_error(monkeypatch, tmp_path, capsys):
    import drake_pns.bundle

    monkeypatch.setattr(drake_pns.bundle, "shipped_checkpoints", lambda task: tmp_path / "checkpoints" / task)
    err = main_error(capsys, "demo", "--headless")
    assert "no shipped striking checkpoints" in err and "--checkpoints DIR" in err and "--scripted" in err
    err = main_error(capsys, "sim2sim", "--task", "edge_pushing", "--episodes", 1)
    assert "no shipped edge_pushing checkpoints" in err and "--scripted" not in err


def test_evaluate_iiwa_json(deploy_folders, monkeypatch, capsys):
    monkeypatch.setattr(deploy_eval, "DEFAULT_MAX_TIME_S", 1.0)  # in-process: workers 1
    code = cli.main(
        [
            "evaluate",
            "--sim",
            "iiwa",
            "--episodes",
            "2",
            "--workers",
            "1",
            "--seed",
            "5",
            "--json",
            "--checkpoints",
            str(deploy_folders["striking"]),
        ]
    )
    assert code == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert SUMMARY_KEYS <= set(s) and s["sim"] == "iiwa" and s["episodes"] == 2
    assert s["exploration_time_s_mean"] == pytest.approx(0.5) and s["realtime_factor_mean"] > 0


def test_sim2sim_json_and_the_same_objects_in_both_simulators(deploy_folders):
    out = pns(
        "sim2sim",
        "--episodes",
        1,
        "--workers",
        2,
        "--seed",
        7,
        "--max-time",
        1.0,
        "--json",
        "--checkpoints",
        deploy_folders["striking"],
    )
    assert out.returncode == 0, out.stderr
    s = last_json(out)
    for key in ("training", "hifi", "iiwa", "success_rate_hifi", "gap_hifi", "paired_hifi", "physics"):
        assert key in s
    for key in ("success_rate_training", "success_rate_iiwa", "gap", "paired"):
        assert key in s
    assert s["training"]["sim"] == "training" and s["iiwa"]["sim"] == "iiwa" and s["hifi"]["sim"] == "hifi"
    for world in ("training", "hifi", "iiwa"):
        assert SUMMARY_KEYS <= set(s[world]) and "per_property_bias" in s[world]
    assert s["gap"] == pytest.approx(s["success_rate_training"] - s["success_rate_iiwa"])
    assert s["gap_hifi"] == pytest.approx(s["success_rate_training"] - s["success_rate_hifi"])
    assert sum(s["paired"].values()) == 1 and sum(s["paired_hifi"].values()) == 1
    assert set(s["paired_hifi"]) == {"both", "training_only", "hifi_only", "neither"}
    # the arm's worst joint speed against the data sheet, from the iiwa episodes' records
    assert s["iiwa_joint_speed_max_ratio"] == s["iiwa"]["iiwa_joint_speed_max_ratio"]
    assert 0.0 < s["iiwa_joint_speed_max_ratio"] <= 1.0


def test_sim2sim_worlds_flag(deploy_folders, capsys):
    err = main_error(
        capsys, "sim2sim", "--sims", "training,mujoco", "--checkpoints", deploy_folders["striking"]
    )
    assert "--sims" in err and "mujoco" in err
    err = main_error(capsys, "sim2sim", "--sims", "hifi,iiwa", "--checkpoints", deploy_folders["striking"])
    assert "name training" in err


def test_hifi_world_runs_the_same_objects_in_the_hydroelastic_scene(deploy_folders):
    from drake_pns.bundle import load_bundle
    from drake_pns.envs.drake_env import ManipulationEnv
    from drake_pns.evaluation import episode_env_config, evaluate_one_shot, run_episodes

    bundle = load_bundle(deploy_folders["striking"], "striking")
    env = ManipulationEnv(episode_env_config("striking", 0.5, 2, bundle.physics), fidelity="hifi")
    assert env.sim.fidelity == "hifi" and env.sim.free and env.sim.time_step == pytest.approx(0.002)
    training = run_episodes(bundle, episodes=2, seed=11, workers=1, task_horizon_steps=2)
    summary, hifi = evaluate_one_shot(
        bundle, episodes=2, seed=11, workers=1, task_horizon_steps=2, fidelity="hifi"
    )
    assert summary["sim"] == "hifi" and summary["episodes"] == 2
    for a, b in zip(training, hifi):
        assert a.true_properties == b.true_properties
    # the two worlds' physics differ: the same policies on the same objects do not end alike
    assert [a.final_object_xy for a in training] != [b.final_object_xy for b in hifi]


def test_episode_i_draws_the_same_properties_as_the_training_evaluation(deploy_folders):
    """Pairing: both evaluations sample episode i's properties first from default_rng([seed, i])."""
    from drake_pns.bundle import load_bundle
    from drake_pns.evaluation import run_episodes

    bundle = load_bundle(deploy_folders["striking"], "striking")
    training = run_episodes(bundle, episodes=2, seed=11, workers=1, task_horizon_steps=2)
    for i, rec in enumerate(training):
        np.testing.assert_array_equal(rec.true_properties, deploy_eval.episode_draw("striking", 11, i)[0])
    iiwa = deploy_eval.run_deployed_episodes(bundle, episodes=2, seed=11, workers=1, max_time_s=0.25)
    for a, b in zip(training, iiwa):
        assert a.true_properties == b.true_properties
    assert iiwa[0].noise_seed != iiwa[1].noise_seed and iiwa[0].terminated_by == "max_time"
