"""``fcfca-gcs``'s station against ArduPilot's own ArduCopter SITL on a link whose
stream rates nobody set: ArduPilot sends no position, the station asks for its
streams (REQUEST_DATA_STREAM, as MAVProxy does) and then hears the vehicle's position."""

from __future__ import annotations

import time

import pytest
from conftest import binaries_or_skip, report, running, speedup

from ground_station.links import UdpLink
from ground_station.model import FleetModel, ModelConfig
from ground_station.station import Station
from sitl_harness.ardupilot_sitl import Airframe, InstanceSpec, free_instances
from sitl_harness.fleet import free_udp_ports

pytestmark = [pytest.mark.e2e, pytest.mark.ardupilot]


def test_the_station_asks_a_silent_arducopter_for_its_streams_and_hears_its_position():
    binaries_or_skip()
    k = speedup("copter", 2.0)
    (g,) = free_udp_ports(1)
    (inst,) = free_instances(1, start=95)
    st = Station([UdpLink(f"udpin:127.0.0.1:{g}", name="gcs")], FleetModel(ModelConfig()), stream_rate_hz=4.0)
    try:
        with running([InstanceSpec(Airframe.COPTER, inst, sysid=1, serial0_udp_port=g, speedup=k)]):
            end = time.monotonic() + 120.0
            t_hb = t_pos = None
            while time.monotonic() < end and t_pos is None:
                st.step(0.05)
                v = st.model.vehicles.get(1)
                if v is not None and t_hb is None and st.model.snapshot(st.clock()).vehicles[0]["heartbeat_age_s"] is not None:
                    t_hb = time.monotonic()
                if v is not None and st.model.snapshot(st.clock()).vehicles[0]["pos_ned_m"]:
                    t_pos = time.monotonic()
            assert t_hb is not None, "no HEARTBEAT from ArduCopter SITL in 120 s"
            assert t_pos is not None, f"no position 120 s after the first heartbeat; asked {st.streams_requested()}"
            asked = st.streams_requested()
    finally:
        st.close()
    # asked because it was silent (the station asks nobody who streams)
    assert asked and set(asked) == {(1, 1)}, asked
    report("gcs stream request", speedup=k, requests=asked[(1, 1)], wall_s_heartbeat_to_position=round(t_pos - t_hb, 1))
