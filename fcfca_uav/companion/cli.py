"""``fcfca-companion``: parse, load, build, run (one process per UAV).

::

    fcfca-companion --id 0 --autopilot udpout:127.0.0.1:14580 --config FORMATION.toml \\
        [--network udp:127.0.0.1:15600] [--gcs udp:127.0.0.1:14600 ...] \\
        [--log v0.tlog] [--event-log v0.events] [--time-scale K] [--algorithm baseline]

Stdout carries machine-readable lines only::

    FCFCA_COMPANION_READY id=0 autopilot=px4 vehicle=fixed-wing sysid=1 network=127.0.0.1:15600 rate_hz=20 time_scale=1
    FCFCA_COMPANION_ENGAGED id=0 mode=OFFBOARD
    FCFCA_COMPANION_STOPPED id=0 setpoints=1234 signing_rejected=0 provisioning_refused=0

Exit codes: 0 after SIGINT/SIGTERM, 2 bad arguments or configuration (message names the
key or vehicle), 3 an endpoint cannot be opened or the autopilot does not answer.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
from dataclasses import replace

from fcfca_uav.core.guidance import Algorithm
from fcfca_uav.inputs import finite_float, int_range, positive_float, probability

from .clock import FormationClock
from .config import ConfigError, load_config, load_key, parse_hostport, with_network
from .daemon import Companion, StartupError
from .eventlog import EventLog
from .links import LinkError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fcfca-companion", description="FCFCA formation guidance companion (one per UAV)")
    p.add_argument("--id", type=int_range(0), required=True, help="this vehicle's id in FORMATION.toml")
    p.add_argument("--autopilot", required=True, metavar="URL",
                   help="MAVLink connection: udpout:HOST:PORT, udpin:HOST:PORT, udp://HOST:PORT, tcp:HOST:PORT")
    p.add_argument("--config", required=True, metavar="FORMATION.toml")
    p.add_argument("--network", metavar="udp:HOST:BASEPORT",
                   help="formation network: vehicle k-th in the file listens on BASEPORT+k (overrides [network])")
    p.add_argument("--gcs", action="append", default=[], metavar="udp:HOST:PORT",
                   help="a ground station to send states and status to (repeatable)")
    p.add_argument("--key", metavar="FILE",
                   help="formation MAVLink 2 signing key (64 hex digits, mode 0600); overrides network.key_file")
    p.add_argument("--accept-provisioning", action="store_true",
                   help="take the formation key by SETUP_SIGNING from a ground station and store it in the "
                        "--key / network.key_file file (which may then be missing at start); see docs/signing.md")
    p.add_argument("--autopilot-key", metavar="FILE",
                   help="the key the autopilot was provisioned with (64 hex digits, mode 0600): sign setpoints, "
                        "accept only signed autopilot packets; overrides autopilot.key_file")
    p.add_argument("--log", metavar="FILE.tlog", help="tlog of every MAVLink packet in and out")
    p.add_argument("--event-log", metavar="FILE", help="readable event log (one line per event)")
    p.add_argument("--time-scale", type=finite_float(0.0, 1000.0, lo_open=True, hi_open=True), help="formation clock speed (match fcfca-sitl --speedup)")
    p.add_argument("--rate", type=positive_float(200.0), metavar="HZ", help="setpoint rate (overrides companion.rate_hz)")
    p.add_argument("--algorithm", choices=[a.value for a in Algorithm], help="overrides companion.algorithm")
    p.add_argument("--connect-timeout", type=positive_float(3600.0), default=15.0, metavar="S",
                   help="wall seconds to wait for the autopilot's HEARTBEAT (default 15)")
    p.add_argument("--net-loss", type=probability, default=0.0, metavar="P",
                   help="fault injection: drop outgoing formation-network datagrams with probability P")
    p.add_argument("--net-seed", type=int_range(0), default=0, help="seed of --net-loss")
    p.add_argument("--log-level", default="WARNING")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.WARNING),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    try:
        cfg = load_config(args.config)
        if args.network:
            host, base = parse_hostport(args.network, "--network")
            cfg = with_network(cfg, host, base)
        comp = cfg.companion
        if args.time_scale is not None:
            if not 0 < args.time_scale < 1000:
                raise ConfigError("--time-scale", f"must be in (0, 1000), got {args.time_scale}")
            comp = replace(comp, time_scale=args.time_scale)
        if args.rate is not None:
            if not 0 < args.rate <= 200:
                raise ConfigError("--rate", f"must be in (0, 200] Hz, got {args.rate}")
            comp = replace(comp, rate_hz=args.rate)
        if args.algorithm:
            comp = replace(comp, algorithm=Algorithm(args.algorithm))
        cfg = replace(cfg, companion=comp)
        cfg.index_of(args.id)
        gcs = tuple(parse_hostport(g, f"--gcs {g}") for g in args.gcs)
        if not 0 <= args.net_loss < 1:
            raise ConfigError("--net-loss", f"must be in [0, 1), got {args.net_loss}")
        key = None
        key_path, key_name = (args.key, "--key") if args.key else (cfg.network.key_file, "network.key_file")
        accept = args.accept_provisioning or cfg.network.accept_provisioning
        if accept and not key_path:
            raise ConfigError("--accept-provisioning", "needs --key FILE or network.key_file: the file the "
                                                       "provisioned key is stored in")
        if key_path and not (accept and not os.path.lexists(key_path)):
            key = load_key(key_path, key_name)
        ap_path, ap_name = ((args.autopilot_key, "--autopilot-key") if args.autopilot_key
                            else (cfg.network.autopilot_key_file, "autopilot.key_file"))
        ap_key = load_key(ap_path, ap_name) if ap_path else None
        if ap_key is not None and args.autopilot.startswith("tcp"):
            raise ConfigError(ap_name, f"signing needs a UDP autopilot link, not {args.autopilot}")
    except ConfigError as exc:
        print(f"fcfca-companion: error: {exc}", file=sys.stderr)
        return 2

    if key is None and accept:
        print(f"WARNING: formation network is UNAUTHENTICATED (no key in {key_path} yet): any host on the network "
              f"can command vehicle {args.id}, and a ground station's SETUP_SIGNING sets the key",
              file=sys.stderr, flush=True)
    elif key is None:
        print(f"WARNING: formation network is UNAUTHENTICATED (no --key): any host on the network "
              f"can command vehicle {args.id}", file=sys.stderr, flush=True)
    elif accept:
        print(f"fcfca-companion: vehicle {args.id}: key rotation by signed SETUP_SIGNING enabled ({key_path})",
              file=sys.stderr, flush=True)
    clock = FormationClock(cfg.companion.time_scale)
    tlog = events = None
    try:
        from fcfca_uav.mavlink.tlog import TlogWriter
        if args.log:
            tlog = TlogWriter(open(args.log, "ab"))
        events = EventLog(open(args.event_log, "a", encoding="utf-8") if args.event_log else None, args.id)
        comp = Companion(cfg, args.id, args.autopilot, clock=clock, tlog=tlog, events=events,
                         net_loss=args.net_loss, net_seed=args.net_seed, extra_gcs=gcs, key=key,
                         key_file=key_path if accept else None, accept_provisioning=accept,
                         autopilot_key=ap_key)
    except (LinkError, OSError) as exc:
        print(f"fcfca-companion: error: vehicle {args.id}: {exc}", file=sys.stderr)
        return 3

    signal.signal(signal.SIGTERM, lambda *_: comp.stop())
    signal.signal(signal.SIGINT, lambda *_: comp.stop())
    try:
        comp.wait_for_autopilot(args.connect_timeout)
        if not comp._stop:
            me = cfg.vehicles[comp.index]
            print(f"FCFCA_COMPANION_READY id={args.id} autopilot={comp.family.value} vehicle={comp.vclass.value} "
                  f"sysid={comp.ap_sysid} network={cfg.network.host}:{me.network_port} "
                  f"rate_hz={cfg.companion.rate_hz:g} time_scale={cfg.companion.time_scale:g}", flush=True)
            comp.run()
    except StartupError as exc:
        print(f"fcfca-companion: error: {exc}", file=sys.stderr)
        comp.close()
        return 3
    except Exception:
        logging.getLogger("fcfca_uav.companion").exception("vehicle %s: guidance loop failed; "
                                                           "setpoint stream stopped", args.id)
        comp.close()
        return 1
    comp.close()
    print(f"FCFCA_COMPANION_STOPPED id={args.id} setpoints={comp.core.setpoints_sent} "
          f"signing_rejected={comp.core.signing_rejected} provisioning_refused={comp.core.provisioning['refused']}",
          flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
