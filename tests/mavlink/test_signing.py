import hashlib
import os
import stat

import pytest
from pymavlink.dialects.v20 import common as pym_common

from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.signing import (SIGNING_EPOCH_UNIX_S, SigningError, Verdict, Verifier,
                                       check_key_file_mode, key_from_file_bytes, sign, signing_timestamp)

KEY = hashlib.sha256(b"formation alpha").digest()
OTHER = hashlib.sha256(b"someone else").digest()
T0 = 1_800_000_000.0


def hb(enc, t, mode=0):
    return enc.message("HEARTBEAT", now_unix_s=t, type=2, autopilot=12, base_mode=0, custom_mode=mode,
                       system_status=4, mavlink_version=3)


def test_timestamp_units_and_epoch_follow_the_spec():
    assert signing_timestamp(SIGNING_EPOCH_UNIX_S) == 0
    assert signing_timestamp(SIGNING_EPOCH_UNIX_S + 1.0) == 100_000      # 10 µs units
    with pytest.raises(SigningError):
        signing_timestamp(SIGNING_EPOCH_UNIX_S - 1.0)


def test_signed_packets_are_accepted_and_pymavlink_agrees_they_are_genuine():
    enc = codec.Encoder(3, 1, signing_key=KEY, link_id=7)
    pkt = hb(enc, T0)
    assert pkt[2] & 1 and len(pkt) == 12 + 9 + 13
    p = codec.Parser(signing=Verifier(KEY))
    assert [m.get_type() for m in p.feed_datagram(pkt, T0)] == ["HEARTBEAT"]
    assert p.signing.stats.ok == 1
    # an independent implementation (pymavlink's own signing) verifies our signature
    mav = pym_common.MAVLink(None)
    mav.signing.secret_key = KEY
    mav.signing.allow_unsigned_callback = lambda *_: False
    assert mav.parse_buffer(pkt)[0].get_type() == "HEARTBEAT"
    assert mav.signing.goodsig_count == 1
    # and our block equals the spec's construction
    ts = int.from_bytes(pkt[-12:-6], "little")
    assert ts == signing_timestamp(T0)
    assert sign(pkt[:-13], KEY, 7, ts) == pkt


def test_unsigned_wrong_key_and_replayed_packets_are_dropped_and_counted():
    v = Verifier(KEY)
    p = codec.Parser(signing=v)
    good = codec.Encoder(3, 1, signing_key=KEY)
    forged = codec.Encoder(3, 1, signing_key=OTHER)
    plain = codec.Encoder(3, 1)
    first = hb(good, T0)
    assert p.feed_datagram(first, T0)
    assert p.feed_datagram(hb(plain, T0), T0) == []
    assert p.feed_datagram(hb(forged, T0 + 1), T0 + 1) == []
    assert p.feed_datagram(first, T0 + 2) == []                # the same packet again
    assert (v.stats.ok, v.stats.unsigned, v.stats.bad_signature, v.stats.replayed) == (1, 1, 1, 1)
    assert p.stats.signing_rejected == 3


def test_a_forged_far_future_packet_does_not_lock_out_the_genuine_stream():
    # pymavlink records a stream's timestamp before comparing the signature: one
    # forged packet with a huge timestamp makes the genuine sender look replayed.
    good = codec.Encoder(3, 1, signing_key=KEY)
    forged = codec.Encoder(3, 1, signing_key=OTHER)
    evil = hb(forged, T0 + 10 * 365 * 86400)                   # ten years ahead
    opening = hb(good, T0)
    genuine = [hb(good, T0 + i) for i in range(1, 3)]
    mav = pym_common.MAVLink(None)
    mav.robust_parsing = True
    mav.signing.secret_key = KEY
    mav.signing.allow_unsigned_callback = lambda *_: False
    mav.parse_buffer(opening)
    mav.parse_buffer(evil)
    native = [m for pkt in genuine for m in (mav.parse_buffer(pkt) or []) if m.get_type() == "HEARTBEAT"]
    assert native == []                                        # the lock-out, in pymavlink
    p = codec.Parser(signing=Verifier(KEY))
    assert p.feed_datagram(opening, T0)
    assert p.feed_datagram(evil, T0) == []
    ours = [m for i, pkt in enumerate(genuine) for m in p.feed_datagram(pkt, T0 + i + 1)]
    assert len(ours) == 2


def test_a_new_stream_more_than_a_minute_old_is_stale():
    v = Verifier(KEY)
    old = hb(codec.Encoder(9, 1, signing_key=KEY), T0 - 120.0)
    assert v.check(old, T0) is Verdict.STALE
    fresh = hb(codec.Encoder(9, 1, signing_key=KEY), T0 - 30.0)
    assert v.check(fresh, T0) is Verdict.OK


def test_unsigned_may_pass_where_signing_is_not_required():
    v = Verifier(KEY, require_signed=False)
    assert v.check(hb(codec.Encoder(1, 1), T0), T0) is Verdict.OK
    assert v.stats.unsigned == 1


def test_key_files_must_be_private_and_well_formed(tmp_path):
    f = tmp_path / "formation.key"
    f.write_text(KEY.hex() + "\n")
    os.chmod(f, 0o644)
    with pytest.raises(SigningError, match="chmod 600"):
        check_key_file_mode(f.stat().st_mode, str(f))
    os.chmod(f, 0o600)
    check_key_file_mode(f.stat().st_mode, str(f))
    assert key_from_file_bytes(f.read_bytes(), str(f)) == KEY
    assert key_from_file_bytes(KEY, "raw") == KEY
    with pytest.raises(SigningError, match="64 hex digits"):
        key_from_file_bytes(b"short", "bad.key")
    assert stat.S_IMODE(f.stat().st_mode) == 0o600


def test_signing_encoder_refuses_to_sign_without_a_time():
    enc = codec.Encoder(1, 1, signing_key=KEY)
    with pytest.raises(ValueError, match="now_unix_s"):
        enc.message("HEARTBEAT", type=2, autopilot=12, base_mode=0, custom_mode=0, system_status=4,
                    mavlink_version=3)


def test_garbage_between_signed_packets_is_skipped_and_counted():
    enc = codec.Encoder(3, 1, signing_key=KEY)
    p = codec.Parser(signing=Verifier(KEY))
    data = b"\x01\x02\x03" + hb(enc, T0) + b"\x00" + hb(enc, T0 + 0.1)
    assert len(p.feed_datagram(data, T0 + 0.1)) == 2
    assert p.stats.garbage_bytes == 4


def test_a_rejected_packet_before_a_good_one_in_one_datagram_keeps_its_error():
    """The decode of a later good packet must not clear the datagram's earlier
    rejection (the ground station reads the last one to name it in its alert)."""
    good = codec.Encoder(3, 1, signing_key=KEY)
    plain = codec.Encoder(3, 1)
    p = codec.Parser(signing=Verifier(KEY))
    msgs = p.feed_datagram(hb(plain, T0) + hb(good, T0), T0)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
    assert p.stats.signing_rejected == 1
    assert p.last_errors == ["signing: unsigned"]

