"""The full stack's summary is measured on the vehicles' own clocks (``time_boot_ms``),
not on the time each fix reached the recorder: a tlog whose arrival stamps are
jittered as on a loaded machine gives the flown lateral overload and closest approach,
the same overload as the ground station's analysis of the same tlog."""

from __future__ import annotations

import numpy as np
import pytest

from fcfca_uav.core.guidance import Algorithm
from fcfca_uav.mavlink.codec import Encoder, build
from fcfca_uav.mavlink.frames import GeoPoint, ned_to_geodetic
from fcfca_uav.mavlink.tlog import encode_record, read_messages
from fcfca_lab.scenario import compute, load_scenario
from fcfca_lab.scenario.fullstack import ORIGIN_LAT_DEG, ORIGIN_LON_DEG, _rebuild, flight_tracks
from fcfca_lab.scenario.metrics import G0

from scenario_paths import SCENARIOS

V_MPS = 27.5
A_LAT_G = 0.1                    # v1's turn: |a_lat| = V ω
OMEGA = A_LAT_G * G0 / V_MPS
T_TURN_S = 22.0                  # left 8 s, right 16 s, left 8 s: an S back to north
BOOT0_S = 7.0                    # fleet time at engagement (flight time 0)
SPEEDUP = 4.0
RATE_HZ = 10.0                   # GLOBAL_POSITION_INT, the simulated autopilot's default


def turn_rate(t):
    t = np.asarray(t, float) - T_TURN_S
    return np.where((t >= 0) & (t < 8), -OMEGA, np.where((t >= 8) & (t < 24), OMEGA,
                                                          np.where((t >= 24) & (t < 32), -OMEGA, 0.0)))


def flown(t_s):
    """Exact (pos, vel) of v0 (north at V) and v1 (100 m east, the S-curve) at flight
    times ``t_s``, integrated on a 1 ms grid."""
    fine = np.arange(0.0, 60.0 + 1e-9, 1e-3)
    psi = np.concatenate([[0.0], np.cumsum(turn_rate(fine[:-1]) * 1e-3)])
    vn, ve = V_MPS * np.cos(psi), V_MPS * np.sin(psi)
    n1 = np.concatenate([[0.0], np.cumsum(0.5 * (vn[1:] + vn[:-1]) * 1e-3)])
    e1 = 100.0 + np.concatenate([[0.0], np.cumsum(0.5 * (ve[1:] + ve[:-1]) * 1e-3)])
    t = np.asarray(t_s, float)
    pos = np.zeros(t.shape + (2, 2)); vel = np.zeros(t.shape + (2, 2))
    pos[..., 0, 0] = V_MPS * t; vel[..., 0, 0] = V_MPS
    pos[..., 1, 0] = np.interp(t, fine, n1); pos[..., 1, 1] = np.interp(t, fine, e1)
    vel[..., 1, 0] = np.interp(t, fine, vn); vel[..., 1, 1] = np.interp(t, fine, ve)
    return pos, vel


def jittered_tlog(seed: int = 3) -> bytes:
    """Both vehicles' GLOBAL_POSITION_INT at 10 Hz of their own clock; each reaches the
    recorder 0–25 ms (wall) late at random, at 4× real time: up to 0.1 s of flight."""
    rng = np.random.default_rng(seed)
    origin = GeoPoint(ORIGIN_LAT_DEG, ORIGIN_LON_DEG, 0.0)
    t_fl = np.arange(0.0, 60.0 + 1e-9, 1.0 / RATE_HZ)
    pos, vel = flown(t_fl)
    unix0 = 1.8e9
    recs = []
    for k in range(2):
        enc = Encoder(k + 1, 1)
        for i, t in enumerate(t_fl):
            g = ned_to_geodetic((pos[i, k, 0], pos[i, k, 1], -450.0), origin)
            msg = build("GLOBAL_POSITION_INT", time_boot_ms=int(round((t + BOOT0_S) * 1e3)),
                        lat=int(round(g.lat_deg * 1e7)), lon=int(round(g.lon_deg * 1e7)),
                        alt=int(round(g.alt_m * 1e3)), relative_alt=450_000,
                        vx=int(round(vel[i, k, 0] * 100)), vy=int(round(vel[i, k, 1] * 100)), vz=0, hdg=0)
            arrival = unix0 + (t + BOOT0_S) / SPEEDUP + rng.uniform(0.0, 0.025)
            recs.append((arrival, enc.encode(msg)))
    recs.sort(key=lambda r: r[0])          # the recorder writes in arrival order
    return b"".join(encode_record(int(a * 1e6), p) for a, p in recs)


def summary(data: bytes, stamps: str = "boot"):
    sc = load_scenario(SCENARIOS / "outfield_swap.toml")
    origin = GeoPoint(ORIGIN_LAT_DEG, ORIGIN_LON_DEG, 0.0)
    tracks = flight_tracks(read_messages(data), sc.n, BOOT0_S, {1: 0.0, 2: 0.0}, origin)
    if stamps == "arrival":               # what the summary did before: the recorder's clock
        unix = {1: [], 2: []}
        for t_unix, m in read_messages(data):
            unix[m.get_srcSystem()].append((m.time_boot_ms, t_unix))
        for sysid, tr in tracks.items():
            by_boot = dict(unix[sysid])
            tr[:, 0] = [(by_boot[int(round((t + BOOT0_S) * 1e3))] - 1.8e9) * SPEEDUP - BOOT0_S for t in tr[:, 0]]
            tracks[sysid] = tr[np.argsort(tr[:, 0])]
    res = _rebuild(sc, Algorithm.BASELINE, 0, tracks, None, 60.0, [20.0], 0.0)
    return res, compute(res)


def test_fixes_are_stamped_with_the_vehicles_clock():
    data = jittered_tlog()
    sc = load_scenario(SCENARIOS / "outfield_swap.toml")
    tracks = flight_tracks(read_messages(data), sc.n, BOOT0_S, {1: 0.0, 2: 0.0},
                           GeoPoint(ORIGIN_LAT_DEG, ORIGIN_LON_DEG, 0.0))
    t_fl = np.arange(0.0, 60.0 + 1e-9, 0.1)
    for sysid in (1, 2):
        assert tracks[sysid][:, 0] == pytest.approx(t_fl, abs=1e-6)
    # a boot offset on the fleet's clock moves that vehicle's fixes, nothing else
    moved = flight_tracks(read_messages(data), sc.n, BOOT0_S, {2: 0.5}, GeoPoint(ORIGIN_LAT_DEG, ORIGIN_LON_DEG, 0.0))
    assert moved[2][:, 0] == pytest.approx(t_fl + 0.5, abs=1e-6)
    assert moved[1][:, 0] == pytest.approx(t_fl, abs=1e-6)


def test_a_repeated_fix_is_kept_once():
    data = jittered_tlog()
    sc = load_scenario(SCENARIOS / "outfield_swap.toml")
    twice = list(read_messages(data)) * 2
    tracks = flight_tracks(twice, sc.n, BOOT0_S, {}, GeoPoint(ORIGIN_LAT_DEG, ORIGIN_LON_DEG, 0.0))
    assert len(tracks[1]) == len(tracks[2]) == 601
    assert np.all(np.diff(tracks[1][:, 0]) > 0)


def test_overload_and_closest_approach_come_from_time_boot_ms():
    data = jittered_tlog()
    res, m = summary(data)
    # the flown turn: |a_lat| = V ω = 0.1 g on v1, none on v0
    assert m.peak_lateral_vehicle == 1
    assert m.peak_lateral_per_vehicle_g[1] == pytest.approx(A_LAT_G, abs=0.004)
    assert m.peak_lateral_per_vehicle_g[0] < 0.002
    # the closest approach of the exact trajectories (1 ms grid)
    fine = np.arange(20.0, 60.0, 1e-3)
    p, _ = flown(fine)
    d = np.linalg.norm(p[:, 1] - p[:, 0], axis=-1)
    k = int(np.argmin(d))
    assert m.min_distance_m == pytest.approx(float(d[k]), abs=0.05)
    assert m.min_t_s == pytest.approx(float(fine[k]), abs=0.2)
    # the same tlog stamped by arrival (the summary before): the jitter reads as a
    # much harder turn, the figure this test guards against
    _, m_arr = summary(data, "arrival")
    assert m_arr.peak_lateral_per_vehicle_g[1] > 1.3 * A_LAT_G


def test_the_ground_station_reads_the_same_overload():
    from ground_station.logs import lateral_overload_g, load_log

    data = jittered_tlog()
    _, m = summary(data)
    log = load_log(data)
    gs = {sysid: float(np.nanmax(np.abs(lateral_overload_g(log.tracks[sysid])[1]))) for sysid in (1, 2)}
    assert abs(gs[2] - m.peak_lateral_per_vehicle_g[1]) < 0.005
    assert abs(gs[1] - m.peak_lateral_per_vehicle_g[0]) < 0.005
