"""The station's figures of a run agree with the run's summary: the same window (from the
first new configuration to the end of each vehicle's own guidance), pairs formed on the
vehicles' own clocks, the formation file's ids beside the sysids.

The log is made the way the full stack's recorder makes one: two simulated fixed-wings
whose clocks run 4x faster than the wall stamps of the tlog, every message arriving with
its own delay (0 to 50 ms of wall time, 0 to 0.2 s of flight time), so records are in
arrival order, not in the order the vehicles measured. Vehicle 0's companion stops 10 s
before vehicle 1's, and vehicle 0's autopilot loiters at 1 g one second later (its
offboard-loss failsafe) while vehicle 1 is still guided.
"""

from __future__ import annotations

import numpy as np
import pytest

from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.frames import GeoPoint, ned_to_geodetic
from fcfca_uav.mavlink.tlog import encode_record, read_messages
from fcfca_lab.scenario.fullstack import event_times
from ground_station.logs import load_log, pair_distance_flight, pair_distance_series
from ground_station.params import StationParams
from ground_station.plots import write_figures

T0_US = 1_797_000_000_000_000
SPEEDUP = 4.0
ORIGIN = GeoPoint(30.0, 120.0, 450.0)
V_MPS = 25.0
G0 = 9.80665
BOOT0_S, DT_S, N = 1.0, 0.1, 700            # boot 1.0 .. 70.9 s
PLAN_BOOT_S = 11.0                          # the first FCFCA_PLAN of epoch 1
CLOSEST_BOOT_S, CLOSEST_M = 21.0, 30.0
STOP_BOOT_S = {0: 41.0, 1: 51.0}            # each companion's last report
LOITER_BOOT_S = 42.0                        # vehicle 0 turns at 1 g from here


def truth(vid: int, boot_s: float) -> tuple[float, float, float, float]:
    """(north m, east m, vn, ve) of vehicle ``vid`` at its own clock ``boot_s``."""
    n = V_MPS * boot_s
    if vid == 1:
        east = CLOSEST_M + 0.02 * (boot_s - CLOSEST_BOOT_S) ** 2      # a gentle 0.004 g
        return n, east, V_MPS, 0.04 * (boot_s - CLOSEST_BOOT_S)
    if boot_s <= LOITER_BOOT_S:
        return n, 0.0, V_MPS, 0.0
    r = V_MPS ** 2 / G0                     # 1 g at 25 m/s: r = 63.7 m, turning left
    w = V_MPS / r
    a = w * (boot_s - LOITER_BOOT_S)
    n0 = V_MPS * LOITER_BOOT_S
    return n0 + r * np.sin(a), -r * (1 - np.cos(a)), V_MPS * np.cos(a), -V_MPS * np.sin(a)


def _fields(vid, boot_s):
    n, e, vn, ve = truth(vid, boot_s)
    g = ned_to_geodetic((n, e, 0.0), ORIGIN)
    return g, vn, ve


def make_log(seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    recs: list[tuple[int, bytes]] = []

    def put(boot_s, pkt):
        wall_us = T0_US + int((boot_s / SPEEDUP + rng.uniform(0.0, 0.05)) * 1e6)
        recs.append((wall_us, pkt))

    enc = {1: codec.Encoder(1, 1), 2: codec.Encoder(2, 1), 200: codec.Encoder(200, 191), 201: codec.Encoder(201, 191)}
    for i in range(N):
        b = BOOT0_S + DT_S * i
        for vid in (0, 1):
            g, vn, ve = _fields(vid, b)
            put(b, enc[vid + 1].message("GLOBAL_POSITION_INT", time_boot_ms=int(round(b * 1000)),
                                        lat=int(round(g.lat_deg * 1e7)), lon=int(round(g.lon_deg * 1e7)),
                                        alt=int(g.alt_m * 1000), relative_alt=450_000, vx=int(round(vn * 100)),
                                        vy=int(round(ve * 100)), vz=0, hdg=0))
            if i % 5 == 0 and b <= STOP_BOOT_S[vid]:
                c = enc[200 + vid]
                put(b, c.message("FCFCA_PEER_STATE", time_usec=int(b * 1e6), lat=int(round(g.lat_deg * 1e7)),
                                 lon=int(round(g.lon_deg * 1e7)), alt=int(g.alt_m * 1000), vn=vn, ve=ve, vd=0.0,
                                 epoch=int(b >= PLAN_BOOT_S), vehicle_id=vid, phase=0, flags=7))
                put(b, c.message("FCFCA_STATUS", time_usec=int(b * 1e6), epoch=int(b >= PLAN_BOOT_S),
                                 plan_epoch=int(b >= PLAN_BOOT_S), min_distance_m=0.0, scale=1.0, loop_dt_ms=1.0,
                                 vehicle_id=vid, phase=0, flags=7, autopilot=12, stale_mask=0, ack_mask=0))
        if abs(b - PLAN_BOOT_S) < 1e-9:
            z8 = [0.0] * 8
            put(b, enc[200].message("FCFCA_PLAN", t_snap_usec=int(b * 1e6), t_start_usec=int(b * 1e6), digest=1,
                                    epoch=1, pos_n=z8, pos_e=z8, target_n=[0.0, 100.0] + [0.0] * 6,
                                    target_e=z8, delta_n=z8, delta_e=[0.0, -100.0] + [0.0] * 6,
                                    coordinator=0, status=0, count=2, vehicle_ids=[0, 1] + [0] * 6))
    recs.sort(key=lambda r: r[0])
    return b"".join(encode_record(t, p) for t, p in recs)


@pytest.fixture(scope="module")
def log_bytes():
    return make_log()


def _true_distance(boot_s: float) -> float:
    return float(np.hypot(*np.subtract(truth(1, boot_s)[:2], truth(0, boot_s)[:2])))


def _by_arrival(log) -> np.ndarray:
    """Sample-and-hold by arrival: at every fix received, the latest fix received of each."""
    t1, t2 = log.tracks[1].t_s, log.tracks[2].t_s
    ev = sorted([(t, 0, k) for k, t in enumerate(t1)] + [(t, 1, k) for k, t in enumerate(t2)])
    last, out = [-1, -1], []
    for _, w, k in ev:
        last[w] = k
        if min(last) >= 0:
            out.append((log.tracks[1 + w].boot_s[k],
                        np.hypot(*(log.tracks[1].pos_ned_m[last[0], :2] - log.tracks[2].pos_ned_m[last[1], :2]))))
    return np.array(out)


def test_pairs_are_formed_on_the_vehicles_own_clocks(log_bytes):
    log = load_log(log_bytes)
    assert log.boot_offset_s(1) == log.boot_offset_s(2)          # one fleet, one clock
    off = log.boot_offset_s(1)
    tf, d = pair_distance_flight(log, 1, 2)
    # both vehicles measured at the same instants: one pair per instant, both fixes of
    # that instant, the distance flown then (to the 1e-7 deg of the message) -- never a
    # fix against the other's previous one
    assert np.allclose(tf - off, BOOT0_S + DT_S * np.arange(d.size), atol=1e-6) and d.size == N
    assert np.max(np.abs(d - [_true_distance(b) for b in tf - off])) < 0.05
    j = int(np.argmin(d))
    # (a gentle closing: within the 1 cm of the message's 1e-7 deg from 20.5 to 21.5 s)
    assert d[j] == pytest.approx(CLOSEST_M, abs=0.02) and tf[j] - off == pytest.approx(CLOSEST_BOOT_S, abs=0.5)
    # pairing by arrival, as before, read distances metres away from any flown
    arrival = _by_arrival(log)
    err = arrival[:, 1] - [_true_distance(b) for b in arrival[:, 0]]
    assert np.max(np.abs(err)) > 1.0
    # the log-time form gives the same pairs, at the log time of those instants
    ts, d2 = pair_distance_series(log, 1, 2)
    # (to within the arrival jitter: flight time of a log time is the arrival-based map)
    assert np.array_equal(d2, d) and np.max(np.abs(log.flight_time_s(ts) - tf)) < 0.25


def test_the_window_ends_with_each_vehicles_own_guidance(log_bytes, tmp_path):
    log = load_log(log_bytes)
    data = write_figures(log, StationParams(d_s_m=26.0), tmp_path)
    s = data["summary"]
    after = s["after_first_configuration"]
    # one naming: the formation file's ids, the sysid beside them
    assert data["names"] == {1: "v0 (sysid 1)", 2: "v1 (sysid 2)"}
    ends = after["guidance_end_t_flight_s_of"]
    off = log.boot_offset_s(1)
    assert ends["v0 (sysid 1)"] == pytest.approx(STOP_BOOT_S[0] + off, abs=0.25)
    assert ends["v1 (sysid 2)"] == pytest.approx(STOP_BOOT_S[1] + off, abs=0.25)
    # v0 loiters at 1 g once its companion is gone: in the whole log, not in the window
    assert s["speed_overload"]["1"]["max_abs_lateral_overload_g"] == pytest.approx(1.0, abs=0.05)
    assert after["max_abs_lateral_overload_g"]["v0 (sysid 1)"] < 0.01
    assert after["max_abs_lateral_overload_g"]["v1 (sysid 2)"] < 0.01
    # the closest approach, on the vehicles' clocks, after the first configuration
    t_c = after["first_configuration_t_flight_s"]
    assert t_c == pytest.approx(PLAN_BOOT_S + off, abs=0.25)
    pair = after["distance"]["v0 (sysid 1) - v1 (sysid 2)"]
    assert pair["min_m"] == pytest.approx(CLOSEST_M, abs=0.02)
    tf, d = pair_distance_flight(log, 1, 2)
    assert t_c + pair["after_s"] == pytest.approx(float(tf[np.argmin(d)]), abs=1e-3)


def test_the_full_stacks_event_is_the_stations_first_configuration(log_bytes, tmp_path):
    """The full stack's summary takes its event from the same FCFCA_PLAN, put on the
    same vehicles' clock: its event and the station's window start are one instant."""
    log = load_log(log_bytes)
    after = write_figures(log, StationParams(d_s_m=26.0), tmp_path)["summary"]["after_first_configuration"]
    msgs = list(read_messages(log_bytes))
    (t_event,) = event_times(msgs, 1, t0_s=0.0, boot_offsets_s={})   # on sysid 1's boot clock
    assert t_event + log.boot_offset_s(1) == pytest.approx(after["first_configuration_t_flight_s"], abs=1e-3)
    assert event_times(msgs, 2, 0.0, {})[1] is None                   # no epoch 2 in the log
