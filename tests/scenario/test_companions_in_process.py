"""The formation of companion cores and simulated autopilots flown in process.

The outfield swap (paper IV.B, tests/companion/test_e2e.py's first test over loopback
UDP) with the same companion core and the same simulated PX4 fixed-wings, in
lockstep over the simulator's in-memory links: the same outcomes in seconds. Then
20 % loss with latency on the formation network, and a companion killed
mid-transition. Marked e2e for their length (tens of seconds on a loaded machine),
not for sockets: there are none.
"""

from __future__ import annotations

import numpy as np
import pytest

from fcfca_uav.companion.config import load_config
from fcfca_uav.mavlink import formation as fm
from fcfca_uav.mavlink.frames import GeoPoint, ned_to_geodetic
from fcfca_lab.scenario.companions import Command, Kill, fly
from sitl_harness import dynamics as dyn
from sitl_harness.autopilot import VehicleSpec
from sitl_harness.link import LinkFaults

from scenario_paths import SCENARIOS

pytestmark = pytest.mark.e2e

CFG = load_config(SCENARIOS / "formations" / "companion_outfield.toml")
HOME = GeoPoint(30.0, 120.0, 0.0)
D_S = 26.0
T_CMD = 10.0
SWAP = Command(T_CMD, fm.FormationCommand(1, fm.Command.NEW_CONFIGURATION, (0, 1),
                                          np.array([[0.0, 0.0], [100.0, 0.0]])))


def specs():
    """Each vehicle's home is its spawn point (as in PX4's multi-vehicle SITL)."""
    return [VehicleSpec(profile="px4", limits=dyn.VehicleLimits.fixed_wing(),
                        home=ned_to_geodetic((p[0], p[1], 0.0), HOME), pos_ned_m=(0.0, 0.0, -450.0),
                        vel_ned_mps=(27.5, 0.0, 0.0), airborne=True) for p in CFG.formation.positions_m]


def one_plan(r) -> dict:
    ann = r.of(0, "plan_announced")
    rec = r.of(1, "plan_received")
    assert len(ann) == 1 and ann[0].details["status"] == "transition"
    assert rec and rec[0].details["result"] == "accepted" and rec[0].details["digest"] == ann[0].details["digest"]
    return ann[0].details


def test_outfield_swap_in_process_as_over_udp():
    r = fly(CFG, specs(), duration_s=50.0, commands=[SWAP], seed=1)
    for v in (0, 1):
        assert [e.details["to"] for e in r.of(v, "engage")] == ["warmup", "requesting", "engaged"]
    assert r.of(0, "forecast")[0].details["collisions"] == [[0, 1]]
    ann = one_plan(r)
    assert abs(ann["deltas_m"][1][1]) > 30.0                       # a lateral transition vector
    for v in (0, 1):
        assert [e.details["phase"] for e in r.of(v, "plan_started")] == ["transition"]
        assert r.of(v, "restore") and r.of(v, "formed")
    assert abs(r.of(0, "restore")[0].t_s - r.of(1, "restore")[0].t_s) < 0.25
    forming_s = r.of(0, "formed")[0].t_s - 1000.0 - T_CMD
    rel = r.last_ne_m[1] - r.last_ne_m[0]
    print(f"\nin process: formed {forming_s:.1f} s after the command, min distance {r.min_distance_m:.2f} m, "
          f"{r.sim_s:.0f} s flown in {r.wall_s:.1f} s")
    assert 15.0 < forming_s < 60.0
    assert r.min_distance_m > D_S
    assert abs(rel[0] - 100.0) < 7.1 and abs(rel[1]) < 7.1, rel     # UAV1 100 m ahead
    # the same seed, the same flight
    again = fly(CFG, specs(), duration_s=20.0, commands=[SWAP], seed=1)
    assert [(e.t_s, e.name) for e in again.events[1]] == [(e.t_s, e.name) for e in r.events[1] if e.t_s < 1020.0]


def test_loss_and_latency_on_the_formation_network():
    r = fly(CFG, specs(), duration_s=50.0, commands=[SWAP], seed=2,
            net_faults=LinkFaults(loss=0.2, latency_s=0.1, jitter_s=0.05))
    assert r.network["lost"] > 0.15 * (r.network["passed"] + r.network["lost"])
    one_plan(r)
    assert r.of(0, "formed") and r.of(1, "formed")
    assert r.min_distance_m > D_S


def test_companion_killed_mid_transition_the_other_holds():
    r = fly(CFG, specs(), duration_s=25.0, commands=[SWAP], kills=[Kill(1, T_CMD + 3.0)], seed=3)
    one_plan(r)
    stale = r.of(0, "peer_stale")
    assert stale and stale[0].details["vehicle"] == 1 and stale[0].t_s > 1000.0 + T_CMD + 3.0
    hold = r.of(0, "hold")
    assert hold and hold[0].details["phase"] == "transition"
    assert not r.of(0, "formed")
    assert r.min_distance_m > D_S
