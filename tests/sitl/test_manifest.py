"""Manifest values: what a vehicle config shows of itself."""

from __future__ import annotations


def test_the_signing_key_never_appears_in_a_vehicle_repr():
    from sitl.geodesy import GeodeticPoint
    from sitl.manifest import VehicleConfig

    key = "ab" * 32
    text = repr(
        VehicleConfig(name="v", system_id=1, port=14540, home=GeodeticPoint(52.0, 13.0, 40.0), signing_key_hex=key)
    )
    assert key not in text
