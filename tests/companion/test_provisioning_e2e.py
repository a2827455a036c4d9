"""Provisioning end to end, real processes over UDP on loopback.

Two sitl PX4 fixed-wings and two ``fcfca-companion`` processes started without a key
(``--key FILE`` not yet there, ``--accept-provisioning``). Vehicle 0's autopilot holds a
signing key (provisioned before flight: SETUP_SIGNING is refused while armed) and its
companion has it (``--autopilot-key``), so that link is signed throughout.

1. ``fcfca-gcs provision --key`` gives both companions the formation key; both confirm
   (their FCFCA_STATUS verifies with it) and the key files exist with mode 0600;
2. an unsigned swap is then dropped and counted, a signed ``fcfca-gcs command swap`` is
   accepted and flown, no pair below d_s, every setpoint to vehicle 0 signed;
3. rotating only companion 0's key: the station with the new key shows companion 1's
   link as ``signing_rejected``, and ``provision`` reports who has not taken it.
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import pytest

from harness import COMPANION_NICE, PY, ROOT, Scenario, fixed_wing_spec
from fcfca_uav.mavlink.codec import Encoder, mav
from fcfca_uav.mavlink.signing import signing_timestamp
from sitl_harness.fleet import free_udp_port_range

OUTFIELD = ROOT / "scenarios/formations/companion_outfield.toml"
K = 3.0
D_S = 26.0
BIN = Path(PY).parent


def _key_file(path: Path, key: bytes) -> Path:
    path.write_text(key.hex() + "\n")
    os.chmod(path, 0o600)
    return path


def _gcs(*args, timeout=120):    # a ceiling: a process start takes seconds on a starved machine
    return subprocess.run([str(BIN / "fcfca-gcs"), *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.e2e
def test_provisioned_by_fcfca_gcs_then_unsigned_refused_signed_flown(tmp_path):
    formation_key = os.urandom(32)
    new = _key_file(tmp_path / "gcs_formation.key", formation_key)
    ap_key = os.urandom(32)
    ap_file = _key_file(tmp_path / "ap0.key", ap_key)
    g2 = free_udp_port_range(1)
    specs = [replace(fixed_wing_spec("px4", 0.0), signing_key=ap_key,
                     signing_timestamp=signing_timestamp(time.time())),
             fixed_wing_spec("px4", -60.0)]
    sc = Scenario(tmp_path, specs, OUTFIELD.read_text(), speedup=K, companion_nice=COMPANION_NICE)
    kf = [tmp_path / f"c{k}" / "formation.key" for k in (0, 1)]
    try:
        for k in (0, 1):
            kf[k].parent.mkdir()
            extra = ["--key", str(kf[k]), "--accept-provisioning", "--gcs", f"udp:127.0.0.1:{g2}"]
            if k == 0:
                extra += ["--autopilot-key", str(ap_file)]
            sc.start(k, k, *extra)
        for k in (0, 1):
            sc.procs[k].wait_line("FCFCA_COMPANION_ENGAGED")
        p0, p1 = sc.procs[0], sc.procs[1]
        assert all(not f.exists() for f in kf)
        sc.sleep_sim(2.0)

        # 1. provision both companions
        out = _gcs("provision", "--key", str(new), "--companion", f"127.0.0.1:{sc.net_base}",
                   "--companion", f"127.0.0.1:{sc.net_base + 1}", "--listen", "0.5", "--timeout", "8", "--json")
        assert out.returncode == 0, (out.stdout, out.stderr)
        res = json.loads(out.stdout)
        assert res["action"] == "set" and res["all_confirmed"]
        assert sorted(c["vehicle_id"] for c in res["companions"]) == [0, 1]
        for f in kf:
            assert f.read_text().strip() == formation_key.hex() and stat.S_IMODE(f.stat().st_mode) == 0o600
        for p in (p0, p1):
            (ev,) = [e for e in p.events("provisioning_accepted")]
            assert ev[2]["action"] == "set" and ev[2]["key_file"].endswith("formation.key")

        # 2. an unsigned swap changes nothing and is counted; a signed one is flown
        rel0 = sc.latest_positions()
        north0 = rel0[2][0] - rel0[1][0]
        sc.send_command(7, swap=(0, 1))
        sc.wait_sim(lambda: all(p.events("signing_rejected") and
                                  p.events("signing_rejected")[-1][2]["unsigned"] >= 3 for p in (p0, p1)),
                    15.0, "unsigned swap counted")
        assert not p0.events("command") and not p1.events("command")
        out = _gcs("command", "swap", "0", "1", "--key", str(new), "--link", f"udpin:127.0.0.1:{g2}",
                   "--listen", "1.0", "--timeout", "8", "--json")
        assert out.returncode == 0, (out.stdout, out.stderr)
        epoch = json.loads(out.stdout)["epoch"]
        sc.wait_sim(lambda: all([e for e in p.events("plan_started") if e[2]["epoch"] == epoch] for p in (p0, p1)),
                    30.0, "plan started on both")

        # vehicle 0's autopilot link is signed: a forged unsigned setpoint there is dropped
        ap0 = sc.fleet.vehicle(0)
        before = ap0.stats["rx_signing_unsigned"]
        forged = Encoder(250, 190).message(
            "SET_POSITION_TARGET_LOCAL_NED", time_boot_ms=0, target_system=1, target_component=1,
            coordinate_frame=mav.MAV_FRAME_LOCAL_NED, type_mask=0x0DC7, x=0.0, y=0.0, z=0.0, vx=0.0, vy=30.0,
            vz=0.0, afx=0.0, afy=0.0, afz=0.0, yaw=0.0, yaw_rate=0.0)
        for _ in range(5):
            sc.gcs.sock.sendto(forged, ("127.0.0.1", sc.fleet.endpoint(0, "api").local_port))
        sc.wait_sim(lambda: ap0.stats["rx_signing_unsigned"] >= before + 5, 15.0, "forged setpoint counted")

        def swapped():
            r = sc.latest_positions()
            return r[2][0] - r[1][0] > 0.8 * abs(north0)
        sc.wait_sim(swapped, 90.0, "swap flown")
        assert sc.min_distance() > D_S
        # every packet vehicle 0's autopilot heard from its companion passed the signature check
        assert ap0.stats["setpoints_accepted"] > 100
        assert ap0.stats["rx_signing_bad_signature"] == 0 and ap0.stats["rx_signing_replayed"] == 0
        assert ap0.stats["rx_signing_unsigned"] == before + 5

        # 3. rotate companion 0 only (once formed again: never mid-manoeuvre)
        t_plan = max(e[0] for e in p0.events("plan_started"))
        sc.wait_sim(lambda: all([e for e in p.events("formed") if e[0] > t_plan] for p in (p0, p1)),
                    60.0, "formed after the swap")
        newer = _key_file(tmp_path / "newer.key", os.urandom(32))
        out = _gcs("provision", "--key", str(newer), "--current-key", str(new),
                   "--companion", f"127.0.0.1:{sc.net_base}", "--listen", "0.3", "--timeout", "6", "--json")
        assert out.returncode == 0, (out.stdout, out.stderr)
        assert json.loads(out.stdout)["action"] == "rotate"
        assert kf[0].read_text().strip() == newer.read_text().strip() != kf[1].read_text().strip()
        # the station with the new key: companion 0 believed, companion 1's packets flagged
        snap = _gcs("watch", "--json", "--key", str(newer), "--link", f"udpin:127.0.0.1:{g2}",
                    "--duration", "1.5", "--interval", "0.5", timeout=30)
        last = json.loads(snap.stdout.strip().splitlines()[-1])
        assert ("signing_rejected", f"udpin:127.0.0.1:{g2}") in {(a["kind"], a["subject"]) for a in last["alerts"]}
        assert last["links"][0]["signing_rejected"] > 0
        # provision on the shared link finds the one left behind and rotates it (signed with the old key)
        out = _gcs("provision", "--key", str(newer), "--current-key", str(new),
                   "--link", f"udpin:127.0.0.1:{g2}", "--listen", "0.5", "--timeout", "6", "--json")
        assert out.returncode == 0, (out.stdout, out.stderr)
        by_vid = {c["vehicle_id"]: c for c in json.loads(out.stdout)["companions"]}
        assert by_vid[0]["confirmed"] and by_vid[0]["sent"] == 0          # already had it: not asked
        assert by_vid[1]["confirmed"] and by_vid[1]["sent"] >= 1
        assert p1.events("provisioning_accepted")[-1][2]["action"] == "rotate"
        assert sc.min_distance() > D_S
    finally:
        sc.close()
