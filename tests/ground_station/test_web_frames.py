"""The page's frames (ground_station/web/frames.py), without a browser: the plan drawn
where the formation was, each vehicle's digest, the forecast's closest approach; and
the ``serve`` options' errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from fcfca_uav.core import ParameterError
from fcfca_uav.mavlink.codec import Encoder, Parser, mav
from fcfca_uav.mavlink.frames import GeoPoint, ned_to_geodetic, to_e7
from ground_station.model import FleetModel, ModelConfig
from ground_station.web.frames import FrameBuilder, closest_approach
from ground_station.web.server import parse_map_bounds

BIN = Path(sys.executable).parent
HOME = GeoPoint(47.397742, 8.545594, 488.0)
PAD = [0.0] * 6


def _feed(model: FleetModel, data: bytes, t: float, parser=None) -> None:
    for m in (parser or Parser()).feed_datagram(data):
        model.ingest(m, ("gcs", "127.0.0.1:1"), t)


def _vehicle(model, sysid: int, north_m: float, east_m: float, t: float) -> None:
    enc = Encoder(sysid, 1)
    _feed(model, enc.message("HEARTBEAT", type=mav.MAV_TYPE_QUADROTOR, autopilot=mav.MAV_AUTOPILOT_PX4,
                             base_mode=mav.MAV_MODE_FLAG_SAFETY_ARMED, custom_mode=0, system_status=4,
                             mavlink_version=3), t)
    g = ned_to_geodetic((north_m, east_m, -20.0), HOME)
    _feed(model, enc.message("GLOBAL_POSITION_INT", time_boot_ms=0, lat=to_e7(g.lat_deg), lon=to_e7(g.lon_deg),
                             alt=int(g.alt_m * 1000), relative_alt=20000, vx=0, vy=0, vz=0, hdg=9000), t)


def _peer(model, vid: int, north_m: float, east_m: float, t: float) -> None:
    g = ned_to_geodetic((north_m, east_m, -20.0), HOME)
    _feed(model, Encoder(vid + 1, 191).message(   # a companion: its vehicle's sysid, compid 191
        "FCFCA_PEER_STATE", time_usec=0, lat=to_e7(g.lat_deg), lon=to_e7(g.lon_deg), alt=int(g.alt_m * 1000),
        vn=0.0, ve=0.0, vd=0.0, epoch=1, vehicle_id=vid, phase=0, flags=0), t)


def test_a_plan_is_drawn_where_the_formation_was_and_each_vehicle_shows_its_digest():
    model = FleetModel(ModelConfig(d_s_m=26.0))
    fb = FrameBuilder(model)
    t = 1000.0
    # vehicle 1 at the origin, vehicle 2 60 m south; companions 0 and 1 on them
    _vehicle(model, 1, 0.0, 0.0, t)
    _vehicle(model, 2, -60.0, 0.0, t)
    _peer(model, 0, 0.0, 0.0, t)
    _peer(model, 1, -60.0, 0.0, t)
    f = fb.frame(model.snapshot(t), t)
    assert f["plan"] is None and f["legs"] == []
    assert {v["sysid"]: v["formation_id"] for v in f["vehicles"]} == {1: 0, 2: 1}
    # the coordinator's plan, in the formation reference frame: the snapshot is offset by
    # (+30, +5) from where the vehicles are (only differences are meaningful)
    _feed(model, Encoder(200, 191).message(
        "FCFCA_PLAN", t_snap_usec=0, t_start_usec=0, digest=0x0123456789ABCDEF, epoch=7,
        pos_n=[30.0, -30.0] + PAD, pos_e=[5.0, 5.0] + PAD, target_n=[-30.0, 30.0] + PAD, target_e=[5.0, 5.0] + PAD,
        delta_n=[0.0, 0.0] + PAD, delta_e=[0.0, 77.0] + PAD, coordinator=0, status=0, count=2,
        vehicle_ids=[0, 1] + [0] * 6), t + 0.1)
    _feed(model, Encoder(201, 191).message("FCFCA_PLAN_ACK", digest=0x0123456789ABCDEF, epoch=7, vehicle_id=1,
                                           result=0), t + 0.2)
    f = fb.frame(model.snapshot(t + 0.3), t + 0.3)
    plan = f["plan"]
    assert plan["epoch"] == 7 and plan["status"] == "transition" and plan["digest"] == "0123456789abcdef"
    assert plan["answers"] == {"0": "accepted", "1": "accepted"}
    legs = {leg["id"]: leg for leg in plan["legs"]}
    # offset = mean(q - snapshot) = (-30, -5): vehicle 0's slot is where vehicle 2 is, and back
    assert legs[0]["from_ne_m"] == pytest.approx([0.0, 0.0], abs=0.01)
    assert legs[0]["slot_ne_m"] == pytest.approx([-60.0, 0.0], abs=0.01) and legs[0]["via_ne_m"] is None
    assert legs[1]["slot_ne_m"] == pytest.approx([0.0, 0.0], abs=0.01)
    assert legs[1]["via_ne_m"] == pytest.approx([0.0, 77.0], abs=0.01)  # slot + Δc
    v = {x["sysid"]: x for x in f["vehicles"]}
    assert v[1]["slot_ne_m"] == legs[0]["slot_ne_m"] and v[2]["via_ne_m"] == legs[1]["via_ne_m"]
    assert v[1]["digest"] == v[2]["digest"] == "0123456789abcdef"
    assert v[2]["heading_deg"] == 90.0 and v[2]["pos_ne_m"] == pytest.approx([-60.0, 0.0], abs=0.01)
    # the picture stays where it was announced when the vehicles move on
    _vehicle(model, 1, -20.0, 0.0, t + 1.0)
    f = fb.frame(model.snapshot(t + 1.0), t + 1.0)
    assert {leg["id"]: leg for leg in f["plan"]["legs"]}[0]["slot_ne_m"] == pytest.approx([-60.0, 0.0], abs=0.01)
    assert [p for p in f["vehicles"][0]["trail_ne_m"]] == [[0.0, 0.0], [-20.0, 0.0]]


def test_initial_slots_of_a_formation_file_are_anchored_at_the_mean_offset():
    model = FleetModel(ModelConfig())
    fb = FrameBuilder(model, origin=HOME, initial_slots={0: (0.0, 0.0), 1: (-60.0, 0.0)})  # the frame at HOME
    _vehicle(model, 1, 2.0, 1.0, 5.0)
    _vehicle(model, 2, -60.0, -1.0, 5.0)
    _peer(model, 0, 2.0, 1.0, 5.0)
    _peer(model, 1, -60.0, -1.0, 5.0)
    f = fb.frame(model.snapshot(5.0), 5.0)
    # mean(q - a) = (1, 0)
    assert {leg["id"]: leg["slot_ne_m"] for leg in f["legs"]} == {0: pytest.approx([1.0, 0.0], abs=0.01),
                                                                   1: pytest.approx([-59.0, 0.0], abs=0.01)}


def test_closest_approach_of_two_straight_paths():
    # the straight log: vehicle 2 flies through vehicle 1's hold, 60 m of 160 m in
    s, d = closest_approach([0.0, 0.0], [0.0, 0.0], [-60.0, 0.0], [100.0, 0.0])
    assert s == pytest.approx(0.375) and d == pytest.approx(0.0)
    # a sidestep 50 m east: closest when vehicle 2 is abeam
    s, d = closest_approach([0.0, 0.0], [0.0, 0.0], [-60.0, 50.0], [100.0, 50.0])
    assert s == pytest.approx(0.375) and d == pytest.approx(50.0)
    # moving apart: the start is the closest
    s, d = closest_approach([0.0, 0.0], [0.0, 0.0], [-30.0, 0.0], [-90.0, 0.0])
    assert s == 0.0 and d == pytest.approx(30.0)


def test_map_bounds_and_serve_options_errors(tmp_path):
    assert parse_map_bounds("47.39,8.54,47.40,8.55") == (47.39, 8.54, 47.40, 8.55)
    for bad in ("47.40,8.54,47.39,8.55", "1,2,3", "a,b,c,d", "47,8,95,9"):
        with pytest.raises(ParameterError, match="--map-bounds"):
            parse_map_bounds(bad)
    img = tmp_path / "f.png"
    img.write_bytes(b"\x89PNG")
    for args, want in ((["--map-image", str(img)], "--map-image"),
                       (["--map-image", str(tmp_path / "none.png"), "--map-bounds", "1,2,3,4"], "none.png"),
                       (["--bind", "my-host"], "--bind"),
                       (["--replay", str(tmp_path / "none.tlog")], "none.tlog"),
                       (["--port", "70000"], "--port")):
        out = subprocess.run([str(BIN / "fcfca-gcs"), "serve", *args], capture_output=True, text=True, timeout=30)
        assert out.returncode == 2, (args, out.stdout, out.stderr)
        assert want in out.stderr, (want, out.stderr)
