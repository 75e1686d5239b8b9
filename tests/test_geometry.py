"""hexfault.geometry copies the simulator's hexapod.xml: every number checked against it."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import pytest
from support import REPO

from hexfault import geometry

XML = REPO / "services" / "simulator" / "hexapod.xml"


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split()]


def test_geometry_matches_the_simulator_model():
    root = ET.parse(XML).getroot()
    torso = root.find(".//body[@name='torso']")
    assert _floats(torso.get("pos"))[2] == pytest.approx(geometry.BODY_START_HEIGHT_M)
    box = torso.find("geom[@name='torso']")
    assert tuple(_floats(box.get("size"))) == pytest.approx(geometry.BODY_HALF_SIZE_M)
    for k, (x, y, yaw) in enumerate(geometry.LEG_MOUNTS):
        leg = torso.find(f"body[@name='leg{k}']")
        assert _floats(leg.get("pos")) == pytest.approx([x, y, 0.0]), k
        assert _floats(leg.get("euler"))[2] == pytest.approx(yaw), k
        coxa = leg.find(f"body[@name='coxa{k}']")
        femur = coxa.find(f"body[@name='femur{k}']")
        tibia = femur.find(f"body[@name='tibia{k}']")
        assert _floats(femur.get("pos"))[0] == pytest.approx(geometry.COXA_M)
        assert _floats(tibia.get("pos"))[0] == pytest.approx(geometry.FEMUR_M)
        assert _floats(tibia.find("geom[@name]").get("pos"))[2] == pytest.approx(-geometry.TIBIA_M)
    foot = root.find(".//default[@class='foot']/geom")
    assert _floats(foot.get("size"))[0] == pytest.approx(geometry.FOOT_RADIUS_M)


def test_leg_points_at_zero_and_bent():
    mount, femur, tibia, foot = geometry.leg_points(1)  # L-middle points along +y
    assert mount == pytest.approx((0.0, 0.10, 0.0))
    assert femur == pytest.approx((0.0, 0.10 + geometry.COXA_M, 0.0), abs=1e-4)
    assert foot == pytest.approx((0.0, 0.10 + geometry.COXA_M + geometry.FEMUR_M,
                                  -geometry.TIBIA_M), abs=1e-4)
    # A femur raised by -45 deg lifts the knee; link lengths are kept.
    pts = geometry.leg_points(4, (0.3, -math.pi / 4, 0.2))
    lengths = [math.dist(a, b) for a, b in zip(pts, pts[1:], strict=False)]
    assert lengths == pytest.approx([geometry.COXA_M, geometry.FEMUR_M, geometry.TIBIA_M])
    assert pts[2][2] > 0
