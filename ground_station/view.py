"""Terminal rendering of a :class:`~ground_station.model.Snapshot` with rich.

Pure: a snapshot in, a rich renderable out (``render``), or plain text
(``render_text``, for tests and for terminals without colour). The live loop that
refreshes it lives in :mod:`ground_station.cli`.
"""

from __future__ import annotations

import io
import time

from rich.console import Console, Group
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from .model import AlertKind, Snapshot

__all__ = ["render", "render_text"]


def _f(x, fmt: str, none: str = "-") -> str:
    return none if x is None else format(x, fmt)


def render(snap: Snapshot, title: str = "fcfca-gcs") -> Group:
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
        for col in ("id", "sysid", "vehicle", "phase", "epoch", "plan epoch", "ack", "age s"):
            ct.add_column(col, justify="right")
        for c in snap.companions:
            ct.add_row(str(c["id"]), str(c["sysid"]), _f(c["vehicle_sysid"], "d"), c["phase"] or "-",
                       _f(c["epoch"], "d"), _f(c["plan_epoch"], "d"), c["ack"] or "-", f"{c['age_s']:.1f}",
                       style="red" if c["stale"] else None)
    if snap.alerts:
        lines = Text()
        for a in snap.alerts:
            colour = "bold red" if a.kind in (AlertKind.BREACH, AlertKind.DUPLICATE_SYSID) else "yellow"
            lines.append(f"{a.kind.value.upper():16s} {a.message}\n", style=colour)
        alerts = Panel(lines, title=f"ALERTS ({len(snap.alerts)})", border_style="red")
    else:
        alerts = Panel(Text("none"), title="ALERTS (0)", border_style="green")
    links = Text("links: " + "  ".join(
        f"{lk['name']} {lk['datagrams']} dgrams, silent {lk['silent_s']:.1f} s"
        + (" LOST" if lk["lost"] else "") for lk in snap.links))
    parts = [vt, pt] + ([ct] if ct is not None else []) + [alerts, links]
    return Group(*parts)


def render_text(snap: Snapshot, width: int = 160) -> str:
    buf = io.StringIO()
    Console(file=buf, width=width, color_system=None, force_terminal=False).print(render(snap))
    return buf.getvalue()
