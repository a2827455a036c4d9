"""MAVLink 2 signing in the simulated autopilot, as PX4 and ArduPilot do it (docs/signing.md).

In memory (lockstep): SETUP_SIGNING provisioning, refusal while armed, rotation only
signed, all-zero key disables, the profiles' unsigned allowlists and ArduPilot's open
first channel, every rejection counted by reason, the output signed. Over UDP with
pymavlink as the independent client (e2e): provisioned by SETUP_SIGNING, an unsigned
setpoint from another client is dropped and counted, a signed one is taken, and
pymavlink verifies what the vehicle signs.
"""

from __future__ import annotations

import os
import time

import pytest

from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.codec import mav
from fcfca_uav.mavlink.signing import Verdict, Verifier, signing_timestamp
from sitl_harness.autopilot import AutopilotError, VehicleSpec
from sitl_harness.fleet import Fleet, FleetConfig, PortConfig, free_udp_ports

from memgcs import MASK_VEL, MemGcs

KEY = bytes(range(1, 33))
KEY2 = bytes(range(101, 133))
T0 = 1_800_000_000.0        # a Unix time for the signing clocks of these tests


class SignedGcs(MemGcs):
    """MemGcs whose encoders sign with ``key`` (None: unsigned); time passed in. It asks
    for no streams at start: the tests count every packet the vehicle takes or refuses."""

    REQUEST_STREAMS = False

    def __init__(self, config: FleetConfig) -> None:
        super().__init__(config)
        self.t_unix = T0
        self.key: bytes | None = None

    def use_key(self, key: bytes | None) -> None:
        self.key = key
        self.enc = {lk: codec.Encoder(255, 190, signing_key=key, link_id=i) for i, lk in enumerate(("gcs", "api"))}

    def packet(self, name: str, **fields) -> bytes:
        self.t_unix += 0.01
        return self.enc["gcs"].message(name, now_unix_s=self.t_unix if self.key else None, **fields)

    def send(self, name: str, instance: int = 0, link: str = "gcs", **fields) -> None:
        self.t_unix += 0.01
        self.fleet.send(instance, link, self.enc[link].message(name, now_unix_s=self.t_unix if self.key else None,
                                                               **fields))

    def raw_out(self, link: str = "gcs", seconds: float = 0.3) -> list[bytes]:
        """Advance ``seconds`` and return the vehicle's raw packets on ``link``."""
        out = []
        for _ in range(int(round(seconds / self.fleet.tick_s))):
            self.fleet.advance(self.fleet.tick_s)
            out += self.fleet.received(0, link)
        return out

    def setup_signing(self, key: bytes, ts: int | None = None, link: str = "gcs") -> None:
        self.send("SETUP_SIGNING", link=link, target_system=1, target_component=1, secret_key=list(key),
                  initial_timestamp=signing_timestamp(self.t_unix) if ts is None else ts)
        self.run(0.1)

    @classmethod
    def ground(cls, profile: str = "px4") -> "SignedGcs":
        return cls(FleetConfig.uniform(1, profile, "multirotor"))


def _param_read(g: SignedGcs, link: str = "gcs") -> None:
    g.send("PARAM_REQUEST_READ", link=link, target_system=1, target_component=1, param_id=b"", param_index=0)


def test_px4_setup_signing_then_only_signed_input_and_signed_output():
    g = SignedGcs.ground("px4")
    ap = g.ap
    g.setup_signing(KEY)                                   # first key: unsigned, on any link
    assert ap.signing_active and ap.stats["signing_setup_accepted"] == 1
    out = g.raw_out("api")
    assert out and all(d[0] == 0xFD and d[2] & 0x01 for d in out)        # everything leaves signed
    check = Verifier(KEY, require_signed=True)
    assert all(check.check(d, T0 + 1) is Verdict.OK for d in out)
    # unsigned input is dropped before decoding and counted; no PARAM_VALUE comes back
    n_values = len(g.messages("PARAM_VALUE"))
    _param_read(g)
    g.run(0.2)
    assert ap.stats["rx_signing_unsigned"] == 1 and len(g.messages("PARAM_VALUE")) == n_values
    # unsigned setpoint on the api link: dropped, counted, not taken
    g.setpoint(MASK_VEL, vel=(1.0, 0.0, 0.0))
    g.run(0.1)
    assert ap.stats["rx_signing_unsigned"] == 2 and ap.stats["setpoints_accepted"] == 0
    # HEARTBEAT is on PX4's unsigned allowlist
    hb0 = ap.gcs_heartbeats
    g.send("HEARTBEAT", type=mav.MAV_TYPE_GCS, autopilot=mav.MAV_AUTOPILOT_INVALID, base_mode=0, custom_mode=0,
           system_status=mav.MAV_STATE_ACTIVE, mavlink_version=3)
    g.run(0.1)
    assert ap.gcs_heartbeats == hb0 + 1 and ap.stats["rx_signing_unsigned_accepted"] == 1
    # signed with the key: answered; a signed setpoint is taken
    g.use_key(KEY)
    _param_read(g)
    g.run(0.2)
    assert len(g.messages("PARAM_VALUE")) == n_values + 1
    g.setpoint(MASK_VEL, vel=(1.0, 0.0, 0.0))
    g.run(0.1)
    assert ap.stats["setpoints_accepted"] == 1
    # a wrong key and a replay are rejected, each counted by reason
    wrong = codec.Encoder(255, 190, signing_key=KEY2)
    g.send_raw(wrong.message("PARAM_REQUEST_READ", now_unix_s=g.t_unix + 1, target_system=1, target_component=1,
                             param_id=b"", param_index=0))
    again = g.packet("PARAM_REQUEST_READ", target_system=1, target_component=1, param_id=b"", param_index=0)
    g.send_raw(again)
    g.send_raw(again)
    g.run(0.2)
    assert ap.stats["rx_signing_bad_signature"] == 1 and ap.stats["rx_signing_replayed"] == 1
    assert len(g.messages("PARAM_VALUE")) == n_values + 2      # only the first copy answered


def test_setup_signing_refused_while_armed_with_the_profiles_text():
    for profile, text in (("px4", "MAVLink signing: rejected while armed"),
                          ("ardupilot", "ERROR: Won't setup signing when armed")):
        g = SignedGcs(FleetConfig.uniform(1, profile, "multirotor", airborne_alt_m=20.0))
        g.setup_signing(KEY)
        assert not g.ap.signing_active and g.ap.stats["signing_setup_refused"] == 1
        texts = [bytes(m.text).rstrip(b"\0").decode() if not isinstance(m.text, str) else m.text
                 for m in g.messages("STATUSTEXT")]
        assert any(t.rstrip("\0") == text for t in texts), texts


def test_rotation_needs_the_current_key_and_the_zero_key_disables():
    g = SignedGcs.ground("px4")
    ap = g.ap
    g.setup_signing(KEY)
    g.setup_signing(KEY2)                                   # unsigned rotation attempt: dropped
    assert ap.stats["signing_setup_accepted"] == 1 and ap.stats["rx_signing_unsigned"] == 1
    assert all(Verifier(KEY).check(d, T0 + 1) is Verdict.OK for d in g.raw_out())
    g.use_key(KEY)
    g.setup_signing(KEY2)                                   # signed with the current key: rotated
    assert ap.stats["signing_setup_accepted"] == 2
    assert all(Verifier(KEY2).check(d, T0 + 1) is Verdict.OK for d in g.raw_out())
    g.use_key(KEY2)
    g.setup_signing(bytes(32), ts=0)                        # all-zero key, signed: signing off
    assert not ap.signing_active and ap.stats["signing_setup_disabled"] == 1
    out = g.raw_out()
    assert out and not any(d[2] & 0x01 for d in out)
    g.use_key(None)
    n = len(g.messages("PARAM_VALUE"))
    _param_read(g)
    g.run(0.2)
    assert len(g.messages("PARAM_VALUE")) == n + 1


def test_ardupilot_first_channel_open_api_link_closed_radio_status_allowed():
    g = SignedGcs.ground("ardupilot")
    ap = g.ap
    g.setup_signing(KEY, link="api")
    assert ap.signing_active
    n = len(g.messages("PARAM_VALUE"))
    _param_read(g, "gcs")                                   # channel 0: unsigned still taken
    _param_read(g, "api")                                   # any other: dropped
    g.send("RADIO_STATUS", link="api", rssi=200, remrssi=190, txbuf=90, noise=20, remnoise=21, rxerrors=0, fixed=0)
    g.run(0.2)
    assert len(g.messages("PARAM_VALUE")) == n + 1
    assert ap.stats["rx_signing_unsigned"] == 1 and ap.stats["rx_signing_unsigned_accepted"] == 2
    # and ArduPilot takes an unsigned rotation on channel 0 (the reason to keep it off any network)
    g.setup_signing(KEY2, link="gcs")
    assert ap.stats["signing_setup_accepted"] == 2
    assert all(Verifier(KEY2).check(d, T0 + 1) is Verdict.OK for d in g.raw_out("api"))


def test_a_key_at_boot_and_bad_spec_values():
    base = FleetConfig.uniform(1, "px4", "multirotor").vehicles[0]
    spec = VehicleSpec(profile="px4", limits=base.limits, home=base.home, signing_key=KEY,
                       signing_timestamp=signing_timestamp(T0))
    g = SignedGcs(FleetConfig(vehicles=(spec,)))
    out = g.raw_out()
    v = Verifier(KEY, require_signed=True)
    assert out and all(v.check(d, T0) is Verdict.OK for d in out)
    assert int.from_bytes(out[0][-12:-6], "little") >= signing_timestamp(T0)
    with pytest.raises(AutopilotError, match="signing_key"):
        VehicleSpec(profile="px4", limits=base.limits, home=base.home, signing_key=b"short")
    with pytest.raises(AutopilotError, match="signing_timestamp"):
        VehicleSpec(profile="px4", limits=base.limits, home=base.home, signing_key=KEY, signing_timestamp=-1)


@pytest.mark.e2e
def test_pymavlink_provisions_a_vehicle_over_udp_unsigned_setpoint_dropped_signed_taken():
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    gport, aport = free_udp_ports(2)
    fleet = Fleet(FleetConfig.uniform(1, "px4", "multirotor", ports=PortConfig(
        gcs_local_base=0, api_local_base=0, gcs_remote_port=gport, api_remote_base=aport)))
    fleet.start_background(2.0)
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gport}", source_system=255, source_component=190,
                                     dialect="ardupilotmega")
    api = mavutil.mavlink_connection(f"udpin:127.0.0.1:{aport}", source_system=254, source_component=190,
                                     dialect="ardupilotmega")
    ap = fleet.vehicle(0)
    try:
        assert gcs.wait_heartbeat(timeout=30) is not None and api.wait_heartbeat(timeout=30) is not None
        key = os.urandom(32)
        ts = signing_timestamp(time.time())
        gcs.mav.setup_signing_send(1, 1, list(key), ts)
        gcs.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=None, initial_timestamp=ts)
        deadline = time.monotonic() + 30.0     # a ceiling: the loop ends when it holds
        while not ap.signing_active and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ap.signing_active and ap.stats["signing_setup_accepted"] == 1

        def setpoint(conn):
            conn.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, MASK_VEL,
                                                        0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0)

        for _ in range(5):                                  # the unsigned client: dropped, counted
            setpoint(api)
            time.sleep(0.05)
        deadline = time.monotonic() + 30.0
        while ap.stats["rx_signing_unsigned"] < 5 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ap.stats["rx_signing_unsigned"] >= 5 and ap.stats["setpoints_accepted"] == 0
        for _ in range(5):                                  # the signed one: taken
            setpoint(gcs)
            time.sleep(0.05)
        deadline = time.monotonic() + 30.0
        while ap.stats["setpoints_accepted"] < 5 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ap.stats["setpoints_accepted"] == 5
        # pymavlink (which drops unsigned input now that it has the key) verifies the vehicle
        m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
        assert m is not None and m.get_srcSystem() == 1 and m._signed
        assert gcs.mav.signing.goodsig_count > 0 and gcs.mav.signing.badsig_count == 0
        # a signed command is acknowledged (signed), an unsigned one from the other client is not
        api.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                  0, 0, 0, 0, 0, 0)
        assert api.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0) is None
        gcs.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                  0, 0, 0, 0, 0, 0)
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
        assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED and ack._signed
    finally:
        gcs.close()
        api.close()
        fleet.stop()
        fleet.close()


def test_fcfca_sitl_key_boots_a_signing_vehicle_and_refuses_an_open_key_file(tmp_path):
    """``fcfca-sitl --key FILE``: the vehicle signs what it sends (pymavlink verifies it),
    drops an unsigned client's setpoints and takes signed ones (its SITL_STATS line
    counts both); a key file others may read is refused naming it (exit 2)."""
    import signal
    import subprocess
    import sys

    from pymavlink import mavutil

    from sitlproc import Lines, sitl_env

    os.environ.setdefault("MAVLINK20", "1")
    key = os.urandom(32)
    kf = tmp_path / "vehicle.key"
    kf.write_text(key.hex() + "\n")
    kf.chmod(0o644)
    bad = subprocess.run([sys.executable, "-m", "sitl_harness.cli", "--key", str(kf), "--duration", "1"],
                         capture_output=True, text=True, env=sitl_env(), timeout=30)
    assert bad.returncode == 2 and str(kf) in bad.stderr and "chmod 600" in bad.stderr
    kf.chmod(0o600)
    gport, aport = free_udp_ports(2)
    sitl = subprocess.Popen([sys.executable, "-m", "sitl_harness.cli", "--key", str(kf), "--speedup", "2",
                             "--gcs-port", str(gport), "--gcs-local-base", "0", "--api-local-base", "0",
                             "--api-remote-base", str(aport)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=sitl_env())
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gport}", source_system=255, source_component=190,
                                     dialect="ardupilotmega")
    api = mavutil.mavlink_connection(f"udpin:127.0.0.1:{aport}", source_system=254, source_component=190,
                                     dialect="ardupilotmega")
    try:
        out = Lines(sitl)
        out.wait_for(r"^SITL_READY count=1", 120.0)      # a ceiling: a process start on a starved machine
        gcs.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=None,
                          initial_timestamp=signing_timestamp(time.time()))
        m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        assert m is not None and m._signed and gcs.mav.signing.goodsig_count > 0
        assert api.wait_heartbeat(timeout=5) is not None       # unsigned client hears, cannot check
        for conn in (api, gcs):
            for _ in range(5):
                conn.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, MASK_VEL,
                                                            0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0)
                time.sleep(0.05)
        time.sleep(0.5)
        sitl.send_signal(signal.SIGINT)
        stats = out.wait_for(r"^SITL_STATS sysid=1 .*", 60.0).group(0)
        assert sitl.wait(timeout=60) == 0
        counts = dict(kv.split("=") for kv in stats.split()[1:])
        assert int(counts["rx_signing_unsigned"]) >= 5
        assert int(counts["setpoints_accepted"]) == 5
    finally:
        gcs.close()
        api.close()
        if sitl.poll() is None:
            sitl.kill()
