"""The same scenario and seed, in process and over the full stack (sitl fleet, companion
processes, ground station recording a tlog over loopback): the outcomes agree, and the
full stack's summary agrees with the ground station's figures of its own tlog."""

import json
import subprocess
import sys

import numpy as np
import pytest

from fcfca_uav.companion.eventlog import read_events
from fcfca_uav.core.solver import plan

from fcfca_lab.scenario import compute, load_scenario, run
from fcfca_lab.scenario.fullstack import run_full_stack

from scenario_paths import SCENARIOS

pytestmark = pytest.mark.e2e


def test_outfield_full_stack_agrees_with_in_process(tmp_path):
    sc = load_scenario(SCENARIOS / "outfield_swap.toml")
    fast = compute(run(sc, duration_s=90.0))
    tlog = tmp_path / "outfield.tlog"
    full = compute(run_full_stack(sc, speedup=4.0, tlog=tlog, duration_s=90.0))
    assert tlog.stat().st_size > 10_000
    for m in (fast, full):
        assert m.forecast_pairs == ((0, 1),)
        assert m.formed and not m.breaches and not m.chain
        assert m.min_distance_m > 26.0
        assert list(m.transition_m) == [1]
    # the same plan up to its side (both sides cost the same; the noise at the snapshot
    # decides) and what the snapshot changes: the lateral detour grows about 2.7 m per
    # metre of along-track gap at the snapshot (105.7 m from the nominal -60 m gap, 132.3 m
    # from -50 m), and the full stack's fixed-wings are 4 m off their slots in a gust.
    # So each transition is judged against the planner's answer for its own snapshot:
    # the full stack's, from its coordinator's event log (which keeps the snapshot and the
    # deltas to the millimetre: a 0.5 mm rounding of the gap moves the detour up to 1.4 mm,
    # two such roundings and the deltas' own: 5 mm; CI once saw 2.000000000009 mm against
    # a 2 mm bound); and both near the nominal one.
    assert full.transition_m[1][0] == 0.0
    ann = [d for _, _, d in read_events(tmp_path / "v0.events", "plan_announced")[0]]
    ann += [d for _, _, d in read_events(tmp_path / "v1.events", "plan_announced")[0]]
    assert len(ann) == 1, ann
    snap = np.asarray(ann[0]["snapshot_m"], float)
    replan = plan(snap, np.asarray(sc.events[0].targets_m, float), sc.params)
    assert replan.ok
    assert np.allclose(replan.transition_m, np.asarray(ann[0]["deltas_m"], float), atol=5e-3), (replan, ann[0])
    assert abs(abs(full.transition_m[1][1]) - abs(replan.transition_m[1][1])) < 5e-3
    nominal = plan(np.array([[0.0, 0.0], [-60.0, 0.0]]), np.asarray(sc.events[0].targets_m, float), sc.params)
    for m in (fast, full):
        assert abs(abs(m.transition_m[1][1]) - abs(nominal.transition_m[1][1])) < 30.0, (m.transition_m, nominal)
    # roughly the same forming time (companion loop, PX4 setpoint tracking, reference anchoring differ)
    assert abs(full.forming_time_s - fast.forming_time_s) < 0.4 * fast.forming_time_s
    # the ground station's figures of the same tlog, on the vehicles' clocks: the same
    # peak lateral overload of each vehicle over the window (each vehicle's window ends
    # with its own companion's last report: a fixed-wing whose companion stopped loiters
    # at about 1 g)
    out = subprocess.run([sys.executable, "-m", "ground_station.cli", "plot", str(tlog), "--out",
                          str(tmp_path / "fig"), "--json"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    after = json.loads(out.stdout)["summary"]["after_first_configuration"]
    for vid in (0, 1):
        gs = after["max_abs_lateral_overload_g"][f"v{vid} (sysid {vid + 1})"]
        assert 0.02 < full.peak_lateral_per_vehicle_g[vid] < 0.5
        assert abs(gs - full.peak_lateral_per_vehicle_g[vid]) < 0.02, (vid, gs, full.peak_lateral_per_vehicle_g)
    # the same closest approach, at the same time after the event (the summary's event
    # and the station's window start are the same FCFCA_PLAN; both pair the vehicles'
    # own clocks, the summary on a grid on the fixes' stamps)
    pair = after["distance"]["v0 (sysid 1) - v1 (sysid 2)"]
    assert abs(pair["min_m"] - full.min_distance_m) < 0.1, (pair, full.min_distance_m)
    assert abs(pair["after_s"] - (full.min_t_s - full.event_t_s)) < 0.3, (pair, full.min_t_s, full.event_t_s)
