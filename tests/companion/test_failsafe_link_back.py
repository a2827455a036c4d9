"""The autopilot's link back after a loss, its mode not heard yet (failsafe.py): the
companion streams the hold on its checked path until a HEARTBEAT tells the mode, so an
autopilot that still flies OFFBOARD (a simulator that stalled; a telemetry-only loss)
does not fall to its offboard-loss loiter for want of a setpoint."""

from __future__ import annotations

import pytest

from fcfca_uav.companion.engage import Engage
from fcfca_uav.mavlink import modes
from fcfca_uav.mavlink.frames import ned_to_geodetic

from test_component import ORIGIN, T0, Rig, _lose_link, engage, positions_at


def _positions_only(rig: Rig, now: float, pos_ne, vel_ne=(27.5, 0.0), alt=450.0) -> None:
    """The autopilot's position messages without a HEARTBEAT (1 Hz on PX4: the first
    telemetry after a gap is most often not one)."""
    g = ned_to_geodetic((pos_ne[0], pos_ne[1], -alt), ORIGIN)
    lat, lon, alt_mm = g.to_mavlink()
    for m in (rig.ap_enc.message("LOCAL_POSITION_NED", time_boot_ms=int(now * 1000) % 2**32, x=0.0, y=0.0,
                                 z=-alt, vx=float(vel_ne[0]), vy=float(vel_ne[1]), vz=0.0),
              rig.ap_enc.message("GLOBAL_POSITION_INT", time_boot_ms=int(now * 1000) % 2**32, lat=lat, lon=lon,
                                 alt=alt_mm, relative_alt=alt_mm, vx=int(vel_ne[0] * 100), vy=int(vel_ne[1] * 100),
                                 vz=0, hdg=0)):
        rig.receive_ap(m, now)


def _silence_then_positions(rig: Rig, t: float, periods: int = 8) -> float:
    """2 s of autopilot silence (peers go on), then ``periods`` ticks of positions only."""
    for _ in range(40):
        for v, p in positions_at(t).items():
            if v != rig.vid:
                rig.peer_state(v, t, p)
        rig.tick(t)
        t += 0.05
    assert rig.comp.engage is Engage.LOST
    rig.ap_received()
    for _ in range(periods):
        pos = positions_at(t)
        _positions_only(rig, t, pos[rig.vid])
        for v, p in pos.items():
            if v != rig.vid:
                rig.peer_state(v, t, p)
        rig.tick(t)
        t += 0.05
    return t


@pytest.fixture
def rig():
    return Rig()


def _setpoints(msgs) -> list:
    return [m for m in msgs if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]


def test_link_back_holds_on_the_path_until_the_mode_is_heard_then_engages_again(rig):
    t = engage(rig, T0)
    t = _silence_then_positions(rig, t)
    sp = _setpoints(rig.ap_received())
    assert rig.comp.engage is Engage.LOST               # the mode decides, not the positions
    assert len(sp) >= 7                                  # a setpoint every period from the first
    # the hold: the formation's reference velocity (cruise north), the point on the path
    assert all(m.vx == pytest.approx(27.5, abs=1e-3) and m.vy == pytest.approx(0.0, abs=1e-3) for m in sp)
    holds = [e for e in rig.events("hold") if "autopilot link back" in e["reason"]]
    assert len(holds) == 1 and holds[0]["reason"].endswith("its mode not heard yet")
    # the HEARTBEAT says OFFBOARD: engaged again, the guidance flies on
    rig.step(t, positions_at(t))
    assert rig.comp.engage is Engage.ENGAGED
    assert rig.events("engage")[-1]["reason"] == "autopilot link back"


def test_link_back_to_an_autopilot_that_left_offboard_releases_and_stops(rig):
    t = engage(rig, T0)
    t = _silence_then_positions(rig, t, periods=4)
    assert _setpoints(rig.ap_received())
    rig._mode = modes.FlightMode.HOLD                    # its offboard-loss failsafe took it
    rig.step(t, positions_at(t))
    assert rig.comp.engage is Engage.RELEASED
    rig.ap_received()
    for _ in range(10):
        t += 0.05
        rig.step(t, positions_at(t))
    assert not _setpoints(rig.ap_received())             # released: nothing streams


def test_no_hold_while_the_link_is_still_lost(rig):
    t = engage(rig, T0)
    for k in range(80):
        for v, p in positions_at(t).items():
            if v != rig.vid:
                rig.peer_state(v, t, p)
        rig.tick(t)
        t += 0.05
        if k == 39:
            assert rig.comp.engage is Engage.LOST
            rig.ap_received()
    # lost and nothing comes back: the stream stays stopped (the autopilot's failsafe)
    assert not _setpoints(rig.ap_received())
    assert not [e for e in rig.events("hold") if "autopilot link back" in e["reason"]]


def test_a_link_lost_during_the_warm_up_starts_the_procedure_again():
    """The stream warmed up, OFFBOARD not yet asked for: the autopilot flew its own mode
    all along, so the link's return starts the procedure again instead of releasing."""
    from fcfca_uav.companion.engage import Trigger, link_back_trigger, transition
    assert link_back_trigger(Engage.WARMUP, offboard=False) is Trigger.LINK_BACK_IDLE
    assert transition(Engage.LOST, link_back_trigger(Engage.WARMUP, False)) is Engage.WAITING
    assert link_back_trigger(Engage.WARMUP, offboard=True) is Trigger.LINK_BACK_OFFBOARD
    # once OFFBOARD was asked for, or flown, another mode after the loss releases
    for before in (Engage.REQUESTING, Engage.ENGAGED):
        assert transition(Engage.LOST, link_back_trigger(before, False)) is Engage.RELEASED
    r = Rig()
    t = T0
    for _ in range(80):                                  # ready, then warming up
        r.step(t, positions_at(t))
        t += 0.05
        if r.comp.engage is Engage.WARMUP:
            break
    assert r.comp.engage is Engage.WARMUP
    t = _lose_link(r, t)                                 # 2 s of autopilot silence
    for _ in range(5):                                   # back, its HEARTBEAT says HOLD
        r.step(t, positions_at(t))
        t += 0.05
    assert r.comp.engage in (Engage.WAITING, Engage.WARMUP)
    assert r.events("engage")[-1]["frm"] in ("lost", "waiting")
