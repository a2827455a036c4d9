"""Monte Carlo sweeps: many seeds (random noise, random swaps), both algorithms, all cores.

Every run is independent and fully determined by ``(scenario text, seed, swap)``, so
a run can be repeated alone: the report names the worst case's seed and swap, and
``fcfca scenario run FILE --seed S --swap A,B`` flies it again.

Engines: ``"local"`` (default) uses a :class:`multiprocessing.pool.Pool` with one
worker per core (no extra dependency); ``"dask"`` submits the same pure function to a
``dask.distributed`` cluster (``pip install 'fcfca-uav[distributed]'``; give a
scheduler address, or a local cluster is started); ``"serial"`` runs in the calling
process (tests, debugging).

Ctrl-C (or SIGTERM, which the CLI turns into the same KeyboardInterrupt) stops a sweep
at once: the local pool's workers ignore SIGINT (a terminal sends it to the whole
process group; the sweep, not each worker, decides) and are terminated with the pool,
queued runs are dropped; a worker whose parent is gone (killed with SIGKILL) exits by
itself within half a second. With dask, every pending future is cancelled and the
local cluster closed. ``multiprocessing.Pool`` rather than ``ProcessPoolExecutor``:
the executor's shutdown waits for the running runs and has no public way to stop its
workers.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import multiprocessing
import os
import signal
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from fcfca_uav.core import ParameterError
from .loader import Event, Scenario, parse_scenario
from .metrics import compute
from .runner import run


@dataclass(frozen=True)
class RunSummary:
    """What a sweep keeps of one run (small and picklable)."""

    seed: int
    algorithm: str
    swap: tuple[int, int] | None       # vehicle ids, None when the file's events were flown
    formed: bool
    forming_time_s: float | None
    min_distance_m: float
    min_pair: tuple[int, int]
    breaches: int
    worst_depth_m: float
    chain_effect: int
    approach_retreat: int
    control_effort_mps: float
    peak_lateral_g: float
    infeasible: str = ""


@functools.lru_cache(maxsize=8)
def _parse(text: str, source: str) -> Scenario:
    return parse_scenario(text, source)


def with_swap(sc: Scenario, swap: tuple[int, int]) -> Scenario:
    """The scenario with its first event replaced by the exchange of two vehicles' slots."""
    if not sc.events:
        raise ParameterError("event", "a random swap needs a first [[event]] to take the time from")
    a, b = (sc.index_of(v) for v in swap)
    tg = sc.slots_m.copy()
    tg[[a, b]] = tg[[b, a]]
    ev = Event(sc.events[0].t_s, "swap", f"swap v{swap[0]} and v{swap[1]}", tg, (a, b))
    return dataclasses.replace(sc, events=(ev,))


def random_swap(sc: Scenario, seed: int) -> tuple[int, int]:
    """A pair of vehicle ids drawn from the seed (its own stream, not the air's)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5157A9]))
    i, j = sorted(rng.choice(sc.n, size=2, replace=False).tolist())
    return sc.ids[i], sc.ids[j]


def run_one(text: str, source: str, seed: int, algorithm: str, swap: tuple[int, int] | None,
            duration_s: float | None = None) -> RunSummary:
    """One run of a sweep: pure function of its arguments (what the workers execute)."""
    sc = _parse(text, source)
    if swap is not None:
        sc = with_swap(sc, swap)
    res = run(sc, algorithm, seed, duration_s)
    m = compute(res)
    return RunSummary(seed, algorithm, swap, m.formed, m.forming_time_s, m.min_distance_m, m.min_pair,
                      m.breach_count, m.worst_breach_depth_m, m.chain_effect_count,
                      sum(m.approach_retreat.values()), m.control_effort_mps, m.peak_lateral_g,
                      m.infeasible)


def _run_job(job: tuple) -> RunSummary:
    return run_one(*job)


def _watch_parent(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(0.5)
    os._exit(1)            # the sweep is gone: nobody wants this run


def _worker_init(parent_pid: int) -> None:
    """A local-pool worker: SIGINT ignored (the sweep stops the pool), SIGTERM kills
    (the pool's terminate), and no life after its parent."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True, name="parent-watch").start()


class _signals_deferred:
    """Within the block, SIGINT and SIGTERM are only recorded (``pending``: the exception
    each would have raised); the caller raises the first once it can clean up."""

    def __enter__(self) -> list:
        self.pending: list[BaseException] = []
        self.old = {}
        if threading.current_thread() is not threading.main_thread():
            return self.pending
        for sig in (signal.SIGINT, signal.SIGTERM):
            self.old[sig] = signal.signal(sig, self._record)
        return self.pending

    def _record(self, signum, frame) -> None:
        from fcfca_uav.inputs import Interrupted

        self.pending.append(KeyboardInterrupt() if signum == signal.SIGINT else Interrupted())

    def __exit__(self, *exc) -> None:
        for sig, h in self.old.items():
            signal.signal(sig, h)


def _stop_dask(client, cluster, futs) -> None:
    """Stop a dask sweep now: our own local cluster's worker processes are killed (a
    graceful close waits for the running runs); on a scheduler given by address, the
    sweep's futures are cancelled and its workers stay up for others."""
    import contextlib
    import logging

    logging.getLogger("distributed").setLevel(logging.CRITICAL)   # no noise about cancelled tasks
    if cluster is not None:
        for w in list(getattr(cluster, "workers", {}).values()):
            pid = getattr(getattr(w, "process", None), "pid", None)
            if pid:
                with contextlib.suppress(OSError):
                    os.kill(pid, signal.SIGKILL)
    else:
        with contextlib.suppress(Exception):
            client.cancel(futs, force=True)
    for close in (client.close, getattr(cluster, "close", None)):
        if close is not None:
            with contextlib.suppress(Exception):
                close(timeout=1)


@dataclass
class SweepReport:
    scenario: str
    runs: int
    engine: str
    workers: int
    wall_s: float
    results: list[RunSummary] = field(default_factory=list)

    def of(self, algorithm: str) -> list[RunSummary]:
        return [r for r in self.results if r.algorithm == algorithm]

    def stats(self, algorithm: str) -> dict:
        rs = self.of(algorithm)
        flown = [r for r in rs if not r.infeasible]
        ft = np.array([r.forming_time_s for r in flown if r.formed], float)
        out = {
            "runs": len(rs),
            "infeasible": sum(1 for r in rs if r.infeasible),
            "formed": int(len(ft)),
            "breach_runs": sum(1 for r in flown if r.breaches),
            "breach_rate": (sum(1 for r in flown if r.breaches) / len(flown)) if flown else math.nan,
            "chain_runs": sum(1 for r in flown if r.chain_effect),
            "min_distance_m": min((r.min_distance_m for r in flown), default=math.nan),
        }
        for q, name in ((0.0, "min"), (0.5, "median"), (0.9, "p90"), (1.0, "max")):
            out[f"forming_{name}_s"] = float(np.quantile(ft, q)) if len(ft) else math.nan
        out["forming_mean_s"] = float(ft.mean()) if len(ft) else math.nan
        out["forming_times_s"] = ft
        worst = None
        for r in flown:      # worst: deepest breach, else closest approach, else slowest/unformed
            key = (r.worst_depth_m, -r.min_distance_m, math.inf if not r.formed else r.forming_time_s)
            if worst is None or key > worst[0]:
                worst = (key, r)
        out["worst"] = worst[1] if worst else None
        return out


def _jobs(text: str, source: str, runs: int, seed0: int, algorithms, random_swaps: bool,
          sc: Scenario):
    jobs = []
    for k in range(runs):
        seed = seed0 + k
        swap = random_swap(sc, seed) if random_swaps else None
        for alg in algorithms:
            jobs.append((text, source, seed, alg, swap))
    return jobs


def sweep(text: str, source: str, runs: int, *, seed0: int = 0, algorithms=("fcfca", "baseline"),
          random_swaps: bool = True, engine: str = "local", workers: int | None = None,
          scheduler: str | None = None, duration_s: float | None = None, progress: bool = True) -> SweepReport:
    """Run ``runs`` seeds × ``algorithms`` and collect :class:`RunSummary` rows."""
    from tqdm import tqdm

    if runs < 1:
        raise ParameterError("runs", f"must be >= 1, got {runs}")
    sc = _parse(text, source)
    jobs = _jobs(text, source, runs, seed0, algorithms, random_swaps, sc)
    t0 = time.perf_counter()
    bar = tqdm(total=len(jobs), desc=f"sweep {sc.name}", unit="run", disable=not progress, leave=False)
    results: list[RunSummary] = []
    try:
        nw = _run_jobs(jobs, duration_s, engine, workers, scheduler, results, bar)
    finally:
        bar.close()
    results.sort(key=lambda r: (r.seed, r.algorithm))
    return SweepReport(sc.name, runs, engine, nw, time.perf_counter() - t0, results)


def _run_jobs(jobs, duration_s, engine, workers, scheduler, results, bar) -> int:
    """Run every job on ``engine``, appending to ``results``; the number of workers."""
    if engine == "serial":
        for j in jobs:
            results.append(run_one(*j, duration_s))
            bar.update()
        return 1
    if engine == "local":
        nw = workers or os.cpu_count() or 1
        pool = multiprocessing.Pool(nw, initializer=_worker_init, initargs=(os.getpid(),))
        try:
            for r in pool.imap_unordered(_run_job, [(*j, duration_s) for j in jobs]):
                results.append(r)
                bar.update()
            pool.close()
        except BaseException:          # Ctrl-C, SIGTERM, a failed run: stop every worker now
            pool.terminate()
            raise
        finally:
            pool.join()
        return nw
    if engine == "dask":
        try:
            from dask.distributed import Client, LocalCluster, as_completed as das_completed
        except ImportError:
            raise ParameterError("engine", "dask is not installed: pip install 'fcfca-uav[distributed]'") from None
        cluster = None
        with _signals_deferred() as pending:   # a cluster half started cannot be stopped: start it whole
            try:
                if scheduler:
                    client = Client(scheduler)
                else:
                    cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                                           processes=True, dashboard_address=None)
                    client = Client(cluster)
            except Exception:
                if pending:     # Ctrl-C reached the starting workers too (one process group)
                    raise pending[0] from None
                raise
        if pending:
            _stop_dask(client, cluster, [])
            raise pending[0]
        futs = []
        try:
            nw = len(client.scheduler_info().get("workers", {})) or (workers or 1)
            futs = [client.submit(run_one, *j, duration_s, pure=True) for j in jobs]
            for f in das_completed(futs):
                results.append(f.result())
                bar.update()
        except BaseException:
            _stop_dask(client, cluster, futs)
            raise
        client.close()
        if cluster is not None:
            cluster.close()
        return nw
    raise ParameterError("engine", f"must be local, dask or serial, got {engine!r}")


def render_sweep(rep: SweepReport, file_arg: str, file=None) -> None:
    """Print the sweep's summary (rich): breach rate, forming times, worst case with its seed."""
    from rich.console import Console
    from rich.table import Table

    con = Console(file=file, width=160)
    algs = sorted({r.algorithm for r in rep.results}, key=lambda a: (a != "fcfca", a))
    t = Table(title=f"sweep {rep.scenario}: {rep.runs} seeds × {len(algs)} algorithms, "
                    f"{rep.engine} engine, {rep.workers} workers, {rep.wall_s:.1f} s wall")
    t.add_column("")
    for a in algs:
        t.add_column(a)
    st = {a: rep.stats(a) for a in algs}

    def row(label, fn):
        t.add_row(label, *[fn(st[a]) for a in algs])

    f1 = lambda x: "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.1f}"
    row("runs flown / no safe plan", lambda s: f"{s['runs'] - s['infeasible']} / {s['infeasible']}")
    row("breach rate (runs with d < d_s)", lambda s: "—" if math.isnan(s["breach_rate"]) else
        f"{100 * s['breach_rate']:.1f} % ({s['breach_runs']})")
    row("runs with a chain effect", lambda s: str(s["chain_runs"]))
    row("formed", lambda s: f"{s['formed']} of {s['runs'] - s['infeasible']}")
    row("forming time min / median / p90 / max (s)",
        lambda s: " / ".join(f1(s[f"forming_{k}_s"]) for k in ("min", "median", "p90", "max")))
    row("forming time mean (s)", lambda s: f1(s["forming_mean_s"]))
    row("closest approach over all runs (m)", lambda s: f1(s["min_distance_m"]))
    con.print(t)
    for a in algs:
        w = st[a]["worst"]
        if w is None:
            continue
        swap = f" --swap {w.swap[0]},{w.swap[1]}" if w.swap else ""
        ft = f"formed after {w.forming_time_s:.1f} s" if w.formed else "not formed"
        con.print(f"worst {a}: seed {w.seed}{' swap v%d-v%d' % w.swap if w.swap else ''}: min distance "
                  f"{w.min_distance_m:.1f} m (v{w.min_pair[0]}-v{w.min_pair[1]}), {w.breaches} breaches "
                  f"(deepest {w.worst_depth_m:.1f} m), {ft}; rerun: "
                  f"fcfca scenario run {file_arg} --algorithm {a} --seed {w.seed}{swap}")
    inf = [r for r in rep.results if r.infeasible and r.algorithm == "fcfca"]
    if inf:
        con.print(f"no safe plan (not flown) for {len(inf)} runs, e.g. seed {inf[0].seed}"
                  f"{' swap v%d-v%d' % inf[0].swap if inf[0].swap else ''}: {inf[0].infeasible}")


def sweep_json(rep: SweepReport) -> dict:
    algs = sorted({r.algorithm for r in rep.results})
    out = {"scenario": rep.scenario, "runs": rep.runs, "engine": rep.engine, "workers": rep.workers,
           "wall_s": rep.wall_s, "stats": {}, "results": [dataclasses.asdict(r) for r in rep.results]}
    for a in algs:
        s = dict(rep.stats(a))
        s["forming_times_s"] = [float(x) for x in s["forming_times_s"]]
        s["worst"] = dataclasses.asdict(s["worst"]) if s["worst"] else None
        out["stats"][a] = s
    return out


def plot_sweep(rep: SweepReport, path) -> str:
    """Histogram of forming times per algorithm (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5), constrained_layout=True)
    for a, col in (("fcfca", "tab:blue"), ("baseline", "tab:red")):
        s = rep.stats(a) if rep.of(a) else None
        if not s:
            continue
        if len(s["forming_times_s"]):
            ax[0].hist(s["forming_times_s"], bins=30, alpha=0.6, color=col, label=f"{a} (n = {s['formed']})")
        md = [r.min_distance_m for r in rep.of(a) if not r.infeasible]
        ax[1].hist(md, bins=30, alpha=0.6, color=col, label=a)
    ax[0].set_xlabel("forming time after the event (s)"); ax[0].legend()
    ax[1].set_xlabel("minimum pairwise distance of the run (m)"); ax[1].legend()
    fig.suptitle(f"sweep {rep.scenario}: {rep.runs} seeds")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
