"""``fcfca``: the project's command line (thin: parse, load, build, run).

Exit codes: 0 success, 1 the formation has no safe plan (``status: infeasible``),
2 bad input (the message names the key and the line); 130 / 143 stopped by Ctrl-C /
SIGTERM (every command's workers and child processes stopped first).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from fcfca_uav.core import ParameterError, plan
from fcfca_uav.core.formation_file import Formation, parse_formation
from fcfca_uav.inputs import InputFileError, exit_on_interrupt, int_range, read_text


def _plan_json(form: Formation, p) -> dict:
    ids = form.ids
    n = len(ids)
    clear = {}
    trans = {}
    rest = {}
    for i in range(n):
        for j in range(i + 1, n):
            key = f"{ids[i]}-{ids[j]}"
            clear[key] = round(float(p.evaluation.clearance_m[i, j]), 3)
            trans[key] = round(float(p.evaluation.transition_clearance_m[i, j]), 3)
            rest[key] = round(float(p.evaluation.restoration_clearance_m[i, j]), 3)
    return {
        "status": p.status.value,
        "mode": p.mode.value,
        "solver": p.solver.value,
        "collisions": [[ids[i], ids[j]] for i, j in p.forecast.collisions],
        "transition_m": {str(ids[i]): [round(float(x), 3) for x in p.transition_m[i]] for i in range(n)},
        "group_cost_m": None if not np.isfinite(p.group_cost_m) else round(float(p.group_cost_m), 3),
        "coordinated": [{"pair": [ids[c.pair[0]], ids[c.pair[1]]], "mover": ids[c.mover],
                         "cost_m": round(c.cost_m, 3)} for c in p.coordinated],
        "min_clearance_m": clear,
        "transition_clearance_m": trans,
        "restoration_clearance_m": rest,
        "restoration_fraction": round(float(p.evaluation.restoration_fraction), 6),
        "reason": p.reason,
        "strategy": p.strategy.value,
        "stages_m": [{str(ids[i]): [round(float(x), 3) for x in st[i]] for i in range(n)} for st in p.stages_m],
        "targets_m": ({str(ids[i]): [round(float(x), 3) for x in p.targets_m[i]] for i in range(n)}
                      if p.targets_m is not None else {}),
        "estimated_time_s": None if not np.isfinite(p.estimated_time_s) else round(float(p.estimated_time_s), 3),
        "digest": p.digest(),
    }


def _print_plan(form: Formation, p, out) -> None:
    ids = form.ids
    d = _plan_json(form, p)
    title = form.name or "formation"
    print(f"{title}: {len(ids)} vehicles, mode {d['mode']}, solver {d['solver']}", file=out)
    if d["collisions"]:
        print("forecast collisions: " + ", ".join(f"FC{a},{b}" for a, b in d["collisions"]), file=out)
    else:
        print("forecast collisions: none", file=out)
    if p.ok and p.strategy.value in ("rotation", "batches", "lanes"):
        print(f"plan in {len(p.stages_m)} stage{'s' if len(p.stages_m) > 1 else ''} ({d['strategy']}), "
              f"then the slots; estimated forming time {d['estimated_time_s']}", file=out)
        for k, st in enumerate(d["stages_m"], start=1):
            print(f"  stage {k} targets [north, east] m: "
                  + ", ".join(f"{vid}: ({v[0]:.1f}, {v[1]:.1f})" for vid, v in st.items()), file=out)
        if form.assignment == "free":
            print("  slots taken: " + ", ".join(f"{vid}: ({v[0]:.1f}, {v[1]:.1f})"
                                                for vid, v in d["targets_m"].items()), file=out)
    elif p.ok:
        if form.assignment == "free":
            print("slots taken: " + ", ".join(f"{vid}: ({v[0]:.1f}, {v[1]:.1f})"
                                              for vid, v in d["targets_m"].items()), file=out)
        for c in d["coordinated"]:
            print(f"  coordinate ({c['pair'][0]}, {c['pair'][1]}): move vehicle {c['mover']}, "
                  f"pair cost {c['cost_m']:.1f} m", file=out)
        print("transition vectors [north, east] m:", file=out)
        for vid, v in d["transition_m"].items():
            mark = "" if v != [0.0, 0.0] else "  (stays)"
            print(f"  vehicle {vid}: ({v[0]:.1f}, {v[1]:.1f}){mark}", file=out)
        if d["group_cost_m"] is not None:
            print(f"group cost: {d['group_cost_m']:.1f} m", file=out)
    else:
        print(f"status: INFEASIBLE — {p.reason}", file=out)
    legs = "legs before the last / last leg" if p.multi_stage else "transition / restoration"
    print(f"predicted minimum clearance per pair ({legs}) m:", file=out)
    ds = form.params.d_s_ij_m
    for i in range(len(ids)):
        for j in range(i + 1, len(ids)):
            key = f"{ids[i]}-{ids[j]}"
            flag = "" if p.evaluation.ok[i, j] else "  FAILS the check"

            print(f"  {key}: {d['transition_clearance_m'][key]:.1f} / "
                  f"{d['restoration_clearance_m'][key]:.1f}{flag}", file=out)
    print(f"status: {d['status']}", file=out)


def cmd_plan(args) -> int:
    path = Path(args.file)
    try:
        text = read_text(path)
    except InputFileError as exc:
        print(f"fcfca plan: {exc}", file=sys.stderr)
        return 2
    try:
        form = parse_formation(text, str(path))
        p = plan(form.positions_m, form.targets_m, form.params, mode=args.mode, solver=args.solver,
                 seed=args.seed, assignment=form.assignment)
    except ParameterError as exc:
        print(f"fcfca plan: {path}: {exc}", file=sys.stderr)
        return 2
    if args.json:
        json.dump(_plan_json(form, p), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        _print_plan(form, p, sys.stdout)
    return 0 if p.ok else 1


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="fcfca", description="Formation collision forecast and coordination")
    sub = ap.add_subparsers(dest="command", required=True)
    pp = sub.add_parser("plan", help="forecast and coordinate a new target configuration")
    pp.add_argument("file", help="formation file (TOML): [params] and [[vehicle]] entries")
    pp.add_argument("--json", action="store_true", help="print one JSON object")
    pp.add_argument("--solver", choices=["default", "ga", "grid"], default="default")
    pp.add_argument("--mode", choices=["safe", "paper"], default="safe")
    pp.add_argument("--seed", type=int_range(0), default=0, help="seed of the genetic algorithm")
    pp.set_defaults(func=cmd_plan)
    from .scenario import cli as scenario_cli
    scenario_cli.add_parser(sub)
    return ap


def _main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


#: Ctrl-C / SIGTERM: every command's cleanup runs, then exit 130 / 143 without a traceback
main = exit_on_interrupt(_main, "fcfca")


if __name__ == "__main__":
    sys.exit(main())
