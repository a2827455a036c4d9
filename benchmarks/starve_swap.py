"""The six-missile swap under a CPU hog, measured (issue 13 item 1): what happens in a run.

Flies ``tests/companion/harness.py``'s :func:`six_missile_swap` (six real companion
processes, the simulator over UDP on loopback, 2x real time) ``--runs`` times with one
busy process per core (``--no-hog`` to compare on the machine as it is), and prints for
each run, from the simulator's ground truth and the companions' event logs:

* the smallest true distance, its pair and time, and the ticks below d_s;
* the simulator's pace (achieved x of 2x) and its fall-backs (count, simulated s);
* per vehicle the time held during the transition, and how far apart in formation
  time the vehicles entered and left each formation-wide hold (the onset skew);
* the largest deviation of a true position from the checked transition path: the
  plan's straight legs from the snapshot to target + delta at one common progress
  (formation-centred, the least-squares common progress of the true positions, as
  ``core.guidance.path_tracking`` computes it), and the clearance the checked paths
  had at the progress of the closest approach.

``--analyze DIR`` re-reads a run directory kept by an earlier run (``truth.npz`` and
the ``v*.events``). Run::

    .venv/bin/python benchmarks/starve_swap.py --runs 3
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "companion"))

from harness import CpuHog, six_missile_swap  # noqa: E402


def _events(run_dir: Path) -> dict[int, list[dict]]:
    out = {}
    for f in sorted(run_dir.glob("v*.events")):
        rows = [json.loads(line) for line in f.read_text().splitlines() if line.strip()]
        if rows:
            out[rows[0]["id"]] = rows
    return out


def _hold_intervals(rows: list[dict]) -> list[tuple[float, float]]:
    iv, start = [], None
    for r in rows:
        if r["event"] == "hold" and start is None:
            start = r["t_s"]
        elif r["event"] == "hold_released" and start is not None:
            iv.append((start, r["t_s"]))
            start = None
    return iv


def analyze(run_dir: Path, d_s_m: float = 650.0) -> dict:
    tr = np.load(run_dir / "truth.npz")
    t_sim, pos = tr["t_s"], tr["pos_m"]
    ids = [int(v) for v in tr["ids"]]
    ev = _events(run_dir)
    ann = [r for vid in ids for r in ev[vid] if r["event"] == "plan_announced"][-1]["details"]
    started = {vid: [r for r in ev[vid] if r["event"] == "plan_started"] for vid in ids}
    restore = {vid: [r for r in ev[vid] if r["event"] == "restore"] for vid in ids}
    t_start_f = ann["t_start"]
    t_restore_f = min(r[-1]["t_s"] for r in restore.values() if r) if all(restore.values()) else np.inf
    # simulated time of a formation time: the simulator's Unix time is unix0 + t_sim / 2 and
    # formation = 2 x Unix, so formation = c + t_sim, with c from the first autopilot_clock
    # event (unix_s at boot_s; the vehicles boot with the fleet, so boot s = simulated s)
    clk = [r for r in ev[ids[0]] if r["event"] == "autopilot_clock" and "unix_s" in r["details"]]
    d = clk[0]["details"]
    c = 2.0 * d["unix_s"] - d["boot_s"]
    to_sim = lambda f: f - c                             # noqa: E731
    x0 = np.asarray(ann["snapshot_m"], float)
    delta = np.asarray(ann["deltas_m"], float)
    from fcfca_uav.companion.config import load_config
    cfg = load_config(ROOT / "scenarios/formations/companion_six_missile.toml")
    slots = cfg.initial_slots_m.copy()
    i2, i5 = ids.index(2), ids.index(5)
    slots[[i2, i5]] = slots[[i5, i2]]
    a = slots + delta
    ok = (t_sim >= to_sim(t_start_f)) & (t_sim <= to_sim(t_restore_f))
    span = a - x0
    span = span - span.mean(axis=0)
    den = float((span * span).sum())
    worst_dev, worst = 0.0, None
    for k in np.flatnonzero(ok):
        x = pos[k] - pos[k].mean(axis=0)
        err = (a - a.mean(axis=0)) - x
        f = min(max(float((err * span).sum()) / den, 0.0), 1.0)
        dev = np.linalg.norm(f * span - err, axis=1)
        if dev.max() > worst_dev:
            worst_dev, worst = float(dev.max()), (float(t_sim[k]), ids[int(dev.argmax())], f)
    dd = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=-1)
    n = len(ids)
    dd[:, np.arange(n), np.arange(n)] = np.inf
    win = t_sim >= to_sim(t_start_f) - 2.0
    m = dd[win].reshape(win.sum(), -1).min(axis=1)
    kmin = int(np.flatnonzero(win)[m.argmin()])
    i, j = np.unravel_index(int(dd[kmin].argmin()), (n, n))
    xk = pos[kmin] - pos[kmin].mean(axis=0)
    err = (a - a.mean(axis=0)) - xk
    f_min = min(max(float((err * span).sum()) / den, 0.0), 1.0)
    path = a - f_min * (a - x0)
    checked = float(np.linalg.norm(path[i] - path[j]))
    # holds: per vehicle time held between plan start and restoration; onset skew of
    # each formation-wide hold (the first hold start of any vehicle, and each vehicle's
    # first start within 1.5 s of it)
    holds = {vid: [(s, e) for s, e in _hold_intervals(ev[vid]) if t_start_f - 1 <= s <= t_restore_f] for vid in ids}
    held = {vid: round(sum(e - s for s, e in iv), 1) for vid, iv in holds.items()}
    starts = sorted(s for iv in holds.values() for s, _ in iv)
    skews, k = [], 0
    while k < len(starts):
        s0 = starts[k]
        firsts = [min([s for s, _ in holds[vid] if s0 <= s < s0 + 1.5], default=None) for vid in ids]
        got = [f for f in firsts if f is not None]
        if len(got) == n:
            skews.append(max(got) - min(got))
        while k < len(starts) and starts[k] < s0 + 1.5:
            k += 1
    behind = tr["behind"]
    stalls = {vid: sum(1 for r in ev[vid] if r["event"] == "loop_stall") for vid in ids}
    return dict(min_distance_m=float(m.min()), pair=(ids[i], ids[j]), t_min_after_start_s=float(t_sim[kmin] - to_sim(t_start_f)),
                breach_ticks=int((m < d_s_m).sum()), checked_at_progress_m=checked, progress=f_min,
                worst_dev_m=worst_dev, worst_dev_at=worst, held_s=held,
                hold_skew_s=(float(np.median(skews)), float(max(skews))) if skews else None, formation_holds=len(skews),
                behind_resets=len(behind), behind_s=float(behind[:, 1].sum()) if len(behind) else 0.0,
                loop_stalls=stalls)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--no-hog", action="store_true", help="fly on the machine as it is")
    ap.add_argument("--keep", type=Path, default=None, help="keep the run directories here")
    ap.add_argument("--analyze", type=Path, default=None, help="only analyse a kept run directory")
    args = ap.parse_args()
    if args.analyze is not None:
        print(json.dumps(analyze(args.analyze), indent=1, default=str))
        return 0
    base = args.keep or Path(tempfile.mkdtemp(prefix="starve_"))
    for r in range(args.runs):
        d = base / f"run{r}"
        d.mkdir(parents=True, exist_ok=True)
        try:
            if args.no_hog:
                res = six_missile_swap(d)
            else:
                with CpuHog():
                    res = six_missile_swap(d)
        except AssertionError as exc:
            # a run that did not form (a plan refused five times, the wait ran out): what
            # it flew is still measured
            print(f"run {r}: did not complete: {exc}", flush=True)
            try:
                print("   ", json.dumps(analyze(d), default=str), flush=True)
            except (OSError, KeyError, IndexError, ValueError) as why:
                print(f"    (no analysis: {why!r})", flush=True)
            continue
        a = analyze(d)
        print(f"run {r}: min true distance {res['min_distance_m']:.1f} m (d_s 650), breaches {res['breaches']} ticks, "
              f"fleet {res['pace']:.2f}x of 2x, fell behind {res['behind_resets']}x, holds {res['holds']}, "
              f"formed {res['forming_s']:.1f} sim s", flush=True)
        print("   ", json.dumps(a, default=str), flush=True)
    print(f"kept in {base}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
