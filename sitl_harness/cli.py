"""``fcfca-sitl``: start N simulated vehicles on loopback UDP. Thin: parse, build, run.

Prints one ``SITL_ENDPOINT ...`` line per vehicle link, then ``SITL_READY``;
Ctrl-C (SIGINT) or SIGTERM stops cleanly, prints one ``SITL_STATS ...`` line of
counters per vehicle, then ``SITL_STOPPED``.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from dataclasses import replace

from fcfca_uav.inputs import finite_float, int_range, nonneg_float, port, positive_float, probability
from fcfca_uav.mavlink.frames import GeoPoint
from fcfca_uav.mavlink.signing import SigningError, read_key_file, signing_timestamp
from sitl_harness import dynamics as dyn
from sitl_harness.autopilot import AutopilotError
from sitl_harness.fleet import DEFAULT_HOME, Fleet, FleetConfig, FleetConfigError, PortConfig
from sitl_harness.link import LinkFaultError, LinkFaults
from sitl_harness.profiles import PROFILES, ProfileError


def _home(text: str) -> GeoPoint:
    try:
        lat, lon, alt = (float(x) for x in text.split(","))
        return GeoPoint(lat, lon, alt)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--home: expected LAT,LON,ALT ({exc})") from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fcfca-sitl", description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int_range(1, 250), default=1, help="number of vehicles (sysid 1..N)")
    p.add_argument("--profile", choices=sorted(PROFILES), default="px4")
    p.add_argument("--type", dest="vehicle_type", choices=[t.value for t in dyn.VehicleType],
                   default=dyn.VehicleType.MULTIROTOR.value)
    p.add_argument("--speedup", type=positive_float(1000.0), default=1.0, help="simulated seconds per wall second")
    p.add_argument("--home", type=_home, default=DEFAULT_HOME,
                   help="LAT,LON,ALT of vehicle 0's home (default PX4 SITL's)")
    p.add_argument("--spacing", type=finite_float(0.0, 10000.0), default=5.0, help="east spacing of the homes, m")
    p.add_argument("--airborne", type=positive_float(10000.0), default=None, metavar="ALT_M",
                   help="spawn armed and flying at this altitude above home")
    p.add_argument("--seed", type=int_range(0), default=0)
    p.add_argument("--tick-hz", type=positive_float(1000.0), default=20.0)
    p.add_argument("--gcs-port", type=port, default=14550, help="port every vehicle's gcs link sends to")
    p.add_argument("--gcs-local-base", type=int_range(0, 65535), default=18570,
                   help="first local port of the gcs links (0: ephemeral)")
    p.add_argument("--api-remote-base", type=int_range(0, 65535), default=14540)
    p.add_argument("--api-local-base", type=int_range(0, 65535), default=14580)
    p.add_argument("--loss", type=probability, default=0.0, help="packet loss probability on every link")
    p.add_argument("--latency", type=nonneg_float(60.0), default=0.0, help="one-way latency on every link, s")
    p.add_argument("--rate", action="append", default=[], metavar="MESSAGE=HZ",
                   help="telemetry rate of a message on every link, e.g. GLOBAL_POSITION_INT=20 "
                        "(0 disables; repeatable)")
    p.add_argument("--duration", type=positive_float(), default=None, help="stop after this many simulated s")
    p.add_argument("--key", metavar="FILE", default=None,
                   help="boot every vehicle with this MAVLink 2 signing key (64 hex digits or 32 bytes, "
                        "mode 0600): as a provisioned autopilot, it then wants signed packets "
                        "(docs/signing.md)")
    strict = p.add_mutually_exclusive_group()
    strict.add_argument("--strict", dest="lenient", action="store_false",
                        help="behave as the real autopilot (the default; docs/sitl.md, Strict mode): "
                             "fixed-wings ignore velocity-only setpoints, ArduPilot streams only HEARTBEAT "
                             "until asked")
    strict.add_argument("--lenient", dest="lenient", action="store_true",
                        help="the lenient simulator, for comparison: every airframe obeys velocity-only "
                             "setpoints, streams are on at boot")
    p.add_argument("--log-level", default="WARNING")
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:     # a bad option (argparse printed it, naming the option): exit 2
        return int(exc.code or 0)
    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.WARNING),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    try:
        rates = {}
        for item in args.rate:
            name, sep, hz = item.partition("=")
            if not sep:
                raise ValueError(f"--rate: expected MESSAGE=HZ, got {item!r}")
            try:
                rates[name.strip().upper()] = nonneg_float(1000.0)(hz)
            except argparse.ArgumentTypeError as exc:
                raise ValueError(f"--rate {name}: {exc}") from None
        faults = {}
        if args.loss or args.latency:
            faults["*"] = LinkFaults(loss=args.loss, latency_s=args.latency)
        config = FleetConfig.uniform(
            args.count, args.profile, args.vehicle_type, home=args.home, spacing_m=args.spacing,
            airborne_alt_m=args.airborne, telemetry_hz=rates,
            ports=PortConfig(gcs_local_base=args.gcs_local_base, gcs_remote_port=args.gcs_port,
                             api_local_base=args.api_local_base, api_remote_base=args.api_remote_base),
            faults=faults, seed=args.seed, tick_hz=args.tick_hz)
        if args.key is not None:
            # booted with a stored key; its signing clock starts at the wall time, as an
            # autopilot that has GPS time (clients refuse a new stream far in their past)
            key = read_key_file(args.key)
            ts = signing_timestamp(time.time())
            config = replace(config, vehicles=tuple(replace(v, signing_key=key, signing_timestamp=ts)
                                                    for v in config.vehicles))
        if args.lenient:
            config = replace(config, vehicles=tuple(replace(v, strict=False) for v in config.vehicles))
        fleet = Fleet(config)
    except (FleetConfigError, ProfileError, LinkFaultError, AutopilotError, SigningError, ValueError) as exc:
        print(f"fcfca-sitl: error: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def _on_signal(signum: int, frame: object) -> None:
        stop.set()

    old = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with fleet:
            for e in fleet.endpoints():
                print(e.line(), flush=True)
            print(f"SITL_READY count={args.count} profile={args.profile} type={args.vehicle_type} "
                  f"speedup={args.speedup:g}", flush=True)
            try:
                fleet.run(speedup=args.speedup, duration_s=args.duration, stop=stop)
            except KeyboardInterrupt:
                pass
            for ap, stats in zip(fleet.vehicles, fleet.stats()):
                counts = " ".join(f"{k}={v}" for k, v in sorted(stats.items()))
                print(f"SITL_STATS sysid={ap.sysid} t_s={fleet.t_s:.2f} {counts}", flush=True)
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    print("SITL_STOPPED", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
