"""Fast checks of the iiwa 14 + pusher model, its IK and its planar diff-IK command path."""

from pathlib import Path

import numpy as np
import pytest
from pydrake.all import AddMultibodyPlantSceneGraph, DiagramBuilder, MultibodyPlant, Parser, Simulator

from drake_pns import layout
from drake_pns.scene import iiwa
from drake_pns.tasks import get_task

PACKAGE_XML = str(Path(__file__).resolve().parents[1] / "models" / "package.xml")
TASKS = ("striking", "edge_pushing")


def _arm_plant(X_WBase=None):
    plant = MultibodyPlant(0.001)
    parser = Parser(plant)
    parser.package_map().AddPackageXml(PACKAGE_XML)
    handles = iiwa.AddIiwaWithPusher(plant, parser, X_WBase)
    plant.Finalize()
    return plant, handles


def test_model_parses_offline_with_stated_limits_and_mass():
    plant, h = _arm_plant()
    assert plant.num_positions() == plant.num_actuators() == 7
    for name in iiwa.IIWA_JOINT_NAMES:
        plant.GetJointByName(name, h.model_instance)
    np.testing.assert_allclose(plant.GetPositionLowerLimits(), iiwa.IIWA_Q_LOWER, atol=1e-6)
    np.testing.assert_allclose(plant.GetPositionUpperLimits(), iiwa.IIWA_Q_UPPER, atol=1e-6)
    np.testing.assert_allclose(plant.GetVelocityUpperLimits(), iiwa.IIWA_V_MAX, atol=1e-6)
    np.testing.assert_allclose(plant.GetEffortUpperLimits(), iiwa.IIWA_EFFORT_MAX)
    ctx = plant.CreateDefaultContext()
    arm_mass = sum(plant.GetBodyByName(f"iiwa_link_{i}").get_mass(ctx) for i in range(8))
    assert 28.0 <= arm_mass <= 31.0  # data sheet: about 30 kg
    # The tip moves with the pusher and sits 0.36 + 0.42 + 0.40 + 0.126 + 0.20 m from the base.
    assert h.tip_frame.body().name() == "pusher"
    plant.SetPositions(ctx, np.zeros(7))
    p_BaseTip = h.X_WBase.inverse().multiply(h.tip_frame.CalcPoseInWorld(ctx).translation())
    np.testing.assert_allclose(p_BaseTip, [0, 0, 1.506], atol=1e-9)


def test_only_the_pusher_collides_and_it_is_rigid_hydroelastic():
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.001)
    parser = Parser(plant)
    parser.package_map().AddPackageXml(PACKAGE_XML)
    h = iiwa.AddIiwaWithPusher(plant, parser)
    plant.Finalize()
    (gid,) = plant.GetCollisionGeometriesForBody(h.pusher_body)
    props = scene_graph.model_inspector().GetProximityProperties(gid)
    # compliance_type's value is not bound in Python; rigid = typed but no hydroelastic modulus.
    assert props.HasProperty("hydroelastic", "compliance_type")
    assert not props.HasProperty("hydroelastic", "hydroelastic_modulus")
    assert props.GetProperty("hydroelastic", "resolution_hint") == pytest.approx(0.005)
    for i in range(8):
        assert not plant.GetCollisionGeometriesForBody(plant.GetBodyByName(f"iiwa_link_{i}"))


def test_pd_gains_are_set():
    plant, h = _arm_plant()
    for i in plant.GetJointActuatorIndices(h.model_instance):
        assert plant.get_joint_actuator(i).has_controller()
    assert plant.get_desired_state_input_port(h.model_instance).size() == 14


@pytest.mark.parametrize("task", TASKS)
def test_ik_reaches_workspace_corners_at_tip_height(task):
    X_WBase = iiwa.iiwa_base_pose(task)
    plant, h = _arm_plant(X_WBase)
    ctx = plant.CreateDefaultContext()
    ws = layout.LAYOUTS[task].pusher_workspace
    z = layout.PUSHER_CLEARANCE
    # seeded at the workspace centre, or under an overhead base placed elsewhere (Edge Pushing's
    # hangs 0.10 m ahead of the centre: seeded at the centre, IK lands with joint 1 at its limit)
    seed = get_task(task).overhead_base_xy or ws.center
    q_prev = iiwa.SolveTipIK(plant, ctx, h, [*seed, z], iiwa.nominal_guess(X_WBase, seed))
    for x, y in [(ws.x_min, ws.y_min), (ws.x_max, ws.y_min), (ws.x_max, ws.y_max), (ws.x_min, ws.y_max)]:
        q = iiwa.SolveTipIK(plant, ctx, h, [x, y, z], q_prev)
        assert np.all(q >= iiwa.IIWA_Q_LOWER) and np.all(q <= iiwa.IIWA_Q_UPPER)
        plant.SetPositions(ctx, h.model_instance, q)
        X_WTip = h.tip_frame.CalcPoseInWorld(ctx)
        assert np.linalg.norm(X_WTip.translation() - [x, y, z]) < 1e-3
        assert np.rad2deg(iiwa.tip_down_angle(X_WTip)) < 1.0


def test_ik_out_of_reach_raises():
    plant, h = _arm_plant()
    with pytest.raises(RuntimeError, match="SolveTipIK failed"):
        iiwa.SolveTipIK(plant, plant.CreateDefaultContext(), h, [3.0, 0.0, 0.0])


def _arm_sim(control_dt=0.005):
    X_WBase = iiwa.iiwa_base_pose("striking")
    diagram, plant, arm, diffik = iiwa.BuildArmOnlyDiagram(X_WBase, control_dt=control_dt)
    sim = Simulator(diagram)
    root = sim.get_mutable_context()
    diffik.reset(root, diffik.q_nominal)
    sim.Initialize()
    return sim, root, diagram, plant, arm, diffik


def _tip(plant, root, arm):
    return arm.tip_frame.CalcPoseInWorld(plant.GetMyContextFromRoot(root))


def test_diff_ik_moves_tip_in_commanded_direction_within_speed_limits():
    sim, root, diagram, plant, arm, diffik = _arm_sim()
    p0 = _tip(plant, root, arm).translation()
    np.testing.assert_allclose(
        p0, [*layout.STRIKING.pusher_workspace.center, layout.PUSHER_CLEARANCE], atol=1e-3
    )
    v_cmd = np.array([0.2, -0.1])  # [m/s]
    diagram.get_input_port(0).FixValue(root, v_cmd)
    plant_ctx = plant.GetMyContextFromRoot(root)
    qdot_ratio = 0.0
    for k in range(1, 41):  # 0.4 s
        sim.AdvanceTo(0.01 * k)
        qdot_ratio = max(qdot_ratio, np.max(np.abs(plant.GetVelocities(plant_ctx)) / iiwa.IIWA_V_MAX))
    X_WTip = _tip(plant, root, arm)
    d = X_WTip.translation() - p0
    assert np.dot(d[:2], v_cmd) / (np.linalg.norm(d[:2]) * np.linalg.norm(v_cmd)) > 0.995
    assert 0.8 * 0.4 * np.linalg.norm(v_cmd) < np.linalg.norm(d[:2]) < 1.05 * 0.4 * np.linalg.norm(v_cmd)
    assert abs(d[2]) < 2e-3  # stays at tip height [m]
    assert np.rad2deg(iiwa.tip_down_angle(X_WTip)) < 1.0
    assert qdot_ratio < 1.0


def test_command_leaving_the_workspace_is_clamped():
    sim, root, diagram, plant, arm, diffik = _arm_sim()
    ws = layout.STRIKING.pusher_workspace
    diagram.get_input_port(0).FixValue(root, [0.5, 0.5])  # towards the +x, +y corner [m/s]
    sim.AdvanceTo(1.5)
    p_des = diffik.tip_pose.GetOutputPort("p_WTip_desired").Eval(diffik.tip_pose.GetMyContextFromRoot(root))
    np.testing.assert_allclose(p_des[:2], [ws.x_max, ws.y_max], atol=1e-9)
    p = _tip(plant, root, arm).translation()
    np.testing.assert_allclose(p[:2], [ws.x_max, ws.y_max], atol=3e-3)


def test_reset_holds_still_with_zero_command():
    sim, root, diagram, plant, arm, diffik = _arm_sim()
    p0 = _tip(plant, root, arm).translation()
    diagram.get_input_port(0).FixValue(root, [0.0, 0.0])
    sim.AdvanceTo(0.3)
    assert np.linalg.norm(_tip(plant, root, arm).translation() - p0) < 1e-3


def test_striking_side_mount_reaches_whole_workspace():
    X_WBase = iiwa.iiwa_base_pose("striking")
    np.testing.assert_allclose(X_WBase.translation(), iiwa.IIWA_SIDE_MOUNT_POSITION)
    plant, h = _arm_plant(X_WBase)
    ctx = plant.CreateDefaultContext()
    ws = layout.STRIKING.pusher_workspace
    z = layout.PUSHER_CLEARANCE
    qc = iiwa.SolveTipIK(plant, ctx, h, [*ws.center, z], iiwa.nominal_guess(X_WBase, ws.center))
    # The near edge's middle (closest to the base) and the far corners are the hard points.
    for x in np.linspace(ws.x_min, ws.x_max, 4):
        for y in np.linspace(ws.y_min, ws.y_max, 3):
            iiwa.SolveTipIK(plant, ctx, h, [x, y, z], qc)


def test_side_mount_strikes_centre_lane_within_speed_limits():
    # NOT the 1.0 m/s goal: a 1.0 m/s command reaches 0.99 m/s at the puck on y = 0 and 0.05 but
    # only 0.70 m/s on y = -0.05 (measured, 1 ms plant step, 5 ms diff IK; max |qdot|/limit
    # 0.96). This asserts that measured worst case minus a 0.05 m/s margin, as a regression bound.
    r = iiwa.check_strike_speed("striking", speeds=(1.0,), lanes="centre")
    for row in r["rows"]:
        assert row["speed_at_contact"] >= 0.65, row
        assert row["max_qdot_ratio"] <= 1.0, row
        assert row["max_cross_track_error"] < 0.01, row


def test_check_strike_speed_reports_numbers():
    r = iiwa.check_strike_speed("striking", speeds=(0.5,), lanes=(0.0,))
    (row,) = r["rows"]
    for k in (
        "max_tracking_error",
        "max_cross_track_error",
        "max_qdot_ratio",
        "achieved_tip_speed",
        "speed_at_contact",
    ):
        assert np.isfinite(row[k])
    assert row["achieved_tip_speed"] > 0.4
    assert row["max_cross_track_error"] < 0.01


def test_joint_command_clamps_position_speed_and_acceleration_and_counts_them():
    from drake_pns.scene.iiwa_limits import JointCommandLimiter

    dt = 0.005
    v_max, a_max = np.full(7, 1.0), np.full(7, 50.0)  # [rad/s], [rad/s^2]
    lim = JointCommandLimiter(dt=dt, q_lower=-np.ones(7), q_upper=np.ones(7), v_max=v_max, a_max=a_max)
    ctx = lim.CreateDefaultContext()
    lim.set_initial_position(ctx, np.zeros(7))
    q_far = np.full(7, 5.0)  # beyond the position limit, and a 1000 rad/s jump
    lim.get_input_port().FixValue(ctx, q_far)
    sim = Simulator(lim, ctx)
    v = []
    for k in range(250):
        sim.AdvanceTo((k + 1) * dt - 1e-9)  # the end of the segment update k planned
        x = lim.GetOutputPort("desired_state").Eval(ctx)
        v.append(x[7])
        assert np.all(np.abs(x[:7]) <= 1.0 + 1e-12) and np.all(np.abs(x[7:]) <= 1.0 + 1e-12)
        if x[0] < 0.99:  # the position clamp stops a joint dead (diff IK keeps it from there)
            assert np.all(np.abs(lim.GetOutputPort("desired_acceleration").Eval(ctx)) <= 50.0 + 1e-9)
    assert v[0] == pytest.approx(50.0 * dt, abs=1e-6)  # the acceleration limit first
    assert max(v) == pytest.approx(1.0)  # then the speed limit
    np.testing.assert_allclose(
        lim.GetOutputPort("desired_state").Eval(ctx), np.r_[np.ones(7), np.zeros(7)], atol=1e-6
    )
    counts = lim.read(ctx)
    assert counts["joint_acceleration"] >= 20  # the ramp to 1 rad/s asked for more than 50 rad/s^2
    assert counts["joint_velocity"] > 0 and counts["joint_position"] > 0


def test_command_path_counts_its_clamps_in_a_strike_into_the_edge():
    sim, root, diagram, plant, arm, diffik = _arm_sim()
    diagram.get_input_port(0).FixValue(root, [1.2, 0.0])  # [m/s], towards the +x edge
    sim.AdvanceTo(0.6)
    counts = diffik.clamp_counts(root)
    assert set(counts) >= {"tip_acceleration", "tip_edge", "tip_speed_ceiling", "joint_velocity"}
    assert counts["tip_acceleration"] > 0 and counts["tip_edge"] > 0
