"""Fixed-wings: a companion killed mid-transition, the others re-form once its loiter
circle is behind them (in process, lockstep, seeded: fcfca_lab/scenario/companions.py).

The outfield swap (paper IV.B: UAV1 from 60 m behind UAV0 to 100 m ahead, 27.5 m/s,
d_s 26 m, simulated PX4 fixed-wings) with a third vehicle 250 m west. UAV0's companion is
killed 6 s after the command, while UAV1 passes it; PX4 Hold makes UAV0 loiter (120 m, the
airframe's radius). ``reform-without 0`` 7 s later: the survivors wait until the circle is
behind every leg, then fly their slots. Distances from every vehicle's telemetry, the
loitering UAV0's included. Marked e2e for its length.
"""

from __future__ import annotations

import numpy as np
import pytest

from fcfca_uav.companion.config import parse_config
from fcfca_uav.mavlink import formation as fm
from fcfca_uav.mavlink.frames import GeoPoint, ned_to_geodetic
from fcfca_lab.scenario.companions import Command, Kill, fly
from sitl_harness import dynamics as dyn
from sitl_harness.autopilot import VehicleSpec

from scenario_paths import SCENARIOS

pytestmark = pytest.mark.e2e

TEXT = (SCENARIOS / "formations" / "companion_outfield.toml").read_text().replace(
    "altitude_gain = 0.5", "altitude_gain = 0.5\nlost_loiter_radius_m = 120.0") + """
[[vehicle]]
id = 2
position_m = [0.0, -250.0]
target_m = [0.0, -250.0]
"""
CFG = parse_config(TEXT)
HOME = GeoPoint(30.0, 120.0, 0.0)
D_S = 26.0
T_CMD = 10.0
NEW = np.array([[0.0, 0.0], [100.0, 0.0], [0.0, -250.0]])


def specs():
    return [VehicleSpec(profile="px4", limits=dyn.VehicleLimits.fixed_wing(),
                        home=ned_to_geodetic((float(p[0]), float(p[1]), 0.0), HOME), pos_ned_m=(0.0, 0.0, -450.0),
                        vel_ned_mps=(27.5, 0.0, 0.0), airborne=True) for p in CFG.formation.positions_m]


def test_fixed_wing_killed_the_rest_re_form_once_its_circle_is_behind():
    assert dyn.VehicleLimits.fixed_wing().loiter_radius_m == 120.0
    cmd = Command(T_CMD, fm.FormationCommand(1, fm.Command.NEW_CONFIGURATION, (0, 1, 2), NEW))
    t_kill = T_CMD + 6.0
    reform = Command(t_kill + 7.0, fm.FormationCommand(2, fm.Command.REFORM_WITHOUT, swap=(0, 0)))
    r = fly(CFG, specs(), duration_s=t_kill + 70.0, commands=[cmd, reform], kills=[Kill(0, t_kill)], seed=2)
    for v in (1, 2):
        assert any(e.details["vehicle"] == 0 and e.details["kind"] == "fixed_wing" for e in r.of(v, "peer_lost"))
        assert [e.details["epoch"] for e in r.of(v, "plan_started")] == [1, 2], v
    wait = r.of(1, "reform_waiting")
    rp = r.of(1, "reform_planned")
    assert len(rp) == 1 and rp[0].details["status"] in ("transition", "direct")
    rec = [e.details for e in r.of(2, "plan_received") if e.details["epoch"] == 2]
    assert rec and rec[-1]["result"] == "accepted" and rec[-1]["note"] == "recomputed: identical"
    q = np.array([r.last_ne_m[v] for v in (0, 1, 2)])
    rel = q[1] - q[2]
    err = float(np.linalg.norm(rel - (NEW[1] - NEW[2])))
    started = r.of(1, "plan_started")[-1].t_s
    print(f"\nfixed-wing v0 killed: waited {'%.1f m behind' % wait[0].details['behind_m'] if wait else 'no'}, "
          f"re-formation started {started - 1000.0 - t_kill:.1f} s after the kill, pair error {err:.2f} m, "
          f"min distance {r.min_distance_m:.1f} m (d_s {D_S}), {r.sim_s:.0f} s flown in {r.wall_s:.0f} s")
    assert err <= 7.07                                      # k_c sigma_ij
    assert r.min_distance_m > D_S                           # the loitering UAV0 included
    assert np.hypot(*(q[0] - q[1])) > 300.0                 # left behind
