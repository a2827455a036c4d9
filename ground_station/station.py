"""The station loop: links in, model and recording, heartbeat and commands out.

This module owns the station's clock (``time.time()``: tlog timestamps are wall-clock
microseconds since the Unix epoch, and the model is fed the same numbers so that a
replay of the recording reproduces the live states exactly).

Every datagram is split into MAVLink packets by their header lengths; each packet is
written to the tlog as it arrives (one record each, flushed: a crash loses nothing
already received), then decoded by one :class:`~fcfca_uav.mavlink.codec.Parser` per
(link, sender). Bad packets are counted (per link, in the model) and never stop the
loop. What the station sends (its HEARTBEAT, commands) is recorded too, as MAVProxy
does.

With a formation ``key`` the station signs what it sends (MAVLink 2 signing) and each
(link, sender) parser verifies what it hears with ``require_signed``: unsigned, wrongly
signed, replayed and stale packets are still recorded (the tlog is what arrived) but
never reach the model; they are counted per link (``signing_rejected``) and raise a
``signing_rejected`` alert.

Telemetry streams: ArduPilot's stream rates (``SRn_*`` / ``MAVn_*``) default to 0 on
every link a companion or an operator has not configured, so a station that only
listens hears its heartbeats and nothing else. As MAVProxy does, the station asks each
autopilot it hears for its streams (``REQUEST_DATA_STREAM``, ``MAV_DATA_STREAM_ALL`` at
``stream_rate_hz``, default 4 Hz as MAVProxy's ``streamrate``), sent to the address the
heartbeat came from. Unlike MAVProxy it asks only an autopilot that has sent no
GLOBAL_POSITION_INT for :data:`STREAM_WAIT_S` since it was first heard (or since the
last request; ArduPilot with its streams off still sends STATUSTEXT and TIMESYNC): rates an operator set, or a companion asked for on that link, are never
overridden, and PX4, which streams from boot, is never asked. It asks again every
:data:`STREAM_WAIT_S` while the autopilot stays silent (a lost request, a rebooted
vehicle). ``stream_rate_hz=0`` (``--stream-rate 0``) never asks.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from typing import BinaryIO, Callable

from fcfca_uav.mavlink.codec import Encoder, Message, Parser, mav
from fcfca_uav.mavlink.signing import Verifier
from fcfca_uav.mavlink.tlog import TlogWriter, packet_length

from .links import LinkSet, UdpLink
from .model import FleetModel

__all__ = ["Station", "split_packets", "GCS_SYSID", "GCS_COMPID"]

GCS_SYSID = 255
GCS_COMPID = 190  # MAV_COMP_ID_MISSIONPLANNER, as MAVProxy
#: Sender addresses a station keeps a parser for (a flood from many ports cannot grow it)
MAX_SENDERS = 256
#: Seconds (station clock) an autopilot may send only heartbeats before it is asked
#: for its streams, and between two requests to one that stays silent
STREAM_WAIT_S = 2.0
#: What shows that an autopilot streams to the station (ArduPilot sends STATUSTEXT,
#: TIMESYNC and others with its streams off; the view needs the position)
_STREAMED = frozenset({"GLOBAL_POSITION_INT"})
#: Heartbeat types that are not autopilots (never asked for streams)
_NOT_AUTOPILOTS = frozenset({mav.MAV_TYPE_GCS, mav.MAV_TYPE_ONBOARD_CONTROLLER})


def split_packets(datagram: bytes) -> tuple[list[bytes], int]:
    """Split a datagram into MAVLink packets by header length.

    Returns (packets, bytes that are not the start of a packet). The packets are not
    CRC-checked here (the parser does that and counts); a truncated tail is dropped.
    """
    out: list[bytes] = []
    i, n, junk = 0, len(datagram), 0
    while i < n:
        ln = packet_length(datagram, i)
        if ln is None:
            i += 1
            junk += 1
            continue
        if i + ln > n:
            junk += n - i
            break
        out.append(datagram[i:i + ln])
        i += ln
    return out, junk


class Station:
    """Links, model, optional recording; :meth:`step` does one round of I/O."""

    def __init__(self, links: list[UdpLink], model: FleetModel, record: BinaryIO | None = None,
                 clock: Callable[[], float] = time.time, heartbeat_hz: float = 1.0,
                 key: bytes | None = None, stream_rate_hz: float = 4.0) -> None:
        self.linkset = LinkSet(links)
        self.model = model
        self.clock = clock
        self.writer = TlogWriter(record) if record is not None else None
        self.key = key
        self.encoder = Encoder(GCS_SYSID, GCS_COMPID, signing_key=key)
        # One parser per sender address (bounded, least recently heard dropped first), but
        # one signing verifier per link: replay protection is per signed stream (sysid,
        # compid, link id), so a genuine packet re-sent from another port is a replay.
        self._parsers: OrderedDict[tuple[str, tuple[str, int]], Parser] = OrderedDict()
        self._verifiers: dict[str, Verifier] = {}
        self._hb_period = 1.0 / heartbeat_hz if heartbeat_hz > 0 else None
        self._next_hb = 0.0
        self.listeners: list[Callable[[Message, tuple[str, str], float], None]] = []
        if not (math.isfinite(stream_rate_hz) and 0.0 <= stream_rate_hz <= 65535.0):
            raise ValueError(f"stream_rate_hz must be in [0, 65535] Hz, got {stream_rate_hz!r}")
        self.stream_rate_hz = float(stream_rate_hz)
        # (link, address, sysid, compid) of an autopilot -> [the time from which it must
        # send more than heartbeats, whether anything else came, requests sent]
        self._autopilots: dict[tuple[str, tuple[str, int], int, int], list] = {}
        now = clock()
        for lk in links:
            model.add_link(lk.name, now)

    @property
    def links(self) -> list[UdpLink]:
        return self.linkset.links

    def _record(self, packet: bytes, t_s: float) -> None:
        if self.writer is not None:
            self.writer.write(packet, int(round(t_s * 1e6)))

    def send(self, msg_name: str, **fields) -> int:
        """Encode one message as the station and send it on every link to every peer."""
        t = self.clock()
        data = self.encoder.message(msg_name, now_unix_s=t if self.key is not None else None, **fields)
        self._record(data, t)
        return sum(lk.send(data) for lk in self.links)

    def heartbeat(self) -> None:
        self.send("HEARTBEAT", type=mav.MAV_TYPE_GCS, autopilot=mav.MAV_AUTOPILOT_INVALID,
                  base_mode=0, custom_mode=0, system_status=mav.MAV_STATE_ACTIVE, mavlink_version=3)

    def step(self, timeout_s: float = 0.05) -> int:
        """Poll once (waiting up to ``timeout_s``); returns the number of messages decoded."""
        now = self.clock()
        if self._hb_period is not None and now >= self._next_hb:
            self._next_hb = now + self._hb_period
            self.heartbeat()
        count = 0
        for lk, data, addr in self.linkset.poll(timeout_s):
            # the tlog's microsecond, so that a replay feeds the model the very same time
            t = int(self.clock() * 1e6) / 1e6
            packets, junk = split_packets(data)
            for pk in packets:
                self._record(pk, t)
            parser = self._parsers.get((lk.name, addr))
            if parser is None:
                verifier = None
                if self.key is not None:
                    verifier = self._verifiers.setdefault(lk.name, Verifier(self.key, require_signed=True))
                parser = Parser(signing=verifier)
                self._parsers[(lk.name, addr)] = parser
                while len(self._parsers) > MAX_SENDERS:
                    self._parsers.popitem(last=False)
            else:
                self._parsers.move_to_end((lk.name, addr))
            st = parser.stats
            before = st.bad_crc + st.unknown_msgid + st.other_errors
            rejected_before = st.signing_rejected
            msgs = parser.feed_datagram(data, t) if self.key is not None else parser.feed_datagram(data)
            # bad packets of this datagram: CRC / unknown id / errors, plus one for any junk
            bad = st.bad_crc + st.unknown_msgid + st.other_errors - before + (1 if junk else 0)
            self.model.link_datagram(lk.name, t, bad_packets=bad,
                                     signing_rejected=st.signing_rejected - rejected_before,
                                     last_rejection=parser.last_errors[-1] if st.signing_rejected > rejected_before
                                     else None)
            source = (lk.name, f"{addr[0]}:{addr[1]}")
            for m in msgs:
                self._watch_streams(lk, addr, m, t)
                self.model.ingest(m, source, t)
                for fn in self.listeners:
                    fn(m, source, t)
                count += 1
        return count

    def _watch_streams(self, lk: UdpLink, addr: tuple[str, int], m: Message, t: float) -> None:
        """Ask a silent autopilot for its streams (the module docstring says when)."""
        if self.stream_rate_hz <= 0.0:
            return
        key = (lk.name, addr, m.get_srcSystem(), m.get_srcComponent())
        st = self._autopilots.get(key)
        if m.get_type() != "HEARTBEAT":
            if st is not None and m.get_type() in _STREAMED:
                st[1] = True
            return
        if st is None:
            if m.autopilot == mav.MAV_AUTOPILOT_INVALID or m.type in _NOT_AUTOPILOTS:
                return
            if len(self._autopilots) >= MAX_SENDERS:
                return
            self._autopilots[key] = [t + STREAM_WAIT_S, False, 0]
            return
        if st[1] or t < st[0]:
            return
        st[0] = t + STREAM_WAIT_S
        st[2] += 1
        data = self.encoder.message("REQUEST_DATA_STREAM", now_unix_s=t if self.key is not None else None,
                                    target_system=key[2], target_component=key[3],
                                    req_stream_id=mav.MAV_DATA_STREAM_ALL,
                                    req_message_rate=max(1, int(round(self.stream_rate_hz))), start_stop=1)
        self._record(data, t)
        lk.send(data, to=addr)

    def streams_requested(self) -> dict[tuple[int, int], int]:
        """(sysid, compid) of each autopilot asked for its streams -> requests sent."""
        out: dict[tuple[int, int], int] = {}
        for (_, _, sysid, compid), st in self._autopilots.items():
            if st[2]:
                out[(sysid, compid)] = out.get((sysid, compid), 0) + st[2]
        return out

    def run_for(self, duration_s: float, on_tick: Callable[[float], None] | None = None,
                tick_s: float = 0.25) -> None:
        """Run the loop for ``duration_s`` wall seconds, calling ``on_tick(now)`` every ``tick_s``."""
        end = time.monotonic() + duration_s
        next_tick = 0.0
        while True:
            mono = time.monotonic()
            if mono >= end:
                break
            self.step(min(0.05, end - mono))
            if on_tick is not None and mono >= next_tick:
                next_tick = mono + tick_s
                on_tick(self.clock())

    def close(self) -> None:
        self.linkset.close()
        if self.writer is not None:
            self.writer.close()
