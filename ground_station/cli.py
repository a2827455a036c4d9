"""``fcfca-gcs``: the master ground station. Thin: parse, load, build, run.

Subcommands: ``watch`` (live view), ``record`` (tlog of all links), ``replay``
(re-stream a log to the view, then the forecast re-run), ``analyze`` (the same numbers
without streaming), ``plot`` (PNG figures), ``command`` (new configuration or swap),
``provision`` (the formation key to companions by SETUP_SIGNING), ``serve`` (the live
map in a browser, or a replay of a log with a time slider).

Exit codes: 0 success; 1 the job ran but its answer is "no" (a command not accepted by
every companion; ``analyze --strict``: the log is damaged); 2 bad input (the message
names the option, key or file); 130 / 143 stopped by Ctrl-C / SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

import numpy as np

from fcfca_uav.core import ParameterError
from fcfca_uav.inputs import Interrupted, exit_on_interrupt, finite_float, int_range, nonneg_float, positive_float, read_text

from .links import LinkError, UdpLink
from .logs import LogError, damage_of, first_time_at_alt, load_log, pair_distance_series
from .model import FleetModel, ModelConfig, ModelConfigError
from .params import StationParams, load_formation, load_station_params

DEFAULT_LINK = "udpin:127.0.0.1:14550"


class _Stop(Interrupted):
    pass


def _sigterm(*_):
    raise _Stop()


def _params(args) -> StationParams:
    if getattr(args, "formation", None):
        path = Path(args.formation)
        text = read_text(path, "--formation")
        return load_station_params(text, str(path))
    return StationParams(d_s_m=args.d_s)


def _add_params(p: argparse.ArgumentParser) -> None:
    p.add_argument("--formation", metavar="FILE.toml",
                   help="formation file whose [params] (d_s, sigma, k_c...) apply; default: the paper's outfield values")
    p.add_argument("--d-s", type=positive_float(), default=26.0, help="safe distance d_s in metres when no --formation (26)")


def _add_links(p: argparse.ArgumentParser) -> None:
    p.add_argument("--link", action="append", metavar="URL",
                   help=f"udpin:HOST:PORT or udpout:HOST:PORT (repeatable; default {DEFAULT_LINK})")
    p.add_argument("--key", metavar="FILE",
                   help="formation MAVLink 2 signing key (64 hex digits, mode 0600): sign commands, "
                        "accept only signed packets")
    p.add_argument("--stream-rate", type=int_range(0, 50), default=4, metavar="HZ",
                   help="ask an autopilot that sends only heartbeats (ArduPilot's stream rates default "
                        "to 0) for all its streams at this rate, as MAVProxy does (4; 0: never ask)")


class KeyFileError(ValueError):
    """A --key file that cannot be used (the message names it)."""


def load_key(path: str) -> bytes:
    """The formation key in ``path``; refused when unreadable, group/other-readable or malformed."""
    from fcfca_uav.mavlink.signing import SigningError, read_key_file

    try:
        return read_key_file(path)
    except SigningError as exc:
        raise KeyFileError(f"--key {exc}") from None


def _open_station(args, record=None):
    from .station import Station

    urls = args.link or [DEFAULT_LINK]
    key = load_key(args.key) if getattr(args, "key", None) else None
    if key is None:
        print("WARNING: formation network is UNAUTHENTICATED (no --key): commands go out unsigned and "
              "anything heard is believed", file=sys.stderr, flush=True)
    cfg = ModelConfig(d_s_m=_params(args).d_s_m, stale_s=getattr(args, "stale_s", 3.0),
                      link_timeout_s=getattr(args, "link_timeout_s", 5.0))
    links = []
    try:
        for k, url in enumerate(urls):
            links.append(UdpLink(url, name=url))
    except LinkError:
        for lk in links:
            lk.close()
        raise
    return Station(links, FleetModel(cfg), record=record, key=key,
                   stream_rate_hz=float(getattr(args, "stream_rate", 4)))


def _live(args):
    """A rich Live display, or None for --json."""
    if args.json:
        return None
    from rich.live import Live

    return Live(refresh_per_second=4, transient=False, auto_refresh=False)


def cmd_watch(args) -> int:
    from .view import render

    rec = open(args.record, "ab") if args.record else None
    station = _open_station(args, rec)
    live = _live(args)
    last_json = [0.0]

    def tick(now: float) -> None:
        snap = station.model.snapshot(now)
        if live is not None:
            live.update(render(snap, "fcfca-gcs watch" + (f" -> {args.record}" if args.record else "")),
                        refresh=True)
        elif now - last_json[0] >= args.interval:
            last_json[0] = now
            print(json.dumps(snap.as_dict()), flush=True)

    try:
        if live is not None:
            live.start()
        station.run_for(args.duration if args.duration is not None else float("inf"), on_tick=tick)
    except (KeyboardInterrupt, _Stop):
        pass
    finally:
        if live is not None:
            live.stop()
        station.close()
    if args.record:
        print(f"recorded {station.writer.records} packets to {args.record}", file=sys.stderr)
    return 0


def cmd_record(args) -> int:
    out = Path(args.out)
    f = open(out, "ab")  # append: a restart never truncates an earlier recording
    station = _open_station(args, f)
    last = [0.0]

    def tick(now: float) -> None:
        if now - last[0] >= 5.0:
            last[0] = now
            print(f"recording {out}: {station.writer.records} packets, "
                  f"{len(station.model.vehicles)} vehicles", file=sys.stderr, flush=True)

    try:
        station.run_for(args.duration if args.duration is not None else float("inf"), on_tick=tick)
    except (KeyboardInterrupt, _Stop):
        pass
    finally:
        station.close()
    print(json.dumps({"out": str(out), "packets": station.writer.records,
                      "vehicles": sorted(station.model.vehicles)}) if args.json else
          f"recorded {station.writer.records} packets to {out}")
    return 0


def _read_log(path: str) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror}") from None


def _analysis(path: str, data: bytes, params: StationParams, after_alt_m: float | None) -> dict:
    from .replay import forecast_rerun, goal_rerun

    log = load_log(data)
    t_from = first_time_at_alt(log, after_alt_m) if after_alt_m is not None else None
    pairs = {}
    ids = log.sysids
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            entry = {}
            for metric in ("wgs84", "ardupilot"):
                ts, d = pair_distance_series(log, a, b, metric)
                k = ts >= t_from if t_from is not None else np.ones(ts.shape, bool)
                if not np.any(k):
                    continue
                j = int(np.argmin(np.where(k, d, np.inf)))
                entry[metric] = {"min_m": round(float(d[j]), 4), "t_rel_s": round(float(ts[j] - log.t0_s), 3)}
            pairs[f"{a}-{b}"] = entry
    return {
        "log": path, "records": log.records, "duration_s": round(log.t_end_s - log.t0_s, 3),
        "vehicles": ids, "parser": log.parser_stats, "damage": damage_of(log.parser_stats),
        "origin": [log.origin.lat_deg, log.origin.lon_deg, log.origin.alt_m],
        "d_s_m": params.d_s_m, "after_alt_m": after_alt_m,
        "after_alt_t_rel_s": None if t_from is None else round(t_from - log.t0_s, 3),
        "pair_min_distance": pairs,
        "configurations": forecast_rerun(log, params),
        "goal": goal_rerun(log, params),
    }


def _print_analysis(a: dict, out=sys.stdout) -> None:
    print(f"{a['log']}: {a['records']} records, {a['duration_s']:.1f} s, vehicles {a['vehicles']}, "
          f"bad packets {a['parser']['bad_crc'] + a['parser']['unknown_msgid']}", file=out)
    for d in a["damage"]:
        print(f"DAMAGED: {d}", file=out)
    cond = f" after all reach {a['after_alt_m']} m (t = {a['after_alt_t_rel_s']} s)" if a["after_alt_m"] else ""
    for k, v in a["pair_min_distance"].items():
        w, ap = v.get("wgs84"), v.get("ardupilot")
        if w:
            print(f"pair {k}: min horizontal distance{cond}: {w['min_m']:.2f} m at t = {w['t_rel_s']:.1f} s "
                  f"(ArduPilot's flat-earth metric: {ap['min_m']:.2f} m)", file=out)
    print(f"forecast re-run at each new configuration (d_s = {a['d_s_m']:g} m):", file=out)
    for c in a["configurations"]:
        if "skipped" in c:
            print(f"  #{c['index']} t = {c['t_rel_s']:.1f} s: skipped ({c['skipped']})", file=out)
            continue
        tg = ", ".join(f"{s}->({v[0]:.1f}, {v[1]:.1f})" for s, v in c["targets_m"].items())
        fc = ", ".join(c["forecast_collisions"]) or "none"
        moved = {s: v for s, v in c["transition_m"].items() if v != [0.0, 0.0]}
        pl = ", ".join(f"{s}: dc=({v[0]:.1f}, {v[1]:.1f})" for s, v in moved.items()) or "fly direct"
        print(f"  #{c['index']} t = {c['t_rel_s']:.1f} s [{c['source']}] targets {tg}", file=out)
        print(f"      forecast collisions: {fc}; predicted min "
              + ", ".join(f"{k} {v:.2f} m" for k, v in c["predicted_min_m"].items())
              + f"; plan {c['plan_status']}: {pl}", file=out)
        if "observed" in c:
            obs = ", ".join(f"{k} {v['min_m']:.2f} m at {v['t_rel_s']:.1f} s" for k, v in c["observed"].items())
            print(f"      flown until the next configuration: min {obs}; "
                  f"forecast {'matches' if c['forecast_matches_flight'] else 'DOES NOT match'} the flight", file=out)
        if "plan_matches_log" in c:
            print(f"      companions' plan ({c['logged_status']}) {'matches' if c['plan_matches_log'] else 'DIFFERS from'}"
                  " the re-computed one", file=out)
        for k, st in enumerate(c.get("logged_stages_m", [])):
            print(f"      companions' leg {k + 1} of {len(c['logged_stages_m'])}: "
                  + ", ".join(f"{s}->({v[0]:.1f}, {v[1]:.1f})" for s, v in st.items()), file=out)
    g = a["goal"]
    if g and g["legs"] > 1:
        moved = {s: v for s, v in g["transition_m"].items() if v != [0.0, 0.0]}
        pl = ", ".join(f"{s}: dc=({v[0]:.1f}, {v[1]:.1f})" for s, v in moved.items()) or "fly direct"
        print(f"goal: the last configuration (t = {g['goal_t_rel_s']:.1f} s) from the state at t = {g['t_rel_s']:.1f} s, "
              f"commanded in {g['legs']} legs: forecast collisions {', '.join(g['forecast_collisions']) or 'none'}; "
              f"FCFCA plan {g['plan_status']}: {pl}", file=out)


def cmd_analyze(args) -> int:
    params = _params(args)
    a = _analysis(args.log, _read_log(args.log), params, args.after_alt)
    if args.json:
        print(json.dumps(a))
    else:
        _print_analysis(a)
    if args.strict and a["damage"]:
        print(f"fcfca-gcs analyze: --strict: {args.log} is damaged: " + "; ".join(a["damage"]), file=sys.stderr)
        return 1
    return 0


def cmd_replay(args) -> int:
    from .replay import stream
    from .view import forecast_panel, render

    params = _params(args)
    data = _read_log(args.log)
    a = _analysis(args.log, data, params, args.after_alt)  # the forecast re-run, shown as the log reaches it
    if not args.json:
        model = FleetModel(ModelConfig(d_s_m=params.d_s_m, stale_s=args.stale_s))
        from rich.live import Live

        t0 = load_log(data).t0_s
        configs = a["configurations"]
        with Live(refresh_per_second=4, auto_refresh=False) as live:
            def tick(t: float) -> None:
                shown = [c for c in configs if c["t_rel_s"] <= t - t0 and "skipped" not in c]
                extra = forecast_panel(shown[-1], t0) if shown else None
                live.update(render(model.snapshot(t), f"fcfca-gcs replay {args.log} x{args.speed:g}", extra),
                            refresh=True)
            try:
                stream(data, model, speed=args.speed, on_tick=tick, tick_s=max(0.25, 0.25 * args.speed))
            except (KeyboardInterrupt, _Stop):
                return 0
        print()
    if args.json:
        print(json.dumps(a))
    else:
        _print_analysis(a)
    return 0


def cmd_plot(args) -> int:
    from .plots import write_figures

    params = _params(args)
    log = load_log(_read_log(args.log))
    for d in log.damage:
        print(f"fcfca-gcs plot: WARNING: {args.log} is damaged: {d}", file=sys.stderr)
    data = write_figures(log, params, args.out, title=Path(args.log).stem)
    if args.json:
        print(json.dumps({"out": args.out, "figures": sorted(p.name for p in Path(args.out).glob("*.png")),
                          "summary": data["summary"]}))
    else:
        for name in sorted(p.name for p in Path(args.out).glob("*.png")):
            print(Path(args.out) / name)
        for k, v in data["summary"]["distance"].items():
            if k != "d_s_m":
                print(f"pair {v['pair']}: min distance {v['min_m']:.2f} m at {v['t_flight_s']:.1f} s flight time")
        after = data["summary"].get("after_first_configuration")
        if after:
            print(f"from the first new configuration (t = {after['first_configuration_t_flight_s']:.1f} s) to the end "
                  f"of the companions' guidance (t = {after['guidance_end_t_flight_s']:.1f} s):")
            for k, v in after["distance"].items():
                print(f"  pair {k}: min distance {v['min_m']:.2f} m, {v['after_s']:.1f} s after it")
            for k, g in after["max_abs_lateral_overload_g"].items():
                print(f"  {k}: peak lateral overload " + ("-" if g is None else f"{g:.2f} g"))
    return 0


def cmd_command(args) -> int:
    from .command import run_command

    formation = swap = reform = None
    if args.what[0] == "reform-without":
        if len(args.what) != 2:
            raise ParameterError("reform-without", "usage: fcfca-gcs command reform-without K")
        try:
            reform = int(args.what[1])
        except ValueError:
            raise ParameterError("reform-without", f"K must be a vehicle id, got {args.what[1]!r}") from None
    elif args.what[0] == "swap":
        if len(args.what) != 3:
            raise ParameterError("swap", "usage: fcfca-gcs command swap A B")
        try:
            swap = (int(args.what[1]), int(args.what[2]))
        except ValueError:
            raise ParameterError("swap", f"A and B must be vehicle ids, got {args.what[1:]}") from None
    else:
        if len(args.what) != 1:
            raise ParameterError("command", "usage: fcfca-gcs command FORMATION.toml | swap A B | reform-without K")
        path = Path(args.what[0])
        text = read_text(path)
        formation = load_formation(text, str(path))
    args.formation = None
    args.d_s = 26.0
    station = _open_station(args)
    try:
        res = run_command(station, formation=formation, swap=swap, reform_without=reform, epoch=args.epoch,
                          listen_s=args.listen,
                          timeout_s=args.timeout)
    finally:
        station.close()
    d = res.as_dict()
    if args.json:
        print(json.dumps(d))
    else:
        print(f"epoch {res.epoch}: sent {res.sent} times; companions heard: {res.companions_heard or 'none'}")
        if res.plan and len(res.plan.get("stages_m") or []) > 1:
            from .view import plan_lines
            print("\n".join(plan_lines(res.plan)))
        elif res.plan:
            print(f"plan from coordinator {res.plan['coordinator']}: {res.plan['status']}, transition "
                  + ", ".join(f"{i}: ({dn:.1f}, {de:.1f})" for i, (dn, de) in zip(res.plan["vehicle_ids"], res.plan["delta_m"])))
        for v in res.expected:
            print(f"  vehicle {v}: {res.acks.get(v, 'no answer')}")
        print("all accepted" if res.all_accepted else "NOT accepted by every companion")
    return 0 if res.all_accepted else 1


def cmd_provision(args) -> int:
    from .provision import ZERO_KEY, run_provision

    new = ZERO_KEY if args.disable else (load_key(args.key) if args.key else None)
    if new is None:
        raise ParameterError("--key", "give the key file to provision (or --disable with --current-key)")
    current = None
    if args.current_key:
        try:
            current = load_key(args.current_key)
        except KeyFileError as exc:
            raise KeyFileError(str(exc).replace("--key", "--current-key", 1)) from None
    if args.disable and current is None:
        raise ParameterError("--disable", "needs --current-key: only a SETUP_SIGNING signed with the current "
                                          "key disables signing")
    if current is not None and current == new:
        raise ParameterError("--current-key", "is the key being provisioned")
    links, fixed = [], []
    try:
        for c in args.companion:
            host, sep, port = c.rpartition(":")
            if not sep or not host or not port.isdigit():
                raise ParameterError(f"--companion {c}", "must be HOST:PORT (e.g. 127.0.0.1:15600)")
            lk = UdpLink(f"udpout:{host}:{port}", name=f"companion {host}:{port}")
            links.append(lk)
            fixed.append((lk, (lk.url.host, lk.url.port)))
        for url in (args.link or ([] if args.companion else [DEFAULT_LINK])):
            links.append(UdpLink(url, name=url))
    except (LinkError, ParameterError):
        for lk in links:
            lk.close()
        raise
    res = run_provision(links, new, current_key=current, fixed=fixed, listen_s=args.listen, timeout_s=args.timeout)
    if args.json:
        print(json.dumps(res.as_dict()))
    else:
        print(f"{res.action}: {len(res.peers)} companions")
        for p in res.peers:
            who = f"vehicle {p.vehicle_id}" if p.vehicle_id is not None else "companion"
            print(f"  {who} at {p.addr[0]}:{p.addr[1]} (sysid {p.sysid or '?'}): {res.describe(p)}")
        print("all confirmed" if res.all_confirmed else "NOT confirmed by every companion")
    return 0 if res.all_confirmed else 1


def cmd_serve(args) -> int:
    import ipaddress

    from .web.frames import FrameBuilder
    from .web.server import (LiveSource, MapImage, ReplaySource, TileDir, WebOptions, new_token, parse_map_bounds,
                             run_server)

    host = args.bind or "127.0.0.1"
    try:
        ipaddress.ip_address(host)
    except ValueError:
        raise ParameterError("--bind", f"must be an IP address, got {host!r}") from None
    if not 0 <= args.port <= 65535:
        raise ParameterError("--port", f"must be 0..65535, got {args.port}")
    map_image = None
    if (args.map_image is None) != (args.map_bounds is None):
        raise ParameterError("--map-image", "give --map-image FILE and --map-bounds S,W,N,E together")
    if args.map_image is not None:
        path = Path(args.map_image)
        if not path.is_file():
            raise ParameterError("--map-image", f"{path}: no such file")
        map_image = MapImage(path, *parse_map_bounds(args.map_bounds))
    tiles = TileDir.open(Path(args.tiles), args.tiles_zoom) if args.tiles else None
    if args.tiles_zoom is not None and not args.tiles:
        raise ParameterError("--tiles-zoom", "needs --tiles DIR")
    options = WebOptions(host=host, port=args.port, token=new_token() if args.bind else None,
                         map_image=map_image, tiles=tiles, title="fcfca-gcs " + (f"replay {Path(args.replay).name}"
                                                                    if args.replay else "serve"))
    params = _params(args)
    if args.replay:
        source = ReplaySource(_read_log(args.replay), params, stale_s=args.stale_s, name=Path(args.replay).name)
    else:
        station = _open_station(args, open(args.record, "ab") if args.record else None)
        initial = None
        if params.formation is not None:
            f = params.formation
            initial = {int(i): (float(p[0]), float(p[1])) for i, p in zip(f.ids, f.positions_m)}
        source = LiveSource(station, FrameBuilder(station.model, initial_slots=initial),
                            command_timeout_s=args.command_timeout)

    def announce(url: str) -> None:
        if options.token:
            print(f"fcfca-gcs serve: bound to {host}: the page, its stream and every command need the token "
                  f"{options.token}", flush=True)
        print(f"fcfca-gcs serve: open {url}", flush=True)

    try:
        run_server(source, options, announce)
    except OSError as exc:
        raise ParameterError("--port", f"cannot listen on {host}:{args.port}: {exc.strerror or exc}") from None
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fcfca-gcs", description="FCFCA master ground station")
    sub = p.add_subparsers(dest="cmd", required=True)

    w = sub.add_parser("watch", help="live view of every vehicle and pair")
    _add_links(w)
    _add_params(w)
    w.add_argument("--record", metavar="OUT.tlog", help="also record everything to this tlog (appends)")
    w.add_argument("--json", action="store_true", help="print one JSON snapshot per --interval instead of the view")
    w.add_argument("--interval", type=positive_float(), default=1.0, help="seconds between JSON snapshots")
    w.add_argument("--duration", type=positive_float(), default=None, help="stop after this many seconds")
    w.add_argument("--stale-s", type=positive_float(), default=3.0, help="heartbeat age that makes a vehicle stale")
    w.add_argument("--link-timeout-s", type=positive_float(), default=5.0, help="silence that makes a link lost")
    w.set_defaults(fn=cmd_watch)

    r = sub.add_parser("record", help="record every link to a tlog")
    r.add_argument("out", metavar="OUT.tlog")
    _add_links(r)
    r.add_argument("--duration", type=positive_float(), default=None)
    r.add_argument("--json", action="store_true")
    r.set_defaults(fn=cmd_record, formation=None, d_s=26.0)

    for name, fn, hlp in (("replay", cmd_replay, "re-stream a log to the view, then re-run the forecast"),
                          ("analyze", cmd_analyze, "pair distances and the forecast re-run of a log")):
        a = sub.add_parser(name, help=hlp)
        a.add_argument("log", metavar="LOG.tlog")
        _add_params(a)
        a.add_argument("--after-alt", type=finite_float(), default=None, metavar="M",
                       help="pair minima only after every vehicle has reached M metres above home")
        a.add_argument("--json", action="store_true", help="print the analysis as one JSON object")
        if name == "analyze":
            a.add_argument("--strict", action="store_true",
                           help="exit 1 if the log is damaged (records dropped, bytes skipped, bad CRC)")
        if name == "replay":
            a.add_argument("--speed", type=nonneg_float(1000.0), default=1.0, help="replay speed factor (0: as fast as possible)")
            a.add_argument("--stale-s", type=positive_float(), default=3.0)
        a.set_defaults(fn=fn)

    pl = sub.add_parser("plot", help="PNG figures of a log")
    pl.add_argument("log", metavar="LOG.tlog")
    pl.add_argument("--out", required=True, metavar="DIR")
    _add_params(pl)
    pl.add_argument("--json", action="store_true")
    pl.set_defaults(fn=cmd_plot)

    c = sub.add_parser("command", help="send a new configuration (FORMATION.toml), swap A B, or "
                                       "reform-without K (re-form without the lost vehicle K)")
    c.add_argument("what", nargs="+", metavar="FORMATION.toml | swap A B | reform-without K")
    _add_links(c)
    c.add_argument("--epoch", type=int_range(1, 2 ** 32 - 1), default=None)
    c.add_argument("--listen", type=nonneg_float(3600.0), default=1.5, help="seconds to listen before sending")
    c.add_argument("--timeout", type=positive_float(3600.0), default=10.0, help="seconds to wait for every companion's answer")
    c.add_argument("--json", action="store_true")
    c.set_defaults(fn=cmd_command)

    pv = sub.add_parser("provision", help="give companions the formation key (SETUP_SIGNING)")
    pv.add_argument("--key", metavar="FILE", help="the key to provision (64 hex digits, mode 0600)")
    pv.add_argument("--current-key", metavar="FILE",
                    help="the key the companions have now: signs the SETUP_SIGNING (rotation, --disable)")
    pv.add_argument("--disable", action="store_true",
                    help="send the all-zero key: the companions stop signing (needs --current-key)")
    pv.add_argument("--companion", action="append", default=[], metavar="HOST:PORT",
                    help="a companion's formation-network address (repeatable)")
    pv.add_argument("--link", action="append", metavar="URL",
                    help="also provision every companion heard on this link (udpin:HOST:PORT / udpout:HOST:PORT)")
    pv.add_argument("--listen", type=nonneg_float(3600.0), default=1.0, help="seconds to listen for companions before sending")
    pv.add_argument("--timeout", type=positive_float(3600.0), default=10.0, help="seconds to wait for every companion to confirm")
    pv.add_argument("--json", action="store_true")
    pv.set_defaults(fn=cmd_provision)

    sv = sub.add_parser("serve", help="the live map of the formation in a browser (or --replay LOG)")
    _add_links(sv)
    _add_params(sv)
    sv.add_argument("--port", type=int, default=8765, help="HTTP port (8765; 0: any free port, printed)")
    sv.add_argument("--bind", metavar="ADDR", default=None,
                    help="listen on this address instead of 127.0.0.1; then a token printed at start is "
                         "required for the page, its stream and every command")
    sv.add_argument("--replay", metavar="LOG.tlog", default=None,
                    help="serve a recording with a time slider instead of the live links")
    sv.add_argument("--record", metavar="OUT.tlog", help="also record everything to this tlog (appends)")
    sv.add_argument("--map-image", metavar="FILE", default=None, help="background picture (PNG/JPEG)")
    sv.add_argument("--map-bounds", metavar="S,W,N,E", default=None,
                    help="the picture's south, west, north, east edges in degrees")
    sv.add_argument("--tiles", metavar="DIR", default=None,
                    help="local slippy-map tiles DIR/Z/X/Y.png (Web Mercator) drawn under the formation")
    sv.add_argument("--tiles-zoom", type=int, default=None, metavar="Z",
                    help="the zoom level of --tiles to draw (default: the highest in DIR)")
    sv.add_argument("--stale-s", type=float, default=3.0, help="heartbeat age that makes a vehicle stale")
    sv.add_argument("--link-timeout-s", type=float, default=5.0, help="silence that makes a link lost")
    sv.add_argument("--command-timeout", type=float, default=10.0,
                    help="seconds a command from the page waits for every companion's answer")
    sv.set_defaults(fn=cmd_serve)
    return p


def _main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        signal.signal(signal.SIGTERM, _sigterm)
    except ValueError:  # not the main thread (tests calling main directly)
        pass
    try:
        return int(args.fn(args))
    except (ParameterError, LinkError, LogError, ModelConfigError, KeyFileError) as exc:
        print(f"fcfca-gcs {args.cmd}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a file that cannot be opened or written (not a socket: those are LinkError)
        if isinstance(exc, BrokenPipeError):  # the reader of --json went away (| head): not an error
            try:
                sys.stdout = open("/dev/null", "w")
            except OSError:
                pass
            return 0
        name = exc.filename if exc.filename else "I/O"
        print(f"fcfca-gcs {args.cmd}: error: {name}: {exc.strerror or exc}", file=sys.stderr)
        return 2


#: Ctrl-C outside a command's own handling (loading a log, the forecast re-run): exit 130, no traceback
main = exit_on_interrupt(_main, "fcfca-gcs")


if __name__ == "__main__":
    sys.exit(main())
