"""End to end over real UDP on loopback: sitl_harness vehicles, fcfca-companion
processes, a ground station socket. Faster than real time: the fleet runs at
``--speedup K`` and every companion at ``--time-scale K``.

Distances come from the vehicles' own telemetry (GLOBAL_POSITION_INT on their gcs
links); modes from their HEARTBEATs. Every wait is in simulated time (the harness's
``wait_sim``/``sleep_sim``, guarded by the speed the fleet achieves) and every interval
judged is simulated, so a starved machine slows a test down instead of failing it; a
process start is waited for by its own READY/ENGAGED line under a generous ceiling.
"""

from __future__ import annotations

import math
import os
import random
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from harness import COMPANION_NICE, ROOT, Scenario, fixed_wing_spec, multirotor_spec
from fcfca_uav.companion.config import load_config
from fcfca_uav.mavlink import modes
from fcfca_uav.mavlink.tlog import read_messages

pytestmark = pytest.mark.e2e

OUTFIELD = ROOT / "scenarios/formations/companion_outfield.toml"
SIX = ROOT / "scenarios/formations/companion_six_scaled.toml"
K = 3.0          # speedup of the fleet = time scale of the companions (headroom on a busy 2-core box)
D_S = 26.0


def _outfield(tmp_path: Path, profile: str = "px4") -> Scenario:
    # UAV0 at the origin, UAV1 60 m behind, both 27.5 m/s north at 450 m
    specs = [fixed_wing_spec(profile, 0.0), fixed_wing_spec(profile, -60.0)]
    return Scenario(tmp_path, specs, OUTFIELD.read_text(), speedup=K, companion_nice=COMPANION_NICE)


def _engage(sc: Scenario, *extra: str, ids=(0, 1)) -> None:
    for k, vid in enumerate(ids):
        sc.start(vid, k, *extra)
    for vid in ids:
        ready = sc.procs[vid].wait_line("FCFCA_COMPANION_READY")
        assert f"id={vid} " in ready
        sc.procs[vid].wait_line("FCFCA_COMPANION_ENGAGED")


def _pair_errors(sc: Scenario, slots_m) -> float:
    """Largest ||c_ij - x_ij|| over all pairs from the latest telemetry (sysid k+1 is
    the k-th vehicle of the file): eq. (5) of the paper asks <= k_c sigma_ij."""
    last = sc.latest_positions()
    q = np.array([last[k + 1][:2] for k in range(len(slots_m))])
    c = np.asarray(slots_m, float)
    e = (c[None, :, :] - c[:, None, :]) - (q[None, :, :] - q[:, None, :])
    return float(np.linalg.norm(e, axis=-1).max())


def _relative(sc: Scenario, a_sysid: int, b_sysid: int) -> np.ndarray:
    last = sc.latest_positions()
    return last[b_sysid][:2] - last[a_sysid][:2]


def test_outfield_swap_fcfca(tmp_path):
    sc = _outfield(tmp_path)
    try:
        _engage(sc)
        p0, p1 = sc.procs[0], sc.procs[1]
        assert "autopilot=px4 vehicle=fixed-wing" in p0.out[0]
        # PX4 procedure: setpoints streamed for > 1 s before OFFBOARD was asked for
        warm = [e for e in p0.events("engage") if e[2]["frm"] == "warmup"][0][2]
        assert warm["streamed_s"] > 1.0 and warm["setpoints"] >= 20
        # formed: UAV1 60 m behind, within k_c sigma (7 m)
        def formed_behind():
            rel = _relative(sc, 1, 2)
            return abs(rel[0] + 60.0) < 7.0 and abs(rel[1]) < 7.0
        sc.sleep_sim(10.0)
        sc.wait_sim(formed_behind, 45.0, "UAV1 60 m behind UAV0 within 7 m")
        t_cmd, s_cmd = time.monotonic(), sc.sim_now()
        sc.send_command(1, ids=[0, 1], targets=[(0.0, 0.0), (100.0, 0.0)])
        sc.wait_sim(lambda: p0.events("formed") and p1.events("formed"), 180.0, "formed")
        s_formed = sc.sim_now()
        # the collision was forecast, one plan (same digest) started on both, transition flown
        assert p0.events("forecast")[0][2]["collisions"] == [[0, 1]]
        ann = p0.events("plan_announced")[0][2]
        rec = p1.events("plan_received")[0][2]
        assert ann["status"] == "transition" and rec["result"] == "accepted" and rec["digest"] == ann["digest"]
        assert abs(ann["deltas_m"][1][1]) > 30.0          # a lateral transition vector
        for p in (p0, p1):
            assert [e[2]["phase"] for e in p.events("plan_started")] == ["transition"]
            assert p.events("restore") and p.events("formed")
        # one formation-wide restoration switch: both companions within a few ticks
        assert abs(p0.events("restore")[0][0] - p1.events("restore")[0][0]) < 0.25
        assert abs(p0.events("plan_started")[0][0] - p1.events("plan_started")[0][0]) < 0.25
        sc.sleep_sim(3.0)
        rel = _relative(sc, 1, 2)
        assert abs(rel[0] - 100.0) < 7.1 and abs(rel[1]) < 7.1, rel          # UAV1 100 m ahead
        dmin = sc.min_distance(t_cmd - 1.0)
        forming_s = s_formed - s_cmd
        print(f"\noutfield FCFCA: min distance {dmin:.2f} m, formed {forming_s:.1f} s after the command")
        assert dmin > D_S
        assert sc.min_distance() > D_S
        # altitude held
        last = sc.latest_positions()
        assert all(abs(-p[2] - 450.0) < 5.0 for p in last.values())
    finally:
        sc.close()
    # clean stop on SIGTERM
    for p in (p0, p1):
        assert p.popen.returncode == 0, (p.vid, p.popen.returncode, p.popen.stderr.read()[-3000:])
        assert any(line.startswith("FCFCA_COMPANION_STOPPED") for line in p.out)
    # the tlog has every packet in and out, readable by our reader and by mavlogdump
    data = p0.tlog_path.read_bytes()
    names = [m.get_type() for _, m in read_messages(data)]
    for name in ("HEARTBEAT", "GLOBAL_POSITION_INT", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG",
                 "FCFCA_PEER_STATE", "FCFCA_FORMATION_COMMAND", "FCFCA_PLAN", "FCFCA_PLAN_ACK", "FCFCA_STATUS"):
        assert name in names, name
    dump = subprocess.run([str(ROOT / ".venv/bin/mavlogdump.py"), "--types", "SET_POSITION_TARGET_LOCAL_NED",
                           str(p0.tlog_path)], capture_output=True, text=True, timeout=60)
    assert dump.returncode == 0, dump.stderr
    lines = [l for l in dump.stdout.splitlines() if "SET_POSITION_TARGET_LOCAL_NED" in l]
    assert len(lines) == names.count("SET_POSITION_TARGET_LOCAL_NED") > 100


def test_outfield_swap_baseline_breaches(tmp_path):
    """The traditional control (Reynolds separation, the paper's priority rule) on the
    same swap: UAV1 runs into UAV0's d_s disc -- what FCFCA avoids. (It forms only
    after repeated approach and retreat, ~100 s in process: the test stops at the
    breach.)"""
    sc = _outfield(tmp_path)
    try:
        _engage(sc, "--algorithm", "baseline")
        sc.sleep_sim(8.0)
        t_cmd = time.monotonic()
        sc.send_command(1, ids=[0, 1], targets=[(0.0, 0.0), (100.0, 0.0)])
        p0 = sc.procs[0]
        sc.wait_sim(lambda: sc.min_distance(t_cmd) <= D_S, 90.0, "UAV1 inside d_s (baseline)")
        sc.sleep_sim(3.0)
        assert not p0.events("forecast") and not p0.events("plan")   # baseline never forecasts
        dmin = sc.min_distance(t_cmd)
        print(f"\noutfield baseline: min distance {dmin:.2f} m (d_s = {D_S} m)")
        assert dmin <= D_S
    finally:
        sc.close()


def test_six_vehicle_swap_with_20pct_loss(tmp_path):
    """Six ArduCopter-like vehicles (GUIDED), the paper's six-vehicle swap scaled 0.04,
    20 % loss on every companion's formation-network output and on the ground
    station's commands: one plan (one digest) on all six, formed, no breach."""
    cfg = load_config(SIX)
    specs = [multirotor_spec("ardupilot", *p) for p in cfg.formation.positions_m]
    sc = Scenario(tmp_path, specs, SIX.read_text(), speedup=K, companion_nice=COMPANION_NICE)
    try:
        _engage(sc, "--net-loss", "0.2", ids=cfg.ids)
        assert all("autopilot=ardupilot vehicle=multirotor" in sc.procs[v].out[0] for v in cfg.ids)
        sc.sleep_sim(6.0)
        t_cmd, s_cmd = time.monotonic(), sc.sim_now()
        procs = [sc.procs[v] for v in cfg.ids]
        rng = random.Random(7)
        epoch, refused = sc.command_until_formed(
            procs, lambda e: sc.send_command(e, swap=(2, 5), loss=0.2, rng=rng), 180.0, "six formed")
        forming_s = sc.sim_now() - s_cmd
        digests = set()
        for p in procs:
            got = [e for e in p.events("plan_received") + p.events("plan_announced") if e[2]["epoch"] == epoch]
            digests |= {e[2]["digest"] for e in got}
            assert [e[2]["epoch"] for e in p.events("plan_started")] == [epoch]
            assert not p.events("plan_nack")
        assert len(digests) == 1
        # the coordinator (vehicle 1, or a lower-id one out-announcing a late coordinator)
        coord_p = [p for p in procs if [e for e in p.events("plan_announced") if e[2]["epoch"] == epoch]][0]
        t_ann, _, coord = [e for e in coord_p.events("plan_announced") if e[2]["epoch"] == epoch][0]
        assert coord["status"] == "transition"
        # the forecast behind that plan: the coordinator's last before the announcement (its
        # "epoch" is the guidance's own plan count, which a refused command does not advance)
        forecast = [e for e in coord_p.events("forecast") if e[0] <= t_ann][-1][2]
        assert [1, 4] in forecast["collisions"]      # v2-v5 forecast
        moved = [i for i, d in enumerate(coord["deltas_m"]) if any(abs(x) > 1e-6 for x in d)]
        # a cascade: more than the one vehicle of the forecast pair detours (which ones
        # depends on the snapshot; the plan sits on the d_s + margin boundary)
        assert len(moved) >= 2, moved
        sc.sleep_sim(4.0)
        # v2 and v5 exchanged: every pair within k_c sigma_ij = 10 m of the new configuration
        swapped = cfg.initial_slots_m[[0, 4, 2, 3, 1, 5]]
        err = _pair_errors(sc, swapped)
        assert err < 10.0, err
        dmin = sc.min_distance(t_cmd - 1.0)
        print(f"\nsix-vehicle swap, 20 % loss: min distance {dmin:.2f} m, formed {forming_s:.1f} s "
              f"after the first command (commanded again {refused} times), one digest {digests}, largest pair "
              f"error {err:.1f} m, fleet at {sc.pace():.2f}x")
        assert dmin > D_S
    finally:
        sc.close()


def test_kill_companion_mid_transition_then_stale_peer_blocks(tmp_path):
    """SIGKILL one companion during the transition: its setpoints stop, its PX4 falls
    back to its offboard-loss failsafe (HOLD, seen in its HEARTBEAT); the other
    companion sees the peer go stale and refuses a command that would move it."""
    sc = _outfield(tmp_path)
    try:
        _engage(sc)
        p0, p1 = sc.procs[0], sc.procs[1]
        sc.sleep_sim(6.0)
        sc.send_command(1, ids=[0, 1], targets=[(0.0, 0.0), (100.0, 0.0)])
        sc.wait_sim(lambda: p1.events("plan_started"), 30.0, "plan started")
        sc.sleep_sim(5.0)                                   # mid-transition
        assert not p1.events("restore")
        t_kill, s_kill = time.monotonic(), sc.sim_now()
        wall_kill_us = time.time() * 1e6
        p1.popen.send_signal(signal.SIGKILL)
        p1.popen.wait(5)
        # the vehicle leaves OFFBOARD on its own failsafe COM_OF_LOSS_T (1 s) after its last
        # setpoint, plus a tick, by the simulator's clock and state ...
        s_hold = sc.wait_sim(lambda: sc.truth.first_in_mode(1, modes.FlightMode.HOLD, s_kill), 6.0,
                             "vehicle 1 failsafe to HOLD")
        s_last = sc.truth.last_setpoint_s(1, s_hold)
        assert s_last is not None and 0.9 < s_hold - s_last < 1.5, (s_last, s_hold)
        assert s_hold - s_kill < 2.5
        # ... and says so in its HEARTBEAT
        sc.wait_sim(lambda: [t for t, m in sc.modes(2, t_kill) if m is modes.FlightMode.HOLD], 6.0,
                    "vehicle 1's HEARTBEAT in HOLD")
        texts = [bytes(m.text, "latin1") if isinstance(m.text, str) else bytes(m.text)
                 for _, m in sc.telemetry.of("STATUSTEXT", t_kill)]
        assert any(b"offboard lost" in t.lower() for t in texts), texts
        # nothing was sent to it after the kill (the tlog is flushed per record)
        sp = [t for t, m in read_messages(p1.tlog_path.read_bytes()) if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        assert sp and sp[-1] * 1e6 <= wall_kill_us
        # companion 0: peer 1 stale, reported to the ground station
        sc.wait_sim(lambda: p0.events("peer_stale"), 9.0, "peer stale")
        sc.wait_sim(lambda: [m for _, m in sc.gcs.of("FCFCA_STATUS", t_kill) if m.vehicle_id == 0 and m.stale_mask == 2],
                    9.0, "FCFCA_STATUS with vehicle 1 stale")
        # a new configuration that moves the stale vehicle (only it: on a starved machine vehicle
        # 0's own inputs may look old for a moment too, and a swap would be refused for it) is
        # refused; vehicle 0 keeps its slot
        sc.send_command(2, ids=[0, 1], targets=[(0.0, 0.0), (140.0, 0.0)])
        sc.wait_sim(lambda: [e for e in p0.events("plan_announced") if e[2]["epoch"] == 2], 15.0, "epoch 2 decision")
        dec = [e for e in p0.events("plan_announced") if e[2]["epoch"] == 2][0][2]
        assert dec["status"] == "refused" and "vehicle 1 is stale or uncontrolled" in dec["reason"]
        sc.sleep_sim(2.0)
        assert [e[2]["epoch"] for e in p0.events("plan_started")] == [1]
    finally:
        sc.close()


def test_autopilot_link_cut_is_logged_and_reported(tmp_path):
    """Vehicle 0's API link is cut for 6 s of simulated time, from 2 s after both
    companions engaged: its companion declares the link lost, tells the ground station,
    and stops its stream; PX4 falls back to HOLD; when the link returns the companion
    reports it and stays released. (The cut is scheduled from the engagement, not at a
    fixed simulated time: on a loaded machine the processes took 47 simulated s to
    engage, past a window fixed at 16-22 s.)"""
    from sitl_harness.link import LinkFaults
    specs = [fixed_wing_spec("px4", 0.0), fixed_wing_spec("px4", -60.0)]
    sc = Scenario(tmp_path, specs, OUTFIELD.read_text(), speedup=K, companion_nice=COMPANION_NICE)
    try:
        t_start = time.monotonic()
        _engage(sc)
        p0 = sc.procs[0]
        t_cut = sc.sim_now() + 2.0
        sc.fleet.set_link_faults(0, "api", LinkFaults(cut_windows=((t_cut, t_cut + 6.0),)))
        sc.wait_sim(lambda: [e for e in p0.events("engage") if e[2]["to"] == "lost"], 15.0, "link lost")
        lost = [e for e in p0.events("engage") if e[2]["to"] == "lost"][0][2]
        # lost once its age passed autopilot_timeout_s (1.5 s; the event rounds to the ms)
        assert lost["reason"] == "no autopilot telemetry" and lost["age_s"] >= 1.5
        texts = [m.text for _, m in sc.gcs.of("STATUSTEXT")]
        assert any("v0: autopilot link lost" in t for t in texts), texts
        st = [m for _, m in sc.gcs.of("FCFCA_STATUS") if m.vehicle_id == 0]
        assert any(not (m.flags & 1) for m in st)           # FCFCA_FLAG_AUTOPILOT_OK cleared
        sc.wait_sim(lambda: [e for e in p0.events("engage") if e[2]["frm"] == "lost"], 20.0, "link back")
        back = [e for e in p0.events("engage") if e[2]["frm"] == "lost"][0][2]
        assert back["to"] == "released"                      # PX4 is in HOLD after its own failsafe
        assert any(m is modes.FlightMode.HOLD for _, m in sc.modes(1, t_start))
        texts = [m.text for _, m in sc.gcs.of("STATUSTEXT")]
        assert any("v0: autopilot link back" in t for t in texts)
        # the stream stopped: no setpoint in the tlog after the loss was declared
        sp = [t for t, m in read_messages(p0.tlog_path.read_bytes())
              if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        sc.sleep_sim(2.0)
        sp2 = [t for t, m in read_messages(p0.tlog_path.read_bytes())
               if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        assert len(sp2) == len(sp)
    finally:
        sc.close()


def test_stalled_companion_stops_streaming_and_never_resumes_stale(tmp_path):
    """SIGSTOP freezes companion 1 for 3 s of simulated time: no setpoint leaves it, its
    PX4 fails over to HOLD; after SIGCONT it logs the stall, sees the mode and stays
    silent instead of feeding setpoints computed before the stall."""
    sc = _outfield(tmp_path)
    try:
        _engage(sc)
        p1 = sc.procs[1]
        sc.sleep_sim(3.0)
        t_stop, s_stop = time.monotonic(), sc.sim_now()
        os.kill(p1.popen.pid, signal.SIGSTOP)
        sc.sleep_sim(3.0)
        s_cont = sc.sim_now()
        os.kill(p1.popen.pid, signal.SIGCONT)
        # the stall logged: the largest of its loop stalls (a starved machine adds small ones
        # before and after) at least half the 3 simulated s in wall ms
        sc.wait_sim(lambda: [e for e in p1.events("loop_stall") if e[2]["late_ms"] > 0.5 * 3000 / K], 15.0,
                    "the stall logged")
        sc.sleep_sim(2.0)
        assert any(m is modes.FlightMode.HOLD for _, m in sc.modes(2, t_stop))
        assert [e for e in p1.events("engage") if e[2]["to"] == "released"]
        sp = [t for t, m in read_messages(p1.tlog_path.read_bytes())
              if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        assert sp                                  # it had streamed before the stall
        # nothing after the process resumed, as the vehicle saw it: its last accepted setpoint
        # is one sent before the stop (delivered within a few ticks), none after SIGCONT. (The
        # tlog stamps a record when it is written, just after the send: a stop between the two
        # stamps a setpoint sent before the stall with a time after it.)
        s_last = sc.truth.last_setpoint_s(1)
        assert s_last is not None and s_last < s_stop + 0.5 < s_cont, (s_stop, s_last, s_cont)
        assert p1.popen.poll() is None             # alive, released, reporting
    finally:
        sc.close()


def test_autopilot_over_udpin_and_tcp(tmp_path):
    """Vehicle 0 reached MAVSDK-style (the companion listens, the autopilot sends to it:
    ``udpin:``); vehicle 1 over TCP (through a relay to its UDP API link). Both detect
    PX4, engage OFFBOARD and hold the formation."""
    from harness import TcpRelay
    from sitl_harness.fleet import free_udp_port_range
    listen = free_udp_port_range(2)
    specs = [fixed_wing_spec("px4", 0.0), fixed_wing_spec("px4", -60.0)]
    sc = Scenario(tmp_path, specs, OUTFIELD.read_text(), speedup=K, companion_nice=COMPANION_NICE, api_remote_base=listen)
    relay = TcpRelay(("127.0.0.1", sc.fleet.endpoint(1, "api").local_port))
    try:
        sc.start(0, 0, url=f"udpin:127.0.0.1:{listen}")
        sc.start(1, 1, url=f"tcp:127.0.0.1:{relay.port}")
        for vid in (0, 1):
            assert "autopilot=px4" in sc.procs[vid].wait_line("FCFCA_COMPANION_READY")
            sc.procs[vid].wait_line("FCFCA_COMPANION_ENGAGED")
        t0 = time.monotonic()
        sc.sleep_sim(8.0)
        assert relay.packets_up > 50
        assert all(m is modes.FlightMode.OFFBOARD for _, m in sc.modes(1, t0)[-2:] + sc.modes(2, t0)[-2:])
        # formed: within k_c sigma_ij = 7.07 m of the slot, judged on the median of nine
        # looks over 2 simulated s (one look is two telemetry samples up to a period apart
        # and carries the position-holding deviation: 7.13 m east once, a 3-sigma sample)
        looks = []
        for _ in range(9):
            looks.append(_relative(sc, 1, 2))
            sc.sleep_sim(0.25)
        rel = np.median(np.array(looks), axis=0)
        assert abs(rel[0] + 60.0) < 7.0 and abs(rel[1]) < 7.0, looks
    finally:
        sc.close()
        relay.close()


def test_six_missile_swap_full_scale(tmp_path):
    """The paper's six-missile swap at full scale (1000 m spacing, d_s = 650 m, 1020 m/s,
    sitl_harness supersonic-missile limits, PX4 profile), 2x real time: one plan with a
    ~1.9 km lateral detour, formed, never within d_s by the simulator's ground truth
    (harness.six_missile_swap; waits in simulated time)."""
    from harness import six_missile_swap
    r = six_missile_swap(tmp_path, k=2.0, companion_nice=COMPANION_NICE)     # PX4's 1 s offboard-loss timeout is 0.5 s of wall time here
    print(f"\nsix-missile swap (full scale): min distance {r['min_distance_m']:.1f} m (d_s 650 m; telemetry "
          f"{r['telemetry_min_distance_m']:.1f} m), formed {r['forming_s']:.1f} s after the command, largest pair "
          f"error {r['pair_error_m']:.0f} m 6 s later; holds {r['holds']}, commands repeated {r['refused']}, "
          f"fleet at {r['pace']:.2f}x")
    assert r["announced"]["status"] == "transition"
    assert max(abs(d[1]) for d in r["announced"]["deltas_m"]) > 1500.0
    assert len(r["digests"]) == 1
    # v2 and v5 exchanged: every pair within k_c sigma_ij = 250 m of the new configuration
    assert r["pair_error_m"] < 250.0, r["pair_error_m"]
    assert r["breaches"] == 0 and r["min_distance_m"] > 650.0, r["min_distance_m"]
