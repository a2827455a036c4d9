"""Hostile network on loopback with signing configured: a garbage flood and a replayed
old plan (issue 5, "Hostile and broken input").

Two sitl fixed-wings, two companions started with ``--key``. The setpoint stream is
measured as the vehicle receives it, on the vehicle's own (simulated) clock: the
simulator's count of accepted setpoints, read every tick
(:meth:`harness.GroundTruth.setpoint_window`). It used to be timestamped by a relay
thread in the test process; under load that thread shared the interpreter lock with
the simulator's catching-up thread, read a few hundred datagrams a second at most, and
its socket dropped the rest: 3.3 setpoints/s "at the vehicle" while the companion's
tlog showed 60/s sent. The companion's loop reads at most 4 datagrams per link per
turn before a due tick (a flood on its network socket cannot hold the tick back).

A genuine signed swap (epoch 1) is flown and its FCFCA_PLAN captured from companion
0's tlog. Then a separate process floods companion 0's formation-network port -- the
one socket that takes peer states and ground-station commands -- and the port of a
real ``fcfca-gcs watch --key`` the companions report to, from two source ports (one posing as the peer, one as a ground station) with random bytes,
bit-flipped copies of genuine signed frames and unsigned well-formed FCFCA messages
(swap commands, peer states on top of vehicle 0), paced at ``FLOOD_RATE`` packets/s;
in the middle of it the epoch-1 plan is replayed byte for byte to both companions.

Checked: the setpoint rate over the flood window is >= 90 % of nominal (20 per simulated
second) with no gap above 3 periods (or, if the machine stalled both loops, above the
unflooded companion's largest gap x 1.5 + 1 period: vehicle 1 is the control); nothing changes what either vehicle does
(epoch, no plan received or started, the relative position held within 8 m, as in
test_signing_e2e); the rejections are counted per kind in the event log and
FCFCA_FLAG_SIGNING_REJECTED is set; the replayed plan is counted ``replayed`` by the
companion that had received it and changes nothing on either.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest

from harness import COMPANION_NICE, PY, ROOT, START_CEILING_S, Scenario, fixed_wing_spec
from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.codec import Encoder, mav
from fcfca_uav.mavlink.signing import Verdict, Verifier
from fcfca_uav.mavlink.tlog import iter_records
from sitl_harness.fleet import free_udp_port_range

pytestmark = pytest.mark.e2e

OUTFIELD = ROOT / "scenarios/formations/companion_outfield.toml"
K = 3.0
RATE_HZ = 20.0
D_S = 26.0
FLOOD_RATE = 10000         # packets/s asked of the flooder, half to each target (it reports what it reached)
FLOOD_WALL_S = 4.0

FLOODER = r'''
import json, os, random, socket, sys, time
targets = [tuple(t) for t in json.loads(sys.argv[1])]
rate, duration, seed = float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
samples = [bytes.fromhex(h) for h in json.loads(open(sys.argv[5]).read())]
rng = random.Random(seed)
socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
for s in socks:
    s.bind(("127.0.0.1", 0))
kinds = {"random": 0, "bitflip": 0, "unsigned": 0}
signed = [p for p in samples if p[0] == 0xFD and p[2] & 1]
unsigned = [p for p in samples if not (p[0] == 0xFD and p[2] & 1)]
print("FLOODING", flush=True)          # started: the test times the flood from here
t0 = time.monotonic(); sent = 0; errors = 0
while True:
    now = time.monotonic()
    if now - t0 >= duration:
        break
    due = int((now - t0) * rate) - sent
    for _ in range(max(0, min(due, 200))):
        k = sent % 3
        if k == 0:
            pkt = rng.randbytes(rng.randint(1, 280)); kinds["random"] += 1
        elif k == 1:
            b = bytearray(rng.choice(signed)); i = rng.randrange(len(b)); b[i] ^= 1 << rng.randrange(8)
            pkt = bytes(b); kinds["bitflip"] += 1
        else:
            pkt = rng.choice(unsigned); kinds["unsigned"] += 1
        try:
            socks[sent % 2].sendto(pkt, targets[(sent // 2) % len(targets)])
        except OSError:
            errors += 1
        sent += 1
    time.sleep(0.0005)
el = time.monotonic() - t0
print(json.dumps({"sent": sent, "seconds": el, "rate": sent / el, "kinds": kinds, "errors": errors}))
'''


def _rejections(proc) -> dict:
    ev = proc.events("signing_rejected")
    return ev[-1][2] if ev else {"total": 0, "unsigned": 0, "bad_signature": 0, "replayed": 0, "malformed": 0}


class _Lines:
    """A process's stdout lines, read by a thread as they come."""

    def __init__(self, popen: subprocess.Popen) -> None:
        self.popen = popen
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.popen.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_count(self, n: int, what: str, ceiling_s: float = START_CEILING_S) -> None:
        """At least ``n`` lines; the wall ceiling is a safety net against a hung process
        (a start on a starved machine takes what it takes), not a measurement."""
        end = time.monotonic() + ceiling_s
        while len(self.lines) < n:
            assert self.popen.poll() is None or len(self.lines) >= n, \
                f"{what}: exited {self.popen.returncode}: {self.popen.stderr.read()[-2000:]}"
            assert time.monotonic() < end, f"{what}: fewer than {n} lines within {ceiling_s} s"
            time.sleep(0.02)


def _swap(epoch: int, a: int, b: int) -> dict:
    return dict(epoch=epoch, target_n=[0.0] * 8, target_e=[0.0] * 8, command=mav.FCFCA_COMMAND_SWAP, count=0,
                vehicle_ids=[0] * 8, swap_a=a, swap_b=b)


def test_garbage_flood_and_replayed_plan_change_nothing(tmp_path):
    key = os.urandom(32)
    kf = tmp_path / "formation.key"
    kf.write_text(key.hex() + "\n")
    os.chmod(kf, 0o600)
    specs = [fixed_wing_spec("px4", 0.0), fixed_wing_spec("px4", -60.0)]
    sc = Scenario(tmp_path, specs, OUTFIELD.read_text(), speedup=K, companion_nice=COMPANION_NICE)
    g2 = free_udp_port_range(1)                            # a real fcfca-gcs watch --key listens here
    others: list[subprocess.Popen] = []                     # the station and the flooder, always stopped
    try:
        sc.start(0, 0, "--key", str(kf), "--gcs", f"udp:127.0.0.1:{g2}")
        sc.start(1, 1, "--key", str(kf), "--gcs", f"udp:127.0.0.1:{g2}")
        for k in (0, 1):
            sc.procs[k].wait_line("FCFCA_COMPANION_READY")
            sc.procs[k].wait_line("FCFCA_COMPANION_ENGAGED")
        p0, p1 = sc.procs[0], sc.procs[1]
        sc.sleep_sim(3.0)

        # a genuine signed swap (the station's encoder with the key): epoch 1, flown
        station = Encoder(255, 190, signing_key=key)
        data = station.message("FCFCA_FORMATION_COMMAND", now_unix_s=time.time(), **_swap(1, 0, 1))
        for _ in range(3):
            for k in range(2):
                sc.gcs.sock.sendto(data, sc.net_addr(k))
            time.sleep(0.02)
        sc.wait_sim(lambda: p0.events("formed") and p1.events("formed"), 150.0, "epoch 1 formed")
        sc.sleep_sim(3.0)
        plan_id = codec.message_id("FCFCA_PLAN")
        check = Verifier(key, require_signed=True)
        plans = [r.packet for r in iter_records(p0.tlog_path.read_bytes())
                 if r.packet[0] == 0xFD and int.from_bytes(r.packet[7:10], "little") == plan_id
                 and check.check(r.packet, r.t_s) is Verdict.OK]
        assert plans, "no signed FCFCA_PLAN of epoch 1 in companion 0's tlog"
        # flood material: genuine signed frames to flip bits in, unsigned well-formed FCFCA messages
        genuine = [m for _, m in sc.gcs.of("FCFCA_PEER_STATE")]
        me = [m for m in genuine if m.vehicle_id == 0][-1]
        other = [m for m in genuine if m.vehicle_id == 1][-1]
        forger = Encoder(201, other.get_srcComponent())
        unsigned = [forger.message("FCFCA_PEER_STATE", time_usec=other.time_usec + 100_000 * i, lat=me.lat,
                                   lon=me.lon, alt=me.alt, vn=me.vn, ve=me.ve, vd=me.vd, epoch=other.epoch,
                                   vehicle_id=1, phase=other.phase, flags=other.flags) for i in range(1, 50)]
        unsigned += [Encoder(255, 190).message("FCFCA_FORMATION_COMMAND", **_swap(e, 0, 1)) for e in range(2, 50)]
        recent = list(iter_records(p0.tlog_path.read_bytes()))[-400:]
        signed = plans[:5] + [r.packet for r in recent if r.packet[0] == 0xFD and r.packet[2] & 1][:200]
        samples = tmp_path / "samples.json"
        samples.write_text(json.dumps([p.hex() for p in signed + unsigned]))
        script = tmp_path / "flooder.py"
        script.write_text(FLOODER)

        rel0 = sc.latest_positions()
        north0 = rel0[2][0] - rel0[1][0]
        before = {k: _rejections(sc.procs[k]) for k in (0, 1)}
        n_recv0 = len(p0.events("plan_received")) + len(p0.events("plan_started"))
        n_recv1 = len(p1.events("plan_received")) + len(p1.events("plan_started"))
        added_before = len(p0.events("gcs_added"))
        t_base0, s_base0 = time.monotonic(), sc.sim_now()
        sc.sleep_sim(FLOOD_WALL_S * K)
        base_rate, base_gap = sc.truth.setpoint_window(0, s_base0, sc.sim_now())

        # the station runs until stopped (Ctrl-C) after the flood; the flood starts once the
        # station prints its first view, and is timed from the flooder's own start line
        # (each process takes seconds to start on a starved machine)
        watch = subprocess.Popen([str(Path(PY).parent / "fcfca-gcs"), "watch", "--json", "--key", str(kf), "--link",
                                  f"udpin:127.0.0.1:{g2}", "--interval", "0.5"],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=sc.unraised)
        others.append(watch)
        w_lines = _Lines(watch)
        w_lines.wait_count(1, "fcfca-gcs watch")
        targets = [list(sc.net_addr(0)), ["127.0.0.1", g2]]     # the companion's one socket, the station
        fl = subprocess.Popen([PY, str(script), json.dumps(targets), str(FLOOD_RATE), str(FLOOD_WALL_S), "7",
                               str(samples)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              preexec_fn=sc.unraised)             # the attacker keeps the test's own priority
        others.append(fl)
        fl_lines = _Lines(fl)
        fl_lines.wait_count(1, "the flooder")
        t_fl0, s_fl0 = time.monotonic(), sc.sim_now()
        time.sleep(FLOOD_WALL_S / 2)                            # the flooder's own duration is wall time
        for pkt in plans[:3]:                                   # the old plan, replayed mid-flood
            for k in (0, 1):
                sc.gcs.sock.sendto(pkt, sc.net_addr(k))
        fl_lines.wait_count(2, "the flooder's figures")
        t_fl1, s_fl1 = time.monotonic(), sc.sim_now()
        assert fl.wait(START_CEILING_S) == 0, fl.stderr.read()
        flood = json.loads(fl_lines.lines[1])
        edge = 0.2 * K                                          # simulated seconds off each end
        rate, gap = sc.truth.setpoint_window(0, s_fl0 + edge, s_fl1 - edge)
        c_rate, c_gap = sc.truth.setpoint_window(1, s_fl0 + edge, s_fl1 - edge)
        nominal = RATE_HZ
        print(f"\nMEASURED flood: {flood['sent']} packets in {flood['seconds']:.2f} s = {flood['rate']:.0f}/s "
              f"({flood['kinds']}); setpoints at the flooded vehicle {rate:.1f} per simulated s (nominal "
              f"{nominal:g}), largest gap {gap * 1e3:.0f} simulated ms; the other vehicle meanwhile {c_rate:.1f}/s, "
              f"gap {c_gap * 1e3:.0f} ms; before the flood {base_rate:.1f}/s, gap {base_gap * 1e3:.0f} ms; "
              f"fleet at {(s_fl1 - s_fl0) / (t_fl1 - t_fl0):.2f}x real time during the flood")
        assert flood["rate"] > 6000                             # > 3000/s at each of the two targets
        assert rate >= 0.9 * nominal, (rate, nominal)
        # no gap above 3 periods -- unless the machine itself stalled both loops at that
        # time (the unflooded companion is the control: 2 shared cores stall both, not
        # always by the same amount: under a CPU hog 0.5 s against the control's 0.4 s)
        assert gap <= max(3.0, 1.5 * c_gap * nominal + 1.0) / nominal, (gap, c_gap)

        # the rejections were counted (the event log writes at most one line a second)
        sc.sleep_sim(1.5)
        # the station's view after the flood: two more of its (0.5 s) views, then Ctrl-C
        w_lines.wait_count(len(w_lines.lines) + 2, "fcfca-gcs watch after the flood")
        watch.send_signal(signal.SIGINT)
        assert watch.wait(START_CEILING_S) == 0, watch.stderr.read()
        snaps = [json.loads(line) for line in w_lines.lines]
        r0, r1 = _rejections(p0), _rejections(p1)
        got = r0["total"] - before[0]["total"]
        print(f"companion 0 rejected {got} packets: {r0}; companion 1: {r1}")
        assert r0["unsigned"] - before[0]["unsigned"] >= 0.5 * flood["kinds"]["unsigned"] / 2
        assert r0["bad_signature"] - before[0]["bad_signature"] > 0.3 * flood["kinds"]["bitflip"] / 2
        # the replayed plan: companion 1 had received it, so it is counted as replayed there;
        # companion 0 sent it and never received its own stream, so for its verifier it is
        # a new stream within the spec's one-minute window (accepted as a repeat of the plan
        # it holds: re-acknowledged, nothing else). Neither receives or starts a plan again.
        assert r1["replayed"] - before[1]["replayed"] >= 3
        assert len(p0.events("plan_received")) + len(p0.events("plan_started")) == n_recv0
        assert len(p1.events("plan_received")) + len(p1.events("plan_started")) == n_recv1
        assert not [e for p in (p0, p1) for e in p.events("command") if e[2]["epoch"] != 1]
        st = [m for _, m in sc.gcs.of("FCFCA_STATUS", t_fl0) if m.vehicle_id == 0]
        assert st and all(m.epoch == 1 for m in st) and st[-1].flags & mav.FCFCA_FLAG_SIGNING_REJECTED
        # what the vehicles do: the same slots, no pair below d_s
        rel = sc.latest_positions()
        assert rel[2][0] - rel[1][0] == pytest.approx(north0, abs=8.0)
        assert sc.min_distance(t_base0) > D_S
        assert p0.popen.poll() is None and p1.popen.poll() is None
        assert len(p0.events("gcs_added")) == added_before      # no flooding source became a destination
        # the station under the same flood: the rejections counted and alerted, both companions
        # still heard and fresh in its last view (the flood never reached its model)
        last = snaps[-1]
        print(f"station: {last['links'][0]['signing_rejected']} rejected, {last['bad_packets']} bad packets, "
              f"companions {[(c['id'], c['age_s']) for c in last['companions']]}")
        assert last["links"][0]["signing_rejected"] >= 0.5 * flood["kinds"]["unsigned"] / 2
        assert any(a["kind"] == "signing_rejected" for a in last["alerts"]), last["alerts"]
        assert sorted(c["id"] for c in last["companions"]) == [0, 1]
        assert all(not c["stale"] for c in last["companions"]), last["companions"]
    finally:
        for p in others:
            if p.poll() is None:
                p.kill()
                p.wait(10)
        sc.close()
