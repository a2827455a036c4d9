"""Terminal rendering of a :class:`~ground_station.model.Snapshot` with rich.

Pure: a snapshot in, a rich renderable out (``render``), or plain text
(``render_text``, for tests and for terminals without colour). The live loop that
refreshes it lives in :mod:`ground_station.cli`.
"""

from __future__ import annotations

import io
import math
import time

from rich.console import Console, Group
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from .model import AlertKind, Snapshot

__all__ = ["render", "render_text", "forecast_panel", "plan_lines"]


def _f(x, fmt: str, none: str = "-") -> str:
    return none if x is None else format(x, fmt)


def render(snap: Snapshot, title: str = "fcfca-gcs", extra=None) -> Group:
    """The whole view; ``extra`` is a renderable shown under it (replay: the forecast re-run)."""
    stamp = time.strftime("%H:%M:%S", time.gmtime(snap.t_s))
    vt = Table(title=f"{title}  {stamp} UTC  vehicles {len(snap.vehicles)}  "
               f"bad packets {snap.bad_packets}", expand=False, title_justify="left")
    for col in ("sysid", "type", "autopilot", "mode", "armed", "N m", "E m", "alt m", "speed m/s",
                "hdg", "hb age s", "loss %", "FCFCA", "plan"):
        vt.add_column(col, justify="right" if col not in ("type", "autopilot", "mode", "FCFCA", "plan") else "left")
    for v in snap.vehicles:
        ned = v["pos_ned_m"] or [None, None, None]
        style = "red" if v["stale"] or v["duplicate"] else None
        vt.add_row(
            str(v["sysid"]) + ("!" if v["duplicate"] else ""), v["type"], v["autopilot"], v["mode"],
            "yes" if v["armed"] else "no", _f(ned[0], ".1f"), _f(ned[1], ".1f"),
            _f(v["relative_alt_m"], ".1f"), _f(v["speed_mps"], ".1f"), _f(v["heading_deg"], ".0f"),
            _f(v["heartbeat_age_s"], ".1f"), f"{100 * v['packet_loss']:.1f}",
            v["fcfca_state"] or "-", v["plan_ack"] or "-", style=style)
    pt = Table(title="pairs (horizontal distance vs d_s)", title_justify="left")
    for col in ("pair", "dist m", "d_s m", "vert m", "state"):
        pt.add_column(col, justify="right")
    for p in snap.pairs:
        state = "BREACH" if p.breach else ("ok" if p.fresh else "old fix")
        pt.add_row(f"{p.a}-{p.b}", f"{p.horizontal_m:.2f}", f"{p.d_s_m:g}", f"{p.vertical_m:.1f}", state,
                   style="bold red" if p.breach else None)
    ct = None
    if snap.companions:
        ct = Table(title="companions (FCFCA)", title_justify="left")
        legs = len(snap.plan["stages_m"]) if snap.plan else 0
        for col in ("id", "sysid", "vehicle", "phase", "stage", "epoch", "plan epoch", "ack", "age s"):
            ct.add_column(col, justify="right")
        for c in snap.companions:
            stage = f"{c['stage'] + 1}/{legs}" if c.get("stage") is not None and legs else "-"
            ct.add_row(str(c["id"]), str(c["sysid"]), _f(c["vehicle_sysid"], "d"), c["phase"] or "-", stage,
                       _f(c["epoch"], "d"), _f(c["plan_epoch"], "d"), c["ack"] or "-", f"{c['age_s']:.1f}",
                       style="red" if c["stale"] else None)
    if snap.alerts:
        lines = Text()
        for a in snap.alerts:
            colour = "bold red" if a.kind in (AlertKind.BREACH, AlertKind.DUPLICATE_SYSID,
                                            AlertKind.SIGNING_REJECTED) else "yellow"
            lines.append(f"{a.kind.value.upper():16s} {a.message}\n", style=colour)
        alerts = Panel(lines, title=f"ALERTS ({len(snap.alerts)})", border_style="red")
    else:
        alerts = Panel(Text("none"), title="ALERTS (0)", border_style="green")
    links = Text("links: " + "  ".join(
        f"{lk['name']} {lk['datagrams']} dgrams, silent {lk['silent_s']:.1f} s"
        + (f", {lk['signing_rejected']} REJECTED (signing)" if lk.get("signing_rejected") else "")
        + (" LOST" if lk["lost"] else "") for lk in snap.links))
    plan = Text("\n".join(plan_lines(snap.plan))) if snap.plan else None
    parts = ([vt, pt] + ([ct] if ct is not None else []) + ([plan] if plan is not None else [])
             + [alerts, links] + ([extra] if extra is not None else []))
    return Group(*parts)


def plan_lines(plan: dict) -> list[str]:
    """A plan heard from the companions as text: its head, then one line per stage
    with every vehicle's leg of that stage (its stage target, [north, east] m relative
    to the formation reference), then the final slots."""
    ids = plan["vehicle_ids"]
    stages = plan.get("stages_m") or []
    head = (f"plan epoch {plan['epoch']} from coordinator {plan['coordinator']}: {plan['status']}"
            + (f", {len(stages)} stages" if len(stages) > 1 else "")
            + (f", digest {plan['digest']}" if plan.get("digest") else ""))
    out = [head]
    if plan.get("slots"):
        # a free assignment: vehicle -> the vehicle whose commanded slot it takes
        moved = [f"{v}->{ids[s]}" for v, s in zip(ids, plan["slots"]) if v != ids[s]]
        out += [("  free slots: " if k == 0 else "      ") + " ".join(moved[k:k + 12])
                for k in range(0, len(moved), 12)]

    def rows(head: str, cfg) -> list[str]:
        cells = [f"{v}:({p[0]:.1f}, {p[1]:.1f})" for v, p in zip(ids, cfg)]
        chunks = [cells[k:k + 6] for k in range(0, len(cells), 6)] or [[]]
        return [f"  {head}: " + "  ".join(chunks[0])] + ["      " + "  ".join(c) for c in chunks[1:]]

    prev = plan.get("pos_m")
    for k, st in enumerate(stages):
        moved = sum(1 for a, b in zip(prev, st) if math.hypot(b[0] - a[0], b[1] - a[1]) > 0.05) if prev else len(ids)
        out += rows(f"leg {k + 1} ({moved} move)", st)
        prev = st
    out += rows("slots", plan["target_m"])
    return out


def forecast_panel(entry: dict, t0_s: float) -> Panel:
    """One configuration of the forecast re-run (:func:`ground_station.replay.forecast_rerun`)."""
    lines = Text()
    tg = ", ".join(f"{k}->({v[0]:.1f}, {v[1]:.1f})" for k, v in entry.get("targets_m", {}).items())
    lines.append(f"targets {tg}\n")
    fc = ", ".join(entry.get("forecast_collisions", [])) or "none"
    pred = ", ".join(f"{k} {v:.2f} m" for k, v in entry.get("predicted_min_m", {}).items())
    lines.append(f"forecast collisions: {fc} (predicted min {pred})\n",
                 style="bold red" if entry.get("forecast_collisions") else None)
    moved = {k: v for k, v in entry.get("transition_m", {}).items() if v != [0.0, 0.0]}
    pl = ", ".join(f"{k}: dc=({v[0]:.1f}, {v[1]:.1f})" for k, v in moved.items()) or "fly direct"
    lines.append(f"FCFCA plan {entry.get('plan_status', '?')}: {pl}\n")
    if "observed" in entry:
        obs = ", ".join(f"{k} {v['min_m']:.2f} m" for k, v in entry["observed"].items())
        ok = entry["forecast_matches_flight"]
        lines.append(f"flown until the next configuration: min {obs}; forecast "
                     f"{'matches' if ok else 'DOES NOT match'} the flight", style=None if ok else "bold red")
    if "plan_matches_log" in entry:
        lines.append(f"companions' plan {'matches' if entry['plan_matches_log'] else 'DIFFERS from'} the re-computed one")
    return Panel(lines, title=f"configuration #{entry['index']} at t = {entry['t_rel_s']:.1f} s "
                              f"[{entry['source']}]", border_style="cyan")


def render_text(snap: Snapshot, width: int = 160) -> str:
    buf = io.StringIO()
    Console(file=buf, width=width, color_system=None, force_terminal=False).print(render(snap))
    return buf.getvalue()
