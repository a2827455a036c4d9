"""Geodetic <-> NED frames and MAVLink scalings (fcfca_uav.mavlink.frames)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcfca_uav.mavlink import frames
from fcfca_uav.mavlink.frames import (
    GeoPoint,
    ardupilot_flat_ned_m,
    from_cm,
    from_e7,
    from_mm,
    geodetic_to_ned_m,
    geodetic_to_ned_m_many,
    ned_between_m,
    ned_to_geodetic,
    ned_to_geodetic_many,
    to_cm,
    to_e7,
    to_mm,
)

CANBERRA = GeoPoint(-35.363261, 149.165230, 584.0)  # vehicle 1's home in the logs

# WGS-84, for an independent check of the metres-per-degree
_A = 6378137.0
_F = 1.0 / 298.257223563
_E2 = _F * (2.0 - _F)


def _meridian_radius_m(lat_deg: float) -> float:
    s = math.sin(math.radians(lat_deg))
    return _A * (1.0 - _E2) / (1.0 - _E2 * s * s) ** 1.5


def _prime_vertical_radius_m(lat_deg: float) -> float:
    s = math.sin(math.radians(lat_deg))
    return _A / math.sqrt(1.0 - _E2 * s * s)


# ------------------------------------------------------------------- GeoPoint


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(lat_deg=90.0001, lon_deg=0.0, alt_m=0.0), "lat_deg"),
        (dict(lat_deg=-91.0, lon_deg=0.0, alt_m=0.0), "lat_deg"),
        (dict(lat_deg=0.0, lon_deg=180.5, alt_m=0.0), "lon_deg"),
        (dict(lat_deg=0.0, lon_deg=-181.0, alt_m=0.0), "lon_deg"),
        (dict(lat_deg=math.nan, lon_deg=0.0, alt_m=0.0), "lat_deg"),
        (dict(lat_deg=0.0, lon_deg=math.inf, alt_m=0.0), "lon_deg"),
        (dict(lat_deg=0.0, lon_deg=0.0, alt_m=math.nan), "alt_m"),
        (dict(lat_deg="north", lon_deg=0.0, alt_m=0.0), "lat_deg"),
        (dict(lat_deg=True, lon_deg=0.0, alt_m=0.0), "lat_deg"),
    ],
)
def test_geopoint_rejects_bad_values_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        GeoPoint(**kwargs)


def test_geopoint_accepts_the_bounds_and_is_frozen():
    p = GeoPoint(90.0, -180.0, -400.0)
    assert (p.lat_deg, p.lon_deg, p.alt_m) == (90.0, -180.0, -400.0)
    with pytest.raises(AttributeError):
        p.lat_deg = 0.0  # type: ignore[misc]


# ------------------------------------------------------------- known offsets


def test_a_ten_thousandth_of_a_degree_of_latitude_is_11_1_m_north_at_canberra():
    ned = geodetic_to_ned_m(CANBERRA.lat_deg + 1e-4, CANBERRA.lon_deg, CANBERRA.alt_m, CANBERRA)
    # arc length at the point's height above the ellipsoid: (M + h) dphi
    expected = math.radians(1e-4) * (_meridian_radius_m(CANBERRA.lat_deg) + CANBERRA.alt_m)
    assert 11.08 < ned[0] < 11.10
    assert ned[0] == pytest.approx(expected, abs=1e-4)
    assert abs(ned[1]) < 1e-6
    assert abs(ned[2]) < 1e-4  # curvature drop over 11 m is ~10 µm


def test_a_ten_thousandth_of_a_degree_of_longitude_is_east_scaled_by_cos_lat():
    ned = geodetic_to_ned_m(CANBERRA.lat_deg, CANBERRA.lon_deg + 1e-4, CANBERRA.alt_m, CANBERRA)
    lat = math.radians(CANBERRA.lat_deg)
    expected = math.radians(1e-4) * (_prime_vertical_radius_m(CANBERRA.lat_deg) + CANBERRA.alt_m) * math.cos(lat)
    assert ned[1] == pytest.approx(expected, abs=1e-4)
    assert 9.0 < ned[1] < 9.1
    assert abs(ned[0]) < 1e-5


def test_altitude_maps_to_minus_down():
    ned = geodetic_to_ned_m(CANBERRA.lat_deg, CANBERRA.lon_deg, CANBERRA.alt_m + 20.0, CANBERRA)
    np.testing.assert_allclose(ned, [0.0, 0.0, -20.0], atol=1e-6)


def test_the_origin_maps_to_zero():
    np.testing.assert_allclose(ned_between_m(CANBERRA, CANBERRA), np.zeros(3), atol=1e-9)


def test_tangent_plane_drop_at_10_km():
    # a point 10 km north at the origin's altitude lies below the tangent plane by
    # about d^2 / (2 R): the frame is the exact tangent plane, not a flat-earth map.
    p = ned_to_geodetic((10_000.0, 0.0, 0.0), CANBERRA)
    ned = geodetic_to_ned_m(p.lat_deg, p.lon_deg, CANBERRA.alt_m, CANBERRA)
    r = math.sqrt(_meridian_radius_m(CANBERRA.lat_deg) * _prime_vertical_radius_m(CANBERRA.lat_deg))
    assert ned[2] == pytest.approx(10_000.0**2 / (2 * r), rel=0.01)


# ---------------------------------------------------------------- round trips


@pytest.mark.parametrize(
    "ned",
    [
        (10_000.0, 0.0, 0.0),
        (0.0, 10_000.0, 0.0),
        (-7_071.0, -7_071.0, -450.0),
        (3_000.0, -9_000.0, 584.0),
    ],
)
def test_round_trip_within_1_mm_at_10_km(ned):
    p = ned_to_geodetic(ned, CANBERRA)
    back = geodetic_to_ned_m(p.lat_deg, p.lon_deg, p.alt_m, CANBERRA)
    assert np.max(np.abs(back - np.asarray(ned))) < 1e-3


@settings(max_examples=60, deadline=None)
@given(
    lat=st.floats(-85.0, 85.0),
    lon=st.floats(-180.0, 180.0),
    n=st.floats(-10_000.0, 10_000.0),
    e=st.floats(-10_000.0, 10_000.0),
    d=st.floats(-15_000.0, 500.0),
)
def test_round_trip_property(lat, lon, n, e, d):
    origin = GeoPoint(lat, lon, 100.0)
    p = ned_to_geodetic((n, e, d), origin)
    assert -180.0 <= p.lon_deg <= 180.0
    back = geodetic_to_ned_m(p.lat_deg, p.lon_deg, p.alt_m, origin)
    assert np.max(np.abs(back - np.array([n, e, d]))) < 1e-3


def test_round_trip_across_the_antimeridian_keeps_longitude_in_range():
    origin = GeoPoint(10.0, 179.99, 0.0)
    p = ned_to_geodetic((0.0, 5_000.0, 0.0), origin)
    assert -180.0 <= p.lon_deg < -179.9
    back = geodetic_to_ned_m(p.lat_deg, p.lon_deg, p.alt_m, origin)
    assert np.max(np.abs(back - [0.0, 5_000.0, 0.0])) < 1e-3


def test_vectorised_versions_agree_with_the_scalar_ones():
    rng = np.random.default_rng(3)
    ned = rng.uniform(-5_000.0, 5_000.0, size=(50, 3))
    geo = ned_to_geodetic_many(ned, CANBERRA)
    assert geo.shape == (50, 3)
    for i in (0, 17, 49):
        p = ned_to_geodetic(ned[i], CANBERRA)
        np.testing.assert_allclose(geo[i], [p.lat_deg, p.lon_deg, p.alt_m], rtol=0, atol=1e-9)
    back = geodetic_to_ned_m_many(geo[:, 0], geo[:, 1], geo[:, 2], CANBERRA)
    assert back.shape == (50, 3)
    assert np.max(np.abs(back - ned)) < 1e-3


def test_vectorised_input_is_validated():
    with pytest.raises(ValueError, match="lat_deg"):
        geodetic_to_ned_m_many([91.0], [0.0], [0.0], CANBERRA)
    with pytest.raises(ValueError, match="lat_deg/lon_deg/alt_m"):
        geodetic_to_ned_m_many([1.0, 2.0], [0.0], [0.0], CANBERRA)
    with pytest.raises(ValueError, match="pos_ned_m"):
        ned_to_geodetic_many(np.zeros((4, 2)), CANBERRA)
    with pytest.raises(ValueError, match="pos_ned_m"):
        ned_to_geodetic((1.0, 2.0), CANBERRA)
    with pytest.raises(ValueError, match="pos_ned_m"):
        ned_to_geodetic((1.0, math.nan, 0.0), CANBERRA)


# ------------------------------------------------------------ MAVLink scalings


def test_e7_mm_cm_scalings():
    assert to_e7(-35.363261) == -353632610
    assert from_e7(-353632610) == pytest.approx(-35.363261, abs=1e-12)
    assert to_e7(180.0) == 1_800_000_000
    assert to_mm(584.09) == 584090
    assert from_mm(584090) == pytest.approx(584.09)
    assert to_cm(-1.234) == -123
    assert from_cm(-123) == pytest.approx(-1.23)
    assert to_mm(0.0004) == 0 and to_mm(0.0006) == 1  # nearest, not truncation


def test_scalings_reject_what_does_not_fit():
    with pytest.raises(ValueError, match="int32"):
        to_mm(3_000_000.0)  # 3e9 mm > int32
    with pytest.raises(ValueError, match="deg"):
        to_e7(math.nan)
    with pytest.raises(ValueError, match="value_e7"):
        from_e7(1.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="value_mm"):
        from_mm(True)  # type: ignore[arg-type]


def test_geopoint_mavlink_round_trip_is_within_the_e7_quantum():
    p = GeoPoint(-35.36326123, 149.16523049, 584.0904)
    q = GeoPoint.from_mavlink(*p.to_mavlink())
    ned = ned_between_m(p, q)
    assert np.max(np.abs(ned)) < 0.011  # 1e-7 deg of latitude is 1.1 cm


# --------------------------------------------- the flight logs (real ArduPilot)


def _tlog_messages(path: Path, wanted: set[str]):
    """(timestamp_us, message) for each wanted message of a tlog, read with the
    project's tlog reader."""
    from fcfca_uav.mavlink.tlog import read_messages

    for t_s, msg in read_messages(path.read_bytes()):
        if msg.get_type() in wanted:
            yield round(t_s * 1e6), msg


@pytest.fixture(scope="module")
def straight_log(shared_data):
    path = shared_data / "arducopter-swap-straight.tlog"
    return list(_tlog_messages(path, {"HOME_POSITION", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"}))


def _homes(log):
    homes = {}
    for _, m in log:
        if m.get_type() == "HOME_POSITION":
            homes.setdefault(m.get_srcSystem(), GeoPoint.from_mavlink(m.latitude, m.longitude, m.altitude))
    return homes


def test_log_homes_match_the_readme(straight_log):
    homes = _homes(straight_log)
    h1, h2 = homes[1], homes[2]
    assert (h1.lat_deg, h1.lon_deg) == pytest.approx((-35.363261, 149.165230), abs=1e-6)
    assert h1.alt_m == pytest.approx(584.0, abs=0.5)
    ned = ned_between_m(h1, h2)
    # "vehicle 2 home 60 m south": 60 m in ArduPilot's spherical metres, which is
    # 59.80 m on the WGS-84 ellipsoid (see ardupilot_flat_ned_m).
    assert ned[0] == pytest.approx(-59.80, abs=0.01)
    assert abs(ned[1]) < 0.01 and abs(ned[2]) < 0.01
    flat = ardupilot_flat_ned_m(h2.lat_deg, h2.lon_deg, h2.alt_m, h1)
    assert flat[0] == pytest.approx(-60.0, abs=0.01)


def test_log_local_positions_are_ardupilots_flat_earth_offsets_from_home(straight_log):
    """GLOBAL_POSITION_INT and LOCAL_POSITION_NED with the same time_boot_ms: our
    WGS-84 NED matches within the degE7 quantum while the vehicle stays near home,
    and over vehicle 2's 160 m trip it differs from ArduPilot's LOCAL_POSITION_NED by
    ArduPilot's 0.34 % spherical scaling, which ardupilot_flat_ned_m reproduces."""
    homes = _homes(straight_log)
    glob, loc, pairs = {}, {}, []
    for _, m in straight_log:
        t = m.get_type()
        if t == "HOME_POSITION":
            continue
        key = (m.get_srcSystem(), m.time_boot_ms)
        (glob if t == "GLOBAL_POSITION_INT" else loc)[key] = m
        if key in glob and key in loc:
            pairs.append((key[0], glob.pop(key), loc.pop(key)))
    assert len(pairs) > 1000
    worst_wgs = {1: 0.0, 2: 0.0}
    worst_flat = 0.0
    far = 0.0
    for sid, g, l in pairs:
        home = homes[sid]
        args = (from_e7(g.lat), from_e7(g.lon), from_mm(g.alt), home)
        local = np.array([l.x, l.y, l.z])
        wgs = geodetic_to_ned_m(*args)
        flat = ardupilot_flat_ned_m(*args)
        worst_wgs[sid] = max(worst_wgs[sid], float(np.max(np.abs(wgs - local))))
        worst_flat = max(worst_flat, float(np.max(np.abs(flat - local))))
        if sid == 2:
            far = max(far, abs(l.x))
            if abs(l.x) > 100.0:
                ratio = l.x / wgs[0]
                assert ratio == pytest.approx(
                    frames.ARDUPILOT_LATLON_TO_M
                    / (math.radians(1e-7) * (_meridian_radius_m(home.lat_deg) + home.alt_m)),
                    abs=2e-4,
                )
    assert far > 150.0
    assert worst_wgs[1] < 0.02  # vehicle 1 hardly moves horizontally
    assert 0.3 < worst_wgs[2] < 0.7  # 0.34 % of 160 m
    assert worst_flat < 0.02
