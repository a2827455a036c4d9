"""The fault matrix (docs/faults.md): its parts, then a representative subset flown
full stack.

Parts, fast: the loss/latency relay over real loopback sockets (rate and delay
measured), the strict log readers on damaged logs, sitl's frozen-telemetry fault.

Full stack (e2e): ``quick_matrix()`` -- one companion killed mid-transition, the
ground station killed, 30 % loss + 300 ms latency on the formation network, one
vehicle's telemetry frozen -- one run at a time. Each must give what
``EXPECTED`` (and docs/faults.md) states, with no pair below d_s from ground truth
and nothing lost from any log. ``fcfca scenario faults`` runs the whole matrix.
"""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from fcfca_uav.mavlink.codec import Encoder, Parser
from fcfca_uav.mavlink.tlog import encode_record
from fcfca_uav.companion.eventlog import format_event
from fcfca_lab.scenario import faultmatrix as fm
from sitl_harness import dynamics as dyn
from sitl_harness.autopilot import Autopilot, VehicleSpec


def test_netem_relay_drops_and_delays_as_configured():
    """Two "companions" (plain sockets at the ports the relay expects): 30 % of 2000
    datagrams dropped (seeded), the rest delivered after 300 ms / time scale, from the
    address the receiver expects its peer at; a stranger's datagram is not relayed."""
    scale = 3.0
    relay = fm.NetemRelay(2, loss=0.3, latency_s=0.3, time_scale=scale, seed=4)
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        a.bind(("127.0.0.1", relay.port(0, 0)))
        b.bind(("127.0.0.1", relay.port(1, 1)))
        b.settimeout(1.0)
        sent_at = {}
        for i in range(2000):
            sent_at[i] = time.monotonic()
            a.sendto(i.to_bytes(4, "big"), ("127.0.0.1", relay.port(0, 1)))
            if i % 100 == 0:
                time.sleep(0.002)
        stranger.sendto(b"\xff" * 4, ("127.0.0.1", relay.port(0, 1)))
        got, delays = [], []
        while True:
            try:
                data, addr = b.recvfrom(64)
            except socket.timeout:
                break
            i = int.from_bytes(data, "big")
            got.append(i)
            delays.append(time.monotonic() - sent_at[i])
            assert addr == ("127.0.0.1", relay.port(1, 0))
    finally:
        relay.close()
        for s in (a, b, stranger):
            s.close()
    assert relay.received == 2000 and relay.foreign == 1
    assert relay.dropped + relay.delivered == 2000 and len(got) == relay.delivered
    assert 0.26 < relay.dropped / 2000 < 0.34, relay.dropped
    assert 0xFFFFFFFF not in got
    assert min(delays) >= 0.3 / scale - 0.002
    assert np.median(delays) < 0.3 / scale + 0.05, np.median(delays)


def test_log_readers_find_damage():
    enc = Encoder(1, 1)
    pkts = [enc.message("HEARTBEAT", type=2, autopilot=12, base_mode=0, custom_mode=0, system_status=4,
                        mavlink_version=3) for _ in range(5)]
    good = b"".join(encode_record(1_000_000 + i, p) for i, p in enumerate(pkts))
    got, bad, tail = fm.audit_tlog(good)
    assert (len(got), bad, tail) == (5, 0, 0)
    assert fm.seq_gaps(got, 1) == 0 and fm.seq_gaps(got[:2] + got[4:], 1) == 2
    cut = good[:-3]                                  # a crash in the middle of the last record
    got, bad, tail = fm.audit_tlog(cut)
    assert (len(got), bad) == (4, 0) and tail == len(encode_record(0, pkts[-1])) - 3
    flipped = bytearray(good)
    flipped[8 + 12] ^= 0x40                          # a payload bit of the first record: CRC fails
    got, bad, tail = fm.audit_tlog(bytes(flipped))
    assert (len(got), bad, tail) == (5, 1, 0)
    assert not Parser().feed_datagram(got[0])


def test_event_log_reader_counts_cut_lines(tmp_path):
    p = tmp_path / "v1.events"
    lines = [format_event(1.0, 1, "engage", {"frm": "waiting", "to": "warmup"}),
             format_event(2.0, 1, "formed", {"epoch": 1}), format_event(3.0, 1, "restore", {"epoch": 1, "t_s": 3.0})]
    p.write_text(lines[0] + "\n" + lines[1] + "\n" + lines[2][:-10])     # cut by a crash
    ev, bad = fm.read_events(p)
    assert [e[1] for e in ev] == ["engage", "formed"] and bad == 1
    p.write_text(p.read_text() + "\ngarbage\n")
    assert fm.read_events(p)[1] == 2


def test_frozen_telemetry_repeats_while_the_vehicle_flies():
    from fcfca_uav.mavlink.frames import GeoPoint

    spec = VehicleSpec(profile="ardupilot", limits=dyn.VehicleLimits.multirotor(), home=GeoPoint(30.0, 120.0, 0.0),
                       pos_ned_m=(0.0, 0.0, -50.0), vel_ned_mps=(5.0, 0.0, 0.0), airborne=True,
                       strict=False)   # streaming at boot: the freeze is what is tested, not the request
    ap = Autopilot(spec, 0, np.random.default_rng(1), np.random.default_rng(2))
    parser = Parser()

    def gpi(seconds: float) -> list:
        out = []
        for _ in range(int(seconds / 0.05)):
            ap.step(0.05)
            for d in ap.take_outgoing("api"):
                out += [m for m in parser.feed_datagram(d) if m.get_type() == "GLOBAL_POSITION_INT"]
        return out

    before = gpi(1.0)
    assert len({m.lat for m in before}) > 1                     # moving north, telemetry follows
    ap.freeze_telemetry()
    p0 = np.array(ap.state.pos_ned_m)
    after = gpi(2.0)
    assert len(after) >= 8 and ap.stats["telemetry_frozen"] >= len(after)
    assert len({(m.lat, m.lon, m.time_boot_ms, m.vx) for m in after}) == 1     # repeats the last values
    assert np.linalg.norm(np.array(ap.state.pos_ned_m) - p0) > 1.0   # while the vehicle keeps flying (HOLD brakes)
    gpi(1.0)
    assert ap.stats["telemetry_frozen"] > len(after)


def test_matrix_lists_every_fault_of_the_issue():
    full = fm.full_matrix()
    kinds = [f.kind for f in full]
    assert kinds.count("kill_companion") == 6 and {f.vehicle for f in full if f.kind == "kill_companion"} == set(
        range(1, 7))
    assert {"kill_gcs", "net_loss_latency", "freeze_telemetry", "none", "kill_reform"} <= set(kinds)
    assert {f.vehicle for f in full if f.kind == "kill_reform"} == {2, 3}
    nl = [f for f in full if f.kind == "net_loss_latency"][0]
    assert (nl.loss, nl.latency_s) == (0.3, 0.3)
    assert set(fm.EXPECTED) == set(kinds)                 # the process runs fly every kind
    assert [f.vehicle for f in full if f.kind == "kill_reform_fixed_wing"] == [0]
    inproc = fm.in_process_matrix()
    assert {f.vehicle for f in inproc if f.kind == "kill_reform"} == set(range(1, 7))
    assert [f.vehicle for f in inproc if f.kind == "kill_reform_fixed_wing"] == [0]
    with pytest.raises(ValueError, match="--jobs"):
        fm.run_matrix(fm.quick_matrix(), jobs=3)


def test_cli_refuses_a_bad_speedup():
    import subprocess
    import sys

    for bad in ("0", "-2", "nan", "50"):
        out = subprocess.run([sys.executable, "-m", "fcfca_lab.cli", "scenario", "faults", "--quick", "--speedup", bad],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 2 and "--speedup" in out.stderr, (bad, out.stderr)


def test_cli_refuses_an_unknown_fault_kind(capsys):
    from fcfca_lab.cli import main

    assert main(["scenario", "faults", "--in-process", "--only", "kill_companion,meteor"]) == 2
    err = capsys.readouterr().err
    assert "--only: unknown fault kind meteor" in err and "kill_gcs" in err


def test_the_verdict_is_one_rule_for_process_and_in_process_runs():
    assert fm.outcome_of(True, 1.0, 0.0, 10.0, 0.0) == "no plan"
    assert fm.outcome_of(False, 1.0, 9.9, 10.0, 3.0) == "completed"
    assert fm.outcome_of(False, 1.0, 10.1, 10.0, 0.1) == "held"          # completed, then left the band
    assert fm.outcome_of(False, None, 0.0, 10.0, fm.HOLD_SPEED_MPS - 0.01) == "held"
    assert fm.outcome_of(False, None, 0.0, 10.0, fm.HOLD_SPEED_MPS) == "not settled"


@pytest.mark.e2e
def test_quick_fault_matrix_full_stack(tmp_path):
    results = fm.run_matrix(fm.quick_matrix(), jobs=1, workdir=tmp_path)
    fm.render(results)
    assert [r.fault.kind for r in results] == ["kill_companion", "kill_gcs", "net_loss_latency", "freeze_telemetry"]
    for r in results:
        d = r.as_dict()
        assert r.outcome == fm.EXPECTED[r.fault.kind], d
        assert r.breaches == 0 and r.min_distance_m > r.d_s_m, d
        assert r.logs.lost == 0 and r.logs.records > 10_000, d
    kill, gcs, net, frozen = results
    assert kill.counters["fault_after_command_s"] > fm.FAULT_AFTER_S           # injected mid-transition
    assert kill.counters["setpoints_logged_after_kill"] == 0
    for r in (kill, gcs):                      # each killed process's log runs up to its kill
        assert 0.0 <= r.counters["log_end_before_kill_s"] < 0.5, r.counters
    assert kill.counters["faulted_speed_end_mps"] < fm.HOLD_SPEED_MPS          # its failsafe stopped it
    assert kill.counters["held_by"] == [1, 2, 4, 5, 6]                          # every other companion held
    assert frozen.counters["held_by"] == [1, 2, 4, 5, 6]
    assert gcs.counters["fault_after_command_s"] > fm.FAULT_AFTER_S
    assert 0.25 < net.counters["relay_dropped"] / net.counters["relay_received"] < 0.35
    assert net.counters["relay_foreign"] == 0
    assert net.counters["plan_digests"] == 1 and gcs.counters["plan_digests"] == 1   # one plan everywhere
    assert frozen.counters["telemetry_frozen"] > 100
    assert frozen.counters["own_position_stale_logged"] >= 1
    assert frozen.counters["faulted_speed_end_mps"] < fm.HOLD_SPEED_MPS


@pytest.mark.e2e
def test_companion_killed_the_rest_re_form_without_it_full_stack(tmp_path):
    """Companion 2 (the middle of the front row, swapping with 5) killed mid-transition;
    once the others see it lost, ``fcfca-gcs command reform-without 2``: from ground
    truth the five re-form the configuration without it (their slots, translated clear of
    its disk), nobody -- the stopped v2 included -- comes within d_s, one plan digest."""
    r = fm.run_fault(fm.Fault("kill_reform", 2), speedup=1.0, workdir=tmp_path)   # real time: a busy machine starves 2x
    fm.render([r])
    d = r.as_dict()
    assert r.outcome == "re-formed", d
    assert r.breaches == 0 and r.min_distance_m > r.d_s_m, d
    assert r.logs.lost == 0, d
    c = r.counters
    assert c["fault_after_command_s"] > fm.FAULT_AFTER_S and c["setpoints_logged_after_kill"] == 0
    assert c["lost_logged_by"] == [1, 3, 4, 5, 6]                       # every other companion saw it lost
    assert c["reform"]["status"] in ("transition", "direct") and c["reform"]["radius_m"]["2"] > 0
    assert c["reform_digests"] == 1                                      # one plan everywhere
    assert c["faulted_speed_end_mps"] < fm.HOLD_SPEED_MPS               # its failsafe stopped it
    assert c["min_distance_after_fault_m"] > r.d_s_m
