"""Formations of more than 8 vehicles and plans in stages, flown by companion cores.

The companion core of every vehicle and the simulated autopilots in lockstep over
the simulator's in-memory links (fcfca_lab.scenario.companions.fly: real MAVLink
bytes, no sockets), from the shipped scenarios through the companion formation file
the full stack writes for them: the 16 vehicles of scenarios/grid16_shuffle.toml
(a plan in four stages, in parts on the formation network) and the 9 of
scenarios/three_way_rotation.toml (one transition, 9 rows). Outcomes are judged from
the vehicles' own telemetry (the min distance of their GLOBAL_POSITION_INT), the
companions' event logs and the digests they acknowledged. Marked e2e for their
length.
"""

from __future__ import annotations

import numpy as np
import pytest

from fcfca_uav.companion.config import parse_config
from fcfca_uav.core.guidance import Algorithm
from fcfca_uav.mavlink import formation as fm
from fcfca_uav.mavlink.frames import GeoPoint, ned_to_geodetic
from fcfca_lab.scenario.companions import Command, fly
from fcfca_lab.scenario.fullstack import ORIGIN_LAT_DEG, ORIGIN_LON_DEG, companion_config
from fcfca_lab.scenario.loader import load_scenario
from sitl_harness.autopilot import VehicleSpec

from scenario_paths import SCENARIOS

pytestmark = pytest.mark.e2e

T0 = 1000.0


def _fly(name: str, duration_s: float, seed: int = 1):
    sc = load_scenario(SCENARIOS / name)
    slots = np.array([v.slot_m for v in sc.vehicles])
    cfg = parse_config(companion_config(sc, Algorithm.FCFCA, 15600, slots), name)
    home = GeoPoint(ORIGIN_LAT_DEG, ORIGIN_LON_DEG, 0.0)
    v0 = (sc.cruise_velocity_mps[0], sc.cruise_velocity_mps[1], 0.0)
    specs = [VehicleSpec(profile="px4", limits=v.limits, home=ned_to_geodetic((p[0], p[1], 0.0), home),
                         pos_ned_m=(0.0, 0.0, -sc.altitude_m), vel_ned_mps=v0, airborne=True)
             for v, p in zip(sc.vehicles, slots)]
    ev = sc.events[0]
    cmd = Command(ev.t_s + 10.0, fm.FormationCommand(1, fm.Command.NEW_CONFIGURATION, tuple(sc.ids), ev.targets_m))
    return sc, cfg, fly(cfg, specs, duration_s=duration_s + 10.0, commands=[cmd], seed=seed, t0_s=T0)


def _one_digest(r, ids) -> tuple[dict, list]:
    """The coordinator's announcement, and every other companion's accepted copy of it."""
    anns = [e for v in ids for e in r.of(v, "plan_announced")]
    assert len(anns) == 1, [(e.t_s, e.details.get("status")) for e in anns]
    got = [e for v in ids for e in r.of(v, "plan_received")]
    assert sorted({e.details["digest"] for e in got} | {anns[0].details["digest"]}) == [anns[0].details["digest"]]
    assert {v for v in ids if any(e.details["result"] == "accepted" for e in r.of(v, "plan_received"))} \
        == set(ids) - {min(ids)}
    return anns[0].details, got


def test_sixteen_vehicles_fly_a_plan_in_four_stages_switched_formation_wide():
    sc, cfg, r = _fly("grid16_shuffle.toml", 70.0)
    ids = list(sc.ids)
    ann, _ = _one_digest(r, ids)
    assert len(ann["stages_m"]) == 4 and ann["status"] == "transition"
    for v in ids:
        assert [e.details["phase"] for e in r.of(v, "plan_started")] == ["transition"]
        stages = [e.details["stage"] for e in r.of(v, "stage")]
        assert stages == [1, 2, 3], (v, stages)              # every switch, once, in order
        assert r.of(v, "restore") and r.of(v, "formed"), v
    # a switch is one formation-wide moment: the first companion's check, the others follow
    for k in (1, 2, 3):
        t = [next(e.t_s for e in r.of(v, "stage") if e.details["stage"] == k) for v in ids]
        assert max(t) - min(t) <= 0.25, (k, max(t) - min(t))
    assert r.min_distance_m > sc.params.d_s_ij_m[0, 1], r.min_distance_m
    # every vehicle in its new slot (the formation cruises: relative to vehicle 1)
    tgt = sc.events[0].targets_m
    rel = np.array([r.last_ne_m[v] - r.last_ne_m[ids[0]] for v in ids])
    err = np.abs(rel - (tgt - tgt[0]))
    assert err.max() < 2.0, err.max()
    forming = r.of(ids[0], "formed")[-1].t_s - (T0 + sc.events[0].t_s + 10.0)
    print(f"\n16 vehicles, 4 stages: formed {forming:.1f} s after the command, min distance "
          f"{r.min_distance_m:.2f} m, {r.sim_s:.0f} s flown in {r.wall_s:.1f} s")


def test_nine_vehicles_three_way_rotation():
    sc, cfg, r = _fly("three_way_rotation.toml", 120.0)
    ids = list(sc.ids)
    ann, _ = _one_digest(r, ids)
    assert "stages_m" not in ann and ann["status"] == "transition"
    assert all(r.of(v, "formed") for v in ids)
    assert r.min_distance_m > sc.params.d_s_ij_m[0, 1], r.min_distance_m
    tgt = sc.events[0].targets_m
    rel = np.array([r.last_ne_m[v] - r.last_ne_m[ids[0]] for v in ids])
    assert np.abs(rel - (tgt - tgt[0])).max() < 7.1
