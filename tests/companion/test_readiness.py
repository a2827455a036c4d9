"""The readiness machine, driven message by message in simulated time (no sockets).

The autopilot side is scripted here from what ArduPilot and PX4 send (the real
binaries are flown in tests/ardupilot); every message goes through our encoder and
decoder so source ids are real header fields.
"""

from __future__ import annotations

import pytest

from fcfca_uav.companion.readiness import (
    DEFAULT_TELEMETRY, PLANS, Readiness, ReadinessConfig, ReadinessError, State, StreamNeed, StreamState,
    TransitionError, Trigger, _transition_table,
)
from fcfca_uav.mavlink import modes
from fcfca_uav.mavlink.codec import Encoder, decode_one, mav, message_id

COPTER = (mav.MAV_AUTOPILOT_ARDUPILOTMEGA, mav.MAV_TYPE_QUADROTOR)
PLANE = (mav.MAV_AUTOPILOT_ARDUPILOTMEGA, mav.MAV_TYPE_FIXED_WING)
PX4_QUAD = (mav.MAV_AUTOPILOT_PX4, mav.MAV_TYPE_QUADROTOR)


class Script:
    """A scripted autopilot (sysid 1, compid 1) and a clock."""

    def __init__(self, r: Readiness, kind=COPTER, sysid: int = 1) -> None:
        self.r = r
        self.kind = kind
        self.enc = Encoder(sysid, 1)
        self.t = 0.0
        self.custom_mode = 0
        self.armed = False
        self.rel_alt_m = 0.0
        self.sent: list = []

    def rx(self, name: str, enc: Encoder | None = None, **fields) -> None:
        self.r.receive(decode_one((enc or self.enc).message(name, **fields)), self.t)

    def heartbeat(self) -> None:
        self.rx("HEARTBEAT", type=self.kind[1], autopilot=self.kind[0],
                base_mode=1 | (128 if self.armed else 0), custom_mode=self.custom_mode,
                system_status=4, mavlink_version=3)

    def telemetry(self, names=("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE", "VFR_HUD")) -> None:
        for n in names:
            if n == "GLOBAL_POSITION_INT":
                self.rx(n, time_boot_ms=int(self.t * 1000), lat=-353632610, lon=1491652300,
                        alt=int((584 + self.rel_alt_m) * 1000), relative_alt=int(self.rel_alt_m * 1000),
                        vx=0, vy=0, vz=0, hdg=0)
            elif n == "LOCAL_POSITION_NED":
                self.rx(n, time_boot_ms=int(self.t * 1000), x=0.0, y=0.0, z=-self.rel_alt_m, vx=0.0, vy=0.0, vz=0.0)
            elif n == "ATTITUDE":
                self.rx(n, time_boot_ms=int(self.t * 1000), roll=0.0, pitch=0.0, yaw=0.0, rollspeed=0.0,
                        pitchspeed=0.0, yawspeed=0.0)
            elif n == "VFR_HUD":
                self.rx(n, airspeed=0.0, groundspeed=0.0, heading=0, throttle=0, alt=584.0, climb=0.0)

    def ack(self, command: int, result: int = 0) -> None:
        self.rx("COMMAND_ACK", command=command, result=result)

    def step(self, dt: float = 0.1, streams=True) -> list:
        self.t += dt
        if round(self.t * 10) % 10 == 0:
            self.heartbeat()
        if streams:
            self.telemetry()
        out = self.r.tick(self.t)
        self.sent += [(self.t, m) for m in out]
        return out

    def commands(self, out, command: int) -> list:
        return [m for m in out if m.get_type() == "COMMAND_LONG" and m.command == command]


def answer_intervals(s: Script, out, result: int = 0) -> None:
    for m in s.commands(out, mav.MAV_CMD_SET_MESSAGE_INTERVAL):
        s.ack(mav.MAV_CMD_SET_MESSAGE_INTERVAL, result)


def test_requests_each_message_by_set_message_interval_golden_fields():
    r = Readiness(ReadinessConfig(vehicle="vehicle 3"))
    s = Script(r)
    assert r.tick(0.0) == [] and r.state is State.WAITING_HEARTBEAT
    s.heartbeat()
    assert r.state is State.REQUESTING_TELEMETRY
    out = r.tick(0.05)
    reqs = s.commands(out, mav.MAV_CMD_SET_MESSAGE_INTERVAL)
    got = {(int(m.param1), int(m.param2), m.target_system, m.target_component) for m in reqs}
    assert got == {(message_id(n.name), round(1e6 / n.rate_hz), 1, 1) for n in DEFAULT_TELEMETRY}
    assert {(n.name, 100000) for n in DEFAULT_TELEMETRY if n.rate_hz == 10} <= \
        {(n, int(m.param2)) for m in reqs for n in [n2.name for n2 in DEFAULT_TELEMETRY
                                                   if message_id(n2.name) == int(m.param1)]}
    ev = r.take_events()
    assert any(e.kind == "state" and "vehicle 3" in e.text for e in ev)
    assert sum(e.kind == "telemetry_requested" for e in ev) == len(DEFAULT_TELEMETRY)


def test_nack_falls_back_to_request_data_stream():
    r = Readiness(ReadinessConfig(vehicle="vehicle 0"))
    s = Script(r)
    s.heartbeat()
    out = r.tick(0.0)
    answer_intervals(s, out, result=mav.MAV_RESULT_UNSUPPORTED)
    assert all(r.stream_state(n.name) is StreamState.FALLBACK for n in DEFAULT_TELEMETRY)
    out = r.tick(0.1)
    rds = sorted((m.req_stream_id, m.req_message_rate, m.start_stop) for m in out
                 if m.get_type() == "REQUEST_DATA_STREAM")
    assert rds == [(6, 10, 1), (10, 10, 1), (11, 4, 1)]      # POSITION, EXTRA1, EXTRA2
    assert any(e.kind == "telemetry_fallback" and "MAV_RESULT_UNSUPPORTED" in e.text for e in r.take_events())


def test_no_answer_falls_back_after_the_configured_tries():
    r = Readiness(ReadinessConfig(vehicle="vehicle 0", fallback_after_tries=3))
    s = Script(r)
    s.heartbeat()
    tries = 0
    for k in range(60):
        out = r.tick(k * 0.1)
        tries += len([m for m in s.commands(out, mav.MAV_CMD_SET_MESSAGE_INTERVAL) if int(m.param1) == 33])
    assert tries == 3
    assert r.stream_state("GLOBAL_POSITION_INT") is StreamState.FALLBACK


def test_says_what_it_waits_for_and_checks_the_rate():
    r = Readiness(ReadinessConfig(vehicle="vehicle 2"))
    s = Script(r)
    s.heartbeat()
    answer_intervals(s, r.tick(0.0))
    for k in range(40):                     # GLOBAL_POSITION_INT at 10 Hz, ATTITUDE at 2 Hz only
        s.t = k * 0.1
        s.telemetry(["GLOBAL_POSITION_INT", "VFR_HUD"] + (["ATTITUDE"] if k % 5 == 0 else []))
        r.tick(s.t)
    waits = r.waiting_for(s.t)
    assert any(w.startswith("ATTITUDE at 10 Hz (arriving at 2.0 Hz)") for w in waits), waits
    assert any(w.startswith("LOCAL_POSITION_NED at 10 Hz (accepted, none received yet)") for w in waits), waits
    assert not any(w.startswith("GLOBAL_POSITION_INT") for w in waits)
    # no take-off configured: it waits for an airborne vehicle, and says so
    assert r.state is State.WAITING_AIRBORNE
    assert any("does not take off" in w for w in waits)
    waiting = [e for e in r.take_events() if e.kind == "waiting"]
    assert waiting and all(e.text.startswith("vehicle 2: waiting for") for e in waiting)


def test_without_takeoff_alt_it_never_arms_and_reports_ready_once_airborne():
    r = Readiness(ReadinessConfig(vehicle="vehicle 0"))
    s = Script(r)
    s.heartbeat()
    for _ in range(50):
        answer_intervals(s, s.step())
    assert r.state is State.WAITING_AIRBORNE
    assert not any(m.get_type() == "COMMAND_LONG" and m.command in (mav.MAV_CMD_COMPONENT_ARM_DISARM,
                                                                      mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_CMD_DO_SET_MODE)
                   for _, m in s.sent)
    s.armed, s.rel_alt_m = True, 15.0
    for _ in range(30):
        s.step()
    assert r.state is State.READY
    s.armed = False                         # landed by its pilot: back to waiting, no re-launch
    for _ in range(12):
        s.step()
    assert r.state is State.WAITING_AIRBORNE


def _fly_plan(r: Readiness, s: Script, launch_mode: int | None, join_mode: int | None, alt: float,
              param: bool = False) -> dict:
    """Play the autopilot through a take-off; returns what was asked of it."""
    asked = {"modes": [], "arm": 0, "takeoff": [], "param": []}
    s.heartbeat()
    for _ in range(400):
        out = s.step()
        answer_intervals(s, out)
        for m in out:
            if m.get_type() == "PARAM_SET":
                asked["param"].append((m.param_id, m.param_value, m.param_type))
                s.rx("PARAM_VALUE", param_id=m.param_id.encode(), param_value=m.param_value,
                     param_type=m.param_type, param_count=900, param_index=65535)
            if m.get_type() != "COMMAND_LONG":
                continue
            if m.command == mav.MAV_CMD_DO_SET_MODE:
                asked["modes"].append(int(m.param2))
                s.custom_mode = int(m.param2)
                s.ack(m.command)
            elif m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
                asked["arm"] += 1
                if asked["arm"] < 3:
                    s.ack(m.command, mav.MAV_RESULT_FAILED)
                    s.rx("STATUSTEXT", severity=2, text=b"Arm: Need Position Estimate")
                else:
                    s.armed = True
                    s.ack(m.command)
                    if launch_mode == modes.PlaneMode.TAKEOFF:
                        s.rel_alt_m = 5.0
            elif m.command == mav.MAV_CMD_NAV_TAKEOFF:
                asked["takeoff"].append(m)
                s.ack(m.command)
        if s.armed and (asked["takeoff"] or launch_mode == modes.PlaneMode.TAKEOFF) and s.rel_alt_m < alt:
            s.rel_alt_m = min(alt, s.rel_alt_m + 1.0)
        if r.state is State.READY:
            break
    return asked


def test_arducopter_guided_arm_takeoff_climb_ready():
    r = Readiness(ReadinessConfig(vehicle="vehicle 1", takeoff_alt_m=12.0))
    s = Script(r, COPTER)
    asked = _fly_plan(r, s, modes.CopterMode.GUIDED, None, 12.0)
    assert r.state is State.READY
    assert asked["modes"][0] == modes.CopterMode.GUIDED
    assert asked["arm"] == 3 and asked["param"] == []
    (tk, *_) = asked["takeoff"]
    assert tk.param7 == 12.0 and tk.target_system == 1
    ev = r.take_events()
    texts = [e for e in ev if e.kind == "autopilot_text"]
    # the same refusal twice within text_repeat_s is echoed once
    assert [e.text for e in texts] == ["vehicle 1: autopilot says: Arm: Need Position Estimate"]
    assert [e for e in ev if e.kind == "ready"][0].text.startswith("vehicle 1: airborne and ready to join (GUIDED")
    visited = [new for _, _, _, new in r.transitions]
    assert visited == [State.REQUESTING_TELEMETRY, State.SETTING_LAUNCH_MODE, State.ARMING,
                       State.COMMANDING_TAKEOFF, State.CLIMBING, State.CHECKING_TELEMETRY, State.READY]


def test_arduplane_takeoff_mode_then_guided():
    r = Readiness(ReadinessConfig(vehicle="vehicle 0", takeoff_alt_m=40.0))
    s = Script(r, PLANE)
    asked = _fly_plan(r, s, modes.PlaneMode.TAKEOFF, modes.PlaneMode.GUIDED, 40.0, param=True)
    assert r.state is State.READY
    assert asked["param"][0] == ("TKOFF_ALT", 40.0, mav.MAV_PARAM_TYPE_REAL32)
    assert asked["modes"] == [modes.PlaneMode.TAKEOFF, modes.PlaneMode.GUIDED]
    assert asked["takeoff"] == []            # ArduPlane takes off in its TAKEOFF mode
    assert s.custom_mode == modes.PlaneMode.GUIDED


def test_px4_multirotor_takeoff_altitude_is_amsl():
    r = Readiness(ReadinessConfig(vehicle="vehicle 0", takeoff_alt_m=10.0))
    s = Script(r, PX4_QUAD)
    asked = _fly_plan(r, s, None, None, 10.0)
    assert r.state is State.READY
    assert asked["modes"] == []              # OFFBOARD is the companion's warm-up, not ours
    tk = asked["takeoff"][0]
    assert tk.param7 == pytest.approx(584.0 + 10.0)   # home AMSL + takeoff_alt_m


def _to_arming(r: Readiness, s: Script) -> None:
    """Answer the telemetry requests and take every mode asked for until ``r`` arms."""
    s.heartbeat()
    while r.state is not State.ARMING:
        out = s.step()
        answer_intervals(s, out)
        for m in s.commands(out, mav.MAV_CMD_DO_SET_MODE):
            s.custom_mode = int(m.param2)


def test_a_reverted_mode_sends_the_plan_back_and_a_disarm_after_takeoff_never_relaunches():
    r = Readiness(ReadinessConfig(vehicle="vehicle 0", takeoff_alt_m=10.0))
    s = Script(r, COPTER)
    _to_arming(r, s)
    s.custom_mode = modes.CopterMode.STABILIZE      # ArduCopter drops a mode set before "ArduPilot Ready"
    for _ in range(11):
        s.step()
    assert (State.ARMING, Trigger.MODE_LOST, State.SETTING_LAUNCH_MODE) in [t[1:] for t in r.transitions]
    # fly it up to the climb, then disarm
    s.custom_mode = modes.CopterMode.GUIDED
    s.armed = True
    for _ in range(15):
        out = s.step()
        for m in s.commands(out, mav.MAV_CMD_NAV_TAKEOFF):
            s.ack(m.command)
    assert r.state is State.CLIMBING
    s.armed = False
    for _ in range(15):
        s.step()
    assert r.state is State.WAITING_AIRBORNE
    n_arm = len([m for _, m in s.sent if m.get_type() == "COMMAND_LONG" and m.command == 400])
    for _ in range(50):
        s.step()
    assert len([m for _, m in s.sent if m.get_type() == "COMMAND_LONG" and m.command == 400]) == n_arm


def test_other_systems_and_components_are_ignored():
    r = Readiness(ReadinessConfig(vehicle="vehicle 0"))
    s = Script(r, COPTER, sysid=1)
    gcs = Encoder(255, 190)
    s.rx("HEARTBEAT", enc=gcs, type=mav.MAV_TYPE_GCS, autopilot=mav.MAV_AUTOPILOT_INVALID, base_mode=0,
         custom_mode=0, system_status=4, mavlink_version=3)
    assert r.state is State.WAITING_HEARTBEAT
    s.heartbeat()
    other = Encoder(7, 1)
    for k in range(30):
        s.t = k * 0.1
        s.rx("GLOBAL_POSITION_INT", enc=other, time_boot_ms=0, lat=1, lon=1, alt=0, relative_alt=50000,
             vx=0, vy=0, vz=0, hdg=0)
        r.tick(s.t)
    assert r.stream_rate_hz("GLOBAL_POSITION_INT", s.t) == 0.0
    assert r.state is State.REQUESTING_TELEMETRY


def test_impossible_transitions_raise():
    r = Readiness(ReadinessConfig(vehicle="vehicle 0"))
    with pytest.raises(TransitionError, match="waiting_heartbeat on step_done"):
        r._fire(Trigger.STEP_DONE, 0.0)
    table = _transition_table(PLANS[(modes.AutopilotFamily.ARDUPILOT, modes.VehicleClass.MULTIROTOR)])
    assert (State.CLIMBING, Trigger.DISARMED) in table and table[(State.CLIMBING, Trigger.DISARMED)] \
        is State.WAITING_AIRBORNE
    assert (State.READY, Trigger.STEP_DONE) not in table


@pytest.mark.parametrize("kw, match", [
    (dict(takeoff_alt_m=-5.0), "vehicle 0: takeoff_alt_m"),
    (dict(takeoff_alt_m=float("nan")), "takeoff_alt_m"),
    (dict(arm_retry_s=0.0), "arm_retry_s"),
    (dict(telemetry=(StreamNeed("ATTITUDE", 10.0),)), "must include GLOBAL_POSITION_INT"),
    (dict(min_rate_fraction=1.5), "min_rate_fraction"),
])
def test_bad_configuration_is_refused_naming_the_key(kw, match):
    with pytest.raises(ReadinessError, match=match):
        ReadinessConfig(vehicle="vehicle 0", **kw)


def test_a_message_without_a_stream_group_is_refused():
    with pytest.raises(ReadinessError, match="telemetry HIL_STATE: no REQUEST_DATA_STREAM group"):
        StreamNeed("HIL_STATE", 10.0)


def test_a_telemetry_dip_in_flight_never_restarts_the_takeoff_plan():
    r = Readiness(ReadinessConfig(vehicle="vehicle 0", takeoff_alt_m=40.0))
    s = Script(r, PLANE)
    _fly_plan(r, s, modes.PlaneMode.TAKEOFF, modes.PlaneMode.GUIDED, 40.0, param=True)
    assert r.state is State.READY
    n_sent = len(s.sent)
    for _ in range(40):                      # 4 s with no telemetry at all, heartbeats only
        s.step(streams=False)
    assert r.state is State.CHECKING_TELEMETRY
    for _ in range(40):
        s.step()
    assert r.state is State.READY
    after = [m for _, m in s.sent[n_sent:]]
    assert not [m for m in after if m.get_type() == "PARAM_SET" or (m.get_type() == "COMMAND_LONG" and m.command in (
        mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_NAV_TAKEOFF))]
    # it asked for the telemetry again, and nothing else
    assert after and all(m.get_type() == "COMMAND_LONG" and m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL
                         for m in after)


def test_a_takeoff_step_sends_nothing_while_it_cannot_watch_the_altitude():
    r = Readiness(ReadinessConfig(vehicle="vehicle 0", takeoff_alt_m=10.0))
    s = Script(r, COPTER)
    _to_arming(r, s)
    n_sent = len(s.sent)
    for _ in range(50):
        s.step(streams=False)
    assert r.state is State.ARMING
    assert not [m for _, m in s.sent[n_sent:] if m.get_type() == "COMMAND_LONG"
                and m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM]
    assert any(w.startswith("GLOBAL_POSITION_INT") for w in r.waiting_for(s.t))


@pytest.mark.parametrize("kind", [COPTER, PLANE, PX4_QUAD])
def test_a_companion_restarted_in_flight_never_commands_a_takeoff(kind):
    r = Readiness(ReadinessConfig(vehicle="vehicle 0", takeoff_alt_m=40.0))
    s = Script(r, kind)
    s.armed, s.rel_alt_m, s.custom_mode = True, 55.0, 15 if kind is PLANE else 4
    s.heartbeat()
    for _ in range(40):
        answer_intervals(s, s.step())
    assert r.state is State.READY
    assert [new for _, _, _, new in r.transitions] == [State.REQUESTING_TELEMETRY, State.CHECKING_TELEMETRY,
                                                       State.READY]
    assert not [m for _, m in s.sent if m.get_type() == "PARAM_SET" or (m.get_type() == "COMMAND_LONG" and m.command in (
        mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_NAV_TAKEOFF))]


# ---------------------------------------------------------------- wired into the companion core
def _cfg_text(companion_extra: str = "", v0_extra: str = "", v1_extra: str = "") -> str:
    return f"""
[params]
sigma_m = 3.0
k_c = 1.0
d_s_m = 10.0
mu_m = 40.0
t_c_s = 0.05
k_qp = 0.4
[origin]
lat_deg = 30.0
lon_deg = 120.0
[companion]
max_speed_mps = 5.0
{companion_extra}
[[vehicle]]
id = 0
position_m = [0.0, 0.0]
target_m = [0.0, 0.0]
{v0_extra}
[[vehicle]]
id = 1
position_m = [-40.0, 0.0]
target_m = [-40.0, 0.0]
{v1_extra}
"""


@pytest.mark.parametrize("kw,key", [
    (dict(companion_extra="takeoff_alt_m = 0.0"), "companion.takeoff_alt_m"),
    (dict(companion_extra="takeoff_alt_m = 2000.0"), "companion.takeoff_alt_m"),
    (dict(v1_extra="takeoff_alt_m = -3.0"), "vehicle[1].takeoff_alt_m (id 1)"),
    (dict(companion_extra="path_lead_max_m = 0.0"), "companion.path_lead_max_m"),
    (dict(v0_extra="sysid = 0"), "vehicle[0].sysid (id 0)"),
    (dict(v0_extra='sysid = "one"'), "vehicle[0].sysid (id 0)"),
    (dict(v0_extra="sysid = 3", v1_extra="sysid = 3"), "vehicle[1].sysid (id 1)"),
])
def test_new_companion_keys_are_validated_naming_the_key(kw, key):
    from fcfca_uav.companion.config import ConfigError, parse_config

    with pytest.raises(ConfigError) as exc:
        parse_config(_cfg_text(**kw))
    assert key in str(exc.value)


def test_takeoff_alt_is_per_vehicle_with_the_companion_default():
    from fcfca_uav.companion.config import parse_config

    cfg = parse_config(_cfg_text(companion_extra="takeoff_alt_m = 15.0", v1_extra="takeoff_alt_m = 20.0"))
    assert [v.takeoff_alt_m for v in cfg.vehicles] == [15.0, 20.0]
    assert [v.takeoff_alt_m for v in parse_config(_cfg_text()).vehicles] == [None, None]


def _core_and_autopilot(cfg_text: str, ap_sysid: int):
    from fcfca_uav.companion.config import parse_config
    from fcfca_uav.companion.core import CompanionCore, Link
    from fcfca_uav.mavlink.codec import Encoder, Parser

    core = CompanionCore(parse_config(cfg_text), 0)
    enc = Encoder(ap_sysid, 1)
    parser = Parser()

    def hb(now: float) -> list:
        core.receive(Link.AUTOPILOT, enc.message(
            "HEARTBEAT", type=mav.MAV_TYPE_QUADROTOR, autopilot=mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base_mode=0,
            custom_mode=0, system_status=3, mavlink_version=3), now)
        core.tick(now)
        return [m for o in core.take_outgoing() if o.link is Link.AUTOPILOT for m in parser.feed_datagram(o.data)]
    return core, hb


def test_the_companion_takes_its_vehicles_sysid_with_compid_191_and_requests_telemetry():
    core, hb = _core_and_autopilot(_cfg_text(), ap_sysid=7)
    assert core.sysid == 1                                   # before the autopilot: index + 1
    out = hb(10.0) + hb(10.1)
    assert core.sysid == 7 and core.ap_sysid == 7
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in out} == {(7, 191)}
    asked = {int(m.param1) for m in out if m.get_type() == "COMMAND_LONG"
             and m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL}
    assert asked == {33, 32}                                 # GLOBAL_POSITION_INT, LOCAL_POSITION_NED
    events = [e for e in core.take_events() if e.name == "readiness"]
    assert any("vehicle 0: requesting GLOBAL_POSITION_INT" in e.details["text"] for e in events)


def test_a_configured_sysid_ignores_another_autopilot_and_says_so():
    core, hb = _core_and_autopilot(_cfg_text(v0_extra="sysid = 3"), ap_sysid=7)
    out = hb(10.0) + hb(11.0)
    assert core.family is None and core.sysid == 3
    assert not [m for m in out if m.get_type() == "COMMAND_LONG"]     # nothing asked of a stranger
    (ev,) = [e for e in core.take_events() if e.name == "autopilot_ignored"]
    assert ev.details == {"sysid": 7, "reason": "vehicle[0].sysid is 3"}


def test_only_its_own_commands_refusals_are_reported():
    """The setpoint strategy's commands share the link (PX4 fixed-wing DO_CHANGE_SPEED,
    ArduPlane GUIDED_CHANGE_*): their answers are not the readiness machine's to say,
    which would repeat a line per setpoint."""
    from fcfca_uav.mavlink.codec import Encoder, decode_one

    r = Readiness(ReadinessConfig(vehicle="vehicle 3", takeoff_alt_m=None))
    enc = Encoder(1, 1)
    r.receive(decode_one(enc.message("HEARTBEAT", type=mav.MAV_TYPE_FIXED_WING, autopilot=mav.MAV_AUTOPILOT_PX4,
                                     base_mode=0, custom_mode=0, system_status=3, mavlink_version=3)), 0.0)
    r.tick(0.0)
    r.take_events()
    for cmd in (mav.MAV_CMD_DO_CHANGE_SPEED, mav.MAV_CMD_COMPONENT_ARM_DISARM):
        r.receive(decode_one(enc.message("COMMAND_ACK", command=cmd, result=mav.MAV_RESULT_UNSUPPORTED)), 0.1)
    assert [e.kind for e in r.take_events()] == []
    r._command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)           # one it sends (its arming step)
    r.receive(decode_one(enc.message("COMMAND_ACK", command=mav.MAV_CMD_COMPONENT_ARM_DISARM,
                                     result=mav.MAV_RESULT_DENIED)), 0.2)
    (ev,) = r.take_events()
    assert ev.kind == "command_result" and "MAV_CMD_COMPONENT_ARM_DISARM with MAV_RESULT_DENIED" in ev.text
