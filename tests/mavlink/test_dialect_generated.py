"""The committed dialect module is exactly what the pinned generator makes of fcfca.xml,
and the codec's parser rejects corrupted frames whatever pymavlink's environment says."""

from __future__ import annotations

import difflib
import os
import subprocess
import sys
from pathlib import Path

from fcfca_uav.mavlink.dialect import generate

REPO = Path(__file__).resolve().parents[2]


def test_installed_pymavlink_is_the_pinned_generator():
    assert generate.installed_pymavlink_version() == generate.PYMAVLINK_VERSION, (
        str(generate.GeneratorVersionError(generate.installed_pymavlink_version())))


def test_header_names_the_generator_version():
    head = generate.MODULE.read_text()[:600]
    assert f"Generator: pymavlink {generate.PYMAVLINK_VERSION} mavgen" in head


def test_regenerated_dialect_matches_the_committed_module():
    fresh = generate.generate_text()
    committed = generate.MODULE.read_text()
    if fresh != committed:
        diff = "".join(list(difflib.unified_diff(
            committed.splitlines(True), fresh.splitlines(True),
            "committed fcfca.py", "regenerated fcfca.py"))[:60])
        raise AssertionError("fcfca.py differs from what mavgen makes of fcfca.xml; run "
                             "python -m fcfca_uav.mavlink.dialect.generate\n" + diff)


def test_generator_refuses_another_pymavlink(monkeypatch):
    monkeypatch.setattr(generate, "installed_pymavlink_version", lambda: "2.4.1")
    try:
        generate.generate_text()
    except generate.GeneratorVersionError as exc:
        assert "2.4.1" in str(exc) and generate.PYMAVLINK_VERSION in str(exc)
    else:
        raise AssertionError("generated with an unpinned pymavlink")


def test_gitattributes_marks_the_module_generated():
    lines = (REPO / ".gitattributes").read_text().splitlines()
    assert "fcfca_uav/mavlink/dialect/fcfca.py linguist-generated=true" in lines


# The switch is read when the dialect is imported, so the check runs in a fresh
# interpreter with MAV_IGNORE_CRC=1 in its environment.
_CHILD = r"""
from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.codec import mav

good = codec.Encoder(1, 1).message("HEARTBEAT", type=2, autopilot=12, base_mode=0,
                                   custom_mode=0, system_status=4, mavlink_version=3)
bad = bytearray(good)
bad[-1] ^= 0x5A                      # corrupt the checksum
bad = bytes(bad)

raw = mav.MAVLink(None)
raw.robust_parsing = True
raw_out = raw.parse_buffer(bad) or []
print("raw_accepts", sum(1 for m in raw_out if m.get_type() == "HEARTBEAT"))

p = codec.Parser()
print("parser_bad", len(p.feed_datagram(bad)), p.stats.bad_crc, p.stats.packets_ok)
print("parser_good", len(p.feed_datagram(good)), p.stats.bad_crc, p.stats.packets_ok)
"""


def test_mav_ignore_crc_environment_does_not_let_bad_frames_through():
    env = dict(os.environ, MAV_IGNORE_CRC="1")
    out = subprocess.run([sys.executable, "-c", _CHILD], env=env, cwd=REPO,
                         capture_output=True, text=True, check=True).stdout.split("\n")
    # pymavlink's own parser, with the switch set, takes the corrupted frame...
    assert out[0] == "raw_accepts 1"
    # ...our parser counts it as a bad CRC and returns nothing; a good frame still passes.
    assert out[1] == "parser_bad 0 1 0"
    assert out[2] == "parser_good 1 1 1"
