"""The companion's TCP autopilot link (``tcp:HOST:PORT``) against ArduPilot SITL's own
serial0 TCP server (5760 + 10 x its -I): the readiness machine requests telemetry over
it and the telemetry arrives at its rate, parsed as a stream without an error."""

from __future__ import annotations

import select
import time

import pytest
from conftest import binaries_or_skip, report, running, speedup

from fcfca_uav.companion.links import AutopilotLink, LinkError
from fcfca_uav.companion.readiness import Readiness, ReadinessConfig, State, StreamNeed
from fcfca_uav.mavlink.codec import Encoder, Parser, build, mav
from sitl_harness.ardupilot_sitl import Airframe, InstanceSpec, free_instances

pytestmark = [pytest.mark.e2e, pytest.mark.ardupilot]


def test_tcp_link_to_arducopter_sitl_own_tcp_port():
    binaries_or_skip()
    k = speedup("copter", 2.0)
    (inst,) = free_instances(1, start=50)
    spec = InstanceSpec(Airframe.COPTER, inst, sysid=1, speedup=k)       # no --serial0: its TCP server
    with running([spec]) as fleet:
        url = f"tcp:127.0.0.1:{spec.tcp_port}"
        t_end = time.monotonic() + 30.0
        link = None
        while link is None:
            try:
                link = AutopilotLink(url)
            except LinkError:
                fleet.instances[0].check_alive()
                assert time.monotonic() < t_end, f"ArduCopter SITL never served {url}"
                time.sleep(0.2)
        try:
            assert link.stream
            parser, enc = Parser(), Encoder(1, 191)
            r = Readiness(ReadinessConfig(vehicle="vehicle 0", telemetry=(
                StreamNeed("GLOBAL_POSITION_INT", 10.0), StreamNeed("ATTITUDE", 10.0))))
            t0 = time.monotonic()

            def now():
                return (time.monotonic() - t0) * k

            hb_t, chunks, types = -1.0, 0, set()
            garbage_at_boot = None
            while r.state is not State.WAITING_AIRBORNE:
                if garbage_at_boot is None and now() > 6.0:
                    garbage_at_boot = parser.stats.garbage_bytes
                assert now() < 60.0, r.waiting_for(now())
                if now() - hb_t >= 1.0:
                    hb_t = now()
                    link.send(enc.encode(build("HEARTBEAT", type=mav.MAV_TYPE_ONBOARD_CONTROLLER,
                                               autopilot=mav.MAV_AUTOPILOT_INVALID, base_mode=0, custom_mode=0,
                                               system_status=mav.MAV_STATE_ACTIVE, mavlink_version=3)))
                select.select([link], [], [], 0.02)
                for data in link.receive():
                    chunks += 1
                    for m in parser.feed(data):
                        types.add(m.get_type())
                        r.receive(m, now())
                for m in r.tick(now()):
                    assert link.send(enc.encode(m))
            rate = r.stream_rate_hz("ATTITUDE", now())
            events = r.take_events()
            waits = r.waiting_for(now())
        finally:
            link.close()
    assert rate >= 6.0
    # serial0 is ArduPilot's boot console: its text ("Init ArduCopter V4.7.0-dev ...") comes
    # first and is skipped; after boot the stream is MAVLink only, and no packet failed its CRC
    assert parser.stats.bad_crc == 0
    assert garbage_at_boot is not None and parser.stats.garbage_bytes == garbage_at_boot
    assert {"HEARTBEAT", "COMMAND_ACK", "GLOBAL_POSITION_INT", "ATTITUDE"} <= types
    assert any(e.kind == "waiting" and e.text.startswith("vehicle 0: waiting for ") for e in events)
    assert waits == [w for w in waits if w.startswith("an airborne vehicle")] and waits
    report("tcp link", url=url, speedup=k, attitude_hz=round(rate, 1), packets=parser.stats.packets_ok,
           tcp_reads=chunks, bad_crc=parser.stats.bad_crc, boot_console_bytes_skipped=garbage_at_boot)
