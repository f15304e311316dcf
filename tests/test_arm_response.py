"""The deployed arm's response: limits during a strike, the workspace edge, the calibration file
(models/calibration/arm_response.json) against the deployed command path, and the numpy model."""

import copy
import json
import subprocess
import sys

import numpy as np
import pytest

from drake_pns.scene import arm_calibration as ac
from drake_pns.scene.arm_response import DEFAULT_PATH, ArmResponse, ArmResponseMismatch


@pytest.fixture(scope="module")
def rig():
    return ac.ArmRig("striking")


@pytest.fixture(scope="module")
def edge_strike(rig):
    """A 1.2 m/s +x strike on the centre lane held until the command path stops it at x_max."""
    ws = rig.workspace
    p0 = (ws.x_min + 0.1, ws.center[1])
    return ac.response_of(rig.run(p0, (1.2, 0.0), 0.6), (1.0, 0.0), p0, 0.6, ws)


def test_deployed_strike_at_1_2_m_per_s_stays_within_the_data_sheet(edge_strike):
    # The plant enforces none of these but the effort: every ratio must stay below 1.
    assert edge_strike["qdot_max_ratio"] < 1.0
    assert edge_strike["effort_max_ratio"] < 1.0
    assert edge_strike["q_max_ratio"] < 1.0
    assert edge_strike["speed_ceiling"] > 0.9  # and it is still a strike [m/s]


def test_tip_does_not_pass_the_workspace_edge(edge_strike, rig):
    # Tolerance 0.5 mm: the command path brakes the desired tip 3 mm inside the edge (the arm
    # ran 2 cm past it before) and creeps the rest of the way.
    assert edge_strike["past_edge"] <= 5e-4
    ws = rig.workspace
    p0 = (ws.x_max - 0.1, ws.center[1])  # the same towards the -x edge
    back = ac.response_of(rig.run(p0, (-1.2, 0.0), 0.6), (-1.0, 0.0), p0, 0.6, ws)
    assert back["past_edge"] <= 5e-4


def test_calibration_file_agrees_with_the_deployed_command_path(rig):
    """Re-measures the centre-lane +x strike and compares with the shipped file: speed ceiling
    within 0.03 m/s, acceleration within 15 %, delay within 3 ms, model within 1 cm."""
    response = ArmResponse.load(DEFAULT_PATH, expected=ac.arm_fingerprint("striking"))
    data = json.loads(DEFAULT_PATH.read_text())
    (row,) = [r for r in data["directions"]["+x"] if r["lane"] == 0.0]
    (now,) = ac.measure_direction(rig, "+x", (0.0,))
    assert now["speed_ceiling"] == pytest.approx(row["speed_ceiling"], abs=0.03)
    assert now["acceleration"] == pytest.approx(row["acceleration"], rel=0.15)
    assert now["delay"] == pytest.approx(row["delay"], abs=0.003)
    p0 = (rig.workspace.x_min, 0.0)
    trace = rig.run(p0, (1.2, 0.0), ac.STRIKE_HOLD_S)
    assert ac.model_error(trace, response, p0, rig.command_dt, rig.time_step) < 0.01


def _small_file():
    row = {"lane": 0.0, "delay": 0.01, "speed_ceiling": 1.0, "acceleration": 20.0}
    return {
        "format": "drake_pns.arm_response/1",
        "measured_on": ac.arm_fingerprint("striking"),
        "directions": {d: [dict(row, lane=-0.1), dict(row, lane=0.1)] for d in ac.DIRECTIONS},
    }


def test_calibration_round_trip_and_mismatched_arm_is_a_clear_error(tmp_path):
    path = tmp_path / "arm_response.json"
    ac.write_arm_response(_small_file(), path)
    fingerprint = ac.arm_fingerprint("striking")
    response = ArmResponse.load(path, expected=fingerprint)
    assert response.measured_on == fingerprint
    np.testing.assert_allclose(response.speed_ceiling["+y"], [1.0, 1.0])
    other_mount = dict(fingerprint, mount="overhead")
    with pytest.raises(ArmResponseMismatch, match=r"arm_response\.json.*mount: file has 'side'"):
        ArmResponse.load(path, expected=other_mount)
    other_model = copy.deepcopy(fingerprint)
    other_model["arm_model_sha256"] = "0" * 64
    other_model["p_WBase"][1] += 0.1
    with pytest.raises(ArmResponseMismatch, match=r"arm_model_sha256.*p_WBase"):
        ArmResponse.load(path, expected=other_model)


def test_filter_delays_caps_and_rate_limits_a_step():
    response = ArmResponse.from_dict(_small_file())
    filt = response.filter(2, control_dt=0.04, substeps=40)  # 1 ms sub-steps
    v = filt.step([[2.0, 0.0], [0.5, 0.0]], [[0.0, 0.0], [0.0, 0.0]])
    # nothing for the 10 ms delay, then 20 m/s^2 for 30 ms: 0.6 m/s (both under the cap)
    np.testing.assert_allclose(filt.velocity[:, 0], [0.6, 0.5], atol=1e-9)
    assert 0.0 < v[0, 0] < 0.6 and v[0, 1] == 0.0
    for _ in range(3):
        filt.step([[2.0, 0.0], [0.5, 0.0]], [[0.0, 0.0], [0.0, 0.0]])
    np.testing.assert_allclose(filt.velocity[:, 0], [1.0, 0.5], atol=1e-9)  # capped at the ceiling
    filt.reset([True, False])
    np.testing.assert_allclose(filt.velocity, [[0.0, 0.0], [0.5, 0.0]])


def test_response_model_imports_neither_pydrake_nor_torch():
    code = "import sys, drake_pns.scene.arm_response; print(sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'pydrake')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_pns_calibrate_keeps_restitution_as_the_default():
    from drake_pns.cli import build_parser, cmd_calibrate

    parser = build_parser()
    assert parser.parse_args(["calibrate"]).what == "restitution"
    args = parser.parse_args(["calibrate", "arm", "--output", "x.json"])
    assert (args.what, args.output, args.func) == ("arm", "x.json", cmd_calibrate)
    with pytest.raises(SystemExit):
        parser.parse_args(["calibrate", "elbow"])


def test_training_pusher_with_arm_response_moves_as_the_filter_says():
    """EnvConfig.arm_response: the training pusher is commanded the arm's tip velocity
    (delayed, rate-limited, capped), not the policy's command; without it, the command."""
    from drake_pns.config import EnvConfig
    from drake_pns.envs.drake_env import ManipulationEnv

    full_speed_x = np.array([1.0, 0.0])  # normalised action: 1.2 m/s along +x
    x_travel = {}
    for arm in (False, True):
        env = ManipulationEnv(EnvConfig(task="striking", observation_noise=False, arm_response=arm))
        env.reset(np.random.default_rng(0))
        x0 = env.sim.pusher_xy()[0]
        env.step(full_speed_x)
        x_travel[arm] = env.sim.pusher_xy()[0] - x0
    model = ArmResponse.load().filter(1, control_dt=1.0 / 24.0)
    expected = model.step([[1.2, 0.0]], [[-0.12, 0.0]])[0, 0] / 24.0  # mean velocity x period [m]
    assert x_travel[False] == pytest.approx(1.2 / 24.0, rel=0.1)
    assert x_travel[True] == pytest.approx(expected, rel=0.1) and x_travel[True] < 0.8 * x_travel[False]


def test_the_one_environment_filter_matches_the_vectorised_one():
    from drake_pns.scene.arm_response import ArmResponse

    response = ArmResponse.load()
    rng = np.random.default_rng(3)
    one, many = response.filter(1), response.filter(2)
    for _ in range(40):
        v = rng.uniform(-1.2, 1.2, size=(2, 2)) * (rng.uniform() < 0.8)
        p = rng.uniform([-0.3, -0.2], [0.15, 0.2], size=(2, 2))
        np.testing.assert_allclose(one.step(v[:1], p[:1]), many.step(v, p)[:1], rtol=0, atol=1e-12)
        np.testing.assert_allclose(one.velocity, many.velocity[:1], rtol=0, atol=1e-12)


def test_each_task_reads_its_own_arm_response(tmp_path, monkeypatch):
    import drake_pns.scene.arm_response as ar
    from drake_pns.config import EnvConfig
    from drake_pns.envs.drake_env import ManipulationEnv

    assert ar.path_for("striking") == DEFAULT_PATH
    assert ar.path_for("edge_pushing").name == "arm_response_edge_pushing.json"
    monkeypatch.setattr(ar, "CALIBRATION_DIR", tmp_path)  # no edge file there
    with pytest.raises(ar.ArmResponseMissing, match="pns calibrate arm --task edge_pushing"):
        ManipulationEnv(EnvConfig(task="edge_pushing", arm_response=True))
    (tmp_path / "arm_response_edge_pushing.json").write_text(DEFAULT_PATH.read_text())  # Striking's
    with pytest.raises(ArmResponseMismatch, match="measured for task 'striking'"):
        ManipulationEnv(EnvConfig(task="edge_pushing", arm_response=True))


def test_edge_pushing_arm_response_was_measured_on_its_deployed_arm():
    import drake_pns.scene.arm_calibration as ac
    import drake_pns.scene.arm_response as ar

    response = ArmResponse.load(ar.path_for("edge_pushing"), expected=ac.arm_fingerprint("edge_pushing"))
    data = json.loads(ar.path_for("edge_pushing").read_text())
    assert data["strike_speed"] == 0.6  # the task's max_pusher_speed, not Striking's 1.2
    assert data["worst"]["qdot_max_ratio"] <= 1.0 and response.measured_on["task"] == "edge_pushing"


@pytest.mark.parametrize("task", ["striking", "edge_pushing"])
def test_the_scalar_limits_equal_the_vectorised_ones(task):
    """ArmResponse.limits_one (the one-environment path of the training pusher) gives what
    limits gives, for any command direction, a zero command and tips outside the lanes."""
    from drake_pns.scene.arm_response import ArmResponse, path_for

    response = ArmResponse.load(path_for(task))
    rng = np.random.default_rng(11)
    p = rng.uniform(-0.9, 0.9, size=(300, 2))
    v = rng.uniform(-1.5, 1.5, size=(300, 2)) * (rng.uniform(size=(300, 1)) < 0.9)
    v[:20, 1] = 0.0  # pure x, pure y and zero commands
    v[20:40, 0] = 0.0
    for pi, vi in zip(p, v):
        expected = [float(x[0]) for x in response.limits(pi[None], vi[None])]
        np.testing.assert_allclose(response.limits_one(pi, vi), expected, rtol=0, atol=1e-12)
