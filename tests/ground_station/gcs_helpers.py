"""Helpers for the ground-station tests: sitl fleets on OS-chosen loopback ports and a
station listening where their ``gcs`` links send."""

from __future__ import annotations

import time

from fcfca_uav.mavlink.frames import GeoPoint, ned_to_geodetic, to_e7
from fcfca_uav.mavlink.modes import FlightMode
from ground_station.links import UdpLink
from ground_station.model import FleetModel, ModelConfig
from ground_station.station import Station
from sitl_harness import dynamics as dyn
from sitl_harness.fleet import Fleet, FleetConfig, PortConfig, VehicleSpec, free_udp_ports

HOME = GeoPoint(47.397742, 8.545594, 488.0)


def ports(gcs_port: int, api_port: int = 0) -> PortConfig:
    return PortConfig(gcs_local_base=0, api_local_base=0, gcs_remote_port=gcs_port, api_remote_base=api_port)


def copters(offsets_ne_m, profile="ardupilot", alt_m=20.0, home=HOME, gcs_port=None, mode=FlightMode.OFFBOARD,
            api_port=0, **kw) -> Fleet:
    """Airborne copters at ``offsets_ne_m`` [(north, east)] of ``home`` (each its own home),
    GUIDED (ardupilot) / OFFBOARD by default, ``gcs`` links sending to ``gcs_port``."""
    specs = []
    for n, e in offsets_ne_m:
        h = ned_to_geodetic((float(n), float(e), 0.0), home)
        specs.append(VehicleSpec(profile=profile, limits=dyn.VehicleLimits.multirotor(),
                                 home=GeoPoint(h.lat_deg, h.lon_deg, home.alt_m),
                                 pos_ned_m=(0.0, 0.0, -alt_m), airborne=True, mode=mode))
    return Fleet(FleetConfig(vehicles=tuple(specs), ports=ports(gcs_port, api_port), **kw))


def station(gcs_port: int, record=None, extra_links=(), **cfg) -> Station:
    links = [UdpLink(f"udpin:127.0.0.1:{gcs_port}", name="gcs")]
    links += [UdpLink(url, name=name) for name, url in extra_links]
    return Station(links, FleetModel(ModelConfig(**cfg)), record=record)


def free_port() -> int:
    return free_udp_ports(1)[0]


def run_until(st: Station, cond, timeout_s: float, what: str):
    """Step the station until ``cond(snapshot)`` holds; returns that snapshot."""
    end = time.monotonic() + timeout_s
    snap = None
    while time.monotonic() < end:
        st.step(0.05)
        snap = st.model.snapshot(st.clock())
        if cond(snap):
            return snap
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}; last snapshot: "
                         f"{None if snap is None else snap.as_dict()}")


def goto(st: Station, sysid: int, north_m: float, east_m: float, alt_m: float = 20.0, origin: GeoPoint = HOME) -> None:
    """Send one SET_POSITION_TARGET_GLOBAL_INT (position only, relative altitude) to ``sysid``."""
    g = ned_to_geodetic((north_m, east_m, 0.0), origin)
    st.send("SET_POSITION_TARGET_GLOBAL_INT", time_boot_ms=0, target_system=sysid, target_component=1,
            coordinate_frame=6, type_mask=3576, lat_int=to_e7(g.lat_deg), lon_int=to_e7(g.lon_deg),
            alt=alt_m, vx=0.0, vy=0.0, vz=0.0, afx=0.0, afy=0.0, afz=0.0, yaw=0.0, yaw_rate=0.0)
