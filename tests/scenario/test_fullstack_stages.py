"""More than 8 vehicles over the full stack: the simulated fleet, one fcfca-companion
process per vehicle and the ground station recording, over MAVLink on loopback UDP.

scenarios/grid16_shuffle.toml: 16 vehicles, a plan in four stages (the command and
the plan travel in parts); scenarios/three_way_rotation.toml: 9 vehicles, one
transition. Judged from the ground station's tlog of the autopilots' own
GLOBAL_POSITION_INT (formed, no breach of d_s) and the companions' event logs (one
plan, one digest on every companion, every stage switched by every companion).

Nine or sixteen companion processes and the fleet need CPU the machine may not have
while other work runs: when the runner itself refuses the run because the processes
did not start in time or a setpoint stream was starved (an autopilot's offboard
failsafe fired), the test is skipped with the reason and the load average, never
judged on such a run. Every other failure fails.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from fcfca_uav.companion.eventlog import read_events
from fcfca_lab.scenario import compute, load_scenario
from fcfca_lab.scenario.fullstack import FullStackUnavailable, run_full_stack

from scenario_paths import SCENARIOS

pytestmark = pytest.mark.e2e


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
    # half real time: n companions and the fleet on a small machine (a starved setpoint
    # stream is refused by the runner, not judged)
    try:
        m = compute(run_full_stack(sc, speedup=0.5, tlog=tlog, duration_s=duration_s))
    except FullStackUnavailable as exc:
        if "starved" in str(exc) or "line within" in str(exc):
            pytest.skip(f"the machine could not hold {sc.n} companions (load average "
                        f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores): {exc}")
        raise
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
