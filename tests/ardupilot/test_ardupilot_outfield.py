"""The paper's outfield swap (Section IV.B) flown by two ArduPlane SITL vehicles
(ArduPilot's own flight code) and two unchanged ``fcfca-companion`` processes: each
takes off on its own (TAKEOFF mode, then GUIDED), they form with UAV1 60 m behind UAV0
(at 22 m/s: the SITL plane model does not hold the paper's 27.5 m/s level, see the
configuration), and ``fcfca-gcs command`` sends the configuration that puts UAV1 100 m
ahead. The ground station records both vehicles' own telemetry (their serial1 links)
and the companions' reports to one tlog, from which the separation is measured, and
plots it.

Configuration: scenarios/ardupilot/plane_outfield.toml.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import binaries_or_skip, report, speedup
from stack import ROOT, ApStack

from ground_station.logs import load_log, pair_distance_series
from sitl_harness.ardupilot_sitl import Airframe

pytestmark = [pytest.mark.e2e, pytest.mark.ardupilot]

CONFIG = ROOT / "scenarios" / "ardupilot" / "plane_outfield.toml"
D_S_M = 26.0
PLANE_PARAMS: dict[str, float] = {}        # ArduPilot's own plane.parm as it is


def _formed(st: ApStack, vid: int, epoch: int) -> float | None:
    got = [t for t, d in st.events(vid, "formed") if d.get("epoch") == epoch]
    return got[0] if got else None


def _relative_ne(st: ApStack) -> np.ndarray | None:
    a = st.track(st.vehicles[0], time.monotonic() - 2.0)
    b = st.track(st.vehicles[1], time.monotonic() - 2.0)
    if len(a) == 0 or len(b) == 0:
        return None
    return b[-1, 1:3] - a[-1, 1:3]


def test_two_arduplanes_fly_the_outfield_swap_formed_without_a_breach_recorded_and_plotted(tmp_path):
    binaries_or_skip()
    k = speedup("plane", 3.0)
    tlog = tmp_path / "outfield.tlog"
    st = ApStack(tmp_path, CONFIG, Airframe.PLANE, k, extra_params=PLANE_PARAMS, record=tlog)
    try:
        st.start()
        t0 = time.monotonic()
        st.wait_engaged(400)
        t_engaged = time.monotonic() - t0
        for v in st.vehicles:
            (strategy,) = [d["strategy"] for _, d in st.events(v.vid, "setpoint_strategy")]
            assert strategy.startswith("ArduPlane GUIDED")
        # formed: UAV1 60 m behind UAV0 within k_c sigma + 5 m, held for 5 s
        since = [st.sim_s()]

        def formed_behind():                                # held for 5 s of flight (ArduPilot's time)
            rel = _relative_ne(st)
            if not (rel is not None and abs(rel[0] + 60.0) < 10.0 and abs(rel[1]) < 10.0):
                since[0] = st.sim_s()
            return st.sim_s() - since[0] > 5.0
        st.wait(formed_behind, 300, "UAV1 60 m behind UAV0")
        t_formed_behind = time.monotonic() - t0
        t_cmd_unix = time.time()
        c = subprocess.run([sys.executable, "-m", "ground_station.cli", "command", str(CONFIG), "--link",
                            f"udpin:127.0.0.1:{st.cmd_port}", "--epoch", "1", "--listen", "1.5", "--timeout", "10",
                            "--json"], capture_output=True, text=True, cwd=ROOT, timeout=60)
        assert c.returncode == 0, c.stderr
        st.wait(lambda: _formed(st, 0, 1) and _formed(st, 1, 1), 400, "formed after the command")
        t_formed_wall = time.monotonic()
        st.sleep_sim(15.0)
        # the relative position after "formed" (the companions' view), from ArduPilot's own
        # telemetry: both tracks on vehicle 0's fix times
        a, b = st.track(st.vehicles[0], t_formed_wall), st.track(st.vehicles[1], t_formed_wall)
        rel = np.stack([np.interp(a[:, 0], b[:, 0], b[:, i]) - a[:, i] for i in (1, 2)], axis=1)
        rel_end = rel[a[:, 0] > a[-1, 0] - 3.0 / k].mean(axis=0)
        worst_after_formed_m = float(np.max(np.hypot(rel[:, 0] - 100.0, rel[:, 1])))
        ann = st.events(0, "plan_announced")[0][1]
        t_cmd = next(t for t, d in st.events(0, "command") if d.get("epoch") == 1)
        forming_s = max(_formed(st, 0, 1), _formed(st, 1, 1)) - t_cmd
    finally:
        st.stop()
    assert ann["status"] == "transition" and abs(ann["deltas_m"][1][1]) > 20.0, ann   # around, laterally
    # UAV1 100 m ahead: within k_c sigma (5 m) in the companions' view; in ArduPilot's own
    # telemetry the along-track error after "formed" was 7.5-13 m in two runs (ArduPlane's
    # airspeed loop, TECS, lags the catch-up and its end): 12 m here, cross-track 5 m
    assert abs(rel_end[0] - 100.0) < 12.0 and abs(rel_end[1]) < 5.0, (rel_end, worst_after_formed_m)
    # the ground station's recording: both vehicles' own GLOBAL_POSITION_INT
    log = load_log(tlog.read_bytes(), positions="autopilot")
    assert {1, 2} <= set(log.tracks)
    ts, d = pair_distance_series(log, 1, 2)
    dmin = float(d[ts >= t_cmd_unix].min())              # t_s: Unix seconds (the tlog's stamps)
    assert dmin > D_S_M
    plots = tmp_path / "plots"
    p = subprocess.run([sys.executable, "-m", "ground_station.cli", "plot", str(tlog), "--out", str(plots),
                        "--formation", str(CONFIG), "--json"], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert p.returncode == 0, p.stderr
    pngs = sorted(x.name for x in plots.glob("*.png"))
    assert pngs
    summary = json.loads(p.stdout)
    report("arduplane outfield swap", speedup=k, engaged_after_wall_s=round(t_engaged, 1),
           formed_behind_after_wall_s=round(t_formed_behind, 1), min_distance_m=round(dmin, 2), d_s_m=D_S_M,
           deltas_m=ann["deltas_m"], formed_after_command_s=round(forming_s, 1),
           final_relative_ne_m=[round(float(x), 1) for x in rel_end],
           worst_error_after_formed_m=round(worst_after_formed_m, 1), plots=pngs)
    assert summary                                        # the station's --json summary of the figures
