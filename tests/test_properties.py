import math

import numpy as np
import pytest

from drake_pns import layout
from drake_pns.properties import CARTPOLE, EDGE_PUSHING, STRIKING, PropertyError, property_set


def test_striking_ranges_follow_the_paper_table():
    lo, hi = dict(zip(STRIKING.names, STRIKING.low)), dict(zip(STRIKING.names, STRIKING.high))
    assert (lo["static_friction"], hi["static_friction"]) == (0.05, 0.3)
    assert (lo["dynamic_friction"], hi["dynamic_friction"]) == (0.05, 0.3)
    assert (lo["mass"], hi["mass"]) == (0.02, 0.5)
    assert hi["com_x"] == pytest.approx(0.7 * layout.PUCK_RADIUS)
    assert CARTPOLE.names == ("cart_friction", "pole_friction", "cart_mass", "pole_mass")


def test_sampling_is_seeded_and_in_range():
    a = STRIKING.sample(np.random.default_rng(3), 2000)
    b = STRIKING.sample(np.random.default_rng(3), 2000)
    np.testing.assert_array_equal(a, b)
    STRIKING.check(a)  # raises if any sample is out of range
    r = np.hypot(a[:, STRIKING.index("com_x")], a[:, STRIKING.index("com_y")])
    assert r.max() <= STRIKING.com_radius_max + 1e-12
    # distance is uniform on [0, 0.7 r]: its mean is 0.35 r
    assert r.mean() == pytest.approx(0.5 * STRIKING.com_radius_max, rel=0.05)
    mu = a[:, STRIKING.index("dynamic_friction")]
    assert mu.mean() == pytest.approx(0.175, abs=0.01)


def test_normalisation_maps_range_to_unit_interval_and_back():
    for pset in (STRIKING, EDGE_PUSHING, CARTPOLE):
        np.testing.assert_allclose(pset.normalize(pset.low), -1.0)
        np.testing.assert_allclose(pset.normalize(pset.high), 1.0)
        x = pset.sample(np.random.default_rng(0), 10)
        np.testing.assert_allclose(pset.denormalize(pset.normalize(x)), x)


def test_out_of_range_value_names_the_property():
    v = STRIKING.nominal()
    v[STRIKING.index("mass")] = -0.1
    with pytest.raises(PropertyError, match="mass=-0.1"):
        STRIKING.check(v)
    v = STRIKING.nominal()
    v[STRIKING.index("com_x")] = v[STRIKING.index("com_y")] = 0.9 * STRIKING.com_radius_max
    with pytest.raises(PropertyError, match="CoM distance"):
        STRIKING.check(v)


def test_mapping_rejects_unknown_and_missing_names():
    good = STRIKING.to_mapping(STRIKING.nominal())
    np.testing.assert_allclose(STRIKING.from_mapping(good), STRIKING.nominal())
    with pytest.raises(PropertyError, match="unknown property 'frictoin'"):
        STRIKING.from_mapping({**good, "frictoin": 0.1})
    del good["mass"]
    with pytest.raises(PropertyError, match="missing"):
        STRIKING.from_mapping(good)
    with pytest.raises(PropertyError, match="unknown task"):
        property_set("juggling")


def test_strike_geometry_is_reachable_and_target_beyond_workspace():
    L = layout.STRIKING
    release_x = L.pusher_workspace.x_max + layout.PUCK_RADIUS + layout.PUSHER_RADIUS
    near_edge = L.target_center[0] - L.target_half_size
    assert near_edge > release_x  # the target lies beyond where the pusher can carry the puck
    hardest = math.sqrt(2 * 0.3 * layout.GRAVITY * (L.target_center[0] - release_x))
    assert hardest <= L.max_pusher_speed
