"""The run's figure says what its summary says: the same minimum distance, pair and
time, the same peak overload per vehicle (over the same window), flight time on the
time axis, one naming of the vehicles (scenario ids, sysids beside them)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from fcfca_lab.scenario.calibrate import K_MAX, K_MIN, LATENESS_MARGIN, choose
from fcfca_lab.scenario.loader import load_scenario
from fcfca_lab.scenario.metrics import compute
from fcfca_lab.scenario.plots import plot_compare, plot_numbers
from fcfca_lab.scenario.runner import run

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def outfield():
    sc = load_scenario(ROOT / "scenarios/outfield_swap.toml")
    res = run(sc)
    return res, compute(res)


def test_the_figure_marks_the_summary_numbers(outfield, tmp_path):
    res, m = outfield
    sysids = {0: 1, 1: 2}
    png = plot_compare([(res, m)], tmp_path / "run.png", sysids)
    assert png.stat().st_size > 10_000
    drawn = json.loads(png.with_suffix(".json").read_text())
    assert drawn == json.loads(json.dumps(plot_numbers([(res, m)], sysids)))
    r = drawn["runs"]["fcfca"]
    assert r["min_distance_m"] == m.min_distance_m and r["min_t_s"] == m.min_t_s
    assert r["min_after_event_s"] == pytest.approx(m.min_t_s - m.event_t_s)
    assert r["min_pair"] == [f"v{m.min_pair[0]} (sysid {sysids[m.min_pair[0]]})",
                             f"v{m.min_pair[1]} (sysid {sysids[m.min_pair[1]]})"]
    assert r["peak_lateral_g"] == m.peak_lateral_g
    assert max(v["peak_lateral_g"] for v in r["lateral_overload"].values()) == m.peak_lateral_g
    assert set(r["lateral_overload"]) == {"v0 (sysid 1)", "v1 (sysid 2)"}
    # the peak is where the drawn curve peaks after the event, and the time axis is flight time
    k = res.scenario.index_of(1)
    t_pk = r["lateral_overload"]["v1 (sysid 2)"]["t_s"]
    j = int(np.argmin(np.abs(res.t_s - t_pk)))
    assert abs(res.lat_accel_mps2[j, k]) / 9.80665 == pytest.approx(m.peak_lateral_per_vehicle_g[1])
    assert t_pk >= m.event_t_s and r["flight_s"] == pytest.approx(res.scenario.duration_s)


def test_without_autopilots_the_vehicles_are_the_scenario_ids(outfield):
    res, m = outfield
    r = plot_numbers([(res, m)])["runs"]["fcfca"]
    assert set(r["lateral_overload"]) == {"v0", "v1"} and r["min_pair"] == ["v0", "v1"]


def test_auto_speedup_rule():
    # an idle laptop: capped at the speedup the demo always used
    assert choose(200.0, 300.0, 0.001)[0] == K_MAX
    # a busy machine: the CPU the run needs bounds it
    k, cpu, late = choose(20.0, 20.0, 0.005)
    assert cpu == pytest.approx(0.1 / (2 / 20.0)) and k == 1.0
    # a machine that wakes processes 300 ms late: the setpoint-loss timeout bounds it
    k, cpu, late = choose(200.0, 300.0, 0.15)
    assert late == pytest.approx(1.0 / (LATENESS_MARGIN * 0.15)) and k == math.floor(4 * late) / 4
    assert choose(1.0, 1.0, 1.0)[0] == K_MIN
