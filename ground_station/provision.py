"""``fcfca-gcs provision``: give companions the formation key by SETUP_SIGNING.

The companion's acceptance policy is in :mod:`fcfca_uav.companion.provisioning`
(opt-in, ground station only, never mid-manoeuvre, a first key unsigned, a rotation
only signed with the current key, an all-zero key disables). This side:

1. listen ``listen_s`` on the links and note every sender that is an onboard
   computer (compid 191: a companion) and its sysid;
2. send SETUP_SIGNING (``target_system`` = the companion's sysid, or 0 for a
   ``--companion`` address not heard yet; ``target_component`` 191, so an autopilot
   that shares the link ignores it) every ``repeat_s`` to each companion not yet
   confirmed, signed with ``current_key`` when given (rotation, disable), unsigned
   otherwise (first key);
3. a companion is **confirmed** when an FCFCA_STATUS from it verifies with the new
   key and carries FCFCA_FLAG_SIGNED (disable: an unsigned one without the flag). That
   checks what matters — the companion signs with the new key — not merely that a
   packet left.

A companion that answers but does not confirm is reported with what its packets
show: still signed with another key (it refused or never got the key: its event log
says which), or unsigned. After a rotation, the companions that did not take the new
key and those that did reject each other's packets (``bad_signature``); each sees the
other as a stale peer — an obstacle that no plan moves — and the ground station,
using the new key, raises ``signing_rejected`` for them. Re-run ``provision`` (signed
with the old key) for those.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

from fcfca_uav.mavlink.codec import Encoder, Parser, mav
from fcfca_uav.mavlink.signing import Verdict, Verifier, signing_timestamp
from fcfca_uav.mavlink.tlog import packet_length

from .links import LinkSet, UdpLink
from .station import GCS_COMPID, GCS_SYSID

__all__ = ["ProvisionResult", "run_provision", "COMPID_ONBOARD"]

COMPID_ONBOARD = 191
ZERO_KEY = bytes(32)


@dataclass
class _Peer:
    link: UdpLink
    addr: tuple[str, int]
    sysid: int = 0                 # 0 until heard
    vehicle_id: int | None = None
    sent: int = 0
    confirmed: bool = False
    verified: int = 0              # packets that passed the new key's check
    rejected: dict[str, int] = field(default_factory=dict)


@dataclass
class ProvisionResult:
    action: str                    # "set" / "rotate" / "disable"
    peers: list[_Peer]

    @property
    def all_confirmed(self) -> bool:
        return bool(self.peers) and all(p.confirmed for p in self.peers)

    def describe(self, p: _Peer) -> str:
        if p.confirmed:
            return "signing disabled" if self.action == "disable" else "provisioned: signs with the new key"
        if not p.sent:
            return "not sent"
        if p.rejected.get("bad_signature"):
            return f"NOT provisioned: still signing with another key ({p.rejected['bad_signature']} packets failed)"
        if p.rejected.get("unsigned"):
            return f"NOT provisioned: still unsigned ({p.rejected['unsigned']} packets)"
        if p.verified or p.rejected:
            return "NOT confirmed"
        return "no answer"

    def as_dict(self) -> dict:
        return {"action": self.action, "all_confirmed": self.all_confirmed,
                "companions": [{"addr": f"{p.addr[0]}:{p.addr[1]}", "link": p.link.name, "sysid": p.sysid,
                                "vehicle_id": p.vehicle_id, "sent": p.sent, "confirmed": p.confirmed,
                                "verified_packets": p.verified, "rejected": dict(p.rejected),
                                "result": self.describe(p)} for p in self.peers]}


def run_provision(links: list[UdpLink], new_key: bytes, *, current_key: bytes | None = None,
                  fixed: list[tuple[UdpLink, tuple[str, int]]] = (), listen_s: float = 1.0,
                  timeout_s: float = 10.0, repeat_s: float = 0.5,
                  wall: Callable[[], float] = time.time) -> ProvisionResult:
    """Provision (or, with an all-zero ``new_key``, disable) every companion on ``links``.

    ``fixed``: (link, address) of companions named on the command line; they are
    expected even if not heard. Companions heard on the links (compid 191) are added.
    The links are closed on return.
    """
    if len(new_key) != 32:
        raise ValueError(f"signing key must be 32 bytes, got {len(new_key)}")
    if current_key is not None and len(current_key) != 32:
        raise ValueError(f"current key must be 32 bytes, got {len(current_key)}")
    disable = new_key == ZERO_KEY
    if disable and current_key is None:
        raise ValueError("disabling signing needs the current key (--current-key)")
    action = "disable" if disable else ("rotate" if current_key is not None else "set")
    # SETUP_SIGNING and our HEARTBEAT (which makes a companion reached by address add us
    # as a ground station) go out as the companion can still verify them: with the
    # current key, unsigned for a first key; only to companions not yet confirmed, so a
    # confirmed one never hears a packet it would have to reject
    sender = Encoder(GCS_SYSID, GCS_COMPID, signing_key=current_key)
    hb_enc = sender
    peers: dict[tuple[str, tuple[str, int]], _Peer] = {}
    for lk, addr in fixed:
        peers[(lk.name, addr)] = _Peer(lk, addr)
    checks: dict[tuple[str, tuple[str, int]], Verifier] = {}
    parser = Parser()
    linkset = LinkSet(links)
    try:
        _loop(linkset, peers, checks, parser, sender, hb_enc, new_key, current_key, disable, listen_s,
              timeout_s, repeat_s, wall)
    finally:
        linkset.close()
    return ProvisionResult(action, sorted(peers.values(), key=lambda p: (p.vehicle_id is None,
                                                                        p.vehicle_id or 0, p.addr)))


def _loop(linkset, peers, checks, parser, sender, hb_enc, new_key, current_key, disable, listen_s, timeout_s,
          repeat_s, wall) -> None:
    t_end_listen = time.monotonic() + listen_s
    t_end = t_end_listen + timeout_s
    next_send = t_end_listen
    next_hb = 0.0
    while time.monotonic() < t_end:
        now_m = time.monotonic()
        if now_m >= next_hb:
            next_hb = now_m + 1.0
            t = wall()
            hb = hb_enc.message("HEARTBEAT", now_unix_s=t if current_key is not None else None,
                                type=mav.MAV_TYPE_GCS, autopilot=mav.MAV_AUTOPILOT_INVALID, base_mode=0,
                                custom_mode=0, system_status=mav.MAV_STATE_ACTIVE, mavlink_version=3)
            for p in peers.values():
                if not p.confirmed:
                    p.link.send(hb, p.addr)
        if now_m >= next_send:
            next_send = now_m + repeat_s
            t = wall()
            for p in peers.values():
                if p.confirmed:
                    continue
                data = sender.message("SETUP_SIGNING", now_unix_s=t if current_key is not None else None,
                                      target_system=p.sysid, target_component=COMPID_ONBOARD,
                                      secret_key=list(new_key),
                                      initial_timestamp=0 if disable else signing_timestamp(t))
                p.link.send(data, p.addr)
                p.sent += 1
        for lk, data, addr in linkset.poll(0.05):
            t = wall()
            key = (lk.name, addr)
            off = 0
            while off < len(data):
                n = packet_length(data, off)
                if n is None or off + n > len(data):
                    break
                pkt = data[off:off + n]
                off += n
                if len(pkt) < 10 or pkt[0] != 0xFD or pkt[6] != COMPID_ONBOARD:
                    continue
                p = peers.get(key)
                if p is None:
                    p = peers[key] = _Peer(lk, addr)
                p.sysid = pkt[5]
                if disable:
                    ok = not pkt[2] & 0x01
                else:
                    v = checks.setdefault(key, Verifier(new_key, require_signed=True))
                    verdict = v.check(pkt, t)
                    ok = verdict is Verdict.OK
                    if not ok:
                        p.rejected[verdict.value] = p.rejected.get(verdict.value, 0) + 1
                if not ok:
                    continue
                p.verified += 1
                for m in parser.feed_datagram(pkt):
                    if m.get_type() != "FCFCA_STATUS":
                        continue
                    p.vehicle_id = int(m.vehicle_id)
                    signed_flag = bool(m.flags & mav.FCFCA_FLAG_SIGNED)
                    if signed_flag != disable:
                        p.confirmed = True
        if now_m >= t_end_listen and peers and all(p.confirmed for p in peers.values()):
            return
