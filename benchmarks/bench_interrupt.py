"""How fast Ctrl-C and SIGTERM stop the long commands, and whether anything is left.

Each case starts a command in its own session (as a terminal would: Ctrl-C is SIGINT
to the whole process group; ``kill PID`` is SIGTERM to the command alone), waits until
it is busy (its worker or child processes exist, or a line shows it is running), sends
the signal, and measures the wall time until the command has exited and every process
of its tree is gone. Prints one line per case and the ratio against the 1 s target.

    .venv/bin/python benchmarks/bench_interrupt.py                 # every case
    .venv/bin/python benchmarks/bench_interrupt.py sweep-local-int sitl-int
    .venv/bin/python benchmarks/bench_interrupt.py --root /tmp/old # another checkout's code

Needs psutil (installed with dask.distributed, the ``distributed`` extra).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
TARGET_S = 1.0


def _cases(tmp: Path) -> dict:
    py = sys.executable
    six = str(ROOT / "scenarios/six_missile_swap.toml")
    out = str(ROOT / "scenarios/outfield_swap.toml")
    tlog = "/work/shared/data/arducopter-swap-sidestep.tlog"
    fcfca = [py, "-m", "fcfca_lab.cli"]
    gcs = [py, "-m", "ground_station.cli"]
    return {
        # name: (argv, ready: (min descendants, or a text the output must show), signal, to the group?)
        "sweep-local-int": (fcfca + ["scenario", "sweep", six, "--runs", "40", "--workers", "2", "--no-progress"],
                            (2, None), signal.SIGINT, True),
        "sweep-local-term": (fcfca + ["scenario", "sweep", six, "--runs", "40", "--workers", "2", "--no-progress"],
                             (2, None), signal.SIGTERM, False),
        "sweep-dask-int": (fcfca + ["scenario", "sweep", six, "--runs", "40", "--workers", "2", "--engine", "dask",
                                    "--no-progress"], (3, None), signal.SIGINT, True),
        "sweep-dask-term": (fcfca + ["scenario", "sweep", six, "--runs", "40", "--workers", "2", "--engine", "dask",
                                     "--no-progress"], (3, None), signal.SIGTERM, False),
        "fullstack-int": (fcfca + ["scenario", "run", out, "--full-stack", "--speedup", "2",
                                   "--tlog", str(tmp / "fs-int" / "x.tlog")], (3, None), signal.SIGINT, True),
        "fullstack-term": (fcfca + ["scenario", "run", out, "--full-stack", "--speedup", "2",
                                    "--tlog", str(tmp / "fs-term" / "x.tlog")], (3, None), signal.SIGTERM, False),
        "faults-int": (fcfca + ["scenario", "faults", "--quick", "--workdir", str(tmp / "faults")],
                       (3, None), signal.SIGINT, True),
        "faults-term": (fcfca + ["scenario", "faults", "--quick", "--workdir", str(tmp / "faults2")],
                        (3, None), signal.SIGTERM, False),
        "faults2-term": (fcfca + ["scenario", "faults", "--quick", "--jobs", "2", "--workdir", str(tmp / "faults3")],
                         (6, None), signal.SIGTERM, False),
        "sitl-int": ([py, "-m", "sitl_harness.cli", "--count", "3", "--gcs-port", "9", "--gcs-local-base", "0",
                      "--api-local-base", "0", "--api-remote-base", "0"], (0, "SITL_READY"), signal.SIGINT, True),
        "gcs-watch-int": (gcs + ["watch", "--json", "--link", "udpin:127.0.0.1:0"], (0, "{"), signal.SIGINT, True),
        "gcs-replay-int": (gcs + ["replay", tlog, "--speed", "1"], (0, None), signal.SIGINT, True),
        "gcs-replay-term": (gcs + ["replay", tlog, "--speed", "1"], (0, None), signal.SIGTERM, False),
    }


def measure(argv, ready, sig, group: bool, env, cwd=ROOT, busy_s: float = 1.0, settle_s: float = 2.0,
            start_timeout_s: float = 90.0) -> dict:
    """Start, wait until busy, signal, time the stop; what was left over."""
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=cwd,
                         start_new_session=True)
    lines: list[str] = []

    def read(stream):
        for line in stream:
            lines.append(line)

    for s in (p.stdout, p.stderr):
        threading.Thread(target=read, args=(s,), daemon=True).start()
    leader = psutil.Process(p.pid)
    tree: dict[int, psutil.Process] = {}
    want_n, want_text = ready
    t_end = time.monotonic() + start_timeout_s
    while time.monotonic() < t_end and p.poll() is None:
        for c in leader.children(recursive=True):
            tree.setdefault(c.pid, c)
        busy = len(tree) >= want_n and (want_text is None or any(want_text in x for x in lines))
        if busy:
            break
        time.sleep(0.05)
    else:
        p.kill()
        return {"error": f"never busy (exit {p.poll()}): {''.join(lines)[-400:]}"}
    time.sleep(busy_s)                   # let it settle into its work
    for c in leader.children(recursive=True):
        tree.setdefault(c.pid, c)
    t0 = time.monotonic()
    if group:
        os.killpg(p.pid, sig)
    else:
        p.send_signal(sig)
    try:
        rc = p.wait(30)
    except subprocess.TimeoutExpired:
        rc = None
    t_leader = time.monotonic() - t0
    t_all = None
    while time.monotonic() - t0 < t_leader + settle_s:
        alive = [c for c in tree.values() if c.is_running() and c.status() != psutil.STATUS_ZOMBIE]
        if not alive:
            t_all = time.monotonic() - t0
            break
        time.sleep(0.02)
    left = [f"{c.pid}:{' '.join(c.cmdline()[:4])}" for c in tree.values()
            if c.is_running() and c.status() != psutil.STATUS_ZOMBIE]
    for c in tree.values():              # leave nothing behind, whatever the command did
        try:
            c.kill()
        except psutil.Error:
            pass
    if rc is None:
        p.kill()
        p.wait(5)
    time.sleep(0.2)
    text = "".join(lines)
    return {"rc": rc, "leader_s": t_leader, "all_s": t_all, "processes": len(tree) + 1, "left": left,
            "tracebacks": text.count("Traceback (most recent call last)"), "tail": text.strip().splitlines()[-1:]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="*")
    ap.add_argument("--root", default=None, help="run the code of this checkout (PYTHONPATH) instead")
    args = ap.parse_args()
    env = dict(os.environ)
    if args.root:
        env["PYTHONPATH"] = str(Path(args.root).resolve())
    with tempfile.TemporaryDirectory(prefix="fcfca-interrupt-") as d:
        cases = _cases(Path(d))
        names = args.cases or list(cases)
        for name in names:
            argv, ready, sig, group = cases[name]
            r = measure(argv, ready, sig, group, env, cwd=args.root or ROOT,
                        busy_s=3.0 if "dask" in name or "replay" in name else 1.0)
            if "error" in r:
                print(f"{name:18s} ERROR {r['error']}")
                continue
            stop = "never" if r["all_s"] is None else f"{r['all_s']:.2f} s"
            ratio = "" if r["all_s"] is None else f" ({r['all_s'] / TARGET_S:.2f} x the {TARGET_S:g} s target)"
            print(f"{name:18s} {signal.Signals(sig).name:7s} to {'group ' if group else 'leader'}: exit {r['rc']} "
                  f"after {r['leader_s']:.2f} s, whole tree ({r['processes']} processes) gone after {stop}{ratio}; "
                  f"left {len(r['left'])} {r['left'][:3]}; tracebacks {r['tracebacks']}; last line {r['tail']}",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
