"""One companion core driven directly: bytes and time in, bytes and events out, no sockets.

The test speaks MAVLink on both of the core's links: as its autopilot (HEARTBEAT,
GLOBAL_POSITION_INT, LOCAL_POSITION_NED) and as the other companions and the ground
station (FCFCA_PEER_STATE, commands, plans). ``receive`` and ``tick`` take the
formation time, so every timeout is exercised exactly.
"""

from __future__ import annotations

import numpy as np
import pytest

from fcfca_uav.companion import consensus as cs
from fcfca_uav.companion.config import parse_config
from fcfca_uav.companion.core import CompanionCore, Link, companion_sysid
from fcfca_uav.companion.engage import TRANSITIONS, Engage, EngageError, Trigger, transition
from fcfca_uav.core.coordination import evaluate
from fcfca_uav.core.guidance import Phase
from fcfca_uav.mavlink import formation as fm
from fcfca_uav.mavlink import modes
from fcfca_uav.mavlink.codec import Encoder, Parser, mav
from fcfca_uav.mavlink.frames import GeoPoint, ned_to_geodetic
from paper_params import PAPER_PARAMS_TOML

ORIGIN = GeoPoint(30.0, 120.0, 0.0)
T0 = 1000.0
BASE_PORT = 14600
GCS = ("127.0.0.1", 9999)


def three_vehicle_config(base: int, algorithm: str = "fcfca") -> str:
    return f"""
name = "three in a row"
{PAPER_PARAMS_TOML}[origin]
lat_deg = 30.0
lon_deg = 120.0
alt_m = 0.0
[companion]
cruise_velocity_mps = [27.5, 0.0]
max_speed_mps = 33.0
min_speed_mps = 21.0
max_accel_mps2 = 1.5
algorithm = "{algorithm}"
[network]
base_port = {base}
[[vehicle]]
id = 0
position_m = [0.0, 0.0]
target_m = [0.0, 0.0]
[[vehicle]]
id = 1
position_m = [-60.0, 0.0]
target_m = [100.0, 0.0]
[[vehicle]]
id = 2
position_m = [0.0, 80.0]
target_m = [0.0, 80.0]
"""


class Rig:
    """Companion ``vid`` of a three-vehicle formation; the test is everyone else."""

    def __init__(self, vid: int = 1, algorithm: str = "fcfca") -> None:
        self.cfg = parse_config(three_vehicle_config(BASE_PORT, algorithm))
        self.comp = CompanionCore(self.cfg, vid, extra_gcs=(GCS,))
        self.vid = vid
        self.ap_enc = Encoder(vid + 1, 1)
        self.peer_enc = {v: Encoder(companion_sysid(k), 191) for k, v in enumerate(self.cfg.ids)}
        self.addr = {v.id: (self.cfg.network.host, v.network_port) for v in self.cfg.vehicles}
        self.ap_parser, self.peer_parser = Parser(), Parser()
        self._ap_out: list = []
        self._net_out: list = []            # (message, destinations)
        self.event_log: list = []

    def _collect(self) -> None:
        for out in self.comp.take_outgoing():
            if out.link is Link.AUTOPILOT:
                self._ap_out += self.ap_parser.feed_datagram(out.data)
            else:
                self._net_out += [(m, out.to) for m in self.peer_parser.feed_datagram(out.data)]
        self.event_log += self.comp.take_events()

    def receive_ap(self, data: bytes, now: float) -> None:
        self.comp.receive(Link.AUTOPILOT, data, now)
        self._collect()

    def receive_net(self, data: bytes, now: float, vid: int | None = None) -> None:
        self.comp.receive(Link.NETWORK, data, now, self.addr[vid] if vid is not None else GCS)
        self._collect()

    def tick(self, now: float) -> None:
        self.comp.tick(now)
        self._collect()

    # --- the test as the autopilot
    def autopilot(self, now: float, pos_ne, vel_ne=(27.5, 0.0), mode=modes.FlightMode.HOLD, alt=450.0) -> None:
        enc = modes.encode_mode(modes.AutopilotFamily.PX4, modes.VehicleClass.FIXED_WING, mode, armed=True)
        g = ned_to_geodetic((pos_ne[0], pos_ne[1], -alt), ORIGIN)
        lat, lon, alt_mm = g.to_mavlink()
        msgs = [self.ap_enc.message("HEARTBEAT", type=mav.MAV_TYPE_FIXED_WING, autopilot=mav.MAV_AUTOPILOT_PX4,
                                    base_mode=enc.base_mode, custom_mode=enc.custom_mode,
                                    system_status=mav.MAV_STATE_ACTIVE, mavlink_version=3),
                self.ap_enc.message("LOCAL_POSITION_NED", time_boot_ms=int(now * 1000) % 2**32, x=0.0, y=0.0,
                                    z=-alt, vx=float(vel_ne[0]), vy=float(vel_ne[1]), vz=0.0),
                self.ap_enc.message("GLOBAL_POSITION_INT", time_boot_ms=int(now * 1000) % 2**32, lat=lat, lon=lon,
                                    alt=alt_mm, relative_alt=alt_mm, vx=int(vel_ne[0] * 100), vy=int(vel_ne[1] * 100),
                                    vz=0, hdg=0)]
        for m in msgs:
            self.receive_ap(m, now)

    def ap_received(self) -> list:
        out, self._ap_out = self._ap_out, []
        return out

    def peer_received(self, to=GCS) -> list:
        """What the core sent on the formation network to ``to`` since the last call."""
        out = [m for m, dest in self._net_out if to in dest]
        self._net_out = []
        return out

    # --- the test as the other companions
    def peer_state(self, vid: int, t_s: float, pos_ne, vel_ne=(27.5, 0.0), flags: int = 7, epoch: int = 0) -> None:
        g = ned_to_geodetic((pos_ne[0], pos_ne[1], -450.0), ORIGIN)
        lat, lon, alt = g.to_mavlink()
        data = self.peer_enc[vid].message("FCFCA_PEER_STATE", time_usec=int(t_s * 1e6), lat=lat, lon=lon, alt=alt,
                                          vn=float(vel_ne[0]), ve=float(vel_ne[1]), vd=0.0, epoch=epoch,
                                          vehicle_id=vid, phase=0, flags=flags)
        self.receive_net(data, t_s, vid)

    def send(self, vid: int, name: str, now: float = T0, **fields) -> None:
        self.receive_net(self.peer_enc[vid].message(name, **fields), now, vid)

    def step(self, now: float, positions: dict, stale: tuple = ()) -> None:
        """Feed the autopilot (unless this vehicle is in ``stale``) and the fresh peers at
        ``now``, then one receive + tick."""
        if self.vid not in stale:
            self.autopilot(now, positions[self.vid], mode=self._mode)
        for v, p in positions.items():
            if v != self.vid and v not in stale:
                self.peer_state(v, now, p)
        self.tick(now)

    _mode = modes.FlightMode.HOLD

    def events(self, name: str) -> list[dict]:
        return [e.details for e in self.event_log if e.name == name]


def positions_at(t: float, slots=((0.0, 0.0), (-60.0, 0.0), (0.0, 80.0))) -> dict:
    """Every vehicle on its slot, the reference cruising north at 27.5 m/s."""
    return {v: (s[0] + 27.5 * (t - T0), s[1]) for v, s in zip((0, 1, 2), slots)}


def command_new_configuration(rig: Rig, t: float) -> None:
    """The three-vehicle formation's epoch-1 command (vehicle 1 from -60 m to 100 m
    ahead), as the ground station sends it through peer 1's address."""
    rig.receive_net(rig.peer_enc[1].message(
        "FCFCA_FORMATION_COMMAND", epoch=1, target_n=[0.0, 100.0, 0.0] + [0.0] * 5,
        target_e=[0.0, 0.0, 80.0] + [0.0] * 5, command=1, count=3, vehicle_ids=[0, 1, 2] + [0] * 5,
        swap_a=0, swap_b=0), t)


@pytest.fixture
def rig():
    return Rig()


def engage(rig: Rig, t: float) -> float:
    """Run the PX4 procedure: readiness (telemetry at its rate), warm-up stream,
    OFFBOARD request, heartbeat shows it."""
    for _ in range(80):
        rig.step(t, positions_at(t))
        t += 0.05
        if rig.comp.engage is Engage.REQUESTING:
            rig._mode = modes.FlightMode.OFFBOARD
        if rig.comp.engage is Engage.ENGAGED:
            return t
    raise AssertionError(f"not engaged: {rig.comp.engage}")


def test_px4_procedure_streams_before_offboard_and_sets_all_axes(rig):
    t = engage(rig, T0)
    msgs = rig.ap_received()
    # before anything else, the telemetry the companion reads was asked for
    intervals = [m for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert {int(m.param1) for m in intervals} >= {33, 32}   # GLOBAL_POSITION_INT, LOCAL_POSITION_NED
    first_mode = next(i for i, m in enumerate(msgs) if m.get_type() == "COMMAND_LONG"
                      and m.command == mav.MAV_CMD_DO_SET_MODE)
    sp = [m for m in msgs[:first_mode] if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(sp) >= 20                                # > 1 s at 20 Hz before the switch
    cmd = msgs[first_mode]
    assert (int(cmd.param2), int(cmd.param3)) == (modes.Px4MainMode.OFFBOARD, 0)
    last = sp[-1]
    # PX4 fixed-wing: a path (position + velocity), with the airspeed by DO_CHANGE_SPEED
    assert last.type_mask == 0x0DC0 and last.coordinate_frame == mav.MAV_FRAME_LOCAL_NED
    assert last.vx == pytest.approx(27.5, abs=0.5) and abs(last.vz) < 0.1     # formed: cruise, hold altitude
    assert last.z == pytest.approx(-450.0, abs=0.5)
    speeds = [m for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == mav.MAV_CMD_DO_CHANGE_SPEED]
    assert speeds and speeds[-1].param2 == pytest.approx(27.5, abs=0.5)
    assert t - T0 > 1.0


def test_engage_table_refuses_every_pair_it_does_not_hold():
    for state in Engage:
        for trig in Trigger:
            if (state, trig) in TRANSITIONS:
                assert transition(state, trig) is TRANSITIONS[(state, trig)]
            else:
                with pytest.raises(EngageError, match=f"trigger {trig.value} is not allowed in state {state.value}"):
                    transition(state, trig)
    # nothing reaches ENGAGED but the mode showing in the heartbeat (or coming back in it)
    assert {k for k, v in TRANSITIONS.items() if v is Engage.ENGAGED} == {
        (Engage.REQUESTING, Trigger.MODE_SHOWN), (Engage.LOST, Trigger.LINK_BACK_OFFBOARD)}
    # a released companion never takes the vehicle back by itself
    assert {v for (s, _), v in TRANSITIONS.items() if s is Engage.RELEASED} == {Engage.LOST}


def test_the_core_fires_only_table_triggers(rig):
    rig.comp.engage = Engage.RELEASED
    with pytest.raises(EngageError):
        rig.comp._fire(Trigger.MODE_SHOWN, T0)


def test_autopilot_silence_stops_the_stream_and_is_reported(rig):
    t = engage(rig, T0)
    t_last_ap = t - 0.05
    rig.ap_received(); rig.peer_received()
    # the autopilot goes silent: peers keep talking, the loop keeps ticking
    for _ in range(40):
        for v, p in positions_at(t).items():
            if v != rig.vid:
                rig.peer_state(v, t, p)
        rig.tick(t)
        t += 0.05
    got = rig.ap_received()
    sp_times = [m.time_boot_ms / 1000 for m in got if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    # setpoints only while the last position was younger than autopilot_timeout_s (1.5 s)
    assert sp_times and max(sp_times) <= t_last_ap + 1.5 + 1e-6
    assert max(sp_times) < t - 0.4           # the last 0.4 s of ticks sent nothing
    assert rig.comp.engage is Engage.LOST
    texts = [m.text for m in rig.peer_received() if m.get_type() == "STATUSTEXT"]
    assert any("autopilot link lost" in x for x in texts), texts
    assert rig.events("engage") and rig.events("engage")[-1]["reason"] == "no autopilot telemetry"


def test_a_vehicle_without_the_plan_keeps_its_slot_then_adopts_a_late_plan(rig):
    t = engage(rig, T0)
    rig.send(0, "FCFCA_FORMATION_COMMAND", epoch=1, target_n=[0.0, 100.0, 0.0] + [0.0] * 5,
             target_e=[0.0, 0.0, 80.0] + [0.0] * 5, command=1, count=3, vehicle_ids=[0, 1, 2] + [0] * 5,
             swap_a=0, swap_b=0)
    for _ in range(60):                      # 3 s: the coordinator (vehicle 0) is fresh, its plan never arrives
        rig.step(t, positions_at(t))
        t += 0.05
    st = rig.comp.state
    assert st.epoch == 0 and st.phase is Phase.FORMED
    np.testing.assert_allclose(st.targets_m[1], (-60.0, 0.0))
    assert rig.comp.coordinator(t) == 0 and not rig.events("plan_announced")
    # the command was relayed once to the peers
    relayed = [m for m in rig.peer_received(to=rig.addr[2]) if m.get_type() == "FCFCA_FORMATION_COMMAND"]
    assert [m.epoch for m in relayed] == [1]
    assert not [m for m in rig.peer_received() if m.get_type() == "FCFCA_FORMATION_COMMAND"]
    # now the coordinator's plan arrives (late): verified, acknowledged, flown
    x = np.array([[0.0, 0.0], [-60.0, 0.0], [0.0, 80.0]])
    ann, _, _ = cs.compute(rig.comp.state, rig.comp.gcfg, epoch=1, coordinator=0, ids=(0, 1, 2), positions_m=x,
                           targets_m=[[0, 0], [100, 0], [0, 80]], stale=[False] * 3, t_snap_s=t, t_start_s=t + 0.5)
    assert ann.status is cs.PlanStatus.TRANSITION
    send_plan(rig, ann)
    for _ in range(20):
        rig.step(t, positions_at(t))
        t += 0.05
    assert rig.comp.state.epoch == 1 and rig.comp.state.phase is Phase.TRANSITION
    np.testing.assert_array_equal(rig.comp.state.transition_m, ann.deltas_m)
    acks = [m for m in rig.peer_received() if m.get_type() == "FCFCA_PLAN_ACK"]
    assert acks and acks[0].result == cs.AckResult.ACCEPTED and acks[0].digest == ann.digest
    # restoration is one formation-wide switch: a peer announcing it switches us too
    rig.send(2, "FCFCA_STATUS", time_usec=int(t * 1e6), epoch=1, plan_epoch=1, min_distance_m=50.0, scale=0.0,
             loop_dt_ms=0.5, vehicle_id=2, phase=3, flags=7, autopilot=12, stale_mask=0, ack_mask=7)
    rig.step(t, positions_at(t))
    assert rig.comp.state.phase is Phase.RESTORATION and rig.comp.state.epoch == 1
    assert rig.events("restore") and rig.events("restore")[-1]["by"] == 2


def send_plan(rig: Rig, ann: cs.Announcement, digest: int | None = None, coordinator: int | None = None) -> None:
    n = len(ann.ids)
    pad = lambda a: [float(v) for v in a] + [0.0] * (8 - n)  # noqa: E731
    rig.send(ann.coordinator if coordinator is None else coordinator, "FCFCA_PLAN",
             t_snap_usec=int(ann.t_snap_s * 1e6), t_start_usec=int(ann.t_start_s * 1e6),
             digest=ann.digest if digest is None else digest, epoch=ann.epoch,
             pos_n=pad(ann.positions_m[:, 0]), pos_e=pad(ann.positions_m[:, 1]),
             target_n=pad(ann.targets_m[:, 0]), target_e=pad(ann.targets_m[:, 1]),
             delta_n=pad(ann.deltas_m[:, 0]), delta_e=pad(ann.deltas_m[:, 1]),
             coordinator=ann.coordinator if coordinator is None else coordinator, status=int(ann.status),
             count=n, vehicle_ids=list(ann.ids) + [0] * (8 - n))


def test_tampered_plan_is_refused_and_not_flown(rig):
    t = engage(rig, T0)
    x = np.array([[0.0, 0.0], [-60.0, 0.0], [0.0, 80.0]])
    ann, _, _ = cs.compute(rig.comp.state, rig.comp.gcfg, epoch=1, coordinator=0, ids=(0, 1, 2), positions_m=x,
                           targets_m=[[0, 0], [100, 0], [0, 80]], stale=[False] * 3, t_snap_s=t, t_start_s=t + 0.2)
    send_plan(rig, ann, digest=ann.digest ^ 1)
    for _ in range(10):
        rig.step(t, positions_at(t))
        t += 0.05
    assert rig.comp.state.epoch == 0
    acks = [m for m in rig.peer_received() if m.get_type() == "FCFCA_PLAN_ACK"]
    assert acks and acks[0].result == cs.AckResult.MISMATCH


def test_stale_peer_coordinator_refuses_to_move_it_and_keeps_slots():
    """Vehicle 0 (the lowest id) is stale, so companion 1 coordinates; a command that
    moves vehicle 0 is refused, one that does not is planned around its predicted
    position."""
    rig = Rig(vid=1)
    t = engage(rig, T0)
    for _ in range(30):                  # vehicle 0 goes silent for 1.5 s > peer_timeout_s
        rig.step(t, positions_at(t), stale=(0,))
        t += 0.05
    assert rig.comp.stale_ids == {0} and rig.comp.coordinator(t) == 1
    status = [m for m in rig.peer_received() if m.get_type() == "FCFCA_STATUS"]
    assert status[-1].stale_mask == 0b001
    # swap 0 <-> 2 would move the stale vehicle: refused
    rig.send(0, "FCFCA_FORMATION_COMMAND", epoch=1, target_n=[0.0] * 8, target_e=[0.0] * 8, command=2,
             count=0, vehicle_ids=[0] * 8, swap_a=0, swap_b=2)
    rig.step(t, positions_at(t), stale=(0,))
    ev = rig.events("plan_announced")
    assert ev and ev[-1]["status"] == "refused" and "vehicle 0 is stale" in ev[-1]["reason"]
    # vehicle 1 moves to 100 m ahead, straight through vehicle 0's predicted position:
    # planned with vehicle 0 as a fixed obstacle, the exact check clears it by d_s
    rig.send(0, "FCFCA_FORMATION_COMMAND", epoch=2, target_n=[0.0, 100.0, 0.0] + [0.0] * 5,
             target_e=[0.0, 0.0, 80.0] + [0.0] * 5, command=1, count=3, vehicle_ids=[0, 1, 2] + [0] * 5,
             swap_a=0, swap_b=0)
    t += 0.05
    rig.step(t, positions_at(t), stale=(0,))
    ann = rig.comp.ann
    assert ann.epoch == 2
    assert ann.status is cs.PlanStatus.TRANSITION
    assert np.all(ann.deltas_m[0] == 0.0) and abs(ann.deltas_m[1][1]) > 30.0   # vehicle 1 detours
    ev = evaluate(ann.positions_m, ann.targets_m, ann.deltas_m, rig.cfg.formation.params)
    assert ev.clearance_m[0, 1] > 26.0 and ev.clearance_m[1, 2] > 26.0
    # vehicle 0's snapshot is its dead-reckoned position (on its slot, level with vehicle 2)
    assert ann.positions_m[0][0] - ann.positions_m[2][0] == pytest.approx(0.0, abs=0.5)
    assert ann.targets_m[0] == pytest.approx(ann.positions_m[0])     # an obstacle where it is


def test_link_lost_before_engaging_returns_to_waiting(rig):
    t = T0
    rig.autopilot(t, positions_at(t)[1])          # autopilot heard, but no peer yet: waiting
    rig.tick(t)
    assert rig.comp.engage is Engage.WAITING
    t += 2.0                                       # silent for longer than autopilot_timeout_s
    rig.tick(t)
    assert rig.comp.engage is Engage.LOST
    rig.step(t, positions_at(t))                   # back, with peers now
    assert rig.comp.engage in (Engage.WAITING, Engage.WARMUP)
    assert [e for e in rig.events("engage") if (e["frm"], e["to"]) == ("lost", "waiting")]


def test_a_peer_not_streaming_is_no_coordinator_and_an_obstacle(rig):
    """Vehicle 0's companion is fresh but released (its autopilot left OFFBOARD):
    companion 1 coordinates, and a swap that would move vehicle 0 is refused."""
    t = engage(rig, T0)
    for _ in range(3):
        rig.autopilot(t, positions_at(t)[1], mode=modes.FlightMode.OFFBOARD)
        rig.peer_state(0, t, positions_at(t)[0], flags=1)        # AUTOPILOT_OK only
        rig.peer_state(2, t, positions_at(t)[2])
        rig.tick(t)
        t += 0.05
    assert not rig.comp.controlled(0, t) and rig.comp.controlled(2, t)
    assert rig.comp.coordinator(t) == 1
    rig.send(2, "FCFCA_FORMATION_COMMAND", epoch=1, target_n=[0.0] * 8, target_e=[0.0] * 8, command=2,
             count=0, vehicle_ids=[0] * 8, swap_a=0, swap_b=1)
    rig.peer_state(0, t, positions_at(t)[0], flags=1)
    rig.peer_state(2, t, positions_at(t)[2])
    rig.autopilot(t, positions_at(t)[1], mode=modes.FlightMode.OFFBOARD)
    rig.tick(t)
    ann = rig.comp.ann
    assert ann is not None and ann.status is cs.PlanStatus.REFUSED
    assert "vehicle 0 is stale or uncontrolled" in ann.reason


def test_late_loop_and_old_inputs_hold_on_the_checked_path_say_so_and_resume(rig):
    """The companion's own lateness and its inputs' age (failsafe.decide): beyond
    late_hold_s / input_age_hold_s it sends the hold (the reference velocity: no motion
    relative to the formation), raises FCFCA_STATUS health, logs and says it, and flies
    the guidance command again once on time."""
    s = rig.comp.s
    assert (s.late_hold_s, s.input_age_hold_s) == (0.25, 0.5)        # the loader's defaults at 20 Hz
    t = engage(rig, T0)
    rig.ap_received(); rig.peer_received()
    # a tick 0.4 s late against its schedule
    rig.autopilot(t, positions_at(t)[1], mode=modes.FlightMode.OFFBOARD)
    for v, p in positions_at(t).items():
        if v != rig.vid:
            rig.peer_state(v, t, p)
    rig.comp.tick(t, late_s=0.4)
    rig._collect()
    assert rig.comp.decision.action.value == "hold" and rig.comp.health == fm.HealthFlag.LATE
    sp = [m for m in rig.ap_received() if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(sp) == 1 and (sp[0].vx, sp[0].vy) == pytest.approx((27.5, 0.0))
    net = rig.peer_received()
    st = [fm.decode(m) for m in net if m.get_type() == "FCFCA_STATUS"]
    assert st and st[-1].health == fm.HealthFlag.LATE                       # said at once
    assert any("late, holding" in m.text for m in net if m.get_type() == "STATUSTEXT")
    assert rig.events("health")[-1]["names"] == ["late"]
    # on time again: still holding for RESUME_S (0.5 s), then resumes; says so (texts at most one a second)
    t += 0.05
    rig.step(t, positions_at(t))
    assert rig.comp.decision.action.value == "hold" and "resuming" in rig.comp.decision.reason
    for _ in range(10):
        t += 0.05
        rig.step(t, positions_at(t))
    assert rig.comp.decision.action.value == "fly" and rig.comp.health == 0
    assert fm.decode([m for m in rig.peer_received() if m.get_type() == "FCFCA_STATUS"][-1]).health == 0
    for _ in range(20):
        t += 0.05
        rig.step(t, positions_at(t))
    assert [m.text for m in rig.peer_received() if m.get_type() == "STATUSTEXT"] == [
        f"FCFCA v{rig.vid}: on time again, resuming"]
    # its own position 0.6 s old (its autopilot silent, the peers fresh): input stale ->
    # hold (a peer state's age is bounded by peer_timeout_s instead: the network's
    # latency and loss are in it)
    t_last2 = t
    for _ in range(13):
        t += 0.05
        rig.step(t, positions_at(t), stale=(rig.vid,))
    assert t - t_last2 > 0.5
    assert rig.comp.decision.action.value == "hold" and rig.comp.health == fm.HealthFlag.INPUT_STALE
    assert "input" in rig.events("hold")[-1]["reason"]
    for _ in range(11):
        t += 0.05
        rig.step(t, positions_at(t))
    assert rig.comp.decision.action.value == "fly" and rig.comp.health == 0
    # a peer state 0.6 s old (vehicle 2 silent) is not an input-age hold: within
    # peer_timeout_s the peer is dead-reckoned (30 % loss + 300 ms latency is that old)
    for _ in range(13):
        t += 0.05
        rig.step(t, positions_at(t), stale=(2,))
    assert rig.comp.decision.action.value == "fly" and rig.comp.health == 0
    for _ in range(3):
        t += 0.05
        rig.step(t, positions_at(t))
    # a peer that says it holds (its FCFCA_STATUS health) makes this one hold mid-plan only
    rig.comp.peer_health[0] = (t, fm.HealthFlag.LATE)
    t += 0.05
    rig.step(t, positions_at(t))
    assert rig.comp.decision.action.value == "fly"                         # formed: flies on
    assert rig.comp._timing(t)["peer_holding"] is True                    # (mid-plan it holds: test_failsafe)
    assert rig.comp.health == 0                                            # its own health is fine
    rig.comp.peer_health[0] = (t - 2.0, fm.HealthFlag.LATE)                # an old status is not believed
    assert rig.comp._timing(t)["peer_holding"] is False


def test_late_hold_bounds_are_validated_by_the_loader():
    from fcfca_uav.companion.config import ConfigError
    base = three_vehicle_config(BASE_PORT)
    for extra, key in (("late_hold_s = 0.01", "companion.late_hold_s"),          # < one period
                       ("late_hold_s = -1", "companion.late_hold_s"),
                       ("input_age_hold_s = 0.1", "companion.input_age_hold_s"),  # < two peer-state periods
                       ("input_age_hold_s = 2.0", "companion.input_age_hold_s"),  # > autopilot_timeout_s
                       ("late_hold = 0.3", "companion.late_hold")):
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            parse_config(base.replace("[companion]\n", f"[companion]\n{extra}\n"))
    cfg = parse_config(base.replace("[companion]\n", "[companion]\nrate_hz = 4.0\nstate_rate_hz = 4.0\n"))
    assert cfg.companion.late_hold_s == 0.5 and cfg.companion.input_age_hold_s == 0.75   # derived defaults


def _positions_only(rig: Rig, t: float) -> None:
    """The autopilot's position messages without its HEARTBEAT (what comes first after
    a cut: positions stream at 10 Hz, the heartbeat at 1 Hz)."""
    g = ned_to_geodetic((positions_at(t)[rig.vid][0], 0.0, -450.0), ORIGIN)
    lat, lon, alt_mm = g.to_mavlink()
    rig.receive_ap(rig.ap_enc.message("GLOBAL_POSITION_INT", time_boot_ms=int(t * 1000) % 2**32, lat=lat, lon=lon,
                                      alt=alt_mm, relative_alt=alt_mm, vx=2750, vy=0, vz=0, hdg=0), t)
    rig.receive_ap(rig.ap_enc.message("LOCAL_POSITION_NED", time_boot_ms=int(t * 1000) % 2**32, x=0.0, y=0.0,
                                      z=-450.0, vx=0.0, vy=0.0, vz=0.0), t)
    for v, p in positions_at(t).items():
        if v != rig.vid:
            rig.peer_state(v, t, p)


def _lose_link(rig: Rig, t: float) -> float:
    for _ in range(40):                            # 2 s of autopilot silence
        for v, p in positions_at(t).items():
            if v != rig.vid:
                rig.peer_state(v, t, p)
        rig.tick(t)
        t += 0.05
    assert rig.comp.engage is Engage.LOST
    return t


@pytest.mark.parametrize("mode,then", [(modes.FlightMode.HOLD, Engage.RELEASED),
                                       (modes.FlightMode.OFFBOARD, Engage.ENGAGED)])
def test_after_a_link_loss_the_mode_heard_after_it_decides(rig, mode, then):
    """The autopilot's failsafe may have left OFFBOARD during the cut: the mode known
    from before the loss (OFFBOARD) must not re-engage the companion; the first
    HEARTBEAT after the link came back decides."""
    t = _lose_link(rig, engage(rig, T0))
    for _ in range(10):                            # 0.5 s of positions, no heartbeat yet
        _positions_only(rig, t)
        rig.tick(t)
        t += 0.05
    assert rig.comp.engage is Engage.LOST
    rig._mode = mode
    rig.step(t, positions_at(t))
    assert rig.comp.engage is then
    lost_after = [(e["frm"], e["to"]) for e in rig.events("engage")]
    assert lost_after[lost_after.index(("engaged", "lost")) + 1] == ("lost", then.value)


def test_telemetry_back_without_a_heartbeat_releases_after_the_wait(rig):
    from fcfca_uav.companion.core import LINK_BACK_MODE_WAIT_S
    t = _lose_link(rig, engage(rig, T0))
    t_back = t
    while rig.comp.engage is Engage.LOST:
        assert t - t_back < LINK_BACK_MODE_WAIT_S + 0.2, "still lost"
        _positions_only(rig, t)
        rig.tick(t)
        t += 0.05
    assert t - t_back >= LINK_BACK_MODE_WAIT_S
    assert rig.comp.engage is Engage.RELEASED        # the mode is unknown: not offboard
    assert rig.comp.ap_mode is None


def test_a_companion_restarted_behind_the_formation_does_not_engage_and_says_so(rig):
    """Restarted in flight, a companion begins at epoch 0 with its file's slots while
    its peers fly epoch 2: engaging would fly it towards a slot the others no longer
    keep clear. It waits, says why once, and never streams a setpoint or asks for
    OFFBOARD."""
    t = T0
    for _ in range(120):                              # 6 s: far beyond warm-up
        rig.autopilot(t, positions_at(t)[rig.vid])
        for v, p in positions_at(t).items():
            if v != rig.vid:
                rig.peer_state(v, t, p, epoch=2)
        rig.tick(t)
        t += 0.05
    assert rig.comp.engage is Engage.WAITING
    assert rig.comp.behind_formation() == (2, 0)
    assert rig.events("behind_formation") == [{"epoch": 0, "formation_epoch": 2, "peer": 0}]
    texts = [m.text for m in rig.peer_received() if m.get_type() == "STATUSTEXT"]
    assert any("formation epoch 2, mine 0: waiting" in x for x in texts), texts
    sent = {m.get_type() for m in rig.ap_received()}
    assert "SET_POSITION_TARGET_LOCAL_NED" not in sent
    # the same companion among peers at its own epoch engages
    fresh = Rig()
    engage(fresh, T0)
    assert fresh.comp.behind_formation() is None and not fresh.events("behind_formation")
