"""The station asks a silent autopilot for its streams, as MAVProxy does.

Against the simulated ArduPilot in its strict form (like ArduPilot, its stream rates
are 0 on every link until a client asks, sitl_harness/telemetry.py) over loopback UDP:
a station that only listened heard heartbeats and never a position. PX4 streams from
boot and is never asked. The same against ArduPilot's own ArduCopter SITL is in
tests/ardupilot/test_ardupilot_gcs_streams.py."""

from __future__ import annotations

import pytest

from ground_station.links import UdpLink
from ground_station.model import FleetModel, ModelConfig
from ground_station.station import STREAM_WAIT_S, Station

from gcs_helpers import copters, free_port, run_until

pytestmark = pytest.mark.e2e


def _station(g: int, rate: float) -> Station:
    return Station([UdpLink(f"udpin:127.0.0.1:{g}", name="gcs")], FleetModel(ModelConfig()), stream_rate_hz=rate)


def test_a_silent_ardupilot_is_asked_for_its_streams_and_streams():
    g = free_port()
    fleet = copters([(0.0, 0.0), (0.0, 40.0)], profile="ardupilot", gcs_port=g, strict=True)
    st = _station(g, 4.0)
    try:
        fleet.start_background(1.0)
        snap = run_until(st, lambda s: len(s.vehicles) == 2 and all(v["pos_ned_m"] for v in s.vehicles),
                         15.0, "both vehicles' positions after the stream request")
        asked = st.streams_requested()
        assert sorted(asked) == [(1, 1), (2, 1)], asked
        assert all(n <= 2 for n in asked.values()), asked        # asked once (twice if one was lost)
        assert snap.pair(1, 2).horizontal_m == pytest.approx(40.0, abs=0.5)
        # once it streams it is not asked again
        st.run_for(3 * STREAM_WAIT_S)
        assert st.streams_requested() == asked
    finally:
        st.close()
        fleet.close()


@pytest.mark.parametrize("profile,rate,streams", [("ardupilot", 0.0, False),   # --stream-rate 0: only listens
                                                   ("px4", 4.0, True)])         # streams from boot: never asked
def test_the_station_asks_nobody_it_need_not_ask(profile, rate, streams):
    g = free_port()
    fleet = copters([(0.0, 0.0)], profile=profile, gcs_port=g, strict=True)
    st = _station(g, rate)
    try:
        fleet.start_background(1.0)
        run_until(st, lambda s: len(s.vehicles) == 1 and s.vehicles[0]["heartbeat_age_s"] is not None,
                  10.0, "the vehicle's heartbeat")
        st.run_for(2 * STREAM_WAIT_S + 1.0)
        snap = st.model.snapshot(st.clock())
        assert bool(snap.vehicles[0]["pos_ned_m"]) is streams
        assert st.streams_requested() == {}
    finally:
        st.close()
        fleet.close()


def test_a_bad_stream_rate_is_refused_with_its_name():
    with pytest.raises(ValueError, match="stream_rate_hz"):
        Station([], FleetModel(ModelConfig()), stream_rate_hz=float("nan"))
