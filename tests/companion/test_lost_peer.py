"""A lost peer and the re-formation without it: companion cores driven directly, no sockets.

The six-vehicle swap formation (scenarios/formations/companion_six_scaled.toml,
multirotors hovering, d_s 26 m); the test is the autopilot and every other companion.
Vehicle 2 -- in the middle of the front row -- goes silent; times are formation time.
"""

from __future__ import annotations

import numpy as np
import pytest

from fcfca_uav.companion import consensus as cs
from fcfca_uav.companion.config import ConfigError, parse_config
from fcfca_uav.companion.core import CompanionCore, Link, companion_sysid
from fcfca_uav.companion.engage import Engage
from fcfca_uav.companion.failsafe import Action
from fcfca_uav.companion.lost import HORIZON_S
from fcfca_uav.core.coordination import evaluate
from fcfca_uav.core.recovery import obstacle_params
from fcfca_uav.mavlink import modes
from fcfca_uav.mavlink.codec import Encoder, Parser, mav
from fcfca_uav.mavlink.frames import GeoPoint, ned_to_geodetic

from tests.scenario.scenario_paths import ROOT

SIX = (ROOT / "scenarios/formations/companion_six_scaled.toml").read_text()
ORIGIN = GeoPoint(30.0, 120.0, 0.0)
T0 = 1000.0
GCS = ("127.0.0.1", 9999)
LOST = 2


def config(extra: str = ""):
    text = SIX.replace("plan_margin_m = 4.0", "plan_margin_m = 4.0\n" + extra) if extra else SIX
    return parse_config(text)


class Rig:
    """Companion ``vid``; the test is its PX4 multirotor and every other companion."""

    def __init__(self, vid: int, cfg=None) -> None:
        self.cfg = cfg or config()
        self.comp = CompanionCore(self.cfg, vid, extra_gcs=(GCS,))
        self.vid = vid
        self.ap_enc = Encoder(vid, 1)
        self.peer_enc = {v: Encoder(companion_sysid(k), 191) for k, v in enumerate(self.cfg.ids)}
        self.addr = {v.id: (self.cfg.network.host, v.network_port) for v in self.cfg.vehicles}
        self.parser = Parser()
        self.net_out: list = []
        self.events: list = []
        self.mode = modes.FlightMode.HOLD
        self.slots = {v: tuple(p) for v, p in zip(self.cfg.ids, self.cfg.formation.positions_m)}

    def _collect(self) -> None:
        for out in self.comp.take_outgoing():
            if out.link is Link.NETWORK:
                self.net_out += self.parser.feed_datagram(out.data)
        self.events += self.comp.take_events()

    def autopilot(self, now: float, pos_ne) -> None:
        enc = modes.encode_mode(modes.AutopilotFamily.PX4, modes.VehicleClass.MULTIROTOR, self.mode, armed=True)
        g = ned_to_geodetic((pos_ne[0], pos_ne[1], -50.0), ORIGIN)
        lat, lon, alt_mm = g.to_mavlink()
        for m in (self.ap_enc.message("HEARTBEAT", type=mav.MAV_TYPE_QUADROTOR, autopilot=mav.MAV_AUTOPILOT_PX4,
                                      base_mode=enc.base_mode, custom_mode=enc.custom_mode,
                                      system_status=mav.MAV_STATE_ACTIVE, mavlink_version=3),
                  self.ap_enc.message("LOCAL_POSITION_NED", time_boot_ms=int(now * 1000) % 2**32, x=0.0, y=0.0,
                                      z=-50.0, vx=0.0, vy=0.0, vz=0.0),
                  self.ap_enc.message("GLOBAL_POSITION_INT", time_boot_ms=int(now * 1000) % 2**32, lat=lat,
                                      lon=lon, alt=alt_mm, relative_alt=alt_mm, vx=0, vy=0, vz=0, hdg=0)):
            self.comp.receive(Link.AUTOPILOT, m, now)
        self._collect()

    def peer(self, vid: int, t_s: float, pos_ne, vel_ne=(0.0, 0.0), flags: int = 7) -> None:
        g = ned_to_geodetic((pos_ne[0], pos_ne[1], -50.0), ORIGIN)
        lat, lon, alt = g.to_mavlink()
        data = self.peer_enc[vid].message("FCFCA_PEER_STATE", time_usec=int(t_s * 1e6), lat=lat, lon=lon, alt=alt,
                                          vn=float(vel_ne[0]), ve=float(vel_ne[1]), vd=0.0, epoch=0,
                                          vehicle_id=vid, phase=0, flags=flags)
        self.net(data, t_s, vid)

    def net(self, data: bytes, now: float, vid: int | None = None) -> None:
        self.comp.receive(Link.NETWORK, data, now, self.addr[vid] if vid is not None else GCS)
        self._collect()

    def command(self, now: float, command: int, a: int, epoch: int = 1) -> None:
        data = Encoder(255, 190).message("FCFCA_FORMATION_COMMAND", epoch=epoch, target_n=[0.0] * 8,
                                         target_e=[0.0] * 8, command=command, count=0, vehicle_ids=[0] * 8,
                                         swap_a=a, swap_b=0)
        self.net(data, now)

    def step(self, now: float, silent=(), lost_pos=None, lost_vel=(0.0, 0.0)) -> None:
        self.autopilot(now, self.slots[self.vid])
        for v, p in self.slots.items():
            if v != self.vid and v not in silent:
                self.peer(v, now, lost_pos if (v == LOST and lost_pos is not None) else p,
                          lost_vel if v == LOST else (0.0, 0.0))
        self.comp.tick(now)
        self._collect()
        if self.comp.engage is Engage.REQUESTING:
            self.mode = modes.FlightMode.OFFBOARD

    def named(self, name: str) -> list[dict]:
        return [e.details for e in self.events if e.name == name]

    def plans_sent(self) -> list:
        return [m for m in self.net_out if m.get_type() == "FCFCA_PLAN"]


def fly(rig: Rig, t: float, seconds: float, **kw) -> float:
    for _ in range(int(round(seconds / 0.05))):
        rig.step(t, **kw)
        t += 0.05
    return t


def lose_vehicle_2(rig: Rig) -> float:
    """Engage, then vehicle 2 is heard last at T0 + 3 s moving east at 1 m/s, then silent."""
    t = fly(rig, T0, 3.0, lost_vel=(0.0, 1.0))
    assert rig.comp.engage is Engage.ENGAGED
    return fly(rig, t, 6.0, silent=(LOST,))


def test_a_silent_peer_is_stale_then_lost_with_a_growing_disk():
    rig = Rig(1)
    t = fly(rig, T0, 3.0, lost_vel=(0.0, 1.0))
    t_last = t - 0.05
    t = fly(rig, t, 2.0, silent=(LOST,))
    assert rig.comp.stale_ids == {LOST} and not rig.named("peer_lost")      # stale, not yet lost (5 s)
    t = fly(rig, t, 3.5, silent=(LOST,))
    lost = rig.named("peer_lost")
    assert len(lost) == 1 and lost[0]["vehicle"] == LOST and lost[0]["kind"] == "multirotor"
    assert lost[0]["age_s"] == pytest.approx(5.0, abs=0.06)
    lv = rig.comp.lost.lost[LOST]
    assert lv.last_t_s == pytest.approx(t_last)
    # 1 m/s east: it flew on <= 3 s and braked (0.5 m at 1 m/s^2): reach 3.5 m; the disk is
    # centred half-way along it and its radius grows with the drift, to a bound
    assert lv.reach_m(t) == pytest.approx(3.5)
    assert lv.center_m(t) == pytest.approx(np.array([0.0, 1.75]), abs=0.05)
    assert lv.radius_m(t_last + 6) < lv.radius_m(t_last + 20) < lv.bound_radius_m() == pytest.approx(1.75 + 3.0)
    # the companion's view of it is the disk's centre, not its dead-reckoned track
    q = rig.comp.positions(t)
    assert q[rig.cfg.ids.index(LOST)] == pytest.approx(lv.center_m(t))


def test_reform_without_command_plans_the_others_clear_of_the_disk_and_everyone_agrees():
    c1, c3 = Rig(1), Rig(3)
    t = lose_vehicle_2(c1)
    lose_vehicle_2(c3)
    c1.command(t, 3, LOST)          # FCFCA_COMMAND_REFORM_WITHOUT, the lost vehicle in swap_a
    c1.step(t, silent=(LOST,))
    rp = c1.named("reform_planned")
    assert rp and rp[-1]["status"] in ("transition", "direct"), rp
    ann = c1.comp.ann
    k = c1.cfg.ids.index(LOST)
    assert ann.flown and np.all(ann.deltas_m[k] == 0.0)
    assert ann.targets_m[k] == pytest.approx(ann.positions_m[k])             # an obstacle where it is
    r = rp[-1]["radius_m"][LOST]
    assert r == pytest.approx(c1.comp.lost.lost[LOST].radius_m(ann.t_start_s + HORIZON_S), abs=1e-3)
    # the others keep their shape, translated as one ...
    keep = [j for j in range(6) if j != k]
    slots = np.array(c1.cfg.formation.positions_m)
    d = ann.targets_m[keep] - slots[keep]
    assert np.allclose(d, d[0], atol=1e-3) and np.linalg.norm(d[0]) > 0
    # ... every slot clear of the disk by k_c sigma + d_s + r, and the plan passes the exact
    # check with every pair of the lost vehicle at d_s + r (+ the plan margin)
    p = c1.cfg.formation.params
    dist = np.linalg.norm(ann.targets_m[keep] - ann.targets_m[k], axis=1)
    assert np.all(dist > p.k_c * p.sigma_ij_m[0, 1] + 26.0 + r)
    grown = obstacle_params(c1.comp.gcfg.params, {k: r})
    ev = evaluate(ann.positions_m, ann.targets_m, ann.deltas_m, grown)
    assert bool(ev.all_ok) and ev.clearance_m[k, keep].min() > 26.0 + r
    # another companion recomputes the same plan from the message: one digest
    plan = c1.plans_sent()[-1]
    c3.net(plan.get_msgbuf(), t, 1)
    got = c3.named("plan_received")
    assert got[-1]["result"] == "accepted" and got[-1]["note"] == "recomputed: identical"
    # once the plan starts the lost vehicle no longer makes anyone hold, and the reference
    # is anchored on it
    t = fly(c1, t + 0.05, 1.5, silent=(LOST,))
    assert c1.named("plan_started") and c1.comp.state.epoch == 1
    assert c1.comp.stale_ids == {LOST}
    assert c1.comp.decision.action is Action.FLY
    assert c1.comp.lost.anchor_indices() == [k]


def test_reform_without_a_vehicle_that_is_not_lost_is_refused():
    rig = Rig(1)
    t = fly(rig, T0, 3.0)
    rig.command(t, 3, 4)
    rig.step(t)
    rej = rig.named("command_rejected")
    assert rej and "vehicle 4 is not lost" in rej[-1]["reason"] and rig.comp.ann is None
    rig.command(t, 3, 9, epoch=2)
    rig.step(t)
    assert "not in the formation" in rig.named("command_rejected")[-1]["reason"]


def test_without_a_command_the_formation_holds_and_reform_after_s_re_forms_on_its_own():
    rig = Rig(1)                     # default: reform_after_s = 0, off
    t = lose_vehicle_2(rig)
    t = fly(rig, t, 20.0, silent=(LOST,))
    assert rig.comp.ann is None and rig.comp.state.epoch == 0
    auto = Rig(1, config("reform_after_s = 8.0"))
    t = lose_vehicle_2(auto)
    assert auto.comp.ann is None                                   # lost 6 s < 8 s
    t = fly(auto, t, 3.0, silent=(LOST,))
    cmd = auto.named("command")
    assert cmd and cmd[-1]["by"] == "reform_after_s" and cmd[-1]["reform_without"] == LOST
    assert cmd[-1]["age_s"] == pytest.approx(8.0, abs=0.06)
    assert auto.comp.ann is not None and auto.comp.ann.flown and auto.comp.ann.epoch == 1


def test_a_lost_vehicle_that_comes_back_outside_its_disk_makes_the_others_hold():
    rig = Rig(1)
    t = lose_vehicle_2(rig)
    rig.command(t, 3, LOST)
    t = fly(rig, t, 1.5, silent=(LOST,))
    assert rig.comp.decision.action is Action.FLY
    # heard again, 30 m from where its disk is: back, still out of the formation, and a
    # moving obstacle the plan was not checked against: hold
    rig.step(t, lost_pos=(-30.0, 10.0))
    back = rig.named("lost_peer_back")
    assert back and back[-1] == {"vehicle": LOST, "excluded": True}
    assert rig.comp.decision.action is Action.HOLD
    assert rig.comp.lost.anchor_indices() == []


@pytest.mark.parametrize("text, key", [("lost_after_s = 2.0", "companion.lost_after_s"),
                                       ("reform_after_s = 4.0", "companion.reform_after_s"),
                                       ("lost_loiter_radius_m = -1", "companion.lost_loiter_radius_m")])
def test_config_keys_are_validated(text, key):
    with pytest.raises(ConfigError) as e:
        config(text)
    assert e.value.key == key


def test_the_re_formation_waits_while_another_vehicle_is_stale_then_plans():
    rig = Rig(1)
    t = fly(rig, T0, 3.0)
    t = fly(rig, t, 4.0, silent=(LOST,))
    t = fly(rig, t, 2.0, silent=(LOST, 4))          # vehicle 4 stale for a moment, 2 still lost
    rig.command(t, 3, LOST)
    rig.step(t, silent=(LOST, 4))
    w = rig.named("reform_waiting")
    assert w and w[-1]["uncontrolled"] == [4] and rig.comp.ann is None
    t = fly(rig, t + 0.05, 1.2, silent=(LOST,))     # 4 fresh again: planned within a second
    rp = rig.named("reform_planned")
    assert rp and rp[-1]["status"] in ("transition", "direct") and rig.comp.ann.flown
