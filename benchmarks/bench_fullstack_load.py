"""What a full-stack run costs the machine: the scenario flown by the real processes
(fcfca_lab.scenario.fullstack.run_full_stack) with a load monitor
(fcfca_lab.scenario.fullstack_load): CPU per companion, the ground station's recorder
and the simulated fleet's thread; packets per second each companion receives and
sends; its loop stalls, holds for lateness and the longest gap in its setpoint
stream (formation seconds; PX4's offboard-loss timeout COM_OF_LOSS_T is 1 s).

    .venv/bin/python benchmarks/bench_fullstack_load.py [SCENARIO.toml] [--speedup 0.5] [--duration S]

Default: scenarios/three_way_rotation.toml (9 fixed-wings) at speedup 0.5, 60 s.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from fcfca_lab.scenario import compute, load_scenario
from fcfca_lab.scenario.fullstack import FullStackUnavailable, run_full_stack
from fcfca_lab.scenario.fullstack_load import LoadMonitor

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("scenario", nargs="?", default=str(ROOT / "scenarios" / "three_way_rotation.toml"))
    ap.add_argument("--speedup", type=float, default=0.5)
    ap.add_argument("--duration", type=float, default=60.0, help="flight seconds after engaging")
    ap.add_argument("--keep", help="directory for the tlog and event logs (default: a temporary one)")
    args = ap.parse_args()
    sc = load_scenario(Path(args.scenario))
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="fcfca-load-"))
    work.mkdir(parents=True, exist_ok=True)
    mon = LoadMonitor()
    t0 = time.monotonic()
    verdict = "flown"
    try:
        m = compute(run_full_stack(sc, speedup=args.speedup, tlog=work / "run.tlog", duration_s=args.duration,
                                   monitor=mon))
        verdict = (f"formed={m.formed} breaches={len(m.breaches)} min distance {m.min_distance_m:.2f} m")
    except FullStackUnavailable as exc:
        verdict = f"refused: {exc}"
    print(f"{sc.name}: {sc.n} vehicles, {time.monotonic() - t0:.0f} s wall; {verdict}")
    if mon.report is not None:
        print(mon.report.table())
        per = [c.cpu_s for c in mon.report.cpu if c.name.startswith("companion")]
        flown = max((c.wall_s for c in mon.report.cpu), default=0.0) * args.speedup
        if per and flown > 0:
            print(f"companion CPU per formation second: {sum(per) / len(per) / flown * 1e3:.1f} ms "
                  f"(mean of {len(per)}); all companions {sum(per) / flown:.2f} cores at speedup 1")
    print(f"logs in {work}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
