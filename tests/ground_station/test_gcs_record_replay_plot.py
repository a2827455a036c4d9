"""Record a real (loopback UDP) flight of sitl vehicles, replay it, plot it, re-run the forecast."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pymap3d
import pytest

from fcfca_uav.mavlink.tlog import iter_records, read_messages
from ground_station.logs import load_log
from ground_station.model import FleetModel, ModelConfig
from ground_station.params import StationParams
from ground_station.plots import FIGURES, write_figures
from ground_station.replay import forecast_rerun, stream

from gcs_helpers import copters, free_port, goto, run_until, station

pytestmark = pytest.mark.e2e
ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """Two GUIDED copters; vehicle 2 (60 m south) is sent straight through vehicle 1 to
    100 m north of it, setpoints at 5 Hz as the shared logs' script did. Recorded."""
    out = tmp_path_factory.mktemp("rec") / "swap.tlog"
    g = free_port()
    fleet = copters([(0.0, 0.0), (-60.0, 0.0)], gcs_port=g)
    f = open(out, "ab")
    st = station(g, record=f)
    st.model.trace = []
    try:
        fleet.start_background(4.0)
        run_until(st, lambda s: len(s.pairs) == 1, 5.0, "both vehicles")
        t_cmd = None
        end = time.monotonic() + 6.5
        next_sp = 0.0
        while time.monotonic() < end:
            if time.monotonic() >= next_sp:
                next_sp = time.monotonic() + 0.05  # 5 Hz of simulated time at x4
                goto(st, 1, 0.0, 0.0)
                if t_cmd is None and time.monotonic() > end - 5.5:
                    t_cmd = st.clock()
                if t_cmd is not None:
                    goto(st, 2, 100.0, 0.0)
                else:
                    goto(st, 2, -60.0, 0.0)
            st.step(0.02)
        live_final = st.model.snapshot(st.clock())
        records = st.writer.records
    finally:
        st.close()
        fleet.close()
    return {"path": out, "trace": st.model.trace, "final": live_final, "records": records, "t_cmd": t_cmd}


def test_the_recording_is_a_complete_standard_tlog(flight):
    data = flight["path"].read_bytes()
    recs = list(iter_records(data))
    assert len(recs) == flight["records"]
    assert sum(8 + len(r.packet) for r in recs) == len(data)  # nothing between or after records
    ts = [r.t_us for r in recs]
    assert ts == sorted(ts)
    log = load_log(data)
    assert log.parser_stats["packets_ok"] == len(recs)
    assert log.parser_stats["bad_crc"] == log.parser_stats["truncated_bytes"] == 0
    # pymavlink's own reader sees the same positions
    ours = sum(1 for _, m in read_messages(data) if m.get_type() == "GLOBAL_POSITION_INT")
    dump = subprocess.run([str(BIN / "mavlogdump.py"), "--types", "GLOBAL_POSITION_INT", str(flight["path"])],
                          capture_output=True, text=True, timeout=60, env=dict(os.environ, MAVLINK20="1"))
    assert dump.returncode == 0, dump.stderr
    assert sum(1 for line in dump.stdout.splitlines() if "GLOBAL_POSITION_INT" in line) == ours > 50


def test_replayed_states_equal_the_recorded_ones(flight):
    data = flight["path"].read_bytes()
    model = FleetModel(ModelConfig())
    model.trace = []
    stream(data, model, speed=0.0)
    assert len(model.trace) == len(flight["trace"]) > 50
    assert model.trace == flight["trace"]
    snap = model.snapshot(flight["final"].t_s)
    drop = {"heartbeat_age_s", "sources", "stale", "packet_loss"}
    for live, rep in zip(flight["final"].vehicles, snap.vehicles):
        assert {k: v for k, v in live.items() if k not in drop} == {k: v for k, v in rep.items() if k not in drop}
    assert [p.as_dict() for p in snap.pairs] == [p.as_dict() for p in flight["final"].pairs]


def test_replay_is_paced_by_speed(flight):
    data = flight["path"].read_bytes()
    recs = list(iter_records(data))
    span = recs[-1].t_s - recs[0].t_s
    model = FleetModel()
    ticks = []
    t0 = time.monotonic()
    stream(data, model, speed=4.0, on_tick=ticks.append, tick_s=0.5)
    wall = time.monotonic() - t0
    assert span / 4.0 * 0.95 <= wall <= span / 4.0 + 1.5
    assert ticks[-1] == recs[-1].t_s and len(ticks) >= int(span / 0.5)


def _independent_min_distance(data: bytes):
    """Latest fix of each vehicle, distance at every fix: straight from pymap3d."""
    last, best = {}, (math.inf, None)
    for t, m in read_messages(data):
        if m.get_type() != "GLOBAL_POSITION_INT" or m.get_srcComponent() != 1:
            continue
        last[m.get_srcSystem()] = (m.lat / 1e7, m.lon / 1e7, m.alt / 1e3)
        if len(last) == 2:
            (la1, lo1, a1), (la2, lo2, a2) = last[1], last[2]
            n, e, _ = pymap3d.geodetic2ned(la2, lo2, a2, la1, lo1, a1)
            d = math.hypot(n, e)
            if d < best[0]:
                best = (d, t)
    return best


def test_figures_are_written_and_their_data_is_the_log(flight, tmp_path):
    data = flight["path"].read_bytes()
    log = load_log(data)
    params = StationParams()
    fig = write_figures(log, params, tmp_path / "fig")
    for name in FIGURES:
        png = (tmp_path / "fig" / name).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert (tmp_path / "fig" / "figures.json").is_file()
    # distance (Figs. 8(a), 12(c)): the curve's minimum is the log's minimum, at the same time
    curve = fig["distance"]["pairs"][(1, 2)]
    d_ind, t_ind = _independent_min_distance(data)
    assert float(np.min(curve["distance_m"])) == pytest.approx(d_ind, abs=1e-6)
    assert float(curve["t_rel_s"][np.argmin(curve["distance_m"])]) + log.t0_s == pytest.approx(t_ind, abs=1e-6)
    assert d_ind < 26.0  # straight through: a breach of d_s
    assert fig["distance"]["d_s_m"] == 26.0
    assert fig["summary"]["distance"]["1-2"]["min_m"] == pytest.approx(d_ind, abs=1e-3)
    # configuration error (Fig. 8(b)): 160 m at the command, formed (≤ k_c σ = 7.07 m) at the end
    err = fig["config_error"]["pairs"][(1, 2)]
    assert err["formed_radius_m"] == pytest.approx(math.sqrt(50.0))
    t_change = fig["config_error"]["changes_rel_s"][-1]
    assert t_change + log.t0_s == pytest.approx(flight["t_cmd"], abs=0.05)
    k = int(np.searchsorted(err["t_rel_s"], t_change))
    assert err["error_m"][k] == pytest.approx(160.0, abs=0.5)
    assert err["error_m"][-1] < err["formed_radius_m"]
    # speed (Fig. 7): the logged ground speed of vehicle 2, within the sitl copter's 15 m/s limit
    so = fig["speed_overload"][2]
    vx = np.array([m.vx for _, m in read_messages(data) if m.get_type() == "GLOBAL_POSITION_INT"
                   and m.get_srcSystem() == 2]) / 100.0
    assert float(np.max(so["speed_mps"])) == pytest.approx(float(np.max(np.abs(vx))), abs=0.05)
    assert 9.0 < float(np.max(so["speed_mps"])) <= 15.0 + 0.01
    # a straight flight north: no lateral overload to speak of
    assert float(np.nanmax(np.abs(so["lateral_overload_g"]))) < 0.05
    # paths: the configurations drawn are the commanded slots
    slots = fig["paths"]["slots"]
    assert np.allclose(slots[-1]["targets_m"][2], (100.0, 0.0), atol=0.05)
    assert np.allclose(slots[-1]["targets_m"][1], (0.0, 0.0), atol=0.05)


def test_forecast_rerun_on_the_recording_flags_the_collision_that_happened(flight):
    log = load_log(flight["path"].read_bytes())
    runs = forecast_rerun(log, StationParams())
    last = runs[-1]
    assert last["targets_m"]["2"] == pytest.approx([100.0, 0.0], abs=0.05)
    assert last["forecast_collisions"] == ["1-2"]
    assert last["observed_breaches"] == ["1-2"] and last["forecast_matches_flight"]
    assert last["plan_status"] == "ok"
    dc = last["transition_m"]["2"]
    assert dc[0] == 0.0 and abs(dc[1]) > 26.0  # lateral detour, wider than d_s


def test_a_killed_recorder_leaves_a_whole_log_and_a_restart_appends(tmp_path):
    g = free_port()
    fleet = copters([(0.0, 0.0), (0.0, 40.0)], gcs_port=g)
    out = tmp_path / "crash.tlog"
    cmd = [str(BIN / "fcfca-gcs"), "record", str(out), "--link", f"udpin:127.0.0.1:{g}"]
    try:
        fleet.start_background(2.0)
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and (not out.exists() or out.stat().st_size < 20_000):
            time.sleep(0.1)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(5)
        first = out.read_bytes()
        recs = list(iter_records(first))
        assert len(recs) > 100
        assert sum(8 + len(r.packet) for r in recs) == len(first)
        log = load_log(first)
        assert log.parser_stats["packets_ok"] == len(recs)
        assert log.parser_stats["truncated_bytes"] == 0
        # a second recording into the same file keeps the first one intact
        proc = subprocess.run(cmd + ["--duration", "1.0", "--json"], capture_output=True, text=True, timeout=20)
        assert proc.returncode == 0, proc.stderr
        both = out.read_bytes()
        assert both[:len(first)] == first and len(both) > len(first)
        assert '"vehicles": [1, 2]' in proc.stdout
    finally:
        fleet.close()


def test_a_damaged_log_is_read_with_the_damage_counted(flight):
    data = bytearray(flight["path"].read_bytes())
    recs = list(iter_records(bytes(data)))
    # flip a payload byte of the 100th record (bad CRC) and cut the last record in half
    off = sum(8 + len(r.packet) for r in recs[:100]) + 8 + 12
    data[off] ^= 0xFF
    cut = bytes(data[: len(data) - len(recs[-1].packet) // 2])
    log = load_log(cut)
    assert log.parser_stats["bad_crc"] == 1
    assert log.sysids == [1, 2]
    model = FleetModel()
    n = stream(cut, model, speed=0.0)
    assert n == log.parser_stats["packets_ok"] and model.bad_packets == 1
    assert sorted(model.vehicles) == [1, 2]
    assert forecast_rerun(log, StationParams())[-1]["forecast_collisions"] == ["1-2"]
