"""Fuzz the ground station's receive path: the real Station loop on a real UDP link.

A :class:`~ground_station.station.Station` listens on ``udpin:127.0.0.1:0`` with its
:class:`~ground_station.model.FleetModel`; the test first plays a formation for it
(two PX4 fixed-wing vehicles, sysids 1 and 2, 60 m apart, with their companions'
FCFCA_STATUS / FCFCA_PEER_STATE), then sends one hostile datagram per example over
UDP and runs ``Station.step`` (split, record, parse, verify, ingest) and
``FleetModel.snapshot``. Inputs: random bytes, valid packets truncated / bit-flipped /
spliced, valid-CRC messages whose fields range over their whole wire type.

Properties, per input:

* no exception escapes ``step`` or ``snapshot``; the snapshot is strict JSON (what
  ``fcfca-gcs watch --json`` prints: no NaN, no Infinity);
* an input that does not decode changes no vehicle, companion or plan (it is only
  counted as a bad packet of the link);
* a rejected position (off the globe, or 0/0 = no fix) leaves the vehicle's position
  as it was; a breach alert is only ever raised for a pair of fresh fixes closer than
  d_s, and every alert names a vehicle, pair, link or companion that is in the view;
* with a formation key, nothing unsigned or wrongly signed changes the view, and it
  is counted (``signing_rejected``) with an alert.

The model is rebuilt for every example from the same recorded warm-up, so each
example starts from the same view.
"""

from __future__ import annotations

import copy
import json
import math
import os
import select
import socket
import time

import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from fcfca_uav.mavlink import modes
from fcfca_uav.mavlink.codec import Encoder, Parser, build, mav
from fcfca_uav.mavlink.frames import GeoPoint, ned_to_geodetic
from ground_station.links import UdpLink
from ground_station.model import AlertKind, FleetModel, ModelConfig
from ground_station.station import Station

from fuzzkit import float_field, fuzz_settings, int_field, message_fields, mutate_packet

ORIGIN = GeoPoint(30.0, 120.0, 0.0)
SLOTS = {1: (0.0, 0.0), 2: (-60.0, 0.0)}       # autopilot sysid -> [north, east] m
FORMATION_ID = {1: 0, 2: 1}
KEY = bytes(range(32))
MESSAGES = ("HEARTBEAT", "GLOBAL_POSITION_INT", "VFR_HUD", "FCFCA_STATUS", "FCFCA_PEER_STATE", "FCFCA_PLAN",
            "FCFCA_PLAN_ACK", "FCFCA_FORMATION_COMMAND", "STATUSTEXT", "SYS_STATUS", "COMMAND_ACK",
            "LOCAL_POSITION_NED")


def geo(sysid: int) -> tuple[int, int, int]:
    n, e = SLOTS[sysid]
    return ned_to_geodetic((n, e, -450.0), ORIGIN).to_mavlink()


def warmup(key: bytes | None) -> list[bytes]:
    """The formation as the station hears it: heartbeats, fixes, companion messages."""
    out = []
    enc = modes.encode_mode(modes.AutopilotFamily.PX4, modes.VehicleClass.FIXED_WING, modes.FlightMode.OFFBOARD,
                            armed=True)
    now = time.time() if key else None
    for sysid in SLOTS:
        lat, lon, alt = geo(sysid)
        ap = Encoder(sysid, 1, signing_key=key, link_id=sysid)
        comp = Encoder(199 + sysid, 191, signing_key=key, link_id=10 + sysid)
        out.append(ap.message("HEARTBEAT", now, type=mav.MAV_TYPE_FIXED_WING, autopilot=mav.MAV_AUTOPILOT_PX4,
                              base_mode=enc.base_mode, custom_mode=enc.custom_mode,
                              system_status=mav.MAV_STATE_ACTIVE, mavlink_version=3))
        out.append(ap.message("GLOBAL_POSITION_INT", now, time_boot_ms=1000, lat=lat, lon=lon, alt=alt,
                              relative_alt=450_000, vx=2750, vy=0, vz=0, hdg=0))
        out.append(comp.message("FCFCA_PEER_STATE", now, time_usec=1_000_000, lat=lat, lon=lon, alt=alt, vn=27.5,
                                ve=0.0, vd=0.0, epoch=0, vehicle_id=FORMATION_ID[sysid], phase=0, flags=7))
        out.append(comp.message("FCFCA_STATUS", now, time_usec=1_000_000, epoch=0, plan_epoch=0,
                                min_distance_m=60.0, scale=0.0, loop_dt_ms=1.0, vehicle_id=FORMATION_ID[sysid],
                                phase=0, flags=7, autopilot=mav.MAV_AUTOPILOT_PX4, stale_mask=0, ack_mask=0))
    return out


class Rig:
    """A Station on a loopback link, and the sockets that talk to it."""

    def __init__(self, key: bytes | None = None) -> None:
        self.key = key
        self.link = UdpLink("udpin:127.0.0.1:0", name="gcs")
        self.station = Station([self.link], FleetModel(ModelConfig(d_s_m=26.0)), key=key, heartbeat_hz=0)
        self.addr = ("127.0.0.1", self.link.local_port)
        self.vehicles = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicles.bind(("127.0.0.1", 0))
        self.stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.stranger.bind(("127.0.0.1", 0))
        for data in warmup(key):
            self._send_and_step(data, self.vehicles)
        m = self.station.model
        assert set(m.vehicles) == {1, 2} and set(m.companions) == {0, 1}
        assert m.vehicles[1].lat_deg is not None and m.vehicles[2].formation_id == 1
        self.base = copy.deepcopy(m)
        self.parsers = dict(self.station._parsers)

    def _send_and_step(self, data: bytes, sock: socket.socket) -> None:
        sock.sendto(data, self.addr)
        r, _, _ = select.select([self.link.sock], [], [], 1.0)
        assert r, "the datagram never arrived"
        n = self.link.datagrams_in
        while self.link.datagrams_in == n:
            self.station.step(0.05)

    def deliver(self, data: bytes, sock: socket.socket | None = None):
        """A fresh copy of the warmed-up model, one datagram; returns (before, after)."""
        m = copy.deepcopy(self.base)
        self.station.model = m
        before = view(m)
        self._send_and_step(data, sock or self.vehicles)
        snap = m.snapshot(time.time())
        json.dumps(snap.as_dict(), allow_nan=False)          # strict JSON, as `watch --json` prints
        check_alerts(snap)
        return before, view(m), snap

    def close(self) -> None:
        self.station.close()
        self.vehicles.close()
        self.stranger.close()


def view(m: FleetModel):
    """What the view shows about vehicles, companions and plans (no counters)."""
    veh = {s: (v.mav_type, v.autopilot, v.mode, v.armed, v.lat_deg, v.lon_deg, v.alt_m, v.vel_ned_mps,
               v.heading_deg, v.last_position_s, v.last_heartbeat_s, v.formation_id)
           for s, v in m.vehicles.items()}
    comps = {k: {f: c[f] for f in ("phase", "epoch", "plan_epoch", "flags", "ack", "vehicle_sysid",
                                   "min_distance_m")} for k, c in m.companions.items()}
    return repr((veh, comps, m.plans, m.acks, m.max_epoch, m.origin))


def check_alerts(snap) -> None:
    pairs = {f"{p.a}-{p.b}": p for p in snap.pairs}
    subjects = ({str(v["sysid"]) for v in snap.vehicles} | set(pairs) | {lk["name"] for lk in snap.links}
                | {f"companion {c['id']}" for c in snap.companions})
    for a in snap.alerts:
        assert a.subject in subjects, f"alert about nothing in the view: {a}"
        if a.kind is AlertKind.BREACH:
            p = pairs[a.subject]
            assert p.fresh and p.horizontal_m < p.d_s_m and math.isfinite(p.horizontal_m), a


def must_keep_position(m) -> bool:
    """A GLOBAL_POSITION_INT the model must not take (model docstring)."""
    return (m.lat == 0 and m.lon == 0) or not (-90e7 <= m.lat <= 90e7 and -180e7 <= m.lon <= 180e7)


@pytest.fixture(scope="module")
def rig():
    r = Rig()
    yield r
    r.close()


@pytest.fixture(scope="module")
def signed_rig():
    r = Rig(KEY)
    yield r
    r.close()


def hints() -> dict:
    lat, lon, _ = geo(2)
    ids = int_field(0, 255, (0, 1, 2, 255))
    return {"vehicle_id": ids, "count": int_field(0, 255, (0, 1, 2, 8, 9, 255)), "vehicle_ids": ids,
            "lat": int_field(-2**31, 2**31 - 1, (lat, lat + 10, 0, 900000001)),
            "lon": int_field(-2**31, 2**31 - 1, (lon, lon + 10, 0, -1800000001)),
            "type": int_field(0, 255, (mav.MAV_TYPE_FIXED_WING, mav.MAV_TYPE_GCS, mav.MAV_TYPE_ONBOARD_CONTROLLER)),
            "autopilot": int_field(0, 255, (mav.MAV_AUTOPILOT_PX4, mav.MAV_AUTOPILOT_ARDUPILOTMEGA)),
            "min_distance_m": float_field((10.0, 60.0))}


@st.composite
def datagram(draw) -> bytes:
    kind = draw(st.sampled_from(("message", "message", "message", "mutated", "bytes")))
    if kind == "bytes":
        return draw(st.binary(max_size=300))
    name = draw(st.sampled_from(MESSAGES))
    fields = draw(message_fields(name, hints()))
    sysid = draw(st.sampled_from((1, 2, 3, 200, 201, 255)))
    data = Encoder(sysid, draw(st.sampled_from((1, 1, 191, 0)))).encode(build(name, **fields))
    return draw(mutate_packet(data)) if kind == "mutated" else data


@fuzz_settings(200)
@given(blob=datagram())
@example(blob=Encoder(200, 191).message(   # IndexError out of Station.step: count > 8 in FCFCA_PLAN
    "FCFCA_PLAN", t_snap_usec=0, t_start_usec=0, digest=0, epoch=1, pos_n=[0.0] * 8, pos_e=[0.0] * 8,
    target_n=[0.0] * 8, target_e=[0.0] * 8, delta_n=[0.0] * 8, delta_e=[0.0] * 8, coordinator=0, status=0,
    count=9, vehicle_ids=[0] * 8))
@example(blob=Encoder(200, 191).message(   # NaN in the snapshot: `watch --json` printed invalid JSON
    "FCFCA_STATUS", time_usec=0, epoch=0, plan_epoch=0, min_distance_m=float("nan"), scale=0.0, loop_dt_ms=0.0,
    vehicle_id=0, phase=0, flags=7, autopilot=12, stale_mask=0, ack_mask=0))
@example(blob=Encoder(200, 191).message(   # ValueError out of Station.step: a companion state off the globe
    "FCFCA_PEER_STATE", time_usec=0, lat=-2**31, lon=-2**31, alt=0, vn=0.0, ve=0.0, vd=0.0, epoch=0,
    vehicle_id=0, phase=0, flags=0))
def test_any_datagram_never_crashes_the_station_and_rejected_input_changes_nothing(rig, blob):
    before, after, snap = rig.deliver(blob)
    msgs = Parser().feed_datagram(blob)
    if not msgs:
        assert after == before, "an input that does not decode changed the view"
        return
    for m in msgs:
        if m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcComponent() == 1 and must_keep_position(m):
            v0, v1 = rig.base.vehicles.get(m.get_srcSystem()), rig.station.model.vehicles.get(m.get_srcSystem())
            if v0 is not None:
                assert (v1.lat_deg, v1.lon_deg, v1.last_position_s) == (v0.lat_deg, v0.lon_deg, v0.last_position_s)
            else:
                assert v1.lat_deg is None


@fuzz_settings(100)
@given(data=st.data())
def test_signed_station_ignores_unsigned_and_forged_input(signed_rig, data):
    rig = signed_rig
    how = data.draw(st.sampled_from(("unsigned", "wrong_key", "flipped")), label="how")
    name = data.draw(st.sampled_from(MESSAGES), label="message")
    fields = data.draw(message_fields(name, hints()), label="fields")
    sysid = data.draw(st.sampled_from((1, 2, 200)), label="sysid")
    if how == "unsigned":
        blob = Encoder(sysid, 1).encode(build(name, **fields))
    else:
        key = os.urandom(32) if how == "wrong_key" else KEY
        blob = bytearray(Encoder(sysid, 1, signing_key=key, link_id=77).encode(build(name, **fields),
                                                                                now_unix_s=time.time()))
        if how == "flipped":
            i = data.draw(st.integers(0, len(blob) - 1), label="byte")
            blob[i] ^= 1 << data.draw(st.integers(0, 7), label="bit")
        blob = bytes(blob)
    sock = data.draw(st.sampled_from((rig.vehicles, rig.stranger)), label="from")
    before, after, snap = rig.deliver(blob, sock)
    assert after == before, f"{how} {name} changed the signed station's view"
    lk = snap.links[0]
    if lk["signing_rejected"]:
        assert any(a.kind is AlertKind.SIGNING_REJECTED for a in snap.alerts)
    else:                      # not even a packet (a flipped start byte): a bad packet of the link
        assert lk["bad_packets"] > rig.base.links["gcs"]["bad_packets"]
