"""MAVLink 2 signing as the profile's autopilot does it (docs/signing.md): a key from
SETUP_SIGNING or from ``VehicleSpec.signing_key``; then every link signs its output and
drops unsigned (except the profile's allowlist), wrongly signed, replayed and stale
packets, counted per reason."""

from __future__ import annotations

from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.codec import mav
from fcfca_uav.mavlink.signing import SIGNING_EPOCH_UNIX_S, Verdict, Verifier
from sitl_harness.base import AutopilotBase, _Link, log



class SigningMixin(AutopilotBase):
    """One key and one replay state for all links, as both autopilots keep them."""

    @property
    def signing_active(self) -> bool:
        """A signing key is set: output signed, input checked."""
        return self._sign_key is not None

    def _verify_datagram(self, lk: _Link, data: bytes) -> list[tuple[codec.Message, bool]]:
        """Split a datagram, check every packet's signature before decoding it.

        Accepted: signed with the key (new timestamp per stream), or unsigned when the
        profile lets it through (allowlisted message; ArduPilot's first link). The rest
        is counted as ``rx_signing_<reason>`` and never decoded."""
        packets, garbage, truncated = codec.split_packets(data)
        lk.parser.stats.garbage_bytes += garbage
        lk.parser.stats.truncated_bytes += truncated
        out: list[tuple[codec.Message, bool]] = []
        first_link = next(iter(self._links)) == lk.name
        for pkt in packets:
            verdict = self._verifier.check(pkt, self._sign_unix_s())
            signed = verdict is Verdict.OK
            if signed:
                self._sign_ts = max(self._sign_ts, int.from_bytes(pkt[-12:-6], "little"))
            elif verdict is Verdict.UNSIGNED and (
                    (first_link and self.profile.signing_first_link_unsigned)
                    or self._header_name(pkt) in self.profile.signing_unsigned_allowlist):
                self.stats["rx_signing_unsigned_accepted"] += 1
            else:
                self.stats[f"rx_signing_{verdict.value}"] += 1
                self._reject("rx_signing_rejected", f"{self._header_name(pkt) or '?'} on link {lk.name}: "
                                                    f"{verdict.value}")
                continue
            out.extend((m, signed) for m in lk.parser.feed_datagram(pkt))
        return out

    @staticmethod
    def _header_name(pkt: bytes) -> str | None:
        if pkt[0] == 0xFD and len(pkt) >= 10:
            return codec.message_name(int.from_bytes(pkt[7:10], "little"))
        if pkt[0] == 0xFE and len(pkt) >= 6:
            return codec.message_name(pkt[5])
        return None

    def _sign_unix_s(self) -> float:
        """The signing clock as a Unix time. The simulator has no wall clock (time is
        passed in as simulated seconds, which run faster than real time at a speedup),
        so the timestamp is kept as the MAVLink C library keeps it without GPS time:
        it starts at the stored / provisioned timestamp, rises to every accepted
        packet's timestamp, and each signed packet sent takes the next 10 us."""
        return SIGNING_EPOCH_UNIX_S + self._sign_ts / 100_000

    def _set_signing(self, key: bytes | None, timestamp: int) -> None:
        """Set (or, with None, remove) the key on every link, as both autopilots do."""
        self._sign_key = key
        self._sign_ts = timestamp
        self._verifier = Verifier(key, require_signed=True) if key is not None else None
        for i, lk in enumerate(self._links.values()):
            lk.encoder = codec.Encoder(self.sysid, self.compid, signing_key=key, link_id=i)

    def _encode(self, lk: _Link, msg: codec.Message) -> bytes:
        if self._sign_key is None:
            return lk.encoder.encode(msg)
        return lk.encoder.encode(msg, now_unix_s=self._sign_unix_s())

    def _on_setup_signing(self, msg: codec.Message, link: str) -> None:
        """SETUP_SIGNING as PX4 and ArduPilot take it (docs/signing.md): addressed to us
        or broadcast; refused while armed; with a key set only a signed one reaches this
        point (or an unsigned one on ArduPilot's first link); all-zero key and timestamp
        removes the key. The key is kept for the vehicle's life (no storage here)."""
        if not self._for_us(msg, "SETUP_SIGNING"):
            return
        if self.armed:
            self.stats["signing_setup_refused"] += 1
            self._statustext(mav.MAV_SEVERITY_WARNING, self.profile.signing_armed_text)
            return
        key = bytes(msg.secret_key)
        ts = int(msg.initial_timestamp)
        if len(key) != 32 or not 0 <= ts < 2 ** 48:
            self.stats["signing_setup_refused"] += 1
            self._reject("rx_rejected", f"SETUP_SIGNING with a {len(key)}-byte key / timestamp {ts}")
            return
        if key == bytes(32) and ts == 0:
            self._set_signing(None, 0)
            self.stats["signing_setup_disabled"] += 1
            log.warning("vehicle %d: signing key cleared via SETUP_SIGNING on link %s", self.sysid, link)
            return
        self._set_signing(key, ts)
        self.stats["signing_setup_accepted"] += 1
        log.warning("vehicle %d: signing key set via SETUP_SIGNING on link %s (%s)", self.sysid, link,
                    "signed" if self._rx_signed else "unsigned")
