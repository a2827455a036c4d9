"""The companion's cost per formation second, by formation size: what one
``fcfca-companion`` spends on its tick (guidance for the whole formation, the setpoint,
its broadcasts) and on what it receives (its autopilot's telemetry, the peers' states,
statuses and plans), against the core guidance step alone on the same positions.

The companion cores of every vehicle and the simulated autopilots in one process
(fcfca_lab.scenario.companions.fly: real MAVLink bytes, no sockets), flying a formation
of n multirotors on a grid for ``--seconds`` simulated seconds, then a plan: a swap
of two neighbours. Each core's ``tick`` and ``receive`` are timed (CPU clock); the
reference is :func:`fcfca_uav.core.guidance.step` on the same n positions, run here
in the same process: the ratio is what the companion costs over the mathematics it
flies. Also: the packets a companion receives per formation second (peer states grow
with n - 1, plan copies with the plan's parts), and the CPU of one plan received
(the exact check of every leg, and the recompute).

    .venv/bin/python benchmarks/bench_companion_tick.py [--sizes 2,9,16,25] [--seconds 20]
"""

from __future__ import annotations

import argparse
import math
import time
from collections import Counter

import numpy as np

from fcfca_uav.companion import core as core_mod
from fcfca_uav.companion.config import parse_config
from fcfca_uav.core.guidance import initial_state, step
from fcfca_uav.mavlink import formation as fm
from fcfca_uav.mavlink.codec import Parser
from fcfca_uav.mavlink.frames import GeoPoint, ned_to_geodetic
from fcfca_lab.scenario.companions import Command, fly
from sitl_harness import dynamics as dyn
from sitl_harness.autopilot import VehicleSpec

ORIGIN = GeoPoint(30.0, 120.0, 0.0)
SPACING_M = 12.0


def formation_toml(n: int) -> tuple[str, np.ndarray]:
    side = math.ceil(math.sqrt(n))
    slots = np.array([[-SPACING_M * (k // side), SPACING_M * (k % side)] for k in range(n)], float)
    lines = ['name = "grid"', "", "[params]", "sigma_m = 0.6", "k_c = 1.0", "d_s_m = 4.0", "mu_m = 12.0",
             "t_c_s = 0.02", "k_qp = 0.8", "lateral_only = false", "heading_deg = 0.0", "",
             "[origin]", f"lat_deg = {ORIGIN.lat_deg}", f"lon_deg = {ORIGIN.lon_deg}", "alt_m = 0.0", "",
             "[companion]", "rate_hz = 10.0", "cruise_velocity_mps = [5.0, 0.0]", "max_speed_mps = 10.0",
             "max_accel_mps2 = 3.0", "plan_margin_m = 0.85", "", "[network]", 'host = "127.0.0.1"',
             "base_port = 15600", ""]
    for k, p in enumerate(slots):
        lines += ["[[vehicle]]", f"id = {k + 1}", f"position_m = [{float(p[0])!r}, {float(p[1])!r}]",
                  f"target_m = [{float(p[0])!r}, {float(p[1])!r}]", "altitude_m = 50.0", ""]
    return "\n".join(lines), slots


class Timed:
    """CPU seconds spent in CompanionCore.tick / receive, by vehicle and link."""

    def __init__(self) -> None:
        self.cpu = Counter()
        self.rx = Counter()
        self._tick = core_mod.CompanionCore.tick
        self._receive = core_mod.CompanionCore.receive

    def __enter__(self):
        timed = self

        def tick(core, now, *a, **k):
            t = time.process_time()
            try:
                return timed._tick(core, now, *a, **k)
            finally:
                timed.cpu[(core.id, "tick")] += time.process_time() - t

        def receive(core, link, data, now, addr=None):
            t = time.process_time()
            try:
                return timed._receive(core, link, data, now, addr)
            finally:
                dt = time.process_time() - t
                timed.cpu[(core.id, link.value)] += dt
                if link is core_mod.Link.NETWORK:
                    for m in Parser().feed_datagram(data):
                        timed.rx[(core.id, m.get_type())] += 1
                        timed.cpu[(core.id, m.get_type())] += dt

        core_mod.CompanionCore.tick = tick
        core_mod.CompanionCore.receive = receive
        return self

    def __exit__(self, *exc):
        core_mod.CompanionCore.tick = self._tick
        core_mod.CompanionCore.receive = self._receive


def reference_step_s(cfg, slots: np.ndarray, rate_hz: float, reps: int) -> float:
    """CPU seconds of one core guidance step on n formed positions (the reference)."""
    gc = cfg.guidance_config()
    st = initial_state(slots)
    rng = np.random.default_rng(0)
    q = slots + rng.normal(0.0, 0.3, slots.shape)
    t = time.process_time()
    for i in range(reps):
        out = step(st, gc, q, i / rate_hz, 1.0 / rate_hz)
        st = out.state
    return (time.process_time() - t) / reps


def one(n: int, seconds: float) -> dict:
    text, slots = formation_toml(n)
    cfg = parse_config(text, f"grid{n}")
    rate = cfg.companion.rate_hz
    specs = [VehicleSpec(profile="px4", limits=dyn.VehicleLimits.multirotor(),
                         home=ned_to_geodetic((p[0], p[1], 0.0), ORIGIN), pos_ned_m=(0.0, 0.0, -50.0),
                         vel_ned_mps=(5.0, 0.0, 0.0), airborne=True) for p in slots]
    tgt = slots.copy()
    tgt[[0, 1]] = tgt[[1, 0]]
    t_cmd = seconds
    cmd = Command(t_cmd, fm.FormationCommand(1, fm.Command.NEW_CONFIGURATION, tuple(cfg.ids), tgt))
    with Timed() as tm:
        r = fly(cfg, specs, duration_s=seconds + 8.0, commands=[cmd], seed=1)
    ids = cfg.ids
    engaged = [min((e.t_s for e in r.of(v, "engage") if e.details.get("to") == "engaged"), default=math.nan)
               for v in ids]
    flown = r.sim_s
    tick = np.array([tm.cpu[(v, "tick")] for v in ids]) / flown
    net = np.array([tm.cpu[(v, "network")] for v in ids]) / flown
    ap = np.array([tm.cpu[(v, "autopilot")] for v in ids]) / flown
    rx_states = np.mean([tm.rx[(v, "FCFCA_PEER_STATE")] for v in ids]) / flown
    state_us = 1e6 * sum(tm.cpu[(v, "FCFCA_PEER_STATE")] for v in ids) / max(1, sum(tm.rx[(v, "FCFCA_PEER_STATE")]
                                                                                  for v in ids))
    plan_ms = 1e3 * np.mean([tm.cpu[(v, "FCFCA_PLAN")] + tm.cpu[(v, "FCFCA_PLAN_STAGE")] for v in ids[1:]])
    rx_all = np.mean([sum(c for (vv, _), c in tm.rx.items() if vv == v) for v in ids]) / flown
    ref = reference_step_s(cfg, slots, rate, 200)
    got = [e for v in ids for e in r.of(v, "plan_received")]
    return dict(n=n, tick_ms=1e3 * tick.mean(), net_ms=1e3 * net.mean(), ap_ms=1e3 * ap.mean(),
                ref_ms=1e3 * ref * rate, rx_states=rx_states, rx_all=rx_all, state_us=state_us, plan_ms=plan_ms,
                engaged=bool(np.all(np.isfinite(engaged))), plans=len(got),
                notes=sorted({e.details.get("note", "") for e in got}))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="2,9,16,25")
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds before the swap")
    args = ap.parse_args()
    print("CPU ms per formation second of one companion (mean over the formation), rate 10 Hz;")
    print("reference: the core guidance step alone on the same n positions, 10 steps")
    print(f"{'n':>4}{'tick':>9}{'net rx':>9}{'ap rx':>9}{'total':>9}{'ref':>8}{'ratio':>7}"
          f"{'rx/s':>8}{'states/s':>10}{'us/state':>9}{'plan rx ms':>11}  plan")
    for n in (int(x) for x in args.sizes.split(",")):
        f = one(n, args.seconds)
        total = f["tick_ms"] + f["net_ms"] + f["ap_ms"]
        print(f"{f['n']:>4}{f['tick_ms']:>9.1f}{f['net_ms']:>9.1f}{f['ap_ms']:>9.1f}{total:>9.1f}"
              f"{f['ref_ms']:>8.1f}{total / f['ref_ms']:>7.1f}{f['rx_all']:>8.0f}{f['rx_states']:>10.0f}"
              f"{f['state_us']:>9.0f}{f['plan_ms']:>11.1f}  "
              f"{f['plans']} received, {'; '.join(f['notes'])}{'' if f['engaged'] else ' (NOT ALL ENGAGED)'}")


if __name__ == "__main__":
    main()
