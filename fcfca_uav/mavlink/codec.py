"""Thin adapter around pymavlink's generated MAVLink 2 dialect.

This is the one module of the project that imports pymavlink. Everything else
goes through:

* :class:`Parser` -- ``feed(bytes) -> list[Message]`` (stream) and
  ``feed_datagram(bytes)`` (UDP: a datagram never continues into the next),
  counting bad CRCs, garbage bytes and unknown message ids instead of raising;
  it checks every frame's CRC itself, so pymavlink's process-wide ``MAV_IGNORE_CRC``
  environment switch cannot let a corrupted frame through;
* :class:`Encoder` -- one per (sysid, compid) and per link, because the MAVLink
  sequence number belongs to a link; ``encode(msg) -> bytes``;
* :func:`build` -- construct a message object by its MAVLink name;
* :data:`mav` -- the dialect module, used only as a namespace of MAVLink
  constants (``mav.MAV_CMD_NAV_TAKEOFF``, ``mav.MAV_RESULT_ACCEPTED``...).

The dialect is ``fcfca`` (:mod:`fcfca_uav.mavlink.dialect`): ``ardupilotmega``, which
includes ``common``, plus the formation network messages. PX4 speaks common,
and MAVProxy or ArduPilot ground stations send a few ArduPilot-only messages
(e.g. ``REQUEST_DATA_STREAM`` handling differs) that would otherwise be counted
as unknown. mavutil (process globals, dialect chosen through ``os.environ``) is
never used.

No I/O happens here.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

from .dialect import fcfca as _dialect
from .signing import Verdict, Verifier, signing_timestamp

__all__ = [
    "mav",
    "Message",
    "EncodeError",
    "UnknownMessageError",
    "ParserStats",
    "Parser",
    "Encoder",
    "build",
    "message_id",
    "message_class",
    "crc_extra",
    "decode_one",
    "packet_length",
    "split_packets",
]

#: Namespace of MAVLink constants (enums and message ids) of the dialect.
mav = _dialect

#: Base class of decoded / built messages; fields are attributes named as in
#: the MAVLink XML (``msg.lat``), ``msg.get_type()`` gives the name,
#: ``msg.get_srcSystem()`` / ``msg.get_srcComponent()`` the sender.
Message = _dialect.MAVLink_message

_BAD_DATA = _dialect.MAVLink_bad_data
_UNKNOWN = getattr(_dialect, "MAVLink_unknown", None)

# name ("HEARTBEAT") -> message class
_CLASS_BY_NAME: dict[str, type] = {
    cls.msgname: cls for cls in _dialect.mavlink_map.values()  # type: ignore[attr-defined]
}


def packet_length(buf: bytes | memoryview, offset: int = 0) -> int | None:
    """Length of the MAVLink packet starting at ``offset``, or None if no packet starts there."""
    if offset + 2 > len(buf):
        return None
    stx = buf[offset]
    if stx == 0xFE:
        return 6 + buf[offset + 1] + 2
    if stx == 0xFD:
        if offset + 3 > len(buf):
            return None
        signed = buf[offset + 2] & 0x01
        return 10 + buf[offset + 1] + 2 + (13 if signed else 0)
    return None


def split_packets(data: bytes) -> tuple[list[bytes], int, int]:
    """Split one datagram into whole packets by their header lengths.

    Returns (packets, garbage bytes skipped, bytes of a truncated packet at the end).
    """
    out: list[bytes] = []
    i, n, garbage = 0, len(data), 0
    while i < n:
        length = packet_length(data, i)
        if length is None:
            if data[i] in (0xFD, 0xFE):  # a header cut short
                return out, garbage, n - i
            garbage += 1
            i += 1
            continue
        if i + length > n:
            return out, garbage, n - i
        out.append(data[i:i + length])
        i += length
    return out, garbage, 0


class EncodeError(ValueError):
    """A message could not be encoded (a field out of its wire type's range)."""

    def __init__(self, msg_name: str, reason: str) -> None:
        super().__init__(f"cannot encode {msg_name}: {reason}")
        self.msg_name = msg_name
        self.reason = reason


class UnknownMessageError(KeyError):
    """No message of that name in the dialect."""

    def __init__(self, name: str) -> None:
        super().__init__(f"no MAVLink message named {name!r} in the fcfca dialect")
        self.name = name


def message_class(name: str) -> type:
    """The generated class for MAVLink message ``name`` (e.g. ``"HEARTBEAT"``)."""
    try:
        return _CLASS_BY_NAME[name]
    except KeyError:
        raise UnknownMessageError(name) from None


def message_id(name: str) -> int:
    """The numeric id of MAVLink message ``name``."""
    return int(message_class(name).id)


def message_name(msgid: int) -> str | None:
    """The name of the message with numeric id ``msgid``, or None if unknown."""
    cls = _dialect.mavlink_map.get(msgid)
    return None if cls is None else cls.msgname


def crc_extra(name: str) -> int:
    """The CRC_EXTRA seed byte of message ``name`` (computed from its XML definition)."""
    return int(message_class(name).crc_extra)


def build(name: str, **fields: Any) -> Message:
    """Construct message ``name`` from keyword fields (extension fields default to 0)."""
    cls = message_class(name)
    try:
        return cls(**fields)
    except TypeError as exc:
        raise EncodeError(name, str(exc)) from None


@dataclass
class ParserStats:
    """Counters of one parser. Mutable on purpose: it is a tally."""

    bytes_in: int = 0
    packets_ok: int = 0
    bad_crc: int = 0
    unknown_msgid: int = 0
    garbage_bytes: int = 0
    truncated_bytes: int = 0
    other_errors: int = 0
    #: packets dropped by the signing check (see ``Parser.signing.stats`` for why)
    signing_rejected: int = 0

    @property
    def errors(self) -> int:
        return self.bad_crc + self.unknown_msgid + self.other_errors + (
            1 if self.garbage_bytes or self.truncated_bytes else 0
        )


def _crc_ok(m: Message) -> bool:
    """Check a decoded message's checksum ourselves (X.25 over the frame after its
    magic byte, plus the message's CRC_EXTRA), independent of pymavlink's
    ``MAV_IGNORE_CRC`` environment switch."""
    buf = m.get_msgbuf()
    sig_len = _dialect.MAVLINK_SIGNATURE_BLOCK_LEN if (
        buf[0] == _dialect.PROTOCOL_MARKER_V2 and buf[2] & _dialect.MAVLINK_IFLAG_SIGNED) else 0
    body = bytearray(buf[1:len(buf) - 2 - sig_len])
    body.append(m.crc_extra)
    (crc,) = struct.unpack_from("<H", buf, len(buf) - 2 - sig_len)
    return _dialect.x25crc(body).crc == crc


class Parser:
    """MAVLink 1/2 parser that never raises on bad input.

    ``feed`` treats its input as a byte stream (a packet may span calls);
    ``feed_datagram`` treats it as one UDP datagram: bytes left over at its end
    (a truncated packet) are dropped and counted, so they cannot corrupt the
    next datagram.
    """

    def __init__(self, signing: Verifier | None = None) -> None:
        self._mav = _dialect.MAVLink(None)
        self._mav.robust_parsing = True
        self.stats = ParserStats()
        self.last_errors: list[str] = []
        #: when set, every datagram's packets are verified before decoding
        self.signing = signing

    def feed(self, data: bytes) -> list[Message]:
        self.stats.bytes_in += len(data)
        self.last_errors = []
        try:
            parsed = self._mav.parse_buffer(data) or []
        except Exception as exc:  # pymavlink raising despite robust_parsing
            self.stats.other_errors += 1
            self.last_errors.append(f"parser error: {exc}")
            self._reset()
            return []
        out: list[Message] = []
        for m in parsed:
            if isinstance(m, _BAD_DATA):
                reason = str(m.reason)
                if "CRC" in reason:
                    self.stats.bad_crc += 1
                elif "unknown MAVLink message ID" in reason:
                    self.stats.unknown_msgid += 1
                elif reason == "Bad prefix":
                    self.stats.garbage_bytes += len(m.data)
                else:
                    self.stats.other_errors += 1
                self.last_errors.append(reason)
            elif _UNKNOWN is not None and isinstance(m, _UNKNOWN):
                self.stats.unknown_msgid += 1
                self.last_errors.append(f"unknown MAVLink message ID {m.get_msgId()}")
            elif _dialect.MAVLINK_IGNORE_CRC and not _crc_ok(m):
                # pymavlink skips its own CRC check when the process environment
                # has MAV_IGNORE_CRC set (read once, when the dialect is imported);
                # then this parser checks every CRC itself (otherwise pymavlink has
                # checked it), so it never accepts a corrupted frame.
                self.stats.bad_crc += 1
                self.last_errors.append(f"invalid MAVLink CRC in msgID {m.get_msgId()}")
            else:
                self.stats.packets_ok += 1
                out.append(m)
        return out

    def feed_datagram(self, data: bytes, now_unix_s: float | None = None) -> list[Message]:
        """Decode one datagram. With ``signing`` set, ``now_unix_s`` (the receive
        time) is required and packets that fail the signing check are dropped and
        counted before pymavlink sees them."""
        if self.signing is not None:
            if now_unix_s is None:
                raise ValueError("feed_datagram needs now_unix_s when signing is configured")
            packets, garbage, truncated = split_packets(data)
            self.stats.garbage_bytes += garbage
            self.stats.truncated_bytes += truncated
            out: list[Message] = []
            errors: list[str] = []          # the whole datagram's, in order (feed() resets its own)
            for pkt in packets:
                verdict = self.signing.check(pkt, now_unix_s)
                if verdict is not Verdict.OK:
                    self.stats.signing_rejected += 1
                    self.stats.bytes_in += len(pkt)
                    errors.append(f"signing: {verdict.value}")
                    continue
                out.extend(self._feed_whole(pkt))
                errors.extend(self.last_errors)
            self.last_errors = errors
            return out
        return self._feed_whole(data)

    def _feed_whole(self, data: bytes) -> list[Message]:
        out = self.feed(data)
        left = self._mav.buf_len()
        if left:
            self.stats.truncated_bytes += left
            self.last_errors.append(f"{left} trailing bytes of a truncated packet")
            self._reset()
        return out

    def _reset(self) -> None:
        m = self._mav
        m.buf = bytearray()
        m.buf_index = 0
        m.expected_length = _dialect.HEADER_LEN_V1 + 2
        m.have_prefix_error = False


class Encoder:
    """Encodes messages as MAVLink 2 from one (sysid, compid), numbering them."""

    def __init__(self, sysid: int, compid: int, signing_key: bytes | None = None,
                 link_id: int = 0) -> None:
        if not 1 <= sysid <= 255:
            raise ValueError(f"sysid must be in 1..255, got {sysid}")
        if not 0 <= compid <= 255:
            raise ValueError(f"compid must be in 0..255, got {compid}")
        self.sysid = sysid
        self.compid = compid
        self._mav = _dialect.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.packets_out = 0
        self.signed = signing_key is not None
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError(f"signing key must be 32 bytes, got {len(signing_key)}")
            if not 0 <= link_id <= 255:
                raise ValueError(f"link_id must be in 0..255, got {link_id}")
            self._mav.signing.secret_key = bytes(signing_key)
            self._mav.signing.link_id = link_id
            self._mav.signing.sign_outgoing = True

    @property
    def seq(self) -> int:
        return self._mav.seq

    def encode(self, msg: Message, now_unix_s: float | None = None) -> bytes:
        """Encode ``msg``; a signing encoder needs the send time ``now_unix_s``
        (timestamps never go backwards: each packet takes max(clock, last + 1))."""
        if self.signed:
            if now_unix_s is None:
                raise ValueError("a signing Encoder needs now_unix_s")
            sg = self._mav.signing
            sg.timestamp = max(sg.timestamp, signing_timestamp(now_unix_s))
        try:
            buf = msg.pack(self._mav)
        except (struct.error, TypeError, ValueError) as exc:
            raise EncodeError(msg.get_type(), str(exc)) from None
        self._mav.seq = (self._mav.seq + 1) & 0xFF
        self.packets_out += 1
        return bytes(buf)

    def message(self, name: str, now_unix_s: float | None = None, **fields: Any) -> bytes:
        """Build and encode message ``name`` in one go."""
        return self.encode(build(name, **fields), now_unix_s=now_unix_s)


def decode_one(data: bytes) -> Message:
    """Decode exactly one well-formed packet (for tests and tools); raises ValueError."""
    p = Parser()
    msgs = p.feed_datagram(data)
    if len(msgs) != 1 or p.last_errors:
        raise ValueError(f"expected one valid packet, got {len(msgs)} ({p.last_errors})")
    return msgs[0]
