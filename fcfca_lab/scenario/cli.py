"""``fcfca scenario run|compare|sweep|faults``: thin — parse, load, build, run, print.

``run`` flies the scenario with companion cores in process by default
(:mod:`.companion_run`); ``--engine guidance`` flies the formation-wide guidance step
(:mod:`.runner`), ``--full-stack`` the real processes (:mod:`.fullstack`).

Exit codes: 0 success; 1 the run did not achieve its goal (not formed, a breach of
d_s, no safe plan; for a sweep: any FCFCA breach; for the fault matrix: any run not
ok); 2 bad input (the message names the key and the line); 3 a component of the full
stack is missing or does not start, or the companions did not fly the scenario (one
never engaged its autopilot, or lost it).
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import replace

from fcfca_uav.core import ParameterError
from fcfca_uav.inputs import InputFileError, count, int_range, positive_float, read_text

#: the full stack's speedup: K in (0, 100] or ``auto`` (measured, :mod:`.calibrate`)
SPEEDUP_MAX = 100.0
#: what flies an in-process run: companion cores (default of ``run``) or the guidance step
ENGINES = ("companions", "guidance")
#: how the summary names what flew the run (RunResult.engine)
ENGINE_TEXT = {"companions": "companion cores in process", "guidance": "guidance step in process",
               "full-stack": "full stack"}


def _speedup(text: str):
    if text == "auto":
        return text
    return positive_float(SPEEDUP_MAX)(text)


_speedup.__name__ = "speedup"


def _load(path: str, prog: str):
    try:
        text = read_text(path)
    except InputFileError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return None, None
    from .loader import parse_scenario

    try:
        return parse_scenario(text, path), text
    except ParameterError as exc:
        print(f"{prog}: {path}: {exc}", file=sys.stderr)
        return None, None


def _check_duration(sc, duration_s: float | None) -> None:
    """``--duration`` must leave the run its first event: a run that ends before it has
    nothing to measure (the file's own duration_s is checked by the loader)."""
    if duration_s is None or not sc.events:
        return
    ev = sc.events[0]
    if duration_s <= ev.t_s:
        raise ParameterError("--duration", f"{duration_s:g} s ends before the first event ({ev.label}, at "
                                           f"t = {ev.t_s:g} s): nothing to measure; give more than {ev.t_s:g} s")


def _swap(sc, arg: str | None):
    if not arg:
        return sc
    from .sweep import with_swap

    try:
        a, b = (int(x) for x in arg.split(","))
    except ValueError:
        raise ParameterError("--swap", f"must be two vehicle ids like 2,5, got {arg!r}") from None
    for v in (a, b):
        if v not in sc.ids:
            raise ParameterError("--swap", f"unknown vehicle id {v} (ids: {list(sc.ids)})")
    return with_swap(sc, (a, b))


def _print_metrics(m, res, out, sysids: dict[int, int] | None = None) -> None:
    """The run's summary; vehicles by the file's ids, the autopilot's sysid beside them
    when the run had autopilots (``sysids``), as the ground station names them."""
    from .plots import vehicle_name

    def v(vid):
        return vehicle_name(vid, sysids)

    print(f"{res.scenario.name}: {res.algorithm.value}, seed {res.seed}, {ENGINE_TEXT.get(res.engine, res.engine)}, "
          f"{res.t_s[-1]:.0f} s simulated in {res.wall_s:.2f} s wall "
          f"({res.t_s[-1] / max(res.wall_s, 1e-9):.0f}x real time)", file=out)
    if res.engaged_s is not None:
        print(f"companions engaged: every one by t = {res.engaged_s:.1f} s", file=out)
    print(f"event: {m.event_label} at t = {m.event_t_s:g} s", file=out)
    if m.infeasible:
        print(f"plan: INFEASIBLE — {m.infeasible} (not flown; slots kept)", file=out)
    if m.forecast_pairs:
        print("forecast collisions: " + ", ".join(f"FC{a}{b}" for a, b in m.forecast_pairs), file=out)
    if m.staged:
        from .metrics import stages_text

        head, lines = stages_text(m)
        print(f"plan in stages [north, east] (m): {head}", file=out)
        for ln in lines:
            print(f"  {ln}", file=out)
    elif m.transition_m:
        print("transition vectors: " + ", ".join(f"Δc{k} = ({v[0]:.1f}, {v[1]:.1f})" for k, v in m.transition_m.items())
              + ("" if m.group_cost_m is None else f"; group cost {m.group_cost_m:.1f} m"), file=out)
    print("formed after: " + (f"{m.forming_time_s:.1f} s" if m.formed else "NOT FORMED"), file=out)
    print(f"minimum distance: {m.min_distance_m:.1f} m ({v(m.min_pair[0])} - {v(m.min_pair[1])} at "
          f"{m.min_t_s - m.event_t_s:.1f} s after the event)", file=out)
    print(f"breaches of d_s: {len(m.breaches)}", file=out)
    for b in m.breaches:
        print(f"  {b.start_s - m.event_t_s:.1f}–{b.end_s - m.event_t_s:.1f} s {v(b.pair[0])} - {v(b.pair[1])} "
              f"min {b.min_distance_m:.1f} m, depth {b.depth_m:.1f} m", file=out)
    print(f"chain effect: {len(m.chain)}" + ("" if not m.chain else " (" + ", ".join(
        f"FC{c.pair[0]}{c.pair[1]} at {c.first_s - m.event_t_s:.1f} s" for c in m.chain) + ")"), file=out)
    print(f"control effort: {m.control_effort_mps:.0f} m/s; peak lateral overload {m.peak_lateral_g:.2f} g "
          f"({v(m.peak_lateral_vehicle)})", file=out)


def cmd_run(args) -> int:
    prog = "fcfca scenario run"
    sc, text = _load(args.file, prog)
    if sc is None:
        return 2
    try:
        sc = _swap(sc, args.swap)
        _check_duration(sc, args.duration)
        if args.speedup is not None and not args.full_stack:
            raise ParameterError("--speedup", "paces the full stack; the in-process run goes as fast as it can")
        if (args.autopilot != "sitl" or args.ardupilot_dir) and not args.full_stack:
            raise ParameterError("--autopilot", "chooses the full stack's autopilots: add --full-stack")
        if args.engine is not None and args.full_stack:
            raise ParameterError("--engine", "chooses what flies the in-process run; --full-stack flies the "
                                             "processes: give one of them")
        if args.full_stack:
            from .fullstack import FullStackUnavailable, run_full_stack

            speedup = args.speedup or 1.0
            auto = speedup == "auto"
            if auto:
                from .calibrate import K_MIN, calibrate

                cal = calibrate(sc)
                print(f"{prog}: {cal.line()}", file=sys.stderr, flush=True)
                speedup = cal.speedup
            while True:
                try:
                    res = run_full_stack(sc, args.algorithm, args.seed, speedup=speedup,
                                         tlog=args.tlog, duration_s=args.duration, autopilot=args.autopilot,
                                         ardupilot_dir=args.ardupilot_dir)
                    break
                except FullStackUnavailable as exc:
                    if auto and "starved" in str(exc) and speedup / 2 >= K_MIN:
                        speedup /= 2     # measured, yet the machine got busier: once more, slower
                        auto = False
                        print(f"{prog}: --full-stack: {exc}; flying once more at --speedup {speedup:g}",
                              file=sys.stderr, flush=True)
                        continue
                    print(f"{prog}: --full-stack: {exc}", file=sys.stderr)
                    return 3
            res = replace(res, engine="full-stack")
        elif args.engine == "guidance":
            from .runner import run

            res = run(sc, args.algorithm, args.seed, args.duration)
        else:
            from .companion_run import CompanionRunError, run_companions

            try:
                res = run_companions(sc, args.algorithm, args.seed, args.duration)
            except CompanionRunError as exc:
                print(f"{prog}: {exc}", file=sys.stderr)
                return 3
        from .metrics import compute

        m = compute(res)
    except ParameterError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    if args.json:
        from .compare import to_json, Comparison

        d = to_json(Comparison(sc, res.seed, (res, m), (res, m)))["fcfca"]
        json.dump({"scenario": sc.name, "algorithm": res.algorithm.value, "seed": res.seed, "engine": res.engine,
                   "engaged_s": None if res.engaged_s is None else round(res.engaged_s, 3), **d},
                  sys.stdout, indent=2)
        sys.stdout.write("\n")
    # the full stack's autopilots: vehicle k of the file is sysid k + 1 (fullstack.py)
    sysids = {vid: k + 1 for k, vid in enumerate(sc.ids)} if args.full_stack else None
    if not args.json:
        _print_metrics(m, res, sys.stdout, sysids)
        if sysids:
            print("autopilots: " + ", ".join(f"v{v} = sysid {s}" for v, s in sysids.items()), file=sys.stdout)
    if args.plot:
        from .plots import plot_compare

        print(f"plot: {plot_compare([(res, m)], args.plot, sysids)}")
    return 0 if (m.formed and not m.breaches and not m.infeasible) else 1


def cmd_compare(args) -> int:
    prog = "fcfca scenario compare"
    sc, _ = _load(args.file, prog)
    if sc is None:
        return 2
    from .compare import compare, render, to_json

    try:
        sc = _swap(sc, args.swap)
        _check_duration(sc, args.duration)
        from .companion_run import CompanionRunError

        try:
            cmp = compare(sc, args.seed, args.duration, engine=args.engine)
        except CompanionRunError as exc:
            print(f"{prog}: {exc}", file=sys.stderr)
            return 3
    except ParameterError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    if args.json:
        json.dump(to_json(cmp), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        render(cmp)
    if args.plot:
        from .plots import plot_compare

        print(f"plot: {plot_compare([cmp.fcfca, cmp.baseline], args.plot)}")
    f = cmp.fcfca[1]
    return 0 if (f.formed and not f.breaches and not f.chain and not f.infeasible) else 1


def cmd_sweep(args) -> int:
    prog = "fcfca scenario sweep"
    sc, text = _load(args.file, prog)
    if sc is None:
        return 2
    from .sweep import render_sweep, sweep, sweep_json

    try:
        _check_duration(sc, args.duration)
        rep = sweep(text, args.file, args.runs, seed0=args.seed0, algorithms=tuple(args.algorithms.split(",")),
                    random_swaps=not args.file_events, engine=args.executor, workers=args.workers,
                    scheduler=args.scheduler, duration_s=args.duration, progress=not args.no_progress)
    except ParameterError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    if args.json:
        json.dump(sweep_json(rep), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        render_sweep(rep, args.file)
    if args.plot:
        from .sweep import plot_sweep

        print(f"plot: {plot_sweep(rep, args.plot)}")
    fs = [r for r in rep.results if r.algorithm == "fcfca" and not r.infeasible]
    return 0 if not any(r.breaches for r in fs) else 1


def cmd_faults(args) -> int:
    from .faultmatrix import SIX_SCALED, full_matrix, in_process_matrix, quick_matrix, render, run_matrix
    from .shipped import ShippedFileMissing, shipped_file

    try:
        shipped_file(SIX_SCALED)
    except ShippedFileMissing as exc:
        print(f"fcfca scenario faults: {exc}", file=sys.stderr)
        return 2
    faults = quick_matrix() if args.quick else in_process_matrix() if args.in_process else full_matrix()
    if args.only:
        kinds = {f.kind for f in faults}
        want = [k.strip() for k in args.only.split(",") if k.strip()]
        bad = [k for k in want if k not in kinds]
        if bad or not want:
            print(f"fcfca scenario faults: --only: unknown fault kind {', '.join(bad) or repr(args.only)} "
                  f"(kinds: {', '.join(sorted(kinds))})", file=sys.stderr)
            return 2
        faults = [f for f in faults if f.kind in want]
    if not (math.isfinite(args.speedup) and 0 < args.speedup <= 10):
        print(f"fcfca scenario faults: --speedup: must be in (0, 10], got {args.speedup!r}", file=sys.stderr)
        return 2
    progress = None if args.json else (lambda m: print(m, file=sys.stderr, flush=True))
    try:
        if args.in_process:
            from .faults_in_process import run_matrix_in_process

            res = run_matrix_in_process(faults, seed=args.seed, progress=progress)
        else:
            res = run_matrix(faults, jobs=args.jobs, speedup=args.speedup, seed=args.seed, workdir=args.workdir,
                             progress=progress)
    except (ValueError, RuntimeError) as exc:
        print(f"fcfca scenario faults: {exc}", file=sys.stderr)
        return 3
    if args.json:
        json.dump([r.as_dict() for r in res], sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        render(res)
    return 0 if all(r.ok for r in res) else 1


def cmd_shipped(args) -> int:
    from .shipped import shipped_dir, shipped_files

    names = shipped_files()
    if not names:
        print(f"fcfca scenario shipped: no scenario files in {shipped_dir()} (this installation lacks "
              "them; reinstall fcfca-uav)", file=sys.stderr)
        return 2
    for name in names:
        print(shipped_dir() / name)
    return 0


def add_parser(sub) -> None:
    """Add ``scenario`` and its subcommands to the ``fcfca`` subparsers."""
    sp = sub.add_parser("scenario", help="run scenario files: one run, FCFCA vs baseline, Monte Carlo")
    ss = sp.add_subparsers(dest="scenario_command", required=True)

    r = ss.add_parser("run", help="fly a scenario (companion cores in process by default, faster than real time)")
    r.add_argument("file", help="scenario file (TOML), e.g. scenarios/six_missile_swap.toml")
    r.add_argument("--engine", choices=ENGINES, default=None,
                   help="in process: companions (default: one companion core per vehicle and simulated "
                        "autopilots, the formation network in memory) or guidance (one formation-wide "
                        "guidance step on the vehicle dynamics, several times faster)")
    r.add_argument("--algorithm", choices=["fcfca", "baseline"], default=None, help="override the file's algorithm")
    r.add_argument("--seed", type=int_range(0), default=None, help="override the file's seed")
    r.add_argument("--duration", type=positive_float(), default=None, help="override duration_s (simulated seconds)")
    r.add_argument("--swap", default=None, metavar="A,B", help="replace the first event by swapping vehicles A and B")
    r.add_argument("--full-stack", action="store_true",
                   help="simulated autopilots + companion processes + ground station over MAVLink on loopback")
    r.add_argument("--speedup", type=_speedup, default=None, metavar="K",
                   help="full stack: run K times faster than real time, K in (0, 100]; auto: the speedup this "
                        "machine holds now, measured before the run")
    r.add_argument("--autopilot", choices=["sitl", "ardupilot-sitl"], default="sitl",
                   help="full stack: the autopilots: sitl (the built-in simulator, default) or ardupilot-sitl "
                        "(ArduPilot's own SITL binaries: arducopter / arduplane)")
    r.add_argument("--ardupilot-dir", default=None, metavar="DIR",
                   help="--autopilot ardupilot-sitl: the binaries' directory (default $FCFCA_ARDUPILOT_SITL, "
                        "else ../shared/ardupilot-sitl beside the checkout)")
    r.add_argument("--tlog", default=None, help="full stack: where the ground station records (default: a new temporary directory)")
    r.add_argument("--plot", default=None, metavar="PNG", help="write the run's plots")
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=cmd_run)

    c = ss.add_parser("compare", help="FCFCA and the baseline on the same seed, with the paper's figures")
    c.add_argument("file")
    c.add_argument("--engine", choices=ENGINES, default="guidance",
                   help="guidance (default: the formation-wide guidance step) or companions (companion cores "
                        "and simulated autopilots in process, several times slower)")
    c.add_argument("--seed", type=int_range(0), default=None)
    c.add_argument("--duration", type=positive_float(), default=None)
    c.add_argument("--swap", default=None, metavar="A,B")
    c.add_argument("--plot", default=None, metavar="PNG", help="write the comparison figure (paper Figs. 5–8)")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_compare)

    w = ss.add_parser("sweep", help="Monte Carlo over noise seeds and random swaps, all cores")
    w.add_argument("file")
    w.add_argument("--runs", type=count, required=True, help="number of seeds (each flown by every algorithm)")
    w.add_argument("--seed0", type=int_range(0), default=0, help="first seed (runs use seed0 .. seed0+runs-1)")
    w.add_argument("--algorithms", default="fcfca,baseline")
    w.add_argument("--file-events", action="store_true", help="fly the file's events instead of random swaps")
    # --executor says where the runs go; `run` and `compare` use --engine for what flies a run
    # (companion cores or the guidance step: a sweep always flies the guidance step). The old
    # spelling --engine stays accepted here so scripts written against it keep working.
    w.add_argument("--executor", "--engine", dest="executor", choices=["local", "dask", "serial"], default="local",
                   help="where the runs go: local, one process per core (default); dask, a dask.distributed "
                        "cluster; serial, this process (--engine is the old name of this option)")
    w.add_argument("--workers", type=int_range(1, 1024), default=None, help="processes (local) or local-cluster workers (dask)")
    w.add_argument("--scheduler", default=None, help="dask scheduler address (tcp://host:8786); default a local cluster")
    w.add_argument("--duration", type=positive_float(), default=None)
    w.add_argument("--no-progress", action="store_true")
    w.add_argument("--plot", default=None, metavar="PNG", help="write the forming-time histograms")
    w.add_argument("--json", action="store_true")
    w.set_defaults(func=cmd_sweep)

    f = ss.add_parser("faults", help="the fault matrix over the six-vehicle swap, full stack (docs/faults.md)")
    f.add_argument("--quick", action="store_true",
                   help="one companion kill, the ground station kill, loss + latency, frozen telemetry")
    f.add_argument("--jobs", type=int, default=1, choices=[1, 2], help="runs at a time (default 1)")
    f.add_argument("--speedup", type=positive_float(10.0), default=2.0, help="fleet speedup = companions' time scale")
    f.add_argument("--seed", type=int_range(0), default=1)
    f.add_argument("--workdir", default=None, help="keep every run's logs here (default a new temporary directory)")
    f.add_argument("--only", default=None, metavar="KIND[,KIND]",
                   help="only these fault kinds (none, kill_companion, kill_gcs, net_loss_latency, freeze_telemetry, "
                        "kill_reform; in process also kill_reform_fixed_wing)")
    f.add_argument("--in-process", action="store_true",
                   help="companion cores and simulated autopilots in this process, seeded, no sockets "
                        "(--speedup, --jobs and --workdir do not apply)")
    f.add_argument("--json", action="store_true")
    f.set_defaults(func=cmd_faults)

    h = ss.add_parser("shipped", help="the scenario and formation files shipped with the package, one path a line")
    h.set_defaults(func=cmd_shipped)
