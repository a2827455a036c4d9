"""Companion killed mid-swap, the others re-form without it: companion cores and simulated
autopilots in process, lockstep (fcfca_lab/scenario/companions.py), seeded.

The fault matrix's row over real processes (tests/scenario/test_fault_matrix.py) on a
loaded machine may starve; this is the same flight, the same cores and the same
simulated ArduCopters, deterministic, for every vehicle of the six as the dead one (the
planner is told that the lost vehicle may not move: it is never a mover of the
re-formation). Distances from every vehicle's own telemetry and from the simulator's
ground truth, the dead one's included. Marked e2e for its length (about 25 s each).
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


@pytest.mark.parametrize("dead", [1, 2, 3, 4, 5, 6])
def test_companion_killed_the_rest_re_form_without_it_no_breach(dead):
    swap = Command(T_CMD, fm.FormationCommand(1, fm.Command.SWAP, swap=(2, 5)))
    t_kill = T_CMD + 1.0 + 5.0                        # 5 s into the transition (plan_lead_s 1 s)
    reform = Command(t_kill + 7.0, fm.FormationCommand(2, fm.Command.REFORM_WITHOUT, swap=(dead, dead)))
    r = fly(CFG, specs(), duration_s=t_kill + 60.0, commands=[swap, reform], kills=[Kill(dead, t_kill)], seed=4,
            control=lambda f: ())                     # records the ground truth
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
    # from ground truth: when the five first came within k_c sigma_ij of the re-formation
    # (after the command), and the closest any two came -- the dead one included
    t_re = reform.t_s
    tr = r.truth_t_s >= t_re
    errs = np.array([pair_error(x[idx], tgt[idx]) for x in r.truth_ne_m[tr]])
    formed = np.nonzero(errs <= 10.0)[0]
    t_formed = float(r.truth_t_s[tr][formed[0]] - t_re) if formed.size else None
    dist = np.linalg.norm(r.truth_ne_m[:, :, None] - r.truth_ne_m[:, None, :], axis=-1)
    dist[:, np.arange(6), np.arange(6)] = np.inf
    truth_min = float(dist.min())
    print(f"\nkill v{dead}: re-formed {t_formed:.1f} s after the command, pair error {err:.2f} m, shift "
          f"{rp[0]['shift_m']}, radius {rp[0]['radius_m'][dead]:.2f} m, tries {rp[0]['tries']}, min distance "
          f"{r.min_distance_m:.2f} m telemetry / {truth_min:.2f} m ground truth (d_s {D_S}), "
          f"{r.sim_s:.0f} s flown in {r.wall_s:.0f} s")
    assert err <= 10.0
    assert t_formed is not None and t_formed < 45.0
    assert r.min_distance_m > D_S and truth_min > D_S
    # and clear of the dead vehicle's disk by d_s at the end
    dq = np.linalg.norm(q[idx] - q[ids.index(dead)], axis=1)
    assert dq.min() > D_S + rp[0]["radius_m"][dead]
