"""The serial autopilot link, through a real pseudo-terminal pair (os.openpty): the
companion holds the terminal side as its "serial port", the test plays the flight
controller on the master side. MAVLink goes both ways as a byte stream."""

from __future__ import annotations

import os
import select
import time

import pytest

from fcfca_uav.companion.links import AutopilotLink, LinkError, parse_autopilot_url, serial_device_path
from fcfca_uav.mavlink.codec import Encoder, Parser, mav

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a POSIX pseudo-terminal")


def test_serial_urls_name_the_device_as_the_user_does():
    u = parse_autopilot_url("serial:ttyACM0:921600")
    assert (u.kind, u.device, u.baud) == ("serial", "/dev/ttyACM0", 921600)
    u = parse_autopilot_url("serial:/dev/ttyUSB0:57600")
    assert (u.device, u.baud) == ("/dev/ttyUSB0", 57600)
    u = parse_autopilot_url("serial:/dev/serial/by-id/usb-ArduPilot_CubeOrange_1234-if00:115200")
    assert u.device == "/dev/serial/by-id/usb-ArduPilot_CubeOrange_1234-if00"
    assert serial_device_path("COM3") == "COM3"


@pytest.mark.parametrize("bad, match", [
    ("serial:/dev/ttyS0", "expected serial:DEVICE:BAUD"),
    ("serial:ttyACM0:12345", "bad baud rate '12345'"),
    ("serial::57600", "expected serial:DEVICE:BAUD"),
    ("serial:ttyACM0:fast", "bad baud rate"),
])
def test_bad_serial_urls_are_refused(bad, match):
    with pytest.raises(LinkError, match=match):
        parse_autopilot_url(bad)


def test_a_missing_device_is_named():
    with pytest.raises(LinkError, match=r"serial:ttyFCFCA_NONE9:57600: no serial device /dev/ttyFCFCA_NONE9"):
        AutopilotLink("serial:ttyFCFCA_NONE9:57600")


def _read_master(fd: int, want: int, timeout_s: float = 3.0) -> bytes:
    buf = b""
    t_end = time.monotonic() + timeout_s
    while len(buf) < want and time.monotonic() < t_end:
        r, _, _ = select.select([fd], [], [], 0.05)
        if r:
            buf += os.read(fd, 4096)
    return buf


def _receive_link(link: AutopilotLink, parser: Parser, n: int, timeout_s: float = 3.0) -> list:
    got = []
    t_end = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < t_end:
        select.select([link], [], [], 0.05)
        for chunk in link.receive():
            got += parser.feed(chunk)
    return got


@pytest.mark.parametrize("as_named", ["path", "short"])
def test_mavlink_both_ways_through_a_pseudo_terminal(as_named):
    master, slave = os.openpty()
    name = os.ttyname(slave)               # /dev/pts/N
    url_dev = name if as_named == "path" else name[len("/dev/"):]
    link = AutopilotLink(f"serial:{url_dev}:57600")
    try:
        assert link.stream and link.fileno() >= 0
        # the flight controller side: 30 heartbeats and a GLOBAL_POSITION_INT in one burst, split oddly
        fc = Encoder(1, 1)
        burst = b"".join(fc.message("HEARTBEAT", type=mav.MAV_TYPE_QUADROTOR,
                                    autopilot=mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base_mode=1, custom_mode=4,
                                    system_status=4, mavlink_version=3) for _ in range(30))
        burst += fc.message("GLOBAL_POSITION_INT", time_boot_ms=1234, lat=-353632610, lon=1491652300, alt=584000,
                            relative_alt=10000, vx=1, vy=2, vz=3, hdg=90)
        for k in range(0, len(burst), 37):
            os.write(master, burst[k:k + 37])
        got = _receive_link(link, Parser(), 31)
        assert [m.get_type() for m in got] == ["HEARTBEAT"] * 30 + ["GLOBAL_POSITION_INT"]
        assert got[-1].relative_alt == 10000 and got[-1].get_srcSystem() == 1
        # the companion side: a command reaches the flight controller intact
        comp = Encoder(1, 191)
        pkt = comp.message("COMMAND_LONG", target_system=1, target_component=1,
                           command=mav.MAV_CMD_SET_MESSAGE_INTERVAL, confirmation=0, param1=33.0,
                           param2=100000.0, param3=0, param4=0, param5=0, param6=0, param7=0)
        assert link.send(pkt)
        raw = _read_master(master, len(pkt))
        (m,) = Parser().feed(raw)
        assert (m.command, m.param1, m.param2, m.get_srcComponent()) == (511, 33.0, 100000.0, 191)
    finally:
        link.close()
        os.close(master)
        os.close(slave)


def test_garbage_on_the_line_loses_no_packet_after_it():
    master, slave = os.openpty()
    link = AutopilotLink(f"serial:{os.ttyname(slave)}:921600")
    try:
        fc = Encoder(1, 1)
        hb = fc.message("HEARTBEAT", type=mav.MAV_TYPE_FIXED_WING, autopilot=mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                        base_mode=1, custom_mode=15, system_status=4, mavlink_version=3)
        os.write(master, b"\x00\xffnoise on the wire" + hb + b"\x17" * 40 + hb)
        p = Parser()
        got = _receive_link(link, p, 2)
        assert [m.get_type() for m in got] == ["HEARTBEAT"] * 2 and got[1].custom_mode == 15
        assert p.stats.garbage_bytes > 0
    finally:
        link.close()
        os.close(master)
        os.close(slave)
