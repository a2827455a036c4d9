"""The REQUEST_DATA_STREAM fallback, answered by the real ArduCopter.

ArduPilot of this version accepts MAV_CMD_SET_MESSAGE_INTERVAL, so it never NACKs
it. Here the readiness machine is told UNSUPPORTED for each request, as older
firmware or a router would answer (the one scripted input, and the only thing not
from ArduPilot); the REQUEST_DATA_STREAM messages it then sends go to the real
ArduCopter SITL, and what is checked is ArduPilot's answer: each message the companion
needs arrives at its rate."""

from __future__ import annotations

import pytest
from aploop import ApLoop
from conftest import binaries_or_skip, report, running, speedup

from fcfca_uav.companion.readiness import Readiness, ReadinessConfig, StreamNeed, StreamState
from fcfca_uav.mavlink.codec import Encoder, decode_one, mav
from sitl_harness.ardupilot_sitl import Airframe, InstanceSpec, free_instances

pytestmark = [pytest.mark.e2e, pytest.mark.ardupilot]

NEEDS = (StreamNeed("GLOBAL_POSITION_INT", 10.0), StreamNeed("ATTITUDE", 10.0), StreamNeed("VFR_HUD", 4.0))


def test_request_data_stream_fallback_makes_arducopter_stream_at_the_rates_needed():
    binaries_or_skip()
    k = speedup("copter", 2.0)
    lp = ApLoop(sysid=1, speedup=k)
    (inst,) = free_instances(1, start=90)
    try:
        with running([InstanceSpec(Airframe.COPTER, inst, sysid=1, serial0_udp_port=lp.port, speedup=k)]):
            r = Readiness(ReadinessConfig(vehicle="vehicle 0", telemetry=NEEDS))
            while r.v.sysid is None:
                assert lp.now_s() < 60.0, "no HEARTBEAT from ArduCopter SITL"
                for s in lp.pump(0.1):
                    r.receive(s.msg, s.t_s)
            nack = Encoder(1, 1)       # as from the autopilot's own ids
            first = r.tick(lp.now_s())
            assert len(first) == len(NEEDS)
            for m in first:
                assert m.get_type() == "COMMAND_LONG" and m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL
                r.receive(decode_one(nack.message("COMMAND_ACK", command=m.command,
                                                  result=mav.MAV_RESULT_UNSUPPORTED)), lp.now_s())
            assert all(r.stream_state(n.name) is StreamState.FALLBACK for n in NEEDS)
            t_fallback = lp.now_s()
            lp.drive(r, lambda: all(r.stream_rate_hz(n.name, lp.now_s()) >= 0.8 * n.rate_hz for n in NEEDS),
                     timeout_s=30.0)
            t_ok = lp.now_s()
            sent = {m.get_type() for _, m in lp.sent}
            rates = {n.name: round(r.stream_rate_hz(n.name, lp.now_s()), 1) for n in NEEDS}
            groups = sorted({m.req_stream_id for _, m in lp.sent if m.get_type() == "REQUEST_DATA_STREAM"})
    finally:
        lp.close()
    assert "REQUEST_DATA_STREAM" in sent
    assert not [m for _, m in lp.sent if m.get_type() == "COMMAND_LONG"
                and m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert groups == [6, 10, 11]
    report("request_data_stream fallback", speedup=k, seconds_to_rates=round(t_ok - t_fallback, 1), rates_hz=rates)
