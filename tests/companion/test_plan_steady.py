"""A commanded transition starts only once every vehicle flies its guidance command
(fcfca_uav/companion/steady.py): the tolerance, the judgement, and the six-missile swap
commanded while the formation still turns back from its autopilot's loiter."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fcfca_uav.companion import steady
from fcfca_uav.companion.config import load_config
from fcfca_uav.mavlink import formation as fm
from fcfca_uav.mavlink.frames import GeoPoint, ned_to_geodetic
from sitl_harness import dynamics as dyn
from sitl_harness.autopilot import VehicleSpec

ROOT = Path(__file__).resolve().parents[2]


def test_the_tolerance_is_the_error_removed_within_half_the_margin():
    # e^2 / (2 a) = margin / 2
    e = steady.tolerance_mps(8.0, 50.0)
    assert e == pytest.approx(20.0) and e ** 2 / (2 * 8.0) == pytest.approx(25.0)
    assert steady.tolerance_mps(1.5, 6.0) == pytest.approx(3.0)
    # no margin, or none given: the floor (a hovering multirotor's velocity noise)
    assert steady.tolerance_mps(3.0, 0.0) == steady.FLOOR_MPS
    assert steady.tolerance_mps(0.0, 10.0) == steady.FLOOR_MPS


def test_off_command_names_the_vehicles_beyond_their_tolerance():
    vel = {1: np.array([1020.0, 0.0]), 2: np.array([632.0, 806.0]), 3: np.array([1021.0, 5.0]),
           4: np.array([math.nan, 0.0])}
    cmd = {1: np.array([1020.0, 0.0]), 2: np.array([1020.0, 0.0]), 3: np.array([1020.0, 0.0]),
           4: np.array([1020.0, 0.0])}
    off = steady.off_command(vel, cmd, {1: 20.0, 2: 20.0, 3: 5.0, 4: 20.0})
    assert set(off) == {2, 3, 4}                       # a velocity that is not finite is off
    assert off[2] == pytest.approx(math.hypot(388.0, 806.0))
    assert off[3] == pytest.approx(math.hypot(1.0, 5.0))
    # a vehicle without a command is not judged
    assert steady.off_command({5: np.array([0.0, 0.0])}, {}, {5: 1.0}) == {}


@pytest.mark.e2e
def test_six_missile_swap_commanded_mid_turn_waits_for_the_formation_then_keeps_d_s():
    """The missiles fly 52 degrees off their cruise heading when the companions engage
    (as after the simulated PX4's loiter on a starved machine) and the swap is commanded
    at once: the coordinator waits (plan_waiting, its STATUSTEXT) until every missile
    flies its command, then plans; the swap keeps d_s by the simulator's ground truth."""
    from fcfca_lab.scenario.companions import Command, Stop, fly
    cfg = load_config(ROOT / "scenarios/formations/companion_six_missile.toml")
    home = GeoPoint(30.0, 120.0, 0.0)
    specs = [VehicleSpec(profile="px4", limits=dyn.VehicleLimits.supersonic_missile(),
                         home=ned_to_geodetic((p[0], p[1], 0.0), home), pos_ned_m=(0.0, 0.0, -10000.0),
                         vel_ned_mps=(632.0, 806.0, 0.0), airborne=True) for p in cfg.formation.positions_m]
    swap = Command(6.0, fm.FormationCommand(1, fm.Command.SWAP, swap=(2, 5)))
    def control(f):
        # the truth is recorded with a control; stop 2 s after every companion said formed
        done = [f.of(v, "formed") for v in cfg.ids]
        if all(done) and f.now_s > max(e[-1].t_s for e in done) + 2.0:
            return [Stop()]
        return ()

    r = fly(cfg, specs, duration_s=200.0, commands=[swap], seed=1, control=control)
    wait = r.of(1, "plan_waiting")
    go = r.of(1, "plan_steady")
    ann = r.of(1, "plan_announced")
    assert len(wait) == 1 and wait[0].details["epoch"] == 1 and max(wait[0].details["off_command_mps"].values()) > 100
    assert len(go) == 1 and go[0].t_s >= wait[0].t_s and ann and ann[0].t_s >= go[0].t_s
    assert go[0].details["waited_s"] > 5.0
    assert all(r.of(v, "formed") for v in cfg.ids)
    t = np.asarray(r.truth_t_s)
    q = np.asarray(r.truth_ne_m)
    d = np.linalg.norm(q[:, :, None, :] - q[:, None, :, :], axis=-1)
    d[:, np.arange(6), np.arange(6)] = np.inf
    dmin = float(d.min())
    print(f"\nMEASURED mid-turn swap in process: waited {go[0].details['waited_s']:.1f} s, "
          f"min true distance {dmin:.1f} m (d_s 650 m), formed at {r.of(1, 'formed')[0].t_s - 1000.0:.1f} s")
    assert dmin > 650.0, dmin
