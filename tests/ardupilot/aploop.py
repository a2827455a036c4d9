"""A small loop of our own around one real ArduPilot SITL over real UDP.

It stands where the companion will: one UDP socket the autopilot's ``--serial0
udpclient`` sends to, our MAVLink codec, an encoder with the vehicle's sysid and
MAV_COMP_ID_ONBOARD_COMPUTER (191), a HEARTBEAT a second, and a clock that runs
``speedup`` times the wall clock (the autopilot's own time, when it keeps up).
"""

from __future__ import annotations

import math
import select
import socket
import time
from dataclasses import dataclass, field

from fcfca_uav.companion.readiness import Readiness
from fcfca_uav.mavlink.codec import Encoder, Message, Parser, build, mav

COMPID = 191


@dataclass
class Sample:
    t_s: float           # loop clock when received
    msg: Message


@dataclass
class ApLoop:
    sysid: int
    speedup: float = 1.0
    sock: socket.socket = field(init=False)
    port: int = field(init=False)

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.parser = Parser()
        self.enc = Encoder(self.sysid, COMPID)
        self.addr: tuple[str, int] | None = None
        self.t0_wall = time.monotonic()
        self.log: list[Sample] = []
        self.sent: list[tuple[float, Message]] = []
        self._hb_t = -math.inf
        # (wall s, time_boot_ms) of the first and latest ATTITUDE, for the clock rate
        self.boot_first: tuple[float, int] | None = None
        self.boot_last: tuple[float, int] | None = None

    def now_s(self) -> float:
        return (time.monotonic() - self.t0_wall) * self.speedup

    def close(self) -> None:
        self.sock.close()

    def send(self, msg: Message) -> None:
        if self.addr is None:
            return
        self.sent.append((self.now_s(), msg))
        self.sock.sendto(self.enc.encode(msg), self.addr)

    def heartbeat(self) -> None:
        now = self.now_s()
        if now - self._hb_t >= 1.0:
            self._hb_t = now
            self.send(build("HEARTBEAT", type=mav.MAV_TYPE_ONBOARD_CONTROLLER, autopilot=mav.MAV_AUTOPILOT_INVALID,
                            base_mode=0, custom_mode=0, system_status=mav.MAV_STATE_ACTIVE, mavlink_version=3))

    def pump(self, timeout_wall_s: float) -> list[Sample]:
        """Receive what arrives within ``timeout_wall_s``."""
        out: list[Sample] = []
        select.select([self.sock], [], [], timeout_wall_s)
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            self.addr = addr
            now = self.now_s()
            for m in self.parser.feed_datagram(data):
                s = Sample(now, m)
                out.append(s)
                self.log.append(s)
                if m.get_type() == "ATTITUDE":
                    wall = time.monotonic()
                    if self.boot_first is None:
                        self.boot_first = (wall, m.time_boot_ms)
                    self.boot_last = (wall, m.time_boot_ms)
        return out

    def first_contact(self, timeout_s: float, what: str, listen_s: float = 5.0) -> None:
        """Wait (loop-clock seconds) for the first packet from ``what``, then only listen,
        sending our HEARTBEAT and no request, for ``listen_s`` more."""
        t_end = self.now_s() + timeout_s
        while self.addr is None:
            assert self.now_s() < t_end, f"no packet from {what}"
            self.pump(0.1)
        t_quiet = self.now_s() + listen_s
        while self.now_s() < t_quiet:
            self.heartbeat()
            self.pump(0.05)

    def clock_rate(self) -> float:
        """Autopilot seconds per wall second, from ATTITUDE.time_boot_ms."""
        if self.boot_first is None or self.boot_last is None or self.boot_last[0] <= self.boot_first[0]:
            return math.nan
        return (self.boot_last[1] - self.boot_first[1]) / 1e3 / (self.boot_last[0] - self.boot_first[0])

    def drive(self, readiness: Readiness, until, timeout_s: float, period_s: float = 0.05,
              on_tick=None) -> None:
        """Feed ``readiness`` and send what it asks until ``until()`` holds or ``timeout_s``
        (loop-clock seconds) pass; AssertionError naming what it still waits for."""
        t_end = self.now_s() + timeout_s
        while not until():
            if self.now_s() > t_end:
                raise AssertionError(f"not done within {timeout_s} s in state {readiness.state.value}; "
                                     f"waiting for: {readiness.waiting_for(self.now_s())}")
            self.heartbeat()
            for s in self.pump(period_s / self.speedup):
                readiness.receive(s.msg, s.t_s)
            for m in readiness.tick(self.now_s()):
                self.send(m)
            if on_tick is not None:
                on_tick()

    def of_type(self, name: str, since_s: float = -math.inf) -> list[Sample]:
        return [s for s in self.log if s.t_s >= since_s and s.msg.get_type() == name]


def latest(lp: ApLoop, name: str) -> Message:
    for s in reversed(lp.log):
        if s.msg.get_type() == name:
            return s.msg
    raise AssertionError(f"no {name} received")


def fly(lp: ApLoop, readiness: Readiness, seconds: float, step=None, rate_hz: float = 10.0) -> None:
    """Keep the link alive for ``seconds`` (loop clock), feeding ``readiness``; every
    1/rate_hz call ``step(now_s)`` and send the messages it returns."""
    t_end = lp.now_s() + seconds
    next_step = lp.now_s()
    while lp.now_s() < t_end:
        lp.heartbeat()
        for s in lp.pump(0.02 / lp.speedup):
            readiness.receive(s.msg, s.t_s)
        for m in readiness.tick(lp.now_s()):
            lp.send(m)
        if step is not None and lp.now_s() >= next_step:
            next_step += 1.0 / rate_hz
            for m in step(lp.now_s()):
                lp.send(m)
