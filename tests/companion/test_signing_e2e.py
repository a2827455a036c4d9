"""Hostile network on loopback with MAVLink 2 signing configured (DESIGN: Signing).

Two sitl vehicles, two companions started with ``--key``. Forged formation commands
(unsigned, or signed with a wrong key), a forged peer state on top of a vehicle and a
replayed genuine command change nothing and are counted; a genuine signed
``fcfca-gcs command swap`` is accepted and flown. Plus the key-file refusals and the
warning without a key (no fleet needed).
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path

import pytest

from harness import COMPANION_NICE, PY, ROOT, Scenario, fixed_wing_spec
from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.codec import Encoder, mav
from fcfca_uav.mavlink.signing import Verdict, Verifier
from fcfca_uav.mavlink.tlog import iter_records
from sitl_harness.fleet import free_udp_port_range

OUTFIELD = ROOT / "scenarios/formations/companion_outfield.toml"
K = 3.0
D_S = 26.0
BIN = Path(PY).parent


def _key_file(path: Path, key: bytes, mode: int = 0o600) -> Path:
    path.write_text(key.hex() + "\n")
    os.chmod(path, mode)
    return path


def _swap_fields(epoch: int, a: int, b: int) -> dict:
    return dict(epoch=epoch, target_n=[0.0] * 8, target_e=[0.0] * 8, command=mav.FCFCA_COMMAND_SWAP, count=0,
                vehicle_ids=[0] * 8, swap_a=a, swap_b=b)


def _send(sc: Scenario, data: bytes, repeats: int = 3) -> None:
    for _ in range(repeats):
        for k in range(sc.n):
            sc.gcs.sock.sendto(data, sc.net_addr(k))
        time.sleep(0.02)


def _rejections(proc) -> dict:
    ev = proc.events("signing_rejected")
    return ev[-1][2] if ev else {"total": 0, "unsigned": 0, "bad_signature": 0, "replayed": 0}


@pytest.mark.e2e
def test_forged_and_replayed_are_dropped_genuine_swap_flown(tmp_path):
    key = os.urandom(32)
    kf = _key_file(tmp_path / "formation.key", key)
    g2 = free_udp_port_range(1)                          # the fcfca-gcs terminal's port
    specs = [fixed_wing_spec("px4", 0.0), fixed_wing_spec("px4", -60.0)]
    sc = Scenario(tmp_path, specs, OUTFIELD.read_text(), speedup=K, companion_nice=COMPANION_NICE)
    try:
        for k in (0, 1):
            sc.start(k, k, "--key", str(kf), "--gcs", f"udp:127.0.0.1:{g2}")
        for k in (0, 1):
            sc.procs[k].wait_line("FCFCA_COMPANION_READY")
            sc.procs[k].wait_line("FCFCA_COMPANION_ENGAGED")
        p0, p1 = sc.procs[0], sc.procs[1]
        sc.sleep_sim(3.0)
        st = [m for _, m in sc.gcs.of("FCFCA_STATUS") if m.vehicle_id == 0]
        assert st and st[-1].flags & mav.FCFCA_FLAG_SIGNED
        rel0 = sc.truth.latest()                       # the simulator's truth (vehicle 0, vehicle 1)
        north0 = rel0[1][0] - rel0[0][0]
        assert north0 == pytest.approx(-60.0, abs=8.0)

        # (a) forged swaps: unsigned, and signed with a wrong key
        _send(sc, sc.enc.message("FCFCA_FORMATION_COMMAND", **_swap_fields(5, 0, 1)))
        wrong = Encoder(255, 190, signing_key=os.urandom(32))
        _send(sc, wrong.message("FCFCA_FORMATION_COMMAND", now_unix_s=time.time(), **_swap_fields(6, 0, 1)))
        # (b) a forged peer state of vehicle 1 placed on top of vehicle 0, unsigned and wrong key
        genuine = [m for _, m in sc.gcs.of("FCFCA_PEER_STATE") if m.vehicle_id in (0, 1)]
        me = [m for m in genuine if m.vehicle_id == 0][-1]
        other = [m for m in genuine if m.vehicle_id == 1][-1]
        forged = dict(time_usec=other.time_usec + 100_000, lat=me.lat, lon=me.lon, alt=me.alt, vn=me.vn, ve=me.ve,
                      vd=me.vd, epoch=other.epoch, vehicle_id=1, phase=other.phase, flags=other.flags)
        fake_peer = Encoder(201, other.get_srcComponent())
        fake_peer_wrong = Encoder(201, other.get_srcComponent(), signing_key=os.urandom(32))
        for i in range(20):
            f = dict(forged, time_usec=forged["time_usec"] + i * 50_000)
            sc.gcs.sock.sendto(fake_peer.message("FCFCA_PEER_STATE", **f), sc.net_addr(0))
            sc.gcs.sock.sendto(fake_peer_wrong.message("FCFCA_PEER_STATE", now_unix_s=time.time(), **f),
                               sc.net_addr(0))
            time.sleep(0.03)
        sc.wait_sim(lambda: _rejections(p0)["unsigned"] >= 23 and _rejections(p0)["bad_signature"] >= 23,
                    5.0 * K, "forgeries counted on companion 0")
        sc.wait_sim(lambda: _rejections(p1)["unsigned"] >= 3 and _rejections(p1)["bad_signature"] >= 3,
                    5.0 * K, "forgeries counted on companion 1")
        sc.sleep_sim(3.0)
        for p in (p0, p1):
            assert not p.events("plan_announced") and not p.events("plan_started"), p.events()
        st = [m for _, m in sc.gcs.of("FCFCA_STATUS") if m.vehicle_id == 0]
        assert st[-1].flags & mav.FCFCA_FLAG_SIGNING_REJECTED and st[-1].epoch == 0
        assert min(m.min_distance_m for m in st[-10:]) > D_S
        rel = sc.truth.latest()
        assert rel[1][0] - rel[0][0] == pytest.approx(north0, abs=8.0)      # slots kept
        assert sc.truth.min_distance()[0] > D_S

        # (d) a genuine signed swap from fcfca-gcs is accepted and flown
        out = subprocess.run([str(BIN / "fcfca-gcs"), "command", "swap", "0", "1", "--key", str(kf),
                              "--link", f"udpin:127.0.0.1:{g2}", "--listen", "1.0", "--timeout", "20", "--json"],
                             capture_output=True, text=True, timeout=40)
        assert out.returncode == 0, (out.stdout, out.stderr)
        res = json.loads(out.stdout)
        assert res["all_accepted"] and res["companions_heard"] == [0, 1]
        assert "UNAUTHENTICATED" not in out.stderr
        # the station, listening to the companions that were attacked, alerts on their flags
        snap = subprocess.run([str(BIN / "fcfca-gcs"), "watch", "--json", "--key", str(kf), "--link",
                               f"udpin:127.0.0.1:{g2}", "--duration", "1.5", "--interval", "0.5"],
                              capture_output=True, text=True, timeout=30)
        last = json.loads(snap.stdout.strip().splitlines()[-1])
        kinds = {(a["kind"], a["subject"]) for a in last["alerts"]}
        assert {("signing_rejected", "companion 0"), ("signing_rejected", "companion 1")} <= kinds, last["alerts"]
        assert all(lk["signing_rejected"] == 0 for lk in last["links"])     # its own link: all signed
        epoch = res["epoch"]
        sc.wait_sim(lambda: [e for e in p0.events("plan_started") if e[2]["epoch"] == epoch], 10.0 * K, "plan started")

        # (c) the genuine command, replayed byte for byte, is rejected as replayed
        cmd_id = codec.message_id("FCFCA_FORMATION_COMMAND")
        check = Verifier(key, require_signed=True)
        pkts = [r.packet for r in iter_records(p0.tlog_path.read_bytes())
                if r.packet[0] == 0xFD and int.from_bytes(r.packet[7:10], "little") == cmd_id
                and r.packet[5] == 255 and check.check(r.packet, r.t_s) is Verdict.OK]
        assert pkts
        before = [_rejections(p)["replayed"] for p in (p0, p1)]
        _send(sc, pkts[0], repeats=2)
        sc.wait_sim(lambda: all(_rejections(p)["replayed"] >= b + 2 for p, b in zip((p0, p1), before)),
                    5.0 * K, "replay counted")

        # flown: vehicle 1 ends up ahead of vehicle 0, no pair below d_s
        def swapped():
            r = sc.truth.latest()
            return r[1][0] - r[0][0] > 0.8 * abs(north0)
        sc.wait_sim(swapped, 25.0 * K, "swap flown")
        dmin, _ = sc.truth.min_distance()
        print(f"\nMEASURED signed swap: min true distance {dmin:.1f} m (d_s {D_S:g} m; telemetry "
              f"{sc.min_distance():.1f} m), fleet at {sc.pace():.2f}x of {K:g}x")
        assert dmin > D_S
        assert [e[2]["epoch"] for e in p0.events("plan_started")] == [epoch]
    finally:
        sc.close()


def _companion(tmp_path, *args, timeout=90):
    cfg = tmp_path / "formation.toml"
    if not cfg.exists():
        cfg.write_text(OUTFIELD.read_text())
    return subprocess.run([PY, "-m", "fcfca_uav.companion.cli", "--id", "0", "--autopilot", "udpout:127.0.0.1:9",
                           "--config", str(cfg), "--network", f"udp:127.0.0.1:{free_udp_port_range(2)}", "--connect-timeout", "0.5", *args],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT)


@pytest.mark.e2e  # starts the companion as a process several times: about 18 s
def test_key_file_refused_and_warning_without_key(tmp_path):
    loose = _key_file(tmp_path / "loose.key", os.urandom(32), 0o644)
    bad = tmp_path / "bad.key"
    bad.write_text("not a key\n")
    os.chmod(bad, 0o600)
    for kf in (loose, bad, tmp_path / "missing.key"):
        out = _companion(tmp_path, "--key", str(kf))
        assert out.returncode == 2 and str(kf) in out.stderr, (kf, out.stderr)
        gcs = subprocess.run([str(BIN / "fcfca-gcs"), "command", "swap", "0", "1", "--key", str(kf),
                              "--link", "udpout:127.0.0.1:9"], capture_output=True, text=True, timeout=90)
        assert gcs.returncode == 2 and str(kf) in gcs.stderr, (kf, gcs.stderr)
    # the config file's key_file, relative to the config file, is refused the same way
    cfg = tmp_path / "keyed.toml"
    cfg.write_text(OUTFIELD.read_text().replace("[network]", '[network]\nkey_file = "loose.key"', 1))
    out = subprocess.run([PY, "-m", "fcfca_uav.companion.cli", "--id", "0", "--autopilot", "udpout:127.0.0.1:9",
                          "--config", str(cfg), "--connect-timeout", "0.5"],
                         capture_output=True, text=True, timeout=90, cwd=ROOT)
    assert out.returncode == 2 and "network.key_file" in out.stderr and str(loose) in out.stderr, out.stderr
    # without a key: the loud warning, on stderr, at start
    out = _companion(tmp_path)
    assert "WARNING: formation network is UNAUTHENTICATED (no --key)" in out.stderr
    gcs = subprocess.run([str(BIN / "fcfca-gcs"), "command", "swap", "0", "1", "--link", "udpout:127.0.0.1:9",
                          "--listen", "0.1", "--timeout", "0.2"], capture_output=True, text=True, timeout=90)
    assert "WARNING: formation network is UNAUTHENTICATED (no --key)" in gcs.stderr
    # a good key: no warning
    good = _key_file(tmp_path / "good.key", os.urandom(32))
    out = _companion(tmp_path, "--key", str(good))
    assert "UNAUTHENTICATED" not in out.stderr and out.returncode == 3, out.stderr
