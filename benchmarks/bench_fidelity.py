"""Fidelity of the built-in simulator as a number: the same two-vehicle swap flown by
the whole stack (companions, ground station, MAVLink over loopback) on our simulator
(``sitl_harness``, its PX4 multirotor: its ArduPilot profile streams nothing to the recorder until asked, as ArduPilot does) and on ArduPilot's own SITL (ArduCopter),
and in process (the guidance alone), side by side: forming time after the command and
the minimum distance.

    .venv/bin/python benchmarks/bench_fidelity.py [--speedup 2] [--ardupilot-dir DIR]
        [--scenario scenarios/ardupilot/copter_swap_scenario.toml]

Prints one line per run and the differences against ArduPilot SITL (the reference,
flown in the same process run). Forming time of the full-stack runs is read on the
companions' own clocks (formed minus the command's receipt), so the ground station's
process start is not in it; the minimum distance is from the recorded telemetry. Needs the ArduPilot binaries
(``$FCFCA_ARDUPILOT_SITL`` or ``../shared/ardupilot-sitl``); about 3 minutes at
speedup 2.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fcfca_uav.companion.eventlog import read_events  # noqa: E402
from fcfca_lab.scenario.fullstack import run_full_stack  # noqa: E402
from fcfca_lab.scenario.loader import load_scenario  # noqa: E402
from fcfca_lab.scenario.metrics import compute  # noqa: E402
from fcfca_lab.scenario.runner import run  # noqa: E402


def companions_forming_s(work: Path, ids) -> float | None:
    """Formed after the command, on the companions' own clocks: the last vehicle's first
    "formed" of epoch 1 minus the first "command" of epoch 1 received (the ground
    station's process start is not in it)."""
    cmd, formed = [], []
    for vid in ids:
        events, _ = read_events(work / f"v{vid}.events")
        cmd += [t for t, name, d in events if name == "command" and d.get("epoch") == 1]
        f = [t for t, name, d in events if name == "formed" and d.get("epoch") == 1]
        if not f:
            return None
        formed.append(f[0])
    return max(formed) - min(cmd) if cmd else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "ardupilot" / "copter_swap_scenario.toml"))
    ap.add_argument("--speedup", type=float, default=2.0)
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds of each full-stack run")
    ap.add_argument("--ardupilot-dir", default=None)
    args = ap.parse_args()
    sc = load_scenario(args.scenario)
    tmp = Path(tempfile.mkdtemp(prefix="fcfca-fidelity-"))
    runs = (
        ("in process (guidance alone)", None, lambda: run(sc, duration_s=args.duration)),
        ("full stack, sitl_harness (PX4 multirotor, strict)", tmp / "sitl",
         lambda: run_full_stack(sc, speedup=args.speedup, tlog=tmp / "sitl" / "run.tlog", duration_s=args.duration)),
        ("full stack, ArduCopter SITL (reference)", tmp / "ardupilot",
         lambda: run_full_stack(sc, speedup=args.speedup, autopilot="ardupilot-sitl", ardupilot_dir=args.ardupilot_dir,
                                tlog=tmp / "ardupilot" / "run.tlog", duration_s=args.duration)))
    rows = {}
    for name, work, fly in runs:
        t = time.monotonic()
        m = compute(fly())
        forming = m.forming_time_s if work is None else companions_forming_s(work, sc.ids)
        rows[name] = (forming, m.min_distance_m)
        fs = "not formed" if forming is None else f"{forming:6.1f} s"
        print(f"{name:52s} formed after {fs}   min distance {m.min_distance_m:6.2f} m   "
              f"breaches {len(m.breaches)}   ({time.monotonic() - t:.0f} s wall)", flush=True)
    ref_f, ref_d = rows["full stack, ArduCopter SITL (reference)"]
    for name, (f, d) in rows.items():
        if name.endswith("(reference)"):
            continue
        fd = "n/a" if f is None or ref_f is None else f"{f - ref_f:+6.1f} s ({f / ref_f:.2f}x)"
        print(f"vs ArduCopter SITL: {name:52s} forming {fd}   min distance {d - ref_d:+6.2f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
