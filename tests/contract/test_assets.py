"""Generated files stay in step with their sources."""

import xml.etree.ElementTree as ET

import pytest

from sitl.airframe import M300
from sitl.vehicle_urdf import asset_path, render_assets


@pytest.mark.parametrize("path", list(render_assets()), ids=lambda p: p.name)
def test_urdf_assets_are_current(path):
    assert path.read_text() == render_assets()[path], "run: python -m sitl.vehicle_urdf"


def test_urdf_body_matches_airframe_constants():
    root = ET.parse(asset_path(payload=True)).getroot()
    masses = {link.get("name"): float(link.find("inertial/mass").get("value")) for link in root.iter("link")}
    assert masses["body"] == pytest.approx(M300.body_mass_kg)
    assert masses["payload"] == pytest.approx(M300.arm_mass_kg + M300.package_mass_kg)
    inertia = root.find("link[@name='body']/inertial/inertia")
    assert float(inertia.get("ixx")) == pytest.approx(M300.body_ixx)
    assert float(inertia.get("izz")) == pytest.approx(M300.body_izz)
