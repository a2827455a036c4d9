"""Bad input never crashes a vehicle: it is counted, logged, and the vehicle keeps flying.
Also the seeded link faults (loss, latency, cuts)."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.codec import mav
from fcfca_uav.mavlink.modes import FlightMode
from sitl_harness.fleet import FleetConfig
from sitl_harness.link import FaultyPipe, LinkFaultError, LinkFaults

from memgcs import MASK_POS, MASK_VEL, NAN, MemGcs

INF = float("inf")


def _flying_offboard(profile="px4") -> MemGcs:
    g = MemGcs.single(profile)
    g.arm_and_takeoff(5.0)
    g.setpoint(MASK_POS, pos=(0.0, 0.0, -5.0))
    if profile == "px4":
        assert g.command(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mav.MAV_RESULT_ACCEPTED
    g.fly_setpoints(1.0, MASK_POS, pos=(0.0, 0.0, -5.0))
    return g


def test_garbage_bad_crc_and_truncated_datagrams_are_counted_and_logged(caplog):
    g = _flying_offboard()
    good = codec.Encoder(255, 190).message("PARAM_REQUEST_LIST", target_system=1, target_component=1)
    bad = bytearray(good)
    bad[-2] ^= 0xFF
    with caplog.at_level(logging.WARNING, logger="sitl_harness.autopilot"):
        g.send_raw(b"\x00" * 40 + b"hello")
        g.send_raw(bytes(bad))
        g.send_raw(good[:7])
        g.send_raw(b"\xfd" + bytes(range(255)))
        g.fly_setpoints(0.5, MASK_POS, pos=(0.0, 0.0, -5.0))
    st_ = g.ap.stats
    assert st_["rx_garbage_bytes"] >= 45
    assert st_["rx_bad_crc"] >= 1
    assert st_["rx_truncated_bytes"] >= 7
    assert st_["rx_handler_errors"] == 0
    text = caplog.text
    assert "rx_garbage_bytes" in text and "rx_bad_crc" in text and "vehicle 1" in text
    # the corrupted PARAM_REQUEST_LIST was not acted on
    assert not g.messages("PARAM_VALUE")
    assert g.ap.mode is FlightMode.OFFBOARD and abs(g.ap.state.alt_m - 5.0) < 0.2
    # the drop rate shows up in SYS_STATUS
    g.run(1.1)
    assert g.messages("SYS_STATUS")[-1].errors_comm >= 1


@pytest.mark.parametrize("pos,vel", [
    ((NAN, 0.0, -5.0), None),
    ((0.0, INF, -5.0), None),
    ((1e9, 0.0, -5.0), None),
    ((0.0, 0.0, 50.0), None),          # 50 m below the ground
    (None, (NAN, 0.0, 0.0)),
    (None, (1e4, 0.0, 0.0)),           # faster than 10 x max speed
])
def test_nan_and_out_of_range_setpoints_are_rejected_and_the_vehicle_keeps_flying(pos, vel, caplog):
    g = _flying_offboard()
    before = g.ap.state.pos_ned_m.copy()
    mask = MASK_POS if pos is not None else MASK_VEL
    with caplog.at_level(logging.WARNING, logger="sitl_harness.autopilot"):
        for _ in range(10):
            g.setpoint(mask, pos=pos or (0, 0, 0), vel=vel or (0, 0, 0))
            g.run(0.05)
    assert g.ap.stats["setpoint_rejected"] == 10
    assert "setpoint_rejected" in caplog.text
    # one log line per second of sim time, not one per packet
    assert caplog.text.count("setpoint_rejected") <= 2
    g.run(0.5)  # the last good setpoint is still held (and goes stale -> PX4 holds)
    assert np.allclose(g.ap.state.pos_ned_m, before, atol=0.3)
    assert not g.ap.state.on_ground and g.ap.armed


def test_unsupported_type_masks_are_rejected():
    g = _flying_offboard()
    accel_only = 0b110000111111
    partial_pos = 0b110111111110  # only x ignored
    for mask in (accel_only, partial_pos, 0b111111111111):
        g.setpoint(mask)
        g.run(0.05)
    assert g.ap.stats["setpoint_rejected"] == 3


def test_messages_for_another_sysid_are_ignored():
    g = _flying_offboard()
    g.send("SET_POSITION_TARGET_LOCAL_NED", link="api", time_boot_ms=0, target_system=9, target_component=1,
           coordinate_frame=1, type_mask=MASK_POS, x=100.0, y=0, z=-5.0, vx=0, vy=0, vz=0,
           afx=0, afy=0, afz=0, yaw=0, yaw_rate=0)
    g.send("PARAM_SET", target_system=9, target_component=1, param_id=b"MIS_TAKEOFF_ALT",
           param_value=99.0, param_type=mav.MAV_PARAM_TYPE_REAL32)
    g.fly_setpoints(2.0, MASK_POS, pos=(0.0, 0.0, -5.0))
    assert g.ap.stats["rx_for_other_system"] == 2
    assert g.ap.param("MIS_TAKEOFF_ALT") == 2.5
    assert abs(g.ap.state.pos_ned_m[0]) < 0.2


def test_disarm_in_the_air_is_denied():
    g = _flying_offboard("ardupilot")
    assert g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_DENIED
    assert g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == mav.MAV_RESULT_DENIED
    assert g.ap.armed and not g.ap.state.on_ground


_FUZZ = _flying_offboard("px4")


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(blob=st.binary(min_size=0, max_size=600), prefix=st.booleans())
def test_random_bytes_never_crash_the_vehicle(blob, prefix):
    g = _FUZZ
    data = (b"\xfd" + blob) if prefix else blob
    g.send_raw(data, link="api")
    g.setpoint(MASK_POS, pos=(0.0, 0.0, -5.0))
    g.run(0.05)
    assert g.ap.stats["rx_handler_errors"] == 0
    assert g.ap.armed and abs(g.ap.state.alt_m - 5.0) < 0.5


# ------------------------------------------------------------------ link faults


def test_link_faults_validate_and_name_the_key():
    with pytest.raises(LinkFaultError, match="loss"):
        LinkFaults(loss=1.5)
    with pytest.raises(LinkFaultError, match="cut_windows"):
        LinkFaults(cut_windows=((5.0, 1.0),))
    with pytest.raises(LinkFaultError, match="faults.vehicle0: unknown keys"):
        LinkFaults.from_dict({"los": 0.1}, where="faults.vehicle0")


def test_pipe_loss_latency_and_windows_are_seeded():
    def run(seed):
        p = FaultyPipe(LinkFaults(loss=0.3, latency_s=0.2, jitter_s=0.05, cut_windows=((5.0, 6.0),)),
                       np.random.default_rng(seed))
        got = []
        for k in range(1000):
            t = k * 0.01
            p.push(bytes([k % 256]), t)
            got += [(round(t, 2), d) for d in p.pop_due(t)]
        return got, p
    a, pa = run(7)
    b, _ = run(7)
    c, _ = run(8)
    assert a == b and a != c
    assert 0.25 < pa.dropped_loss / 1000 < 0.35
    assert pa.dropped_cut >= 90
    first_t = a[0][0]
    assert 0.2 <= first_t <= 0.26


def test_cut_link_stops_setpoints_and_the_failsafe_takes_over():
    cfg = FleetConfig.uniform(1, "px4", faults={(0, "api"): LinkFaults(cut_windows=((20.0, 1000.0),))})
    g = MemGcs(cfg)
    g.arm_and_takeoff(5.0)
    g.setpoint(MASK_VEL, vel=(1.0, 0.0, 0.0))
    assert g.command(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mav.MAV_RESULT_ACCEPTED
    while g.fleet.t_s < 22.0:
        g.setpoint(MASK_VEL, vel=(1.0, 0.0, 0.0))
        g.run(0.05)
    assert g.ap.mode is FlightMode.HOLD and g.ap.stats["failsafe_offboard_loss"] == 1
    c = g.fleet.link_counters(0, "api")
    assert c["to_vehicle_cut"] > 0 and c["from_vehicle_cut"] > 0
    assert not [m for (t, i, lk, m) in g.log if lk == "api" and t > 20.1]  # nothing gets out either


def test_latency_delays_the_command_ack():
    cfg = FleetConfig.uniform(1, "px4", faults={"gcs": LinkFaults(latency_s=0.25)})
    g = MemGcs(cfg)
    g.send("COMMAND_LONG", target_system=1, target_component=1, command=400, confirmation=0,
           param1=1, param2=0, param3=0, param4=0, param5=0, param6=0, param7=0)
    t0 = g.fleet.t_s
    g.run(1.0)
    (t_ack,) = [t for (t, i, lk, m) in g.log if m.get_type() == "COMMAND_ACK"]
    assert 0.5 - 1e-9 <= t_ack - t0 <= 0.5 + 2 * g.fleet.tick_s  # 0.25 s each way
