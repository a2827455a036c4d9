"""Key provisioning of a companion by SETUP_SIGNING (MAVLink common message 256).

A ground station gives a companion the formation's 32-byte signing key over the
network (``fcfca-gcs provision``); the companion stores it in its configured key file
and signs from then on. Letting a packet set the key that decides which packets are
believed is the most dangerous thing the formation network can do, so the policy is
narrow, and every decision is an event in the log (``provisioning_accepted`` /
``provisioning_refused``, with the reason and the sender):

1. **Opt-in.** Nothing is provisioned unless the companion was started with
   ``--accept-provisioning`` (or ``[network] accept_provisioning = true``) *and* has a
   key file path to store the key in (``--key FILE`` / ``[network] key_file``). A
   companion that is not set up for it refuses every SETUP_SIGNING (counted). Why:
   a companion that takes a first key from anyone can be locked away from its own
   ground station by the first host that sends one (ArduPilot issue #10298 is exactly
   that attack on a telemetry radio).
2. **Only from a ground station, only to us.** The sender must not be a formation
   peer's address (peers never provision each other: one compromised companion must
   not re-key the rest), and ``target_system`` must be this companion's sysid or 0
   (broadcast), ``target_component`` 191 (onboard computer) or 0.
3. **Never mid-manoeuvre.** Refused while a plan is pending or the formation is in
   TRANSITION or RESTORATION: changing the key then would split the formation into
   companions that hear each other and companions that do not, exactly while the
   restoration switch and the plan acknowledgements need the network. The PX4 and
   ArduPilot equivalent is their refusal while armed; a companion is "armed" for the
   whole flight, so the narrower guard is the useful one (holding formed slots needs
   no network traffic, so a key change there cannot move a vehicle).
4. **First key** (the companion has none): accepted unsigned — there is nothing to
   check it against; without a key the network is unauthenticated anyway, and the
   companion said so loudly at start. Provision over a trusted link, as PX4 and
   ArduPilot advise for their first key.
5. **Rotation** (the companion has a key): only a SETUP_SIGNING that is itself signed
   with the current key. With a key, the daemon's verifier drops unsigned and
   wrongly signed packets before they are decoded; a dropped SETUP_SIGNING is still
   recognised by its message id and logged as a refused provisioning attempt.
6. **Disable**: an all-zero key with a zero ``initial_timestamp`` removes the key (the
   key file is deleted) — only when signed with the current key (rule 5), as PX4 does.
   An all-zero key with a non-zero timestamp is refused (not a key).

The key file is written atomically with mode 0600: a temporary file in the same
directory (``O_CREAT | O_EXCL``, mode 0600), flushed and fsynced, then ``os.replace``
over the key file and the directory fsynced; a crash leaves either the old file or the
new one, never a half-written key.

This module decides and writes files; it opens no sockets and reads no clock.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

from fcfca_uav.mavlink.codec import message_id, split_packets

SETUP_SIGNING_ID = message_id("SETUP_SIGNING")
COMPID_ONBOARD = 191
ZERO_KEY = bytes(32)


class Action(str, Enum):
    SET = "set"             # first key
    ROTATE = "rotate"       # a new key replacing the current one
    DISABLE = "disable"     # all-zero key: signing off


class Refusal(str, Enum):
    NOT_ENABLED = "provisioning not enabled (--accept-provisioning)"
    NO_KEY_FILE = "no key file configured to store the key in (--key / network.key_file)"
    FROM_PEER = "sent from a formation peer's address; only a ground station provisions"
    NOT_FOR_US = "addressed to another system or component"
    IN_MANOEUVRE = "formation is mid-transition or a plan is pending"
    UNSIGNED_ROTATION = "a key is set: SETUP_SIGNING must be signed with the current key"
    UNSIGNED_DISABLE = "disabling signing needs a SETUP_SIGNING signed with the current key"
    NOT_A_KEY = "all-zero key with a non-zero timestamp"
    SAME_KEY = "the key is already the current key"


@dataclass(frozen=True)
class Request:
    """What arrived, as the policy needs it."""

    key: bytes                  # secret_key, 32 bytes
    initial_timestamp: int
    target_system: int
    target_component: int
    from_peer: bool             # the sender's address is a formation peer's
    signed_with_current: bool   # passed the verifier of the current key


@dataclass(frozen=True)
class State:
    """The companion's side of the decision."""

    enabled: bool               # --accept-provisioning
    key_file: str | None        # where the key is stored
    current_key: bytes | None
    sysid: int
    in_manoeuvre: bool          # TRANSITION / RESTORATION or a plan pending


@dataclass(frozen=True)
class Decision:
    action: Action | None       # None: refused
    refusal: Refusal | None = None

    @property
    def accepted(self) -> bool:
        return self.action is not None


def decide(req: Request, st: State) -> Decision:
    """The acceptance policy of the module docstring, in its order of rules."""
    if len(req.key) != 32:
        raise ValueError(f"SETUP_SIGNING secret_key must be 32 bytes, got {len(req.key)}")
    if not st.enabled:
        return Decision(None, Refusal.NOT_ENABLED)
    if st.key_file is None:
        return Decision(None, Refusal.NO_KEY_FILE)
    if req.from_peer:
        return Decision(None, Refusal.FROM_PEER)
    if req.target_system not in (0, st.sysid) or req.target_component not in (0, COMPID_ONBOARD):
        return Decision(None, Refusal.NOT_FOR_US)
    if st.in_manoeuvre:
        return Decision(None, Refusal.IN_MANOEUVRE)
    zero = req.key == ZERO_KEY
    if zero and req.initial_timestamp != 0:
        return Decision(None, Refusal.NOT_A_KEY)
    if st.current_key is None:
        if zero:
            return Decision(None, Refusal.UNSIGNED_DISABLE)
        return Decision(Action.SET)
    if not req.signed_with_current:
        return Decision(None, Refusal.UNSIGNED_DISABLE if zero else Refusal.UNSIGNED_ROTATION)
    if zero:
        return Decision(Action.DISABLE)
    if req.key == st.current_key:
        return Decision(None, Refusal.SAME_KEY)
    return Decision(Action.ROTATE)


def setup_signing_packets(datagram: bytes) -> int:
    """How many SETUP_SIGNING packets (MAVLink 2, by header message id) a datagram holds;
    used to recognise provisioning attempts the signing check dropped undecoded."""
    packets, _, _ = split_packets(datagram)
    return sum(1 for p in packets if p[0] == 0xFD and len(p) >= 10
               and int.from_bytes(p[7:10], "little") == SETUP_SIGNING_ID)


def write_key_file(path: str | Path, key: bytes) -> None:
    """Store ``key`` as 64 hex digits in ``path``, mode 0600, atomically (temp + rename)."""
    if len(key) != 32:
        raise ValueError(f"signing key must be 32 bytes, got {len(key)}")
    p = Path(path)
    d = p.parent if str(p.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=d)   # O_EXCL, mode 0600
    try:
        os.fchmod(fd, 0o600)
        with os.fdopen(fd, "w", encoding="ascii") as f:
            f.write(key.hex() + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(d)


def remove_key_file(path: str | Path) -> None:
    """Delete the key file (signing disabled); a missing file is not an error."""
    p = Path(path)
    try:
        p.unlink()
    except FileNotFoundError:
        return
    _fsync_dir(p.parent if str(p.parent) else Path("."))


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def fingerprint(key: bytes) -> str:
    """A short public name of a key for logs (first 8 bytes of its SHA-256, hex):
    lets two logs be compared without writing the key itself anywhere."""
    return hashlib.sha256(key).digest()[:8].hex()
