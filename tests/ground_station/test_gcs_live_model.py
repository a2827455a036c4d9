"""The live view's model against sitl_harness vehicles over real UDP on loopback."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcfca_uav.mavlink.frames import geodetic_to_ned_m
from ground_station.model import AlertKind
from sitl_harness.link import LinkFaults

from gcs_helpers import HOME, copters, free_port, goto, run_until, station

pytestmark = pytest.mark.e2e


def _kinds(snap, kind):
    return sorted(a.subject for a in snap.alerts if a.kind is kind)


@pytest.mark.parametrize("profile,mode,autopilot", [("px4", "AUTO.LOITER", "px4"),
                                                     ("ardupilot", "LOITER", "ardupilot")])
def test_model_holds_every_vehicle_with_its_values(profile, mode, autopilot):
    g = free_port()
    offsets = [(0.0, 0.0), (0.0, 40.0), (-50.0, 0.0)]
    fleet = copters(offsets, profile=profile, gcs_port=g, mode=None)
    st = station(g)
    try:
        fleet.start_background(2.0)
        snap = run_until(st, lambda s: len(s.vehicles) == 3 and all(v["heartbeat_age_s"] is not None
                                                                   and v["pos_ned_m"] for v in s.vehicles),
                         8.0, "three vehicles with heartbeat and position")
        st.run_for(0.5)
        snap = st.model.snapshot(st.clock())
        assert [v["sysid"] for v in snap.vehicles] == [1, 2, 3]
        for k, v in enumerate(snap.vehicles):
            assert v["type"] == "multirotor"
            assert v["autopilot"] == autopilot
            assert v["mode"] == mode
            assert v["armed"] is True
            assert v["relative_alt_m"] == pytest.approx(20.0, abs=0.3)
            assert v["speed_mps"] == pytest.approx(0.0, abs=0.3)
            assert v["packet_loss"] == 0.0
            assert v["heartbeat_age_s"] < 1.6  # 1 Hz heartbeat at x2 = every 0.5 s wall
            assert not v["stale"] and not v["duplicate"]
            # the view's shared frame is the first fix: vehicle 1's home here
            truth = np.array(offsets[k])
            ap = fleet.vehicle(k)
            assert np.allclose(v["pos_ned_m"][:2], truth + np.array(ap.state.pos_ned_m[:2]), atol=0.5)
        d12 = snap.pair(1, 2).horizontal_m
        assert d12 == pytest.approx(40.0, abs=0.5)
        assert snap.pair(1, 3).horizontal_m == pytest.approx(50.0, abs=0.5)
        assert snap.pair(2, 3).horizontal_m == pytest.approx(math.hypot(50, 40), abs=0.5)
        assert snap.alerts == ()
        assert snap.bad_packets == 0
    finally:
        st.close()
        fleet.close()


def test_breach_alert_when_a_vehicle_is_commanded_onto_another():
    g = free_port()
    fleet = copters([(0.0, 0.0), (0.0, 60.0)], gcs_port=g)
    st = station(g, d_s_m=26.0)
    try:
        fleet.start_background(4.0)
        snap = run_until(st, lambda s: len(s.pairs) == 1, 5.0, "the pair")
        assert _kinds(snap, AlertKind.BREACH) == []
        assert snap.pair(1, 2).horizontal_m == pytest.approx(60.0, abs=0.5)
        goto(st, 2, 0.0, 10.0)  # 10 m east of vehicle 1: inside d_s
        snap = run_until(st, lambda s: _kinds(s, AlertKind.BREACH) == ["1-2"], 10.0, "a breach alert")
        p = snap.pair(1, 2)
        assert p.breach and p.horizontal_m < 26.0
        alert = next(a for a in snap.alerts if a.kind is AlertKind.BREACH)
        assert "vehicles 1 and 2" in alert.message and "d_s 26" in alert.message
        # it arrives and holds at 10 m; the alert stays while it is inside d_s
        snap = run_until(st, lambda s: abs(s.pair(1, 2).horizontal_m - 10.0) < 0.5, 10.0, "arrival at 10 m")
        assert _kinds(snap, AlertKind.BREACH) == ["1-2"]
        goto(st, 2, 0.0, 40.0)  # back out: the alert clears
        run_until(st, lambda s: _kinds(s, AlertKind.BREACH) == [] and s.pair(1, 2).horizontal_m > 26.0,
                  10.0, "the breach to clear")
    finally:
        st.close()
        fleet.close()


def test_stale_alert_for_a_vehicle_whose_link_is_cut():
    g = free_port()
    # vehicle 2's gcs link goes down at 3 s of simulated time (fault injection)
    fleet = copters([(0.0, 0.0), (0.0, 40.0)], gcs_port=g,
                    faults={(1, "gcs"): LinkFaults(cut_windows=((3.0, 1e9),))})
    st = station(g, stale_s=1.5)
    try:
        fleet.start_background(2.0)
        snap = run_until(st, lambda s: len(s.vehicles) == 2 and not s.alerts, 5.0, "two healthy vehicles")
        snap = run_until(st, lambda s: _kinds(s, AlertKind.STALE) == ["2"], 8.0, "vehicle 2 stale")
        assert snap.vehicle(2)["stale"] and not snap.vehicle(1)["stale"]
        assert snap.vehicle(2)["heartbeat_age_s"] >= 1.5
        assert "vehicle 2" in next(a.message for a in snap.alerts if a.kind is AlertKind.STALE)
        # its last pair distance is shown as an old fix, never as a breach
        assert not snap.pair(1, 2).breach
        assert _kinds(snap, AlertKind.LINK_LOST) == []  # vehicle 1 still talks on that link
    finally:
        st.close()
        fleet.close()


def test_link_lost_and_stale_when_the_fleet_on_a_link_stops():
    g1, g2 = free_port(), free_port()
    f1 = copters([(0.0, 0.0)], gcs_port=g1)
    # a second fleet on its own link: sysid 1 (80 m away, so also a duplicate claim) and sysid 2
    f2 = copters([(0.0, 80.0), (0.0, 40.0)], gcs_port=g2, seed=1)
    st = station(g1, extra_links=[("radio2", f"udpin:127.0.0.1:{g2}")], stale_s=1.5, link_timeout_s=1.5)
    try:
        f1.start_background(2.0)
        f2.start_background(2.0)
        # link gcs hears sysid 1, link radio2 hears sysids 1 (80 m away: a duplicate) and 2
        snap = run_until(st, lambda s: len(s.vehicles) == 2 and all(v["heartbeat_age_s"] is not None
                                                                   for v in s.vehicles), 5.0, "vehicles")
        f2.close()
        snap = run_until(st, lambda s: _kinds(s, AlertKind.LINK_LOST) == ["radio2"], 6.0, "radio2 lost")
        lk = next(lk for lk in snap.links if lk["name"] == "radio2")
        assert lk["lost"] and lk["silent_s"] > 1.5
        snap = run_until(st, lambda s: "2" in _kinds(s, AlertKind.STALE), 4.0, "vehicle 2 stale")
        assert "1" not in _kinds(snap, AlertKind.STALE)
        assert _kinds(snap, AlertKind.DUPLICATE_SYSID) == []  # the second claimant went away
    finally:
        st.close()
        f1.close()
        f2.close()


def test_duplicate_sysid_from_two_endpoints_on_one_link():
    g = free_port()
    a = copters([(0.0, 0.0)], gcs_port=g, seed=1)
    b = copters([(0.0, 30.0)], gcs_port=g, seed=2)  # also sysid 1, another UDP port
    st = station(g)
    try:
        a.start_background(2.0)
        b.start_background(2.0)
        snap = run_until(st, lambda s: _kinds(s, AlertKind.DUPLICATE_SYSID) == ["1"], 5.0, "duplicate sysid 1")
        msg = next(x.message for x in snap.alerts if x.kind is AlertKind.DUPLICATE_SYSID)
        assert "sysid 1" in msg and "on link gcs" in msg
        assert snap.vehicle(1)["duplicate"] and len(snap.vehicle(1)["sources"]) == 2
    finally:
        st.close()
        a.close()
        b.close()


def test_duplicate_sysid_across_links_only_when_positions_disagree():
    g1, g2 = free_port(), free_port()
    a = copters([(0.0, 0.0)], gcs_port=g1, seed=1)
    b = copters([(0.0, 30.0)], gcs_port=g2, seed=2)
    st = station(g1, extra_links=[("radio2", f"udpin:127.0.0.1:{g2}")])
    try:
        a.start_background(2.0)
        b.start_background(2.0)
        snap = run_until(st, lambda s: _kinds(s, AlertKind.DUPLICATE_SYSID) == ["1"], 5.0, "duplicate sysid 1")
        msg = next(x.message for x in snap.alerts if x.kind is AlertKind.DUPLICATE_SYSID)
        assert "links" in msg and "30." in msg  # names both links and the disagreement
    finally:
        st.close()
        a.close()
        b.close()


def test_one_vehicle_heard_on_two_links_is_not_a_duplicate():
    g1, g2 = free_port(), free_port()
    # the same vehicle's gcs link sends to g1 and its api link to g2
    fleet = copters([(0.0, 0.0)], gcs_port=g1, api_port=g2)
    st = station(g1, extra_links=[("api", f"udpin:127.0.0.1:{g2}")])
    try:
        fleet.start_background(2.0)
        snap = run_until(st, lambda s: len(s.vehicles) == 1 and len(s.vehicles[0]["sources"]) == 2, 5.0,
                         "vehicle 1 on both links")
        st.run_for(1.0)
        snap = st.model.snapshot(st.clock())
        assert _kinds(snap, AlertKind.DUPLICATE_SYSID) == []
        assert snap.alerts == ()
    finally:
        st.close()
        fleet.close()


def test_bad_packets_are_counted_not_fatal():
    g = free_port()
    fleet = copters([(0.0, 0.0)], gcs_port=g)
    st = station(g)
    import socket

    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        fleet.start_background(2.0)
        run_until(st, lambda s: len(s.vehicles) == 1, 5.0, "vehicle 1")
        good = st.encoder.message("HEARTBEAT", type=2, autopilot=12, base_mode=0, custom_mode=0,
                                  system_status=4, mavlink_version=3)
        bad_crc = good[:-1] + bytes([good[-1] ^ 0xFF])
        for payload in (b"\x00garbage\xff" * 3, bad_crc, good[:7]):
            junk.sendto(payload, ("127.0.0.1", g))
        snap = run_until(st, lambda s: s.bad_packets >= 3, 3.0, "three bad datagrams counted")
        assert snap.vehicle(1)["heartbeat_age_s"] is not None
        st.run_for(0.5)
        assert not st.model.snapshot(st.clock()).vehicle(1)["stale"]  # the loop carried on
        g_pos = st.model.vehicles[1]
        assert geodetic_to_ned_m(g_pos.lat_deg, g_pos.lon_deg, g_pos.alt_m, HOME)[0] == pytest.approx(0.0, abs=0.5)
    finally:
        junk.close()
        st.close()
        fleet.close()


def test_packet_loss_is_measured_from_sequence_gaps():
    g = free_port()
    fleet = copters([(0.0, 0.0), (0.0, 40.0)], gcs_port=g, seed=3,
                    faults={(1, "gcs"): LinkFaults(loss=0.2)})  # vehicle 2's gcs link drops 20 %
    st = station(g)
    try:
        fleet.start_background(4.0)
        run_until(st, lambda s: len(s.vehicles) == 2, 5.0, "two vehicles")
        st.run_for(3.0)
        snap = st.model.snapshot(st.clock())
        c = fleet.link_counters(1, "gcs")  # one packet per datagram from the simulator
        truth = c["from_vehicle_lost"] / (c["from_vehicle_lost"] + c["from_vehicle_passed"])
        assert snap.vehicle(1)["packet_loss"] == 0.0
        assert snap.vehicle(2)["packet_loss"] == pytest.approx(truth, abs=0.02)
        assert truth == pytest.approx(0.2, abs=0.05)
    finally:
        st.close()
        fleet.close()


def test_companion_holding_alert_from_the_status_health_flags():
    """FCFCA_STATUS health (FCFCA_HEALTH_FLAGS) raises a companion_holding alert naming
    the companion and why; it goes when the companion reports healthy again."""
    from fcfca_uav.mavlink import formation as fm
    from fcfca_uav.mavlink.codec import Encoder, Parser
    from ground_station.model import FleetModel

    model = FleetModel()
    enc = Encoder(201, 191)

    def status(health, t):
        x = fm.Status(t, 1, 1, 40.0, 0.5, 2.0, 1, fm.Phase.TRANSITION, fm.StateFlag.STREAMING, 12, 0, 0, health)
        msg = Parser().feed_datagram(enc.encode(fm.to_message(x)))[0]
        model.ingest(msg, ("net", "127.0.0.1:15601"), t)

    status(fm.HealthFlag(0), 10.0)
    assert not [a for a in model.snapshot(10.1).alerts if a.kind is AlertKind.COMPANION_HOLDING]
    status(fm.HealthFlag.LATE | fm.HealthFlag.INPUT_STALE, 10.5)
    got = [a for a in model.snapshot(10.6).alerts if a.kind is AlertKind.COMPANION_HOLDING]
    assert len(got) == 1 and got[0].subject == "companion 1"
    assert "runs late and an input is old" in got[0].message and "holding" in got[0].message
    assert model.snapshot(10.6).as_dict()["companions"][0]["health"] == 3
    status(fm.HealthFlag(0), 11.0)
    assert not [a for a in model.snapshot(11.1).alerts if a.kind is AlertKind.COMPANION_HOLDING]
