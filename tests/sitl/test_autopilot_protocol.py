"""The simulated autopilot's MAVLink protocol, over the fleet's in-memory lockstep transport.

The ground station is ``MemGcs`` (tests/sitl/memgcs.py).
"""

from __future__ import annotations

import struct
from collections import Counter

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.codec import mav
from sitl_harness.fleet import FleetConfig
from sitl_harness.profiles import param_table

from memgcs import NAN, MemGcs


def test_heartbeat_and_default_telemetry_rates():
    g = MemGcs.single("px4")
    g.run(10.0)
    counts = Counter(m.get_type() for (t, i, lk, m) in g.log if lk == "gcs" and t > 0.0)
    # 10 s of simulated time: rates from DEFAULT_TELEMETRY_HZ, +-1 for the boundary
    expected = {"HEARTBEAT": 10, "SYS_STATUS": 10, "GLOBAL_POSITION_INT": 100,
                "LOCAL_POSITION_NED": 100, "ATTITUDE": 100, "GPS_RAW_INT": 50, "ALTITUDE": 50,
                "EXTENDED_SYS_STATE": 10, "BATTERY_STATUS": 10, "HOME_POSITION": 5,
                "GPS_GLOBAL_ORIGIN": 2}
    for name, n in expected.items():
        assert abs(counts[name] - n) <= 1, (name, counts[name])
    hb = g.messages("HEARTBEAT")[-1]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.autopilot == mav.MAV_AUTOPILOT_PX4 and hb.type == mav.MAV_TYPE_QUADROTOR
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    ss = g.messages("SYS_STATUS")[-1]
    for bit in (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO, mav.MAV_SYS_STATUS_SENSOR_GPS,
                mav.MAV_SYS_STATUS_PREARM_CHECK):
        assert ss.onboard_control_sensors_present & bit and ss.onboard_control_sensors_health & bit
    gp = g.messages("GLOBAL_POSITION_INT")[-1]
    home = g.ap.home
    assert abs(gp.lat - round(home.lat_deg * 1e7)) <= 1 and abs(gp.alt - home.alt_m * 1000) <= 1


def test_every_command_long_gets_exactly_one_ack_and_retries_are_harmless():
    g = MemGcs.single("px4")
    g.run(1.0)
    assert g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    for k in range(1, 4):  # client resends with increasing confirmation
        assert g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, confirmation=k) == mav.MAV_RESULT_ACCEPTED
    assert g.ap.armed
    assert g.command(31000) == mav.MAV_RESULT_UNSUPPORTED  # MAV_CMD_USER_1
    assert g.command(mav.MAV_CMD_DO_SET_MODE, 1, 99, 0) == mav.MAV_RESULT_DENIED
    assert g.command(mav.MAV_CMD_DO_SET_MODE, 1, 3, 0) == mav.MAV_RESULT_UNSUPPORTED  # POSCTL
    assert g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_ACCEPTED
    assert not g.ap.armed
    assert g.ap.stats["cmd_unsupported"] == 1


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(command=st.integers(0, 65535),
       params=st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                                 st.integers(-100, 100).map(float)), min_size=7, max_size=7))
def test_any_command_is_acked_once_and_never_crashes(command, params):
    g = _FUZZ_GCS
    before = g.ap.stats["rx_handler_errors"]
    r = g.command(command, *params)
    assert r in (mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED, mav.MAV_RESULT_UNSUPPORTED,
                 mav.MAV_RESULT_TEMPORARILY_REJECTED, mav.MAV_RESULT_FAILED)
    assert g.ap.stats["rx_handler_errors"] == before


_FUZZ_GCS = MemGcs.single("ardupilot")


def test_command_int_takes_the_same_path():
    g = MemGcs.single("px4")
    g.send("COMMAND_INT", target_system=1, target_component=1, frame=0,
           command=mav.MAV_CMD_COMPONENT_ARM_DISARM, current=0, autocontinue=0,
           param1=1, param2=0, param3=0, param4=0, x=0, y=0, z=0)
    acks = [m for m in g.run(0.1) if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [mav.MAV_RESULT_ACCEPTED] and g.ap.armed


def test_commands_for_other_systems_are_ignored_and_counted():
    g = MemGcs.single("px4")
    g.send("COMMAND_LONG", target_system=7, target_component=1, command=400, confirmation=0,
           param1=1, param2=0, param3=0, param4=0, param5=0, param6=0, param7=0)
    assert not [m for m in g.run(0.2) if m.get_type() == "COMMAND_ACK"]
    assert not g.ap.armed and g.ap.stats["rx_for_other_system"] == 1


@pytest.mark.parametrize("profile,vt", [("px4", "multirotor"), ("px4", "fixed-wing"),
                                        ("ardupilot", "multirotor"), ("ardupilot", "fixed-wing")])
def test_parameter_list_is_the_profile_table_with_correct_count_and_index(profile, vt):
    g = MemGcs.single(profile, vt)
    g.send("PARAM_REQUEST_LIST", target_system=1, target_component=1)
    got = [m for m in g.run(0.1) if m.get_type() == "PARAM_VALUE"]
    table = param_table(g.ap.profile, g.ap.vclass, g.ap.limits, 1)
    assert len(got) == len(table) >= 15
    assert sorted(m.param_index for m in got) == list(range(len(table)))
    assert {m.param_count for m in got} == {len(table)}
    assert [m.param_id for m in got] == [p.name for p in table]
    names = {m.param_id for m in got}
    assert ({"MIS_TAKEOFF_ALT", "COM_OF_LOSS_T", "MAV_SYS_ID"} <= names if profile == "px4"
            else {"SYSID_THISMAV", "DISARM_DELAY"} <= names)


def test_px4_sends_integers_bytewise_ardupilot_by_value():
    for profile, name, expected in (("px4", "MAV_SYS_ID", 1), ("ardupilot", "SYSID_THISMAV", 1)):
        g = MemGcs.single(profile)
        g.send("PARAM_REQUEST_READ", target_system=1, target_component=1, param_id=name.encode(),
               param_index=-1)
        (pv,) = [m for m in g.run(0.1) if m.get_type() == "PARAM_VALUE"]
        if profile == "px4":
            assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == expected
            assert pv.param_type == mav.MAV_PARAM_TYPE_INT32
        else:
            assert pv.param_value == float(expected)


def test_param_set_read_back_and_out_of_range_rejection():
    g = MemGcs.single("px4")
    g.send("PARAM_SET", target_system=1, target_component=1, param_id=b"MIS_TAKEOFF_ALT",
           param_value=12.5, param_type=mav.MAV_PARAM_TYPE_REAL32)
    (pv,) = [m for m in g.run(0.1) if m.get_type() == "PARAM_VALUE"]
    assert pv.param_id == "MIS_TAKEOFF_ALT" and pv.param_value == 12.5
    assert g.ap.param("MIS_TAKEOFF_ALT") == 12.5
    g.send("PARAM_SET", target_system=1, target_component=1, param_id=b"COM_OF_LOSS_T",
           param_value=NAN, param_type=mav.MAV_PARAM_TYPE_REAL32)
    (pv,) = [m for m in g.run(0.1) if m.get_type() == "PARAM_VALUE"]
    assert pv.param_value == 1.0 and g.ap.stats["param_rejected"] == 1
    g.send("PARAM_REQUEST_READ", target_system=1, target_component=1, param_id=b"NO_SUCH",
           param_index=-1)
    assert not [m for m in g.run(0.1) if m.get_type() == "PARAM_VALUE"]
    assert g.ap.stats["param_unknown"] == 1
    # the live parameter changes behaviour: takeoff goes to 12.5 m
    assert g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    assert g.command(mav.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, NAN) == mav.MAV_RESULT_ACCEPTED
    g.run(20.0)
    assert abs(g.ap.state.alt_m - 12.5) < 0.3


def test_mission_protocol_answers_an_empty_mission():
    g = MemGcs.single("ardupilot")
    g.send("MISSION_REQUEST_LIST", target_system=1, target_component=1, mission_type=0)
    (mc,) = [m for m in g.run(0.1) if m.get_type() == "MISSION_COUNT"]
    assert mc.count == 0 and mc.target_system == 255
    g.send("MISSION_COUNT", target_system=1, target_component=1, count=3, mission_type=0)
    (ack,) = [m for m in g.run(0.1) if m.get_type() == "MISSION_ACK"]
    assert ack.type == mav.MAV_MISSION_DENIED
    g.send("MISSION_CLEAR_ALL", target_system=1, target_component=1, mission_type=0)
    (ack,) = [m for m in g.run(0.1) if m.get_type() == "MISSION_ACK"]
    assert ack.type == mav.MAV_MISSION_ACCEPTED


def test_ftp_gets_a_nak_so_ground_stations_fall_back():
    g = MemGcs.single("px4")
    req = struct.pack("<HBBBBBBI", 41, 0, 4, 12, 0, 0, 0, 0) + b"@PARAM/param.pck"
    g.send("FILE_TRANSFER_PROTOCOL", target_network=0, target_system=1, target_component=1,
           payload=list(req.ljust(251, b"\0")))
    (ftp,) = [m for m in g.run(0.1) if m.get_type() == "FILE_TRANSFER_PROTOCOL"]
    seq, session, opcode, size, req_opcode = struct.unpack_from("<HBBBB", bytes(ftp.payload))
    assert (seq, opcode, size, req_opcode) == (42, 129, 1, 4)
    assert bytes(ftp.payload)[12] == 10  # FileNotFound


def test_set_message_interval_changes_the_rate_on_that_link_only():
    g = MemGcs.single("px4")
    g.run(1.0)
    gpi = codec.message_id("GLOBAL_POSITION_INT")
    assert g.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 50_000) == mav.MAV_RESULT_ACCEPTED
    t0 = g.fleet.t_s
    g.run(5.0)
    n_gcs = len(g.messages("GLOBAL_POSITION_INT", since=t0))
    n_api = len(g.messages("GLOBAL_POSITION_INT", link="api", since=t0))
    assert abs(n_gcs - 100) <= 1 and abs(n_api - 50) <= 1
    assert g.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, -1) == mav.MAV_RESULT_ACCEPTED
    t1 = g.fleet.t_s
    g.run(2.0)
    assert not g.messages("GLOBAL_POSITION_INT", since=t1)
    assert g.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 0) == mav.MAV_RESULT_ACCEPTED
    t2 = g.fleet.t_s
    g.run(2.0)
    assert abs(len(g.messages("GLOBAL_POSITION_INT", since=t2)) - 20) <= 1
    assert g.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == mav.MAV_RESULT_UNSUPPORTED


def test_request_message_and_unique_uid_per_instance():
    g = MemGcs(FleetConfig.uniform(3, "px4", seed=5))
    uids = set()
    for i in range(3):
        r = g.command(mav.MAV_CMD_REQUEST_MESSAGE, codec.message_id("AUTOPILOT_VERSION"), instance=i)
        assert r == mav.MAV_RESULT_ACCEPTED
        (av,) = [m for (_, j, lk, m) in g.log if j == i and m.get_type() == "AUTOPILOT_VERSION"]
        assert av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        assert av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        uids.add(av.uid)
    assert len(uids) == 3
    assert g.command(mav.MAV_CMD_REQUEST_MESSAGE, codec.message_id("HOME_POSITION")) == mav.MAV_RESULT_ACCEPTED
    assert g.command(mav.MAV_CMD_REQUEST_MESSAGE, 12345) == mav.MAV_RESULT_UNSUPPORTED


def test_mode_change_shows_in_a_heartbeat_right_after_the_ack():
    g = MemGcs.single("px4")
    g.run(1.2)
    g.send("COMMAND_LONG", target_system=1, target_component=1, command=mav.MAV_CMD_DO_SET_MODE,
           confirmation=0, param1=1, param2=4, param3=6, param4=0, param5=0, param6=0, param7=0)
    msgs = g.run(g.fleet.tick_s)
    types = [m.get_type() for m in msgs]
    i_ack = types.index("COMMAND_ACK")
    hbs = [m for m in msgs[i_ack + 1:] if m.get_type() == "HEARTBEAT"]
    assert msgs[i_ack].result == mav.MAV_RESULT_ACCEPTED and hbs
    assert hbs[0].custom_mode == (4 << 16) | (6 << 24)


def test_ping_and_timesync_are_answered():
    g = MemGcs.single("px4")
    g.run(0.5)
    g.send("PING", time_usec=1, seq=9, target_system=0, target_component=0)
    g.send("TIMESYNC", tc1=0, ts1=1234)
    msgs = g.run(0.1)
    (ping,) = [m for m in msgs if m.get_type() == "PING"]
    (ts,) = [m for m in msgs if m.get_type() == "TIMESYNC"]
    assert ping.seq == 9 and ping.target_system == 255 and ts.ts1 == 1234 and ts.tc1 > 0


def test_command_int_takeoff_honours_a_relative_frame():
    g = MemGcs.single("px4")
    assert g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    g.send("COMMAND_INT", target_system=1, target_component=1,
           frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command=mav.MAV_CMD_NAV_TAKEOFF,
           current=0, autocontinue=0, param1=0, param2=0, param3=0, param4=NAN, x=0, y=0, z=7.0)
    g.run(12.0)
    assert abs(g.ap.state.alt_m - 7.0) < 0.25


@pytest.mark.parametrize("param1", [1e10, -5.0, 70000.0, 16777216.0])
def test_get_message_interval_of_an_id_beyond_the_wire_is_refused_not_crashed(param1):
    """MESSAGE_INTERVAL carries a uint16 message id: an id outside it (found by the fuzz
    test above: the encode raised inside the handler) is answered, never crashes."""
    g = MemGcs.single("ardupilot")
    before = g.ap.stats["rx_handler_errors"]
    r = g.command(mav.MAV_CMD_GET_MESSAGE_INTERVAL, param1, 0, 0, 0, 0, 0, 0)
    assert r in (mav.MAV_RESULT_DENIED, mav.MAV_RESULT_UNSUPPORTED)
    assert g.ap.stats["rx_handler_errors"] == before


def test_an_interval_beyond_int32_microseconds_is_reported_as_the_largest():
    g = MemGcs.single("ardupilot")
    assert g.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 3e9, 0, 0, 0, 0, 0) == mav.MAV_RESULT_ACCEPTED
    before = g.ap.stats["rx_handler_errors"]
    assert g.command(mav.MAV_CMD_GET_MESSAGE_INTERVAL, 33, 0, 0, 0, 0, 0, 0) == mav.MAV_RESULT_ACCEPTED
    assert g.ap.stats["rx_handler_errors"] == before
