"""SETUP_SIGNING provisioning of a companion: the acceptance policy, the key file, and
one in-process Companion over real loopback UDP (time passed in) taking, refusing and
rotating keys. The policy itself is documented in fcfca_uav/companion/provisioning.py."""

from __future__ import annotations

import json
import os
import socket
import stat
import time
from dataclasses import replace

import pytest

from fcfca_uav.companion import provisioning as prov
from fcfca_uav.companion.config import load_key, parse_config
from fcfca_uav.companion.daemon import Companion
from fcfca_uav.companion.eventlog import EventLog, read_events
from fcfca_uav.core.guidance import Phase
from fcfca_uav.mavlink.codec import Encoder, Parser, mav
from fcfca_uav.mavlink.signing import Verdict, Verifier, signing_timestamp
from sitl_harness.fleet import free_udp_port_range

from test_component import three_vehicle_config

KEY = bytes(range(1, 33))
KEY2 = bytes(range(50, 82))
KEY3 = bytes(range(150, 182))
ZERO = bytes(32)


def _req(key=KEY, ts=1, target=(0, 191), from_peer=False, signed=False):
    return prov.Request(key, ts, target[0], target[1], from_peer, signed)


def _st(enabled=True, key_file="f.key", current=None, sysid=201, in_manoeuvre=False):
    return prov.State(enabled, key_file, current, sysid, in_manoeuvre)


@pytest.mark.parametrize("req,st,expect", [
    (_req(), _st(), prov.Action.SET),
    (_req(target=(201, 191)), _st(), prov.Action.SET),
    (_req(), _st(enabled=False), prov.Refusal.NOT_ENABLED),
    (_req(), _st(key_file=None), prov.Refusal.NO_KEY_FILE),
    (_req(from_peer=True), _st(), prov.Refusal.FROM_PEER),
    (_req(from_peer=True, signed=True), _st(current=KEY2), prov.Refusal.FROM_PEER),
    (_req(target=(202, 191)), _st(), prov.Refusal.NOT_FOR_US),
    (_req(target=(0, 1)), _st(), prov.Refusal.NOT_FOR_US),
    (_req(), _st(in_manoeuvre=True), prov.Refusal.IN_MANOEUVRE),
    (_req(signed=True), _st(current=KEY2, in_manoeuvre=True), prov.Refusal.IN_MANOEUVRE),
    (_req(), _st(current=KEY2), prov.Refusal.UNSIGNED_ROTATION),
    (_req(signed=True), _st(current=KEY2), prov.Action.ROTATE),
    (_req(signed=True), _st(current=KEY), prov.Refusal.SAME_KEY),
    (_req(key=ZERO, ts=0, signed=True), _st(current=KEY2), prov.Action.DISABLE),
    (_req(key=ZERO, ts=0), _st(current=KEY2), prov.Refusal.UNSIGNED_DISABLE),
    (_req(key=ZERO, ts=0), _st(), prov.Refusal.UNSIGNED_DISABLE),
    (_req(key=ZERO, ts=5, signed=True), _st(current=KEY2), prov.Refusal.NOT_A_KEY),
])
def test_acceptance_policy(req, st, expect):
    d = prov.decide(req, st)
    if isinstance(expect, prov.Action):
        assert d.accepted and d.action is expect and d.refusal is None
    else:
        assert not d.accepted and d.refusal is expect


def test_policy_refuses_a_key_that_is_not_32_bytes():
    with pytest.raises(ValueError, match="32 bytes"):
        prov.decide(_req(key=b"x" * 31), _st())


def test_key_file_written_atomically_with_mode_0600(tmp_path, monkeypatch):
    path = tmp_path / "formation.key"
    old_umask = os.umask(0)
    try:
        prov.write_key_file(path, KEY)
    finally:
        os.umask(old_umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert load_key(path) == KEY
    # a failure before the rename leaves the old key, and no temporary file
    def boom(*_):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(prov.os, "replace", boom)
    with pytest.raises(OSError):
        prov.write_key_file(path, KEY2)
    monkeypatch.undo()
    assert load_key(path) == KEY and sorted(p.name for p in tmp_path.iterdir()) == ["formation.key"]
    prov.write_key_file(path, KEY2)
    assert load_key(path) == KEY2 and sorted(p.name for p in tmp_path.iterdir()) == ["formation.key"]
    prov.remove_key_file(path)
    prov.remove_key_file(path)                     # already gone: not an error
    assert not path.exists()


def test_setup_signing_recognised_in_a_datagram_by_its_header():
    e = Encoder(255, 190, signing_key=KEY2)
    pkt = e.message("SETUP_SIGNING", now_unix_s=time.time(), target_system=0, target_component=191,
                    secret_key=list(KEY), initial_timestamp=1)
    hb = Encoder(255, 190).message("HEARTBEAT", type=6, autopilot=8, base_mode=0, custom_mode=0,
                                   system_status=4, mavlink_version=3)
    assert prov.setup_signing_packets(hb + pkt + pkt) == 2
    assert prov.setup_signing_packets(hb) == 0 and prov.setup_signing_packets(b"\xfd\x01") == 0


class Rig:
    """Companion 1 of the three-vehicle formation in-process; the test is its ground station."""

    def __init__(self, tmp_path, *, accept=True, key=None, key_file="formation.key") -> None:
        base = free_udp_port_range(3)
        self.base = base
        self.cfg = parse_config(three_vehicle_config(base))
        self.ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.ap.bind(("127.0.0.1", 0))
        self.gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs.bind(("127.0.0.1", 0))
        self.gcs.settimeout(0.3)
        self.key_file = str(tmp_path / key_file) if key_file else None
        self.ev_path = tmp_path / "events"
        self.comp = Companion(self.cfg, 1, f"udpout:127.0.0.1:{self.ap.getsockname()[1]}",
                              events=EventLog(open(self.ev_path, "w"), 1), key=key, key_file=self.key_file,
                              accept_provisioning=accept,
                              extra_gcs=(("127.0.0.1", self.gcs.getsockname()[1]),))
        self.addr = ("127.0.0.1", base + 1)
        self.t = self.t0 = time.time()        # formation time of time_scale 1: the signing clock

    def setup_signing(self, key: bytes, *, sign_with: bytes | None = None, ts: int | None = None,
                      sock: socket.socket | None = None, target=(0, 191)) -> None:
        enc = Encoder(255, 190, signing_key=sign_with)
        now = time.time()
        data = enc.message("SETUP_SIGNING", now_unix_s=now if sign_with else None, target_system=target[0],
                           target_component=target[1], secret_key=list(key),
                           initial_timestamp=signing_timestamp(now) if ts is None else ts)
        (sock or self.gcs).sendto(data, self.addr)
        time.sleep(0.05)
        self.t += 0.05
        self.comp._receive(self.t)

    def events(self, name: str) -> list[str]:
        return [json.dumps(d) for _, _, d in read_events(self.ev_path, name)[0]]

    def status_packets(self) -> list[bytes]:
        """Drain the GCS socket, then make the companion send one FCFCA_STATUS."""
        self.gcs.settimeout(0.01)
        try:
            while True:
                self.gcs.recvfrom(65536)
        except (socket.timeout, BlockingIOError):
            pass
        self.gcs.settimeout(0.3)
        self.comp.core._send_status(self.t, False)
        self.comp.flush()
        data, _ = self.gcs.recvfrom(65536)
        return [data]

    def close(self) -> None:
        self.comp.close(self.t)
        self.ap.close()
        self.gcs.close()


def test_unkeyed_companion_provisioned_then_only_a_signed_rotation_is_taken(tmp_path):
    rig = Rig(tmp_path)
    c = rig.comp.core
    try:
        assert c.key is None
        (status,) = rig.status_packets()
        assert not status[2] & 0x01                                  # unsigned before
        rig.setup_signing(KEY)                                        # first key, unsigned: taken
        assert c.key == KEY and load_key(rig.key_file) == KEY
        assert stat.S_IMODE(os.stat(rig.key_file).st_mode) == 0o600
        (ev,) = rig.events("provisioning_accepted")
        assert '"action": "set"' in ev and prov.fingerprint(KEY) in ev and KEY.hex() not in ev
        (status,) = rig.status_packets()
        assert Verifier(KEY, require_signed=True).check(status, time.time()) is Verdict.OK
        m = Parser().feed_datagram(status)[0]
        assert m.flags & mav.FCFCA_FLAG_SIGNED

        rig.setup_signing(KEY2)                                       # unsigned rotation: refused
        rig.setup_signing(KEY2, sign_with=KEY3)                       # wrong key: refused
        assert c.key == KEY and load_key(rig.key_file) == KEY
        assert c.provisioning == {"accepted": 1, "refused": 2} and c.signing_rejected == 2
        refused = rig.events("provisioning_refused")
        assert refused and "failed the signing check (unsigned)" in refused[0]

        rig.setup_signing(KEY2, sign_with=KEY)                        # signed with the current key
        assert c.key == KEY2 and load_key(rig.key_file) == KEY2
        assert c.signing_rejected == 2                                # the count survives the new verifier
        c._rejected_log_t = -1e9
        c._log_rejections(rig.t)
        rig.comp.flush()
        last = rig.events("signing_rejected")[-1]
        assert '"total": 2' in last and '"unsigned": 1' in last and '"bad_signature": 1' in last
        (status,) = rig.status_packets()
        assert Verifier(KEY2, require_signed=True).check(status, time.time()) is Verdict.OK

        c.state = replace(c.state, phase=Phase.TRANSITION)            # mid-transition: refused
        rig.t += 2.0
        rig.setup_signing(KEY3, sign_with=KEY2)
        assert c.key == KEY2 and c.provisioning["refused"] == 3
        assert "mid-transition" in rig.events("provisioning_refused")[-1]
        c.state = replace(c.state, phase=Phase.FORMED)

        rig.setup_signing(ZERO, sign_with=KEY2, ts=0)                 # all-zero, signed: signing off
        assert c.key is None and not os.path.exists(rig.key_file)
        (status,) = rig.status_packets()
        assert not status[2] & 0x01
        assert [e for e in rig.events("provisioning_accepted") if '"action": "disable"' in e]
    finally:
        rig.close()


def test_refused_when_not_enabled_from_a_peer_or_for_another_system(tmp_path):
    rig = Rig(tmp_path, accept=False)
    try:
        rig.setup_signing(KEY)
        assert rig.comp.core.key is None and rig.comp.core.provisioning["refused"] == 1
        assert not os.path.exists(rig.key_file)
        assert "not enabled" in rig.events("provisioning_refused")[0]
    finally:
        rig.close()
    (tmp_path / "b").mkdir()
    rig = Rig(tmp_path / "b")
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", rig.base + 2))                            # vehicle 2's formation port
    try:
        rig.setup_signing(KEY, sock=peer)
        assert rig.comp.core.key is None and "formation peer" in rig.events("provisioning_refused")[0]
        rig.t += 2.0
        rig.setup_signing(KEY, target=(203, 191))                     # for another companion
        assert rig.comp.core.key is None and "another system" in rig.events("provisioning_refused")[-1]
        assert rig.comp.core.provisioning["refused"] == 2 and not os.path.exists(rig.key_file)
    finally:
        peer.close()
        rig.close()


def test_a_flood_of_refused_setup_signing_is_counted_and_logged_once_a_second(tmp_path):
    rig = Rig(tmp_path, accept=False)
    try:
        pkt = Encoder(255, 190).message("SETUP_SIGNING", target_system=0, target_component=191,
                                        secret_key=list(KEY), initial_timestamp=1)
        for _ in range(30):
            rig.gcs.sendto(pkt, rig.addr)
        end = time.monotonic() + 2.0
        while rig.comp.core.provisioning["refused"] < 30 and time.monotonic() < end:
            rig.t += 0.1                    # 0.1 s of formation time per read
            rig.comp._receive(rig.t)
            time.sleep(0.005)
        assert rig.comp.core.provisioning["refused"] == 30 and rig.comp.core.key is None
        span = rig.t - rig.t0
        assert 1 <= len(rig.events("provisioning_refused")) <= 1 + span
    finally:
        rig.close()


def test_a_rejected_setup_signing_sharing_a_datagram_with_a_good_packet(tmp_path):
    """One datagram: a wrong-key SETUP_SIGNING, then a genuine signed HEARTBEAT. The
    first is refused and counted, the second still accepted (the receive loop survives)."""
    rig = Rig(tmp_path, key=KEY)
    try:
        now = time.time()
        bad = Encoder(255, 190, signing_key=KEY3).message(
            "SETUP_SIGNING", now_unix_s=now, target_system=0, target_component=191, secret_key=list(KEY2),
            initial_timestamp=1)
        good = Encoder(255, 190, signing_key=KEY).message(
            "HEARTBEAT", now_unix_s=now, type=mav.MAV_TYPE_GCS, autopilot=mav.MAV_AUTOPILOT_INVALID, base_mode=0,
            custom_mode=0, system_status=mav.MAV_STATE_ACTIVE, mavlink_version=3)
        other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)     # a station not yet known
        other.bind(("127.0.0.1", 0))
        other.sendto(bad + good, rig.addr)
        other.close()
        time.sleep(0.05)
        rig.comp._receive(rig.t)
        assert rig.comp.core.key == KEY and rig.comp.core.signing_rejected == 1
        assert rig.comp.core.provisioning["refused"] == 1
        assert "signing check (bad_signature)" in rig.events("provisioning_refused")[0]
        assert rig.events("gcs_added")                      # the genuine heartbeat was taken
    finally:
        rig.close()


def test_fuzz_hostile_setup_signing_never_changes_the_key(tmp_path):
    """Hypothesis, bounded (60 examples, 1 s deadline each): a keyed companion that accepts
    provisioning is sent SETUP_SIGNING with any key, timestamp and target, unsigned or
    signed with a wrong key, with garbage around it. The key, the key file and the
    formation state never change, and every attempt is counted as refused."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    rig = Rig(tmp_path, key=KEY)
    prov.write_key_file(rig.key_file, KEY)
    file_before = open(rig.key_file).read()
    state_before = rig.comp.core.state
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    sent = [0]

    @settings(max_examples=60, deadline=1000, suppress_health_check=[HealthCheck.too_slow], database=None)
    @given(key=st.binary(min_size=32, max_size=32), ts=st.integers(0, 2 ** 48 - 1),
           target=st.tuples(st.integers(0, 255), st.integers(0, 255)),
           wrong=st.one_of(st.none(), st.binary(min_size=32, max_size=32).filter(lambda k: k != KEY)),
           before=st.binary(max_size=40), after=st.binary(max_size=40))
    def attempt(key, ts, target, wrong, before, after):
        enc = Encoder(255, 190, signing_key=wrong)
        pkt = enc.message("SETUP_SIGNING", now_unix_s=time.time() if wrong else None, target_system=target[0],
                          target_component=target[1], secret_key=list(key), initial_timestamp=ts)
        other.sendto(before.replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00") + pkt
                     + after.replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00"), rig.addr)
        sent[0] += 1
        end = time.monotonic() + 0.5
        while rig.comp.core.provisioning["refused"] < sent[0] and time.monotonic() < end:
            rig.t += 0.01
            rig.comp._receive(rig.t)
        assert rig.comp.core.provisioning["refused"] == sent[0]
        assert rig.comp.core.key == KEY and rig.comp.core.provisioning["accepted"] == 0

    try:
        attempt()
        assert sent[0] == 60
        assert open(rig.key_file).read() == file_before and rig.comp.core.state is state_before
        assert rig.comp.core.signing_rejected == 60
    finally:
        other.close()
        rig.close()
