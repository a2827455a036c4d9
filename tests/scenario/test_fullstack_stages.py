"""More than 8 vehicles over the full stack: the simulated fleet, one fcfca-companion
process per vehicle and the ground station recording, over MAVLink on loopback UDP.

scenarios/grid16_shuffle.toml: 16 vehicles, a plan in four stages (the command and
the plan travel in parts); scenarios/three_way_rotation.toml: 9 vehicles, one
transition. Judged from the ground station's tlog of the autopilots' own
GLOBAL_POSITION_INT (formed, no breach of d_s) and the companions' event logs (one
plan, one digest on every companion, every stage switched by every companion).

The pace is chosen from the machine: the share of a core a process gets
(:func:`_core_share`: a busy loop in this process, and the load average); the fleet thread is the
process that needs the most (measured by benchmarks/bench_fullstack_load.py: about 1 %
of a core per vehicle per unit of speedup, the companions under 10 % each at half real
time), so the run goes at ``min(0.5, share / (2 % x n))`` (twice the measured need),
and is skipped, with the figures, only when that is below 0.15: a machine that gives
a process less than 5 % of a core for 16 vehicles. The companions' start (imports: CPU,
not simulated time) gets the runner's 30 s + 4 s per vehicle, stretched by
0.25 / share on a machine that gives less. Every run prints the load report
(CPU per process, packets per second, loop stalls, longest silence per companion);
a starved setpoint stream is a failure, with that report.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from fcfca_uav.companion.eventlog import read_events
from fcfca_lab.scenario import compute, load_scenario
from fcfca_lab.scenario.fullstack import FullStackUnavailable, run_full_stack
from fcfca_lab.scenario.fullstack_load import LoadMonitor

from scenario_paths import SCENARIOS

pytestmark = pytest.mark.e2e


#: the fleet thread's need, share of a core per vehicle per unit of speedup, with 2x headroom
FLEET_SHARE_PER_VEHICLE = 0.02
MAX_SPEEDUP, MIN_SPEEDUP = 0.5, 0.15
#: the share of a core the runner's default start time (30 s + 4 s per vehicle) was set for
START_SHARE = 0.25


def _core_share(wall_s: float = 1.0) -> float:
    """The share of one core a process gets now: the smaller of a busy loop's CPU over
    wall time (this moment) and cores / (1-minute load average + 1) (the last minute:
    other work comes and goes)."""
    w0, c0 = time.monotonic(), time.thread_time()
    x = 0
    while time.monotonic() - w0 < wall_s:
        x += 1
    busy = (time.thread_time() - c0) / (time.monotonic() - w0)
    return min(busy, 1.0, (os.cpu_count() or 1) / (os.getloadavg()[0] + 1.0))


def _events(work: Path, vid: int, name: str) -> list[dict]:
    return [d for _, _, d in read_events(work / f"v{vid}.events", name)[0]]


def _one_digest(work: Path, ids) -> dict:
    anns = [d for v in ids for d in _events(work, v, "plan_announced")]
    assert len(anns) == 1, anns
    digests = {anns[0]["digest"]}
    for v in ids:
        if v == ids[0]:
            continue
        got = [d for d in _events(work, v, "plan_received") if d["result"] == "accepted"]
        assert got, f"companion {v} accepted no plan"
        digests |= {d["digest"] for d in got}
    assert digests == {anns[0]["digest"]}, digests
    return anns[0]


@pytest.mark.parametrize("name,stages,duration_s", [("grid16_shuffle.toml", 4, 70.0),
                                                    ("three_way_rotation.toml", 0, 90.0)])
def test_a_formation_of_more_than_eight_over_the_full_stack(tmp_path, name, stages, duration_s):
    sc = load_scenario(SCENARIOS / name)
    tlog = tmp_path / "run.tlog"
    share = _core_share()
    speedup = min(MAX_SPEEDUP, share / (FLEET_SHARE_PER_VEHICLE * sc.n))
    if speedup < MIN_SPEEDUP:
        pytest.skip(f"a process gets {100 * share:.0f} % of a core now (load average {os.getloadavg()[0]:.1f} on "
                    f"{os.cpu_count()} cores): {sc.n} vehicles would need speedup {speedup:.2f} < {MIN_SPEEDUP}")
    mon = LoadMonitor()
    try:
        m = compute(run_full_stack(sc, speedup=speedup, tlog=tlog, duration_s=duration_s, monitor=mon,
                                   start_s=(30.0 + 4.0 * sc.n) * max(1.0, START_SHARE / share)))
    finally:
        print(f"\n{name}: {100 * share:.0f} % of a core per process -> speedup {speedup:.2f}")
        if mon.report is not None:
            print(mon.report.table())
    assert mon.report is not None and all(lf.silence_s < 1.0 for lf in mon.report.loops), mon.report.table()
    ids = list(sc.ids)
    ann = _one_digest(tmp_path, ids)
    assert len(ann.get("stages_m", [])) == stages
    if stages:
        assert m.staged and len(m.stages_m) == stages
        for v in ids:
            assert [d["stage"] for d in _events(tmp_path, v, "stage")] == list(range(1, stages)), v
    assert m.formed, m
    assert not m.breaches and m.min_distance_m > float(sc.params.d_s_ij_m[0, 1]), m.min_distance_m
    print(f"\n{name}: formed {m.forming_time_s:.1f} s, min distance {m.min_distance_m:.2f} m")
