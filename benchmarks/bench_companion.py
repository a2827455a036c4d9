"""Benchmark of the companion daemon: guidance-loop latency with six vehicles at 20 Hz.

Six ArduPilot-like multirotors (sitl_harness, real time over UDP on loopback) and six
real ``fcfca-companion`` processes in the scaled six-vehicle formation; halfway through,
the ground station commands the v2/v5 swap so the run covers planning, transition and
restoration. Each companion measures, for every setpoint it sends, the time from the
start of its tick (inputs read) to the setpoint leaving the socket: the formation view,
the core guidance step for all six vehicles, planning when a command is due, encoding
and sending. Prints median / 99th percentile / max per companion and over all, against
the 50 ms period.

Also prints the planning time of the coordinator (``compute_ms`` of the plan).

Run: ``.venv/bin/python benchmarks/bench_companion.py [--seconds 30]``
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "companion"))

from harness import Scenario, multirotor_spec  # noqa: E402
from fcfca_uav.companion.config import load_config  # noqa: E402

SIX = ROOT / "scenarios/formations/companion_six_scaled.toml"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=30.0, help="real seconds of flight after engaging")
    args = ap.parse_args()
    cfg = load_config(SIX)
    with tempfile.TemporaryDirectory() as tmp:
        specs = [multirotor_spec("ardupilot", *p) for p in cfg.formation.positions_m]
        sc = Scenario(Path(tmp), specs, SIX.read_text(), speedup=1.0)
        try:
            for k, vid in enumerate(cfg.ids):
                sc.start(vid, k)
            for vid in cfg.ids:
                sc.procs[vid].wait_line("FCFCA_COMPANION_ENGAGED", 30)
            time.sleep(args.seconds / 2)
            sc.send_command(1, swap=(2, 5))
            time.sleep(args.seconds / 2)
        finally:
            sc.close()
        rows, all_lat = [], []
        for vid in cfg.ids:
            p = sc.procs[vid]
            stop = p.events("stopped")[-1][2]["loop_latency"]
            rows.append((vid, stop))
        plan = sc.procs[cfg.ids[0]].events("plan_announced")
    print(f"six companions, 20 Hz, real time, {args.seconds:g} s (swap at half time)")
    print(f"{'vehicle':>8} {'setpoints':>10} {'median ms':>10} {'p99 ms':>8} {'max ms':>8}")
    for vid, s in rows:
        print(f"{vid:>8} {s['n']:>10} {s['median_ms']:>10.3f} {s['p99_ms']:>8.3f} {s['max_ms']:>8.3f}")
    med = float(np.median([s["median_ms"] for _, s in rows]))
    p99 = float(max(s["p99_ms"] for _, s in rows))
    print(f"over all: median of medians {med:.3f} ms, worst p99 {p99:.3f} ms; period 50 ms "
          f"({100 * p99 / 50:.1f} % of it)")
    if plan:
        print(f"coordinator planning (snapshot -> FCFCA_PLAN): {plan[0][2]['compute_ms']} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
