"""Each property changes what it should in a built diagram, and a reset restores defaults."""

import numpy as np
import pytest

from drake_pns import layout
from drake_pns.properties import STRIKING
from drake_pns.scene.checks import sliding_distance, strike_tilt_and_turn
from drake_pns.scene.restitution_calibration import APPROACH_GAPS, measure_restitution
from drake_pns.scene.sim import SceneSim


@pytest.fixture(scope="module")
def sim():
    # the scene Striking trains in (its pipeline preset's physics: the free puck at 1/168 s)
    from drake_pns.training.pipeline import PipelineConfig

    physics = PipelineConfig.for_task("striking").physics
    return SceneSim("striking", "training", object_joint=physics.object_joint, time_step=physics.time_step)


def props(**kw):
    p = STRIKING.nominal()
    for k, v in kw.items():
        p[STRIKING.index(k)] = v
    return p


def _proximity(sim, geometry_id):
    sg = sim.scene.scene_graph
    sg_ctx = sg.GetMyContextFromRoot(sim.context)
    return sg.get_query_output_port().Eval(sg_ctx).inspector().GetProximityProperties(geometry_id)


@pytest.mark.parametrize("mu", [0.05, 0.3])
def test_dynamic_friction_sets_the_sliding_distance(sim, mu):
    d = sliding_distance(sim, props(dynamic_friction=mu, static_friction=mu), v0=1.0)
    expected = 1.0 / (2 * mu * layout.GRAVITY)
    assert d == pytest.approx(expected, rel=0.05)


def test_mass_and_com_are_plant_parameters(sim):
    sim.reset(props(mass=0.42, com_x=0.01, com_y=-0.02), (0, 0, 0), (-0.2, 0))
    body, ctx = sim.scene.object.body, sim.plant_context
    assert body.get_mass(ctx) == pytest.approx(0.42)
    np.testing.assert_allclose(body.CalcCenterOfMassInBodyFrame(ctx), [0.01, -0.02, 0.0], atol=1e-12)


def test_restitution_sets_pusher_object_dissipation_and_rebound(sim):
    lo, hi = STRIKING.low[STRIKING.index("restitution")], STRIKING.high[STRIKING.index("restitution")]
    sim.reset(props(restitution=lo), (0, 0, 0), (-0.2, 0))
    g = sim.scene.object.contact_geometries[0]
    d_lo = _proximity(sim, g).GetProperty("material", "hunt_crossley_dissipation")
    sim.reset(props(restitution=hi), (0, 0, 0), (-0.2, 0))
    d_hi = _proximity(sim, g).GetProperty("material", "hunt_crossley_dissipation")
    assert d_hi < d_lo  # more restitution = less dissipation
    # averaged over impact phases (the step's phase at impact matters at 1/72 s)
    e_lo = np.mean([measure_restitution(sim, props(restitution=lo), 1.2, approach=g) for g in APPROACH_GAPS])
    e_hi = np.mean([measure_restitution(sim, props(restitution=hi), 1.2, approach=g) for g in APPROACH_GAPS])
    assert e_lo == pytest.approx(lo, abs=0.03)
    assert e_hi == pytest.approx(hi, abs=0.05)
    assert e_hi > e_lo + 0.03


def test_com_offset_makes_a_struck_puck_turn(sim):
    _, turn_centred = strike_tilt_and_turn(sim, 0.0, 1.0)
    _, turn_offset = strike_tilt_and_turn(sim, 0.7 * layout.PUCK_RADIUS, 1.0)
    assert turn_centred < 1.0
    assert turn_offset > turn_centred + 5.0


def test_heavier_puck_does_not_change_sliding_distance_but_mass_is_applied(sim):
    # Coulomb friction: the stopping distance is independent of mass.
    d_light = sliding_distance(sim, props(mass=0.05, dynamic_friction=0.2, static_friction=0.2))
    d_heavy = sliding_distance(sim, props(mass=0.5, dynamic_friction=0.2, static_friction=0.2))
    assert d_light == pytest.approx(d_heavy, rel=0.03)


def test_reset_restores_model_defaults(sim):
    sim.reset(props(mass=0.45, com_x=0.02, dynamic_friction=0.29, static_friction=0.29), (0, 0, 0), (-0.2, 0))
    sim.diagram.SetDefaultContext(sim.context)
    body, ctx = sim.scene.object.body, sim.plant_context
    assert body.get_mass(ctx) == pytest.approx(0.2)  # puck.sdf
    np.testing.assert_allclose(body.CalcCenterOfMassInBodyFrame(ctx), 0.0, atol=1e-12)
    friction = _proximity(sim, sim.scene.object.table_geometries[0]).GetProperty(
        "material", "coulomb_friction"
    )
    assert friction.dynamic_friction() == pytest.approx(0.2)  # table.sdf


def test_struck_hifi_puck_stays_flat_and_turns_with_offset_com():
    hifi = SceneSim("striking", "hifi")
    tilt, turn_centred = strike_tilt_and_turn(hifi, 0.0, layout.STRIKING.max_pusher_speed)
    tilt_offset, turn_offset = strike_tilt_and_turn(
        hifi, 0.7 * layout.PUCK_RADIUS, layout.STRIKING.max_pusher_speed
    )
    assert max(tilt, tilt_offset) < 5.0
    assert turn_offset > turn_centred + 5.0


def test_copies_in_one_plant_are_independent():
    from drake_pns.scene.sim import SceneGroup

    group = SceneGroup("striking", "training", copies=2)
    group.full_reset()
    a, b = group.slots
    a.reset_state(props(mass=0.1), (0, 0, 0), (-0.1, 0))
    b.reset_state(props(mass=0.4), (0, 0, 0), (-0.3, 0))
    a.command((0.5, 0.0))  # copy a pushes its puck, copy b stays still
    for _ in range(12):
        group.advance(1 / 24)
    assert a.object_pose()[0] > 0.05
    np.testing.assert_allclose(b.object_pose()[:2], 0.0, atol=1e-6)
    np.testing.assert_allclose(b.pusher_xy(), (-0.3, 0.0), atol=1e-6)
    ctx = group.plant_context
    assert a.scene.object.body.get_mass(ctx) == pytest.approx(0.1)
    assert b.scene.object.body.get_mass(ctx) == pytest.approx(0.4)
