"""The full stack's load figures (fcfca_lab/scenario/fullstack_load.py) on logs whose
contents are known: a companion's tlog of packets in and out and its event log."""

from __future__ import annotations

import subprocess
import sys

import pytest

from fcfca_uav.companion.eventlog import EventLog
from fcfca_uav.mavlink.codec import Encoder
from fcfca_uav.mavlink.tlog import TlogWriter
from fcfca_lab.scenario.fullstack_load import LoadMonitor, LoadReport, companion_traffic, loop_figures

T0_US = 1_800_000_000_000_000


def _logs(tmp_path, gap_s: float):
    """Companion 3 (sysid 3, compid 191) over 10 wall seconds: a setpoint and a peer state
    every 0.1 s out, its autopilot's position and two peers' states in, and one silence
    of ``gap_s`` at 5 s; its event log with two stalls and a hold for lateness."""
    me, ap = Encoder(3, 191), Encoder(3, 1)
    peers = [Encoder(1, 191), Encoder(2, 191)]
    tl = tmp_path / "v3.tlog"
    with open(tl, "wb") as f:
        w = TlogWriter(f)
        t = 0.0
        while t < 10.0:
            us = T0_US + int(t * 1e6)
            w.write(me.message("SET_POSITION_TARGET_LOCAL_NED", time_boot_ms=0, target_system=3, target_component=1,
                               coordinate_frame=1, type_mask=0, x=0, y=0, z=0, vx=0, vy=0, vz=0, afx=0, afy=0,
                               afz=0, yaw=0, yaw_rate=0), us)
            w.write(me.message("FCFCA_PEER_STATE", time_usec=0, lat=0, lon=0, alt=0, vn=0, ve=0, vd=0, epoch=0,
                               vehicle_id=3, phase=0, flags=0), us)
            w.write(ap.message("GLOBAL_POSITION_INT", time_boot_ms=0, lat=0, lon=0, alt=0, relative_alt=0, vx=0,
                               vy=0, vz=0, hdg=0), us)
            for k, p in enumerate(peers):
                w.write(p.message("FCFCA_PEER_STATE", time_usec=0, lat=0, lon=0, alt=0, vn=0, ve=0, vd=0, epoch=0,
                                  vehicle_id=k + 1, phase=0, flags=0), us)
            t += gap_s if abs(t - 5.0) < 1e-6 else 0.1
            t = round(t, 6)
    ev = tmp_path / "v3.events"
    with open(ev, "w") as f:
        log = EventLog(f, 3)
        log.write(1.0, "loop_stall", late_ms=250.0)
        log.write(2.0, "loop_stall", late_ms=1200.0)
        log.write(2.0, "hold", reason="late 0.3 s > 0.25 s")
        log.write(3.0, "hold", reason="peer 1 stale")
        log.write(9.0, "stopped", loop_latency={"n": 10, "p99_ms": 42.0})
    return tl, ev


def test_packets_in_and_out_per_wall_second_by_type(tmp_path):
    tl, _ = _logs(tmp_path, 0.1)
    tr = companion_traffic(tl, 3, 3)
    assert tr.wall_s == pytest.approx(9.9, abs=0.01)
    per = 100 / tr.wall_s                      # 100 records of each a companion sent or got
    assert tr.tx == pytest.approx({"SET_POSITION_TARGET_LOCAL_NED": per, "FCFCA_PEER_STATE": per})
    assert tr.rx == pytest.approx({"FCFCA_PEER_STATE": 2 * per, "GLOBAL_POSITION_INT": per})
    assert tr.rx_per_s == pytest.approx(3 * per) and tr.tx_per_s == pytest.approx(2 * per)


@pytest.mark.parametrize("gap_s", [0.1, 1.5])
def test_stalls_late_holds_and_the_longest_silence_in_formation_seconds(tmp_path, gap_s):
    tl, ev = _logs(tmp_path, gap_s)
    lf = loop_figures(ev, tl, 3, 3, time_scale=0.5)
    assert lf.stalls == 2 and lf.worst_stall_s == pytest.approx(1.2) and lf.late_holds == 1
    assert lf.latency_p99_ms == 42.0
    assert lf.silence_s == pytest.approx(0.5 * gap_s, abs=1e-6)
    rep = LoadReport(0.5, [], [companion_traffic(tl, 3, 3)], [lf], 1.0, 2.0)
    assert "3 " in rep.table() and f"{lf.silence_s:.2f}" in rep.table()


def test_the_monitor_reads_a_busy_process_and_an_idle_one():
    busy = subprocess.Popen([sys.executable, "-c", "import time\nt=time.time()\nwhile time.time()-t<3: pass"])
    idle = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(3)"])
    mon = LoadMonitor(interval_s=0.2, peak_window_s=0.4)
    try:
        mon.start()
        mon.add_process("busy", busy.pid)
        mon.add_process("idle", idle.pid)
        busy.wait(30)
        mon.stop()
    finally:
        busy.kill()
        idle.kill()
        busy.wait(5)
        idle.wait(5)
    fig = {c.name: c for c in mon.figures()}
    assert fig["busy"].cpu_s > 10 * fig["idle"].cpu_s
    assert fig["busy"].peak_pct >= fig["busy"].mean_pct > fig["idle"].mean_pct
    assert mon.loadavg_start is not None and mon.loadavg_end is not None
    with pytest.raises(ValueError, match="interval_s"):
        LoadMonitor(interval_s=1.0, peak_window_s=0.5)
