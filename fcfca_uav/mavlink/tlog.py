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
for the next plausible record instead of stopping.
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


def iter_records(data: bytes) -> Iterator[Record]:
    """Split tlog bytes into records; resynchronises past damaged records.

    A candidate record is accepted when the next record also looks valid, when it
    ends the log, or when its packet passes the CRC check.
    """
    mv = memoryview(data)
    i, n = 0, len(data)
    checker = None
    while i + 8 + 2 <= n:
        length = packet_length(mv, i + 8)
        if length is not None and i + 8 + length <= n:
            nxt = i + 8 + length
            ok = nxt + 8 + 2 > n or packet_length(mv, nxt + 8) is not None
            if not ok:
                checker = checker or Parser()
                ok = bool(checker.feed_datagram(bytes(mv[i + 8:nxt])))
            if ok:
                yield Record(_TS.unpack_from(mv, i)[0], bytes(mv[i + 8:nxt]))
                i = nxt
                continue
        i += 1


def read_messages(data: bytes) -> Iterator[tuple[float, Message]]:
    """Decode every message of a tlog: yields (t_s since the Unix epoch, message).

    Packets that fail to decode (bad CRC, unknown id) are skipped; the parser's
    counters tell how many.
    """
    parser = Parser()
    for rec in iter_records(data):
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
