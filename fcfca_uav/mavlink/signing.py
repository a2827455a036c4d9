"""MAVLink 2 message signing: keys, timestamps, and a verifier with replay protection.

Pure: the caller reads key files and passes the time in.

* Key: 32 bytes, one per formation. A key file holds 64 hex digits (whitespace
  ignored) or the 32 raw bytes, and must not be readable by group or others
  (mode 0600 or stricter); :func:`key_from_file_bytes` and :func:`check_key_file_mode`
  refuse anything else with a message naming the file.
* Timestamp: 48 bits, units of 10 µs since 2015-01-01 00:00:00 UTC
  (:func:`signing_timestamp`).
* Signature: the first 6 bytes of SHA-256(key ‖ packet up to and including the
  timestamp) (the MAVLink 2 spec).

:class:`Verifier` checks the signature *before* it touches the replay state.
pymavlink's own ``check_signature`` records a stream's timestamp before comparing
the signature, so one forged packet with a far-future timestamp would make every
later genuine packet of that stream look replayed; that is why verification is
done here and pymavlink only decodes packets that passed.
"""

from __future__ import annotations

import hashlib
import os
import stat
from dataclasses import dataclass, field
from enum import Enum

#: 2015-01-01T00:00:00Z as a Unix time.
SIGNING_EPOCH_UNIX_S = 1420070400
#: A new stream is accepted when at most this far behind our clock (spec: 1 minute).
NEW_STREAM_WINDOW = 60 * 100_000
SIGNATURE_LEN = 13
_FLAG_SIGNED = 0x01


class SigningError(ValueError):
    """A key or key file that cannot be used; the message names it."""


def signing_timestamp(unix_s: float) -> int:
    """MAVLink signing timestamp (10 µs units since 2015-01-01) of a Unix time."""
    ts = int((unix_s - SIGNING_EPOCH_UNIX_S) * 100_000)
    if not 0 <= ts < 2 ** 48:
        raise SigningError(f"time {unix_s} is outside the signing timestamp range")
    return ts


def check_key_file_mode(st_mode: int, name: str) -> None:
    """Refuse a key file that group or others may read or write."""
    if st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise SigningError(f"{name}: key file mode {stat.S_IMODE(st_mode):04o} lets others read it; "
                           f"chmod 600 {name}")


def key_from_file_bytes(data: bytes, name: str) -> bytes:
    """The 32-byte key in a key file's contents (64 hex digits, or 32 raw bytes)."""
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return bytes(data)
    raise SigningError(f"{name}: a signing key file holds 64 hex digits or 32 raw bytes")


def read_key_file(path) -> bytes:
    """The 32-byte key in the key file ``path``; :class:`SigningError` naming the file
    when it cannot be read, group/other may read or write it, or it is malformed."""
    try:
        with open(path, "rb") as f:
            check_key_file_mode(os.fstat(f.fileno()).st_mode, str(path))
            return key_from_file_bytes(f.read(), str(path))
    except OSError as exc:
        raise SigningError(f"cannot read key file {path}: {exc.strerror or exc}") from None


def sign(packet_without_signature: bytes, key: bytes, link_id: int, timestamp: int) -> bytes:
    """Append the 13-byte signature block to a MAVLink 2 packet whose signed flag is set."""
    block = bytes([link_id & 0xFF]) + timestamp.to_bytes(6, "little")
    digest = hashlib.sha256(key + packet_without_signature + block).digest()[:6]
    return packet_without_signature + block + digest


class Verdict(str, Enum):
    OK = "ok"
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"
    REPLAYED = "replayed"
    STALE = "stale"
    MALFORMED = "malformed"


@dataclass
class SigningStats:
    """Counters of one verifier (a tally: mutable on purpose)."""

    ok: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0
    stale: int = 0
    malformed: int = 0

    @property
    def rejected(self) -> int:
        return self.unsigned + self.bad_signature + self.replayed + self.stale + self.malformed


@dataclass
class Verifier:
    """Checks MAVLink 2 signatures and rejects replays per stream (link id, sysid, compid).

    ``require_signed``: unsigned packets (MAVLink 1, or 2 without the flag) are
    rejected. Without it they pass (counted as ``unsigned``), for links the
    autopilot does not sign.
    """

    key: bytes
    require_signed: bool = True
    stats: SigningStats = field(default_factory=SigningStats)
    _streams: dict[tuple[int, int, int], int] = field(default_factory=dict)
    _local_ts: int = 0

    def __post_init__(self) -> None:
        if len(self.key) != 32:
            raise SigningError(f"signing key must be 32 bytes, got {len(self.key)}")

    def check(self, packet: bytes, now_unix_s: float) -> Verdict:
        """Verdict on one whole packet (v1 or v2) received at ``now_unix_s``."""
        self._local_ts = max(self._local_ts, signing_timestamp(now_unix_s))
        if len(packet) < 3 or packet[0] not in (0xFD, 0xFE):
            return self._count(Verdict.MALFORMED)
        if packet[0] == 0xFE or not packet[2] & _FLAG_SIGNED:
            return self._count(Verdict.UNSIGNED) if self.require_signed else self._pass_unsigned()
        if len(packet) < 10 + 2 + SIGNATURE_LEN:
            return self._count(Verdict.MALFORMED)
        expected = hashlib.sha256(self.key + packet[:-6]).digest()[:6]
        if expected != packet[-6:]:
            return self._count(Verdict.BAD_SIGNATURE)
        link_id = packet[-13]
        ts = int.from_bytes(packet[-12:-6], "little")
        sysid, compid = packet[5], packet[6]
        stream = (link_id, sysid, compid)
        last = self._streams.get(stream)
        if last is not None and ts <= last:
            return self._count(Verdict.REPLAYED)
        if last is None and ts + NEW_STREAM_WINDOW < self._local_ts:
            return self._count(Verdict.STALE)
        self._streams[stream] = ts
        self._local_ts = max(self._local_ts, ts)
        return self._count(Verdict.OK)

    def _pass_unsigned(self) -> Verdict:
        self.stats.unsigned += 1
        return Verdict.OK

    def _count(self, v: Verdict) -> Verdict:
        setattr(self.stats, v.value, getattr(self.stats, v.value) + 1)
        return v
