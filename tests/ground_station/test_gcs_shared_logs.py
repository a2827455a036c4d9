"""The two ArduPilot Copter SITL logs recorded by MAVProxy (../shared/data, see its README)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcfca_uav.mavlink.frames import GeoPoint, geodetic_to_ned_m
from ground_station.logs import first_time_at_alt, load_log, pair_distance_series
from ground_station.model import AlertKind, FleetModel
from ground_station.params import StationParams
from ground_station.plots import write_figures
from ground_station.replay import forecast_rerun, goal_rerun, stream


@pytest.fixture(scope="module")
def logs(shared_data):
    out = {}
    for name in ("straight", "sidestep"):
        data = (shared_data / f"arducopter-swap-{name}.tlog").read_bytes()
        out[name] = (data, load_log(data))
    return out


def _min_after_alt(log, metric, alt=19.5):
    t_from = first_time_at_alt(log, alt)
    ts, d = pair_distance_series(log, 1, 2, metric)
    k = ts >= t_from
    return float(d[k].min()), float(ts[k][np.argmin(d[k])] - log.t0_s)


@pytest.mark.parametrize("name,records,duration", [("straight", 69632, 128.6), ("sidestep", 77930, 145.7)])
def test_reading_what_a_real_autopilot_sent(logs, name, records, duration):
    _, log = logs[name]
    assert log.records == records
    assert log.t_end_s - log.t0_s == pytest.approx(duration, abs=0.05)
    assert log.sysids == [1, 2]  # the ground script (255) and MAVProxy are not vehicles
    assert log.parser_stats["bad_crc"] == log.parser_stats["unknown_msgid"] == 0
    assert len({k for k in log.message_counts}) >= 36
    # partial parameter traffic: many requests, few answers - read without complaint
    assert log.message_counts["PARAM_VALUE"] < 2000
    # the shared frame is vehicle 1's home; vehicle 2's home is 60 m south (ArduPilot's metres)
    assert (log.origin.lat_deg, log.origin.lon_deg) == pytest.approx((-35.363261, 149.1652299), abs=1e-7)
    tr2 = log.tracks[2]
    assert tr2.pos_ned_m[0, 0] == pytest.approx(-59.8, abs=0.1)  # 60 m on ArduPilot's sphere
    # no-fix samples (lat = lon = 0 before the EKF origin) were left out
    assert np.all(np.abs(tr2.lat_deg) > 1.0)
    assert float(np.max(log.tracks[1].relative_alt_m)) == pytest.approx(20.0, abs=0.5)


@pytest.mark.parametrize("name,readme_m", [("straight", 0.08), ("sidestep", 50.37)])
def test_pair_distance_minimum_matches_the_readme(logs, name, readme_m):
    _, log = logs[name]
    # the README's numbers are ArduPilot's flat-earth metres (a sphere of 6378100 m)
    ap, _ = _min_after_alt(log, "ardupilot")
    assert round(ap, 2) == readme_m
    # the station's WGS-84 tangent plane differs by the sphere/ellipsoid scale only (~0.12 % east)
    wgs, _ = _min_after_alt(log, "wgs84")
    assert wgs == pytest.approx(readme_m, rel=2e-3, abs=0.005)


def test_exact_numbers_on_the_wgs84_plane(logs):
    straight, t1 = _min_after_alt(logs["straight"][1], "wgs84")
    sidestep, t2 = _min_after_alt(logs["sidestep"][1], "wgs84")
    assert straight == pytest.approx(0.0806, abs=5e-4) and t1 == pytest.approx(73.89, abs=0.01)
    assert sidestep == pytest.approx(50.436, abs=5e-4) and t2 == pytest.approx(84.03, abs=0.01)


def test_configurations_come_from_the_ground_scripts_setpoints(logs):
    st = logs["straight"][1].configurations
    assert [round(c.t_s - logs["straight"][1].t0_s, 1) for c in st] == [55.4, 65.4]
    assert st[1].targets_m[2] == pytest.approx((99.67, 0.009), abs=0.01)  # 100 m of ArduPilot's sphere
    assert st[1].targets_m[1] == pytest.approx((0.0, 0.009), abs=0.01)
    sd = logs["sidestep"][1].configurations
    assert len(sd) == 4
    assert [tuple(np.round(c.targets_m[2], 1)) for c in sd] == [(-59.8, 0.0), (-59.8, 50.1), (49.8, 50.1), (99.7, 0.0)]


def test_forecast_rerun_on_the_straight_log_flags_the_collision(logs):
    runs = forecast_rerun(logs["straight"][1], StationParams())
    hold, swap = runs
    assert hold["forecast_collisions"] == [] and hold["forecast_matches_flight"]
    assert swap["forecast_collisions"] == ["1-2"]
    assert swap["predicted_min_m"]["1-2"] < 0.1  # straight through vehicle 1
    assert swap["observed"]["1-2"]["min_m"] == pytest.approx(0.0806, abs=5e-4)
    assert swap["observed_breaches"] == ["1-2"] and swap["forecast_matches_flight"]
    # what FCFCA would have flown instead: a lateral transition target for vehicle 2
    assert swap["plan_status"] == "ok"
    assert swap["transition_m"]["1"] == [0.0, 0.0]
    dn, de = swap["transition_m"]["2"]
    assert dn == 0.0 and abs(de) > 26.0


def test_forecast_rerun_on_the_sidestep_log(logs):
    log = logs["sidestep"][1]
    runs = forecast_rerun(log, StationParams())
    # each leg the script commanded is forecast safe, and was flown safe
    assert [r["forecast_collisions"] for r in runs] == [[], [], [], []]
    assert all(r["forecast_matches_flight"] and r["observed_breaches"] == [] for r in runs)
    assert runs[2]["predicted_min_m"]["1-2"] == pytest.approx(50.13, abs=0.05)
    assert runs[2]["observed"]["1-2"]["min_m"] == pytest.approx(50.436, abs=5e-4)
    # its goal - the last configuration - from the state at the first change is the straight swap:
    goal = goal_rerun(log, StationParams())
    assert goal["legs"] == 3
    assert goal["forecast_collisions"] == ["1-2"]
    assert goal["transition_m"]["2"][0] == 0.0 and goal["transition_m"]["2"][1] > 26.0
    # the script's detour went east: the side FCFCA picks too
    assert runs[1]["targets_m"]["2"][1] > 0


def test_replay_of_the_straight_log_raises_the_breach_and_the_sidestep_log_does_not(logs):
    for name, want in (("straight", True), ("sidestep", False)):
        data, log = logs[name]
        model = FleetModel()
        breaches, mins = [], []

        def tick(t, model=model):
            s = model.snapshot(t)
            breaches.extend(a for a in s.alerts if a.kind is AlertKind.BREACH)
            if s.pairs:
                mins.append(s.pair(1, 2).horizontal_m)
        n = stream(data, model, speed=0.0, on_tick=tick, tick_s=0.1)
        assert n == log.records
        assert bool(breaches) is want, name
        assert sorted(model.vehicles) == [1, 2]
        v = model.vehicles[2]
        assert (v.family.value, v.vehicle_class.value) == ("ardupilot", "multirotor")
        assert v.mode in ("LAND", "GUIDED", "LOITER", "STABILIZE")
        if name == "sidestep":
            assert min(mins) > 26.0


def test_plots_of_the_shared_logs(logs, tmp_path):
    for name, readme in (("straight", 0.08), ("sidestep", 50.37)):
        _, log = logs[name]
        fig = write_figures(log, StationParams(), tmp_path / name, title=name)
        curve = fig["distance"]["pairs"][(1, 2)]
        # the whole-flight minimum is the one after take-off (60 m apart on the ground)
        assert float(np.min(curve["distance_m"])) == pytest.approx(_min_after_alt(log, "wgs84")[0], abs=1e-9)
        assert fig["summary"]["distance"]["1-2"]["min_m"] == pytest.approx(readme, rel=2e-3, abs=0.005)
        assert fig["config_error"]["pairs"][(1, 2)]["formed_radius_m"] == pytest.approx(5.0 * math.sqrt(2))
        # vehicle 2 ends formed in its slot 100 m north of vehicle 1
        assert fig["summary"]["config_error"]["1-2"]["formed_after_last_change_t_rel_s"] is not None
        end = log.tracks[2].pos_ned_m[-1]
        assert end[:2] == pytest.approx((99.67, 0.0), abs=1.5)
        assert geodetic_to_ned_m(log.tracks[1].lat_deg[-1], log.tracks[1].lon_deg[-1], log.tracks[1].alt_m[-1],
                                 GeoPoint(-35.363261, 149.16523, 584.0))[:2] == pytest.approx((0.0, 0.0), abs=0.5)
        so = fig["summary"]["speed_overload"]
        assert so["2"]["max_speed_mps"] == pytest.approx(10.15, abs=0.05)  # ArduCopter WPNAV_SPEED 10 m/s
        if name == "sidestep":
            # three legs with turns: a measurable lateral overload, as in Fig. 7(b)
            assert so["2"]["max_abs_lateral_overload_g"] > 0.05
