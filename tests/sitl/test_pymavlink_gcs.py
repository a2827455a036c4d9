"""pymavlink (mavutil, as ground stations and scripts use it) against the simulator over UDP.

This is an outside client: it uses mavutil with its usual process-wide settings
(MAVLINK20 from the environment), which the project's own code never does.
"""

from __future__ import annotations

import os
import time

import pytest

from sitl_harness.fleet import Fleet, FleetConfig, PortConfig, free_udp_ports

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

pytestmark = pytest.mark.e2e

SPEEDUP = 3.0


@pytest.fixture(params=["px4", "ardupilot"])
def gcs(request):
    (gport,) = free_udp_ports(1)
    fleet = Fleet(FleetConfig.uniform(1, request.param, ports=PortConfig(
        gcs_local_base=0, api_local_base=0, gcs_remote_port=gport, api_remote_base=0)))
    fleet.start_background(SPEEDUP)  # rates are measured in simulated time
    master = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gport}", source_system=255,
                                        source_component=190, dialect="ardupilotmega")
    hb = master.wait_heartbeat(timeout=5)
    assert hb is not None and master.target_system == 1
    if request.param == "ardupilot":
        # ArduPilot sends only HEARTBEAT until asked: ask for every stream at 10 Hz, as a
        # ground station (MAVProxy's "set streamrate") does on connecting
        master.mav.request_data_stream_send(1, 1, mavutil.mavlink.MAV_DATA_STREAM_ALL, 10, 1)
        time.sleep(0.3)
    yield master, fleet
    master.close()
    fleet.close()


def _collect(master, fleet, types, until, timeout_sim_s):
    """Messages of ``types`` until ``until(them)`` or ``timeout_sim_s`` simulated seconds
    (on the fleet's clock: a starved machine flies slower; the wall ceiling is a safety
    net against a stopped fleet)."""
    out = []
    t_end = fleet.t_s + timeout_sim_s
    ceiling = time.monotonic() + 10.0 * timeout_sim_s / SPEEDUP + 10.0
    while fleet.t_s < t_end and time.monotonic() < ceiling and not until(out):
        m = master.recv_match(type=types, blocking=True, timeout=0.2)
        if m is not None:
            out.append(m)
    return out


def test_whole_parameter_list_arrives_with_correct_count(gcs):
    master, fleet = gcs
    master.param_fetch_all()
    n = fleet.vehicles[0].param_count
    got: dict[int, object] = {}

    def done(msgs):
        for m in msgs:
            got[m.param_index] = m
        return len(got) >= n
    _collect(master, fleet, "PARAM_VALUE", done, 15.0)
    assert sorted(got) == list(range(n))
    assert {m.param_count for m in got.values()} == {n}
    names = {m.param_id for m in got.values()}
    assert ("MIS_TAKEOFF_ALT" in names) or ("SYSID_THISMAV" in names)


def test_mission_count_is_zero(gcs):
    master, fleet = gcs
    master.waypoint_request_list_send()
    msgs = _collect(master, fleet, "MISSION_COUNT", lambda m: bool(m), 9.0)
    assert msgs and msgs[0].count == 0


def _rate_hz(master, fleet, msg_type: str, window_sim_s: float) -> float:
    """Rate from the vehicle's own time stamps over a window of simulated time."""
    msgs = _collect(master, fleet, msg_type, lambda m: False, window_sim_s)
    stamps = sorted(m.time_boot_ms if hasattr(m, "time_boot_ms") else m.time_usec // 1000 for m in msgs)
    assert len(stamps) >= 3, f"too few {msg_type}"
    return (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1000.0)


def test_set_message_interval_changes_the_rate(gcs):
    master, fleet = gcs
    assert _rate_hz(master, fleet, "ATTITUDE", 2.4) == pytest.approx(10.0, rel=0.1)
    master.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                 mavutil.mavlink.MAVLINK_MSG_ID_ATTITUDE, 500_000, 0, 0, 0, 0, 0)
    ack = master.recv_match(type="COMMAND_ACK", blocking=True, timeout=2)
    assert ack is not None and ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
    assert ack.command == mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    time.sleep(0.2)
    assert _rate_hz(master, fleet, "ATTITUDE", 4.5) == pytest.approx(2.0, rel=0.1)
    master.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                 mavutil.mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, 50_000, 0, 0, 0, 0, 0)
    time.sleep(0.2)
    assert _rate_hz(master, fleet, "GPS_RAW_INT", 2.4) == pytest.approx(20.0, rel=0.1)
