"""In-memory ground station for the simulated-autopilot tests.

``MemGcs`` plays a ground station: it encodes with its own sysid 255, feeds the
fleet over its in-memory lockstep transport, advances simulated time, and parses
what comes back.
"""

from __future__ import annotations

from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.codec import mav
from fcfca_uav.mavlink.modes import VehicleClass
from sitl_harness.fleet import Fleet, FleetConfig
from sitl_harness.profiles import ARDUPILOT, PX4

NAN = float("nan")
IGNORE_POS = 0b111
IGNORE_VEL = 0b111 << 3
IGNORE_ACC = 0b111 << 6
IGNORE_YAW_RATE = 1 << 11
MASK_VEL = IGNORE_POS | IGNORE_ACC | IGNORE_YAW_RATE
MASK_POS = IGNORE_VEL | IGNORE_ACC | IGNORE_YAW_RATE
MASK_POS_VEL = IGNORE_ACC | IGNORE_YAW_RATE


class MemGcs:
    """A ground station on the in-memory transport of a lockstep fleet."""

    #: ask ArduPilot vehicles for their streams at start (a ground station does)
    REQUEST_STREAMS = True

    def __init__(self, config: FleetConfig) -> None:
        self.fleet = Fleet(config, transport="memory")
        self.enc = {link: codec.Encoder(255, 190) for link in ("gcs", "api")}
        self.parser = codec.Parser()
        self.log: list[tuple[float, int, str, codec.Message]] = []  # (t, instance, link, msg)
        # an ArduPilot vehicle streams only HEARTBEAT until asked (strict, the default):
        # ask for every stream on both links, as MAVProxy and QGroundControl do on connecting
        if self.REQUEST_STREAMS:
            for i, ap in enumerate(self.fleet.vehicles):
                if ap.profile is ARDUPILOT:
                    for link in ("gcs", "api"):
                        self.fleet.send(i, link, self.enc[link].message(
                            "REQUEST_DATA_STREAM", target_system=ap.sysid, target_component=1, req_stream_id=0,
                            req_message_rate=10, start_stop=1))

    @classmethod
    def single(cls, profile="px4", vehicle_type="multirotor", **kw) -> "MemGcs":
        return cls(FleetConfig.uniform(1, profile, vehicle_type, **kw))

    @property
    def ap(self):
        return self.fleet.vehicles[0]

    def send(self, name: str, instance: int = 0, link: str = "gcs", **fields) -> None:
        self.fleet.send(instance, link, self.enc[link].message(name, **fields))

    def send_raw(self, data: bytes, instance: int = 0, link: str = "gcs") -> None:
        self.fleet.send(instance, link, data)

    def run(self, seconds: float) -> list[codec.Message]:
        """Advance and collect; returns what arrived on instance 0's gcs link."""
        new = []
        ticks = max(1, int(round(seconds / self.fleet.tick_s)))
        for _ in range(ticks):
            self.fleet.advance(self.fleet.tick_s)
            for i in range(len(self.fleet.vehicles)):
                for link in ("gcs", "api"):
                    for d in self.fleet.received(i, link):
                        for m in self.parser.feed_datagram(d):
                            self.log.append((self.fleet.t_s, i, link, m))
                            if i == 0 and link == "gcs":
                                new.append(m)
        return new

    def command(self, command: int, *params: float, instance: int = 0, link: str = "gcs",
                confirmation: int = 0) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.send("COMMAND_LONG", instance, link, target_system=instance + 1, target_component=1,
                  command=command, confirmation=confirmation, param1=p[0], param2=p[1],
                  param3=p[2], param4=p[3], param5=p[4], param6=p[5], param7=p[6])
        acks = [m for m in self.run(self.fleet.tick_s)
                if m.get_type() == "COMMAND_ACK" and m.command == command]
        if instance != 0:
            acks = [m for (_, i, lk, m) in self.log[-50:] if i == instance and lk == link
                    and m.get_type() == "COMMAND_ACK" and m.command == command][-1:]
        assert len(acks) == 1, f"expected exactly one COMMAND_ACK for {command}, got {len(acks)}"
        ack = acks[0]
        assert ack.target_system == 255 and ack.target_component == 190
        return ack.result

    def setpoint(self, mask: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), yaw=0.0,
                 frame: int = mav.MAV_FRAME_LOCAL_NED, instance: int = 0, link: str = "api") -> None:
        self.send("SET_POSITION_TARGET_LOCAL_NED", instance, link, time_boot_ms=0,
                  target_system=instance + 1, target_component=1, coordinate_frame=frame,
                  type_mask=mask, x=pos[0], y=pos[1], z=pos[2], vx=vel[0], vy=vel[1], vz=vel[2],
                  afx=0.0, afy=0.0, afz=0.0, yaw=yaw, yaw_rate=0.0)

    def fly_setpoints(self, seconds: float, mask: int, hz: float = 20.0, **kw) -> None:
        for _ in range(int(round(seconds * hz))):
            self.setpoint(mask, **kw)
            self.run(1.0 / hz)

    def arm_and_takeoff(self, alt_m: float = 5.0) -> None:
        ap = self.ap
        if ap.profile is ARDUPILOT and ap.vclass is VehicleClass.MULTIROTOR:
            assert self.command(mav.MAV_CMD_DO_SET_MODE, 1, 4) == mav.MAV_RESULT_ACCEPTED
        assert self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
        if ap.profile is PX4:
            alt_amsl = ap.home.alt_m + alt_m
            r = self.command(mav.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, alt_amsl)
        else:
            r = self.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m)
        assert r == mav.MAV_RESULT_ACCEPTED
        self.run(alt_m / 1.5 + 6.0)
        assert not ap.state.on_ground and abs(ap.state.alt_m - alt_m) < 0.3

    def messages(self, name: str, instance: int = 0, link: str = "gcs", since: float = -1.0):
        return [m for (t, i, lk, m) in self.log if i == instance and lk == link
                and m.get_type() == name and t > since]


# ------------------------------------------------------------------------------ tests
