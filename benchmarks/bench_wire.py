"""The formation network's plan on the wire: messages, bytes and CPU per repeat.

    .venv/bin/python benchmarks/bench_wire.py

For n vehicles and m legs, one repeat of the coordinator's plan (every 0.1 s until
2 s after t_start, to every peer) is ceil(n / 8) FCFCA_PLAN and (m - 1) ceil(n / 24)
FCFCA_PLAN_STAGE messages. Printed: the messages and bytes of one repeat, and the CPU
time to encode it (to_messages + Encoder) and to decode and put it together
(Parser + decode + Reassembly), with the ratio against the paper's two-vehicle
single-transition plan run in the same process (the reference).
"""

from __future__ import annotations

import time

import numpy as np

from fcfca_uav.mavlink import formation as fm
from fcfca_uav.mavlink.codec import Encoder, Parser


def plan(n: int, legs: int) -> fm.Plan:
    rng = np.random.default_rng(n)
    a = lambda: rng.normal(0, 100, (n, 2)).astype(np.float32).astype(float)  # noqa: E731
    return fm.Plan(3, 0, 10.0, 11.0, fm.PlanStatus.TRANSITION, tuple(range(n)), a(), a(), a(), 42,
                   tuple(int(v) for v in rng.permutation(n)) if n > 2 else (), tuple(a() for _ in range(legs - 1)))


def cpu(fn, reps: int) -> float:
    t0 = time.process_time()
    for _ in range(reps):
        fn()
    return (time.process_time() - t0) / reps


def measure(p: fm.Plan, reps: int) -> tuple[int, int, float, float]:
    enc = Encoder(200, 191)
    data = [enc.encode(m) for m in fm.to_messages(p)]
    blob = b"".join(data)

    def encode():
        e = Encoder(200, 191)
        for m in fm.to_messages(p):
            e.encode(m)

    def decode():
        r = fm.Reassembly()
        out = None
        for m in Parser().feed_datagram(blob):
            out = r.feed(fm.decode(m)) or out
        assert isinstance(out, fm.Plan)

    return len(data), len(blob), cpu(encode, reps), cpu(decode, reps)


def main() -> None:
    ref = measure(plan(2, 1), 400)
    print(f"reference (2 vehicles, 1 leg): {ref[0]} message, {ref[1]} bytes, encode {ref[2] * 1e3:.3f} ms, "
          f"decode+reassemble {ref[3] * 1e3:.3f} ms CPU")
    print(f"{'vehicles':>8} {'legs':>4} {'messages':>8} {'bytes':>7} {'encode ms':>9} {'x ref':>6} "
          f"{'decode ms':>9} {'x ref':>6}")
    for n, legs in ((8, 1), (9, 1), (16, 4), (100, 1), (100, 4), (255, 4)):
        k, b, te, td = measure(plan(n, legs), 20 if n > 16 else 100)
        print(f"{n:>8} {legs:>4} {k:>8} {b:>7} {te * 1e3:>9.3f} {te / ref[2]:>6.1f} {td * 1e3:>9.3f} {td / ref[3]:>6.1f}")


if __name__ == "__main__":
    main()
