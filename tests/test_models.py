"""The model files in models/ agree with the numbers in drake_pns.layout (read from the SDF text,
no Drake)."""

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from drake_pns import layout
from drake_pns.tasks import TASKS

MODELS = Path(__file__).resolve().parents[1] / "models"


def _model(file):
    """The SDF's root element; Drake's `drake:` tags carry no namespace declaration, so they are
    renamed `drake_` for the XML parser."""
    return ET.fromstring(re.sub(r"<(/?)drake:", r"<\1drake_", (MODELS / file).read_text()))


def _link(file, link):
    root = _model(file)
    (found,) = [e for e in root.iter("link") if e.get("name") == link]
    return found


def _floats(text):
    return [float(v) for v in text.split()]


def _collision(file, link):
    """(geometry element, pose [x y z r p y]) of the link's one collision."""
    (collision,) = _link(file, link).findall("collision")
    pose = collision.find("pose")
    return collision.find("geometry"), _floats(pose.text) if pose is not None else [0.0] * 6


def _cylinder(geometry):
    c = geometry.find("cylinder")
    return float(c.find("radius").text), float(c.find("length").text)


def test_table_slab_matches_table_size_with_its_top_at_z0():
    geometry, pose = _collision("table.sdf", "table_top")
    size = _floats(geometry.find("box/size").text)
    assert size == pytest.approx(layout.TABLE_SIZE)
    assert pose[2] + 0.5 * size[2] == pytest.approx(0.0)


@pytest.mark.parametrize("name", list(TASKS))
def test_each_tasks_object_model_matches_its_shape(name):
    shape = TASKS[name].object
    assert _model(shape.model_file).find("model").get("name") == shape.body
    geometry, pose = _collision(shape.model_file, shape.body)
    assert pose[:3] == [0.0, 0.0, 0.0]  # centred on the body frame
    if shape.kind == "cylinder":
        assert _cylinder(geometry) == pytest.approx(shape.size)
    else:
        assert _floats(geometry.find("box/size").text) == pytest.approx(shape.size)


def test_puck_and_box_sizes_are_the_layout_constants():
    assert TASKS["striking"].object.size == (layout.PUCK_RADIUS, layout.PUCK_HEIGHT)
    assert TASKS["edge_pushing"].object.size == layout.BOX_SIZE


def test_planar_pusher_matches_radius_length_and_clearance():
    geometry, pose = _collision("planar_pusher.sdf", "pusher")
    radius, length = _cylinder(geometry)
    assert (radius, length) == pytest.approx((layout.PUSHER_RADIUS, layout.PUSHER_LENGTH))
    assert pose[2] - 0.5 * length == pytest.approx(layout.PUSHER_CLEARANCE)  # bottom above the table


def test_iiwa_pusher_rod_has_the_pusher_radius():
    geometry, _ = _collision("iiwa14_pusher.sdf", "pusher")
    assert _cylinder(geometry)[0] == pytest.approx(layout.PUSHER_RADIUS)


def test_no_model_comes_from_outside_models_dir():
    """Every model the library parses lives in models/ (the brief: nothing from the drake wheel or
    a download); a `package://` URL other than our own would load a model written elsewhere."""
    library = Path(__file__).resolve().parents[1] / "drake_pns"
    urls = {
        (path.name, url)
        for path in library.rglob("*.py")
        for url in re.findall(r"package://([A-Za-z0-9_]+)/", path.read_text())
    }
    assert {url for _, url in urls} <= {"drake_pns"}, sorted(urls)
    text = (MODELS / "cartpole.sdf").read_text()
    assert "CartSlider" in text and "PolePin" in text


def test_cartpole_pole_is_a_point_mass_half_a_metre_from_its_pin():
    from drake_pns.scene.cartpole import POLE_LENGTH

    pin = _floats(
        [j for j in _model("cartpole.sdf").iter("joint") if j.get("name") == "PolePin"][0].find("pose").text
    )
    assert pin[:3] == [0.0, 0.0, POLE_LENGTH]
    assert _floats(_link("cartpole.sdf", "Pole").find("pose").text)[:3] == [0.0, 0.0, -POLE_LENGTH]
