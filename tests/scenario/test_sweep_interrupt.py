"""Ctrl-C and SIGTERM stop the long commands with their whole process tree.

Each test starts the real command in its own session, waits until its workers (or
child processes) exist and are working, sends the signal as a terminal would (SIGINT
to the process group) or as ``kill`` would (SIGTERM to the command alone), and checks
from the process table (psutil) that the command and every process it started are
gone, with exit status 130 / 143 and no traceback. How fast: benchmarks/bench_interrupt.py.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from fcfca_uav.inputs import EXIT_SIGINT, EXIT_SIGTERM

ROOT = Path(__file__).resolve().parents[2]
SIX = ROOT / "scenarios/six_missile_swap.toml"
OUTFIELD = ROOT / "scenarios/outfield_swap.toml"


def _start(argv):
    return subprocess.Popen([sys.executable, "-m", "fcfca_lab.cli", *map(str, argv)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT, start_new_session=True)


def _busy_tree(p, n_children: int, cpu_s: float, timeout_s: float = 240.0) -> dict[int, psutil.Process]:
    """Every descendant of ``p`` once ``n_children`` exist and together have used
    ``cpu_s`` of CPU (they are working, not starting)."""
    leader = psutil.Process(p.pid)
    tree: dict[int, psutil.Process] = {}
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        assert p.poll() is None, f"exited {p.returncode} before it was busy: {p.stderr.read()[-2000:]}"
        for c in leader.children(recursive=True):
            tree.setdefault(c.pid, c)
        live = [c for c in tree.values() if c.is_running()]
        try:
            used = sum(c.cpu_times().user for c in live)
        except psutil.NoSuchProcess:
            continue
        if len(live) >= n_children and used >= cpu_s:
            return tree
        time.sleep(0.1)
    p.kill()
    raise AssertionError(f"never busy: {len(tree)} children")


def _stop_and_check(p, tree, sig, group: bool, want_rc: int) -> str:
    for c in psutil.Process(p.pid).children(recursive=True):
        tree.setdefault(c.pid, c)
    if group:
        os.killpg(p.pid, sig)
    else:
        p.send_signal(sig)
    try:
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    gone, alive = psutil.wait_procs(list(tree.values()), timeout=10)
    for c in alive:
        c.kill()
    assert not alive, f"left behind: {[(c.pid, c.cmdline()[:5]) for c in alive]}"
    assert p.returncode == want_rc, err[-2000:]
    assert "Traceback" not in err, err[-3000:]
    return err


@pytest.mark.parametrize("sig,group,rc", [(signal.SIGINT, True, EXIT_SIGINT), (signal.SIGTERM, False, EXIT_SIGTERM)])
def test_sweep_local_pool_stops_with_its_workers(sig, group, rc):
    p = _start(["scenario", "sweep", SIX, "--runs", "40", "--workers", "2", "--no-progress"])
    tree = _busy_tree(p, 2, cpu_s=1.0)
    err = _stop_and_check(p, tree, sig, group, rc)
    assert ("interrupted" if sig == signal.SIGINT else "stopped (SIGTERM)") in err


def test_a_sweep_worker_dies_with_its_parent_even_on_sigkill():
    p = _start(["scenario", "sweep", SIX, "--runs", "40", "--workers", "2", "--no-progress"])
    tree = _busy_tree(p, 2, cpu_s=1.0)
    p.kill()
    p.wait(10)
    gone, alive = psutil.wait_procs(list(tree.values()), timeout=15)
    for c in alive:
        c.kill()
    assert not alive, "a worker outlived the sweep"


@pytest.mark.e2e
@pytest.mark.parametrize("sig,group,rc", [(signal.SIGINT, True, EXIT_SIGINT), (signal.SIGTERM, False, EXIT_SIGTERM)])
def test_sweep_dask_stops_its_local_cluster(sig, group, rc):
    pytest.importorskip("dask.distributed")
    p = _start(["scenario", "sweep", SIX, "--runs", "40", "--workers", "2", "--engine", "dask", "--no-progress"])
    tree = _busy_tree(p, 3, cpu_s=6.0)
    _stop_and_check(p, tree, sig, group, rc)


@pytest.mark.e2e
@pytest.mark.parametrize("sig,group,rc", [(signal.SIGINT, True, EXIT_SIGINT), (signal.SIGTERM, False, EXIT_SIGTERM)])
def test_full_stack_run_stops_its_companions_and_recorder(sig, group, rc, tmp_path):
    p = _start(["scenario", "run", OUTFIELD, "--full-stack", "--speedup", "2", "--tlog", tmp_path / "x.tlog"])
    tree = _busy_tree(p, 3, cpu_s=2.0)          # the recorder and both companions
    _stop_and_check(p, tree, sig, group, rc)
