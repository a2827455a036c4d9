"""Fuzz the simulated autopilot's receive path beyond what tests/sitl already covers.

Already covered in tests/sitl (not repeated here): random bytes, with and without a
MAVLink 2 start byte (``test_autopilot_bad_input.py::test_random_bytes_never_crash_the_vehicle``)
and any COMMAND_LONG number with any parameters
(``test_autopilot_protocol.py::test_any_command_is_acked_once_and_never_crashes``).

Added here, on a PX4 multirotor flying OFFBOARD at 5 m over the fleet's in-memory
lockstep transport (``Autopilot.receive`` is the same code the UDP transport calls):

* valid packets of every message the autopilot handles (commands, setpoints, parameter,
  mission, mode, FTP, ping, timesync) truncated, bit-flipped or spliced: when nothing
  in the datagram decodes, the vehicle is left exactly as it was (mode, armed,
  setpoint, parameters, still holding 5 m);
* valid-CRC messages of each of those types with every field over its whole wire
  type (NaN, inf, huge, negative, other sysids): no handler error, and whatever the
  vehicle does with it, its state stays finite.

``memgcs`` (the in-memory ground station of tests/sitl) is imported from there.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "sitl"))

from memgcs import MASK_POS, MemGcs  # noqa: E402

from fcfca_uav.mavlink.codec import Encoder, Parser, build, mav  # noqa: E402
from fcfca_uav.mavlink.modes import FlightMode  # noqa: E402

from fuzzkit import fuzz_settings, int_field, message_fields, mutate_packet  # noqa: E402

HANDLED = ("COMMAND_LONG", "COMMAND_INT", "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
           "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET", "MISSION_REQUEST_LIST", "MISSION_COUNT",
           "MISSION_CLEAR_ALL", "MISSION_REQUEST_INT", "FILE_TRANSFER_PROTOCOL", "SET_MODE", "PING", "TIMESYNC",
           "HEARTBEAT")
HOLD = dict(pos=(0.0, 0.0, -5.0))


def flying() -> MemGcs:
    g = MemGcs.single("px4")
    g.arm_and_takeoff(5.0)
    g.setpoint(MASK_POS, **HOLD)
    assert g.command(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mav.MAV_RESULT_ACCEPTED
    g.fly_setpoints(1.0, MASK_POS, **HOLD)
    assert g.ap.mode is FlightMode.OFFBOARD
    return g


_SHARED = flying()


def vehicle_view(g: MemGcs):
    ap = g.ap
    return repr((ap.mode, ap.armed, ap._setpoint, list(ap._param_values)))


def hints() -> dict:
    return {"target_system": int_field(0, 255, (1, 1, 0, 2)), "target_component": int_field(0, 255, (1, 0)),
            "command": st.sampled_from((mav.MAV_CMD_NAV_LAND, mav.MAV_CMD_COMPONENT_ARM_DISARM,
                                        mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_NAV_TAKEOFF,
                                        mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                                        mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_CMD_DO_REPOSITION))}


@st.composite
def intact(draw) -> bytes:
    name = draw(st.sampled_from(HANDLED))
    fields = draw(message_fields(name, hints()))
    return Encoder(draw(st.sampled_from((255, 255, 1, 200))), 190).encode(build(name, **fields))


@fuzz_settings(120)
@given(data=st.data())
def test_damaged_packets_change_nothing(data):
    g = _SHARED
    # damaged so that nothing in it decodes (junk appended to a whole packet is not damage)
    blob = data.draw(intact().flatmap(mutate_packet).filter(lambda b: not Parser().feed_datagram(b)),
                     label="datagram")
    errors = g.ap.stats["rx_handler_errors"]
    before = vehicle_view(g)
    g.send_raw(blob, link=data.draw(st.sampled_from(("gcs", "api")), label="link"))
    g.run(g.fleet.tick_s)
    assert g.ap.stats["rx_handler_errors"] == errors
    assert vehicle_view(g) == before, "a packet that does not decode changed the vehicle"
    g.setpoint(MASK_POS, **HOLD)
    g.run(0.05)
    assert g.ap.armed and g.ap.mode is FlightMode.OFFBOARD and abs(g.ap.state.alt_m - 5.0) < 0.5


@fuzz_settings(25, deadline_ms=5000)
@given(blobs=st.lists(intact(), min_size=1, max_size=4))
def test_any_field_values_never_break_the_vehicle(blobs):
    g = flying()
    for b in blobs:
        g.send_raw(b, link="gcs")
        g.run(0.05)
    g.run(0.3)
    ap = g.ap
    assert ap.stats["rx_handler_errors"] == 0
    s = ap.state
    assert all(math.isfinite(float(x)) for x in (*s.pos_ned_m, *s.vel_ned_mps, s.alt_m)), s
