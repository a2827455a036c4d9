"""The clock rate ArduPilot's own SITL achieves at each ``--speedup`` on this machine.

For each airframe and speedup: start a fresh instance (sitl_harness.ardupilot_sitl),
ask for ATTITUDE at 10 Hz, and compare its ``time_boot_ms`` with the wall clock over
``--seconds`` wall seconds. The reference in the same process is speedup 1, which the
autopilot should hold at 1.00; the ratio printed is achieved / asked.

Run: ``.venv/bin/python benchmarks/bench_ardupilot_clock.py [--seconds 10] [--speedups 1,2,4,8]
[--airframes copter,plane]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "ardupilot"))

from aploop import ApLoop  # noqa: E402

from fcfca_uav.mavlink.codec import build, mav  # noqa: E402
from sitl_harness.ardupilot_sitl import Airframe, Fleet, InstanceSpec  # noqa: E402


def measure(airframe: Airframe, speedup: float, seconds: float, instance: int) -> float:
    lp = ApLoop(sysid=1, speedup=speedup)
    try:
        with Fleet([InstanceSpec(airframe, instance, 1, serial0_udp_port=lp.port, speedup=speedup)]):
            t_end = time.monotonic() + 20.0
            while lp.addr is None and time.monotonic() < t_end:
                lp.pump(0.1)
            req = build("COMMAND_LONG", target_system=1, target_component=1,
                        command=mav.MAV_CMD_SET_MESSAGE_INTERVAL, confirmation=0, param1=30.0, param2=1e5,
                        param3=0, param4=0, param5=0, param6=0, param7=0)
            # asked again until it flows: ArduCopter forgets what it is asked before "ArduPilot Ready"
            while lp.boot_first is None and time.monotonic() < t_end:
                lp.send(req)
                lp.pump(1.0)
            lp.boot_first = None
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                lp.pump(0.05)
            return lp.clock_rate()
    finally:
        lp.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--speedups", default="1,2,4,8")
    ap.add_argument("--airframes", default="copter,plane")
    a = ap.parse_args()
    speedups = [float(x) for x in a.speedups.split(",")]
    print(f"{'airframe':8s} {'asked':>6s} {'achieved':>9s} {'ratio':>6s}")
    for af in a.airframes.split(","):
        for k, s in enumerate(speedups):
            rate = measure(Airframe(af), s, a.seconds, instance=60 + k)
            print(f"{af:8s} {s:6g} {rate:9.2f} {rate / s:6.2f}", flush=True)


if __name__ == "__main__":
    main()
