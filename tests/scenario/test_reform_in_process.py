"""Companion killed mid-swap, the others re-form without it: companion cores and simulated
autopilots in process, lockstep (fcfca_lab/scenario/companions.py), seeded.

The fault matrix's row over real processes (tests/scenario/test_fault_matrix.py) on a
loaded machine may starve; this is the same flight, the same cores and the same
simulated ArduCopters, deterministic. Distances from every vehicle's own telemetry
(the simulator's position), the dead one's included. Marked e2e for its length.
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

from scenario_paths import SCENARIOS

pytestmark = pytest.mark.e2e

CFG = load_config(SCENARIOS / "formations" / "companion_six_scaled.toml")
HOME = GeoPoint(30.0, 120.0, 0.0)
D_S = 26.0
T_CMD = 8.0


def specs():
    return [VehicleSpec(profile="ardupilot", limits=dyn.VehicleLimits.multirotor(),
                        home=ned_to_geodetic((float(p[0]), float(p[1]), 0.0), HOME), pos_ned_m=(0.0, 0.0, -50.0),
                        vel_ned_mps=(0.0, 0.0, 0.0), airborne=True) for p in CFG.formation.positions_m]


def pair_error(q: np.ndarray, c: np.ndarray) -> float:
    e = (c[None] - c[:, None]) - (q[None] - q[:, None])
    return float(np.linalg.norm(e, axis=-1).max())


@pytest.mark.parametrize("dead", [2, pytest.param(3, marks=pytest.mark.xfail(strict=False, reason=(
    "open (issue 13, item 3): with v3 lost the re-formation is refused ('the plan would move vehicle 3, which "
    "is stale or uncontrolled', 8 translated configurations tried): the planner is not told that a lost vehicle "
    "may not move, and the consensus refuses a plan that moves it")))])
def test_companion_killed_the_rest_re_form_without_it_no_breach(dead):
    swap = Command(T_CMD, fm.FormationCommand(1, fm.Command.SWAP, swap=(2, 5)))
    t_kill = T_CMD + 1.0 + 5.0                        # 5 s into the transition (plan_lead_s 1 s)
    reform = Command(t_kill + 7.0, fm.FormationCommand(2, fm.Command.REFORM_WITHOUT, swap=(dead, dead)))
    r = fly(CFG, specs(), duration_s=t_kill + 60.0, commands=[swap, reform], kills=[Kill(dead, t_kill)], seed=4)
    alive = [v for v in CFG.ids if v != dead]
    assert all(r.of(v, "plan_started") for v in alive)
    assert not any(e.details.get("phase") == "formed" for e in r.of(alive[0], "plan_started"))
    # every other companion saw it stale, held, then lost, then took the re-formation
    for v in alive:
        assert any(e.details["vehicle"] == dead for e in r.of(v, "peer_lost")), v
        assert any(dead in e.details["stale"] for e in r.of(v, "hold")), v
        assert [e.details["epoch"] for e in r.of(v, "plan_started")] == [1, 2], v
    rp = [e.details for v in alive for e in r.of(v, "reform_planned")]
    assert len(rp) == 1 and rp[0]["status"] in ("transition", "direct") and rp[0]["radius_m"][dead] > 0
    coord = min(alive)
    got = [e.details for v in alive if v != coord for e in r.of(v, "plan_received") if e.details["epoch"] == 2]
    assert len(got) == 4 and all(g["result"] == "accepted" and g["note"] == "recomputed: identical" for g in got)
    # re-formed: the five on the slots of the re-formation (k_c sigma_ij = 10 m), from telemetry
    ids = list(CFG.ids)
    idx = [ids.index(v) for v in alive]
    q = np.array([r.last_ne_m[v] for v in ids])
    tgt = np.array(rp[0]["targets_m"], float)
    err = pair_error(q[idx], tgt[idx])
    print(f"\nkill v{dead}: re-formed, pair error {err:.2f} m, shift {rp[0]['shift_m']}, "
          f"radius {rp[0]['radius_m'][dead]:.2f} m, tries {rp[0]['tries']}, min distance {r.min_distance_m:.2f} m "
          f"(d_s {D_S}), {r.sim_s:.0f} s flown in {r.wall_s:.0f} s")
    assert err <= 10.0
    assert r.min_distance_m > D_S
    # and clear of the dead vehicle's disk by d_s at the end
    dq = np.linalg.norm(q[idx] - q[ids.index(dead)], axis=1)
    assert dq.min() > D_S + rp[0]["radius_m"][dead]
