"""Telemetry logs (tlog): framing, a crash-safe writer and a reader.

A tlog is a stream of records: a big-endian uint64 of microseconds since the Unix
epoch, then one raw MAVLink packet (v1 or v2, as received or sent). MAVProxy,
MAVExplorer and pymavlink's ``mavlogdump.py`` read it.

The framing functions are pure. :class:`TlogWriter` writes to a binary file object
the caller opened (this module opens nothing) and flushes after every record, so a
crash of the process loses nothing already written; ``fsync=True`` also survives a
crash of the machine, at a cost per record.

The reader walks records by the packet lengths in the MAVLink headers, so it needs
no dialect to split them; a record whose header is damaged makes it scan forward
for the next plausible record instead of stopping. Nothing is skipped silently:
:class:`TlogStats` counts the bytes skipped, the damaged places and the records
dropped (see :func:`iter_records` for how they are counted).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from typing import BinaryIO

from .codec import Message, Parser, packet_length

_TS = struct.Struct(">Q")


def encode_record(t_us: int, packet: bytes) -> bytes:
    """One tlog record: timestamp (µs since the Unix epoch) then the packet bytes."""
    if not 0 <= t_us < 2 ** 64:
        raise ValueError(f"tlog timestamp out of range: {t_us}")
    return _TS.pack(int(t_us)) + bytes(packet)


@dataclass(frozen=True)
class Record:
    """One tlog record: ``t_us`` microseconds since the Unix epoch and the raw packet."""

    t_us: int
    packet: bytes

    @property
    def t_s(self) -> float:
        return self.t_us / 1e6


#: A record whose timestamp is this far from the previous record's is damaged, unless
#: the next record agrees with it (a recording appended to the file later).
MAX_JUMP_US = 3600 * 1_000_000


@dataclass
class TlogStats:
    """What :func:`iter_records` accepted and what it skipped (a tally, mutable).

    ``bytes_skipped``: bytes that belong to no accepted record; ``damaged_spans``: the
    places where they are; ``records_dropped``: the records known to be lost there
    (a record start with a plausible timestamp whose packet is cut or damaged, or an
    intact packet whose timestamp is damaged), or, when more, the gap in the MAVLink
    sequence numbers of the one stream (sysid, compid) whose packets come just before
    and just after the damage: that also counts a record whose first bytes are cut
    away. Still a lower bound: the records of other streams lost with them leave no
    trace. Garbage between whole records skips bytes but drops no record.
    """

    records: int = 0
    bytes_skipped: int = 0
    damaged_spans: int = 0
    records_dropped: int = 0

    @property
    def damaged(self) -> bool:
        return bool(self.bytes_skipped or self.records_dropped)

    def as_dict(self) -> dict[str, int]:
        return {"records": self.records, "bytes_skipped": self.bytes_skipped,
                "damaged_spans": self.damaged_spans, "records_dropped": self.records_dropped}


def iter_records(data: bytes, stats: TlogStats | None = None) -> Iterator[Record]:
    """Split tlog bytes into records; resynchronises past damaged records.

    A candidate record (a timestamp, then a MAVLink header whose length fits) is
    accepted when its timestamp is within :data:`MAX_JUMP_US` of the previous record's
    (or the next record agrees with it), and when the next record also looks valid
    (a MAVLink header and a timestamp within :data:`MAX_JUMP_US`), or it ends the log,
    or its packet passes the CRC check. Anything else is skipped byte by byte and
    counted in ``stats``.
    """
    st = stats if stats is not None else TlogStats()
    mv = memoryview(data)
    i, n = 0, len(data)
    checker = None
    prev_t = None
    prev_pkt = None              # offset of the last accepted packet
    span = None                  # start of the bytes being skipped

    def crc_ok(a: int, b: int) -> bool:
        nonlocal checker
        checker = checker or Parser()
        return bool(checker.feed_datagram(bytes(mv[a:b])))

    def agrees(nxt: int, t: int) -> bool:
        return (nxt + 8 + 2 <= n and packet_length(mv, nxt + 8) is not None
                and abs(_TS.unpack_from(mv, nxt)[0] - t) <= MAX_JUMP_US)

    def stream_seq(off: int) -> tuple[tuple[int, int], int] | None:
        if mv[off] == 0xFE and off + 6 <= n:
            return (mv[off + 3], mv[off + 4]), mv[off + 2]
        if mv[off] == 0xFD and off + 7 <= n:
            return (mv[off + 5], mv[off + 6]), mv[off + 4]
        return None

    def close(a: int, b: int, ref_t: int | None) -> None:
        st.bytes_skipped += b - a
        st.damaged_spans += 1
        starts = set()
        for j in range(a, b):
            if j + 8 + 2 <= b and packet_length(mv, j + 8) is not None:
                if ref_t is not None and abs(_TS.unpack_from(mv, j)[0] - ref_t) <= MAX_JUMP_US:
                    starts.add(j)             # a record began here; its packet is damaged
            length = packet_length(mv, j)
            if (length is not None and j + length <= b and (j - 8) not in starts
                    and crc_ok(j, j + length)):
                starts.add(j - 8)             # a whole packet whose timestamp is damaged
        dropped = len(starts)
        if prev_pkt is not None and b + 8 < n:
            before, after = stream_seq(prev_pkt), stream_seq(b + 8)
            if before and after and before[0] == after[0]:
                dropped = max(dropped, (after[1] - before[1] - 1) % 256)
        st.records_dropped += dropped

    while i + 8 + 2 <= n:
        length = packet_length(mv, i + 8)
        if length is not None and i + 8 + length <= n:
            nxt = i + 8 + length
            t = _TS.unpack_from(mv, i)[0]
            nxt_ok = agrees(nxt, t)
            ok = prev_t is None or abs(t - prev_t) <= MAX_JUMP_US or nxt_ok
            if ok:
                ok = nxt_ok or nxt + 8 + 2 > n or crc_ok(i + 8, nxt)
            if ok:
                if span is not None:
                    close(span, i, prev_t if prev_t is not None else t)
                    span = None
                st.records += 1
                yield Record(t, bytes(mv[i + 8:nxt]))
                prev_t = t
                prev_pkt = i + 8
                i = nxt
                continue
        if span is None:
            span = i
        i += 1
    if span is None and i < n:
        span = i
    if span is not None:
        close(span, n, prev_t)


def read_messages(data: bytes, stats: TlogStats | None = None) -> Iterator[tuple[float, Message]]:
    """Decode every message of a tlog: yields (t_s since the Unix epoch, message).

    Packets that fail to decode (bad CRC, unknown id) are skipped; the parser's
    counters tell how many, and ``stats`` what the record reader skipped.
    """
    parser = Parser()
    for rec in iter_records(data, stats):
        for msg in parser.feed_datagram(rec.packet):
            yield rec.t_s, msg


class TlogWriter:
    """Appends records to an open binary file, flushing each one.

    ``clock_us`` supplies timestamps when :meth:`write` is called without one
    (the daemon passes its wall clock; tests pass a fake).
    """

    def __init__(self, fileobj: BinaryIO, *, fsync: bool = False, clock_us=None) -> None:
        self._f = fileobj
        self._fsync = fsync
        self._clock_us = clock_us
        self.records = 0

    def write(self, packet: bytes, t_us: int | None = None) -> None:
        if t_us is None:
            if self._clock_us is None:
                raise ValueError("TlogWriter.write needs t_us when no clock_us was given")
            t_us = int(self._clock_us())
        self._f.write(encode_record(t_us, packet))
        self._f.flush()
        if self._fsync:
            os.fsync(self._f.fileno())
        self.records += 1

    def close(self) -> None:
        self._f.flush()
        self._f.close()
