"""Fuzz the companion's receive path: the companion core and its real parser.

A :class:`~fcfca_uav.companion.core.CompanionCore` of the paper's two-UAV outfield
formation (scenarios/formations/companion_outfield.toml) is engaged (PX4 OFFBOARD) by
the test playing its autopilot and the other companion. Each fuzz input is one
datagram handed to ``CompanionCore.receive`` on the formation network or the autopilot
link (exactly what the daemon's loop hands over from a readable socket), then two
``tick``\\ s. Inputs: random bytes,
valid packets truncated / bit-flipped / spliced, and valid-CRC messages (every
FCFCA_* message, HEARTBEAT, GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ...) whose fields
range over their whole wire type (NaN, inf, huge, negative, ids outside the
formation, wrong sysids); FCFCA_PLAN also with a correct digest, so that hostile
content reaches the plan check and not only the digest compare.

Properties, per input:

* no exception escapes ``receive`` or ``tick``, and each input (its ``receive`` and
  the two ``tick``\\ s after it) is handled within :data:`RX_CPU_BOUND_S` of CPU time
  (:func:`fuzzkit.cpu_bounded`: a plan's exact check included; wall time would measure
  the machine's load);
* a rejected input changes no state: the guidance state (epoch, phase, targets,
  transition vectors), the held and pending plan, the command table, the acks, the
  peer table, the own track and the autopilot view are compared before/after
  ``receive``; which inputs must be rejected is decided by :func:`must_reject`
  from the decoded message (the rules the daemon documents);
* a plan is held only if ``verify`` accepts it, and whatever plan is going to be
  flown passes the exact check, however it was tampered with;
* nothing non-finite ever leaves the companion: every setpoint to the autopilot and
  every FCFCA_PEER_STATE / FCFCA_STATUS it sends has finite fields;
* with a formation key: an unsigned, wrongly signed or replayed message changes
  nothing at all (not even the list of ground stations) and is counted.

State is restored after every input, so each example starts from the same engaged,
formed formation.
"""

from __future__ import annotations

import copy
import math
import os
import time
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import event, example, given
from hypothesis import strategies as st

from fcfca_uav.companion import consensus as cs
from fcfca_uav.companion.config import parse_config, with_network
from fcfca_uav.companion.core import PEER_CLOCK_STEP_S, CompanionCore, Engage, Link
from fcfca_uav.core.coordination import evaluate
from fcfca_uav.mavlink import modes
from fcfca_uav.mavlink.codec import Encoder, Parser, build, mav
from fcfca_uav.mavlink.frames import GeoPoint, ned_to_geodetic

from fuzzkit import ROOT, cpu_bounded, float_field, fuzz_settings, int_field, message_fields, mutate_packet

CONFIG = ROOT / "scenarios" / "formations" / "companion_outfield.toml"
T0 = 1000.0
#: CPU time one input may take (receive, or the two ticks after it); idle it takes milliseconds
RX_CPU_BOUND_S = 2.0
SLOTS = {0: (0.0, 0.0), 1: (-60.0, 0.0)}
CRUISE = 27.5
AP_SYSID = {0: 1, 1: 2}
GCS = ("127.0.0.1", 9999)           # the ground station / other companion's address
STRANGER = ("127.0.0.1", 9998)      # an address nobody configured

#: What a rejected input must leave as it was (attribute names of the Companion).
STATE = ("state", "peers", "commands", "max_cmd_epoch", "ann", "pending", "acks", "family", "vclass",
         "ap_sysid", "ap_mode", "ap_armed", "ap_last_rx_s", "own", "local_z_m", "local_vel",
         "z_target_m", "engage", "stale_ids", "sample_timer", "_last", "min_distance_m")


def fingerprint(o):
    """A comparable, NaN-safe picture of ``o`` (numpy arrays by bytes, floats by repr)."""
    if isinstance(o, np.ndarray):
        return ("nd", o.shape, str(o.dtype), o.tobytes())
    if isinstance(o, float):
        return ("f", repr(o))
    if isinstance(o, dict):
        return ("d", tuple(sorted((repr(k), fingerprint(v)) for k, v in o.items())))
    if isinstance(o, (list, tuple, set, frozenset)) and not hasattr(o, "_fields"):
        items = [fingerprint(x) for x in o]
        return (type(o).__name__, tuple(sorted(items, key=repr) if isinstance(o, (set, frozenset)) else items))
    if hasattr(o, "__dict__") and not isinstance(o, type):
        return (type(o).__name__, fingerprint(vars(o)))
    if hasattr(o, "__dataclass_fields__"):
        return (type(o).__name__, tuple(fingerprint(getattr(o, f)) for f in o.__dataclass_fields__))
    return ("r", repr(o))


def _finite(*xs) -> bool:
    return all(math.isfinite(float(x)) for x in xs)


class Rig:
    """Companion core ``vid`` engaged in a formed two-vehicle formation at ``t0 + ~1.7 s``.

    No sockets: inputs go to :meth:`CompanionCore.receive` as the daemon hands them over,
    outputs are what :meth:`CompanionCore.take_outgoing` queued. With a key the rig's
    formation time is the Unix time (time_scale 1), so that signatures are current."""

    def __init__(self, vid: int, key: bytes | None = None) -> None:
        self.cfg = with_network(parse_config(CONFIG.read_text(), str(CONFIG)), "127.0.0.1", 14600)
        self.vid, self.other = vid, 1 - vid
        self.key = key
        self.comp = CompanionCore(self.cfg, vid, extra_gcs=(GCS,), key=key)
        self.ap_enc = Encoder(AP_SYSID[vid], 1)
        self.peer_enc = Encoder(AP_SYSID[self.other], 191, signing_key=key, link_id=self.other)
        self.mode = modes.FlightMode.HOLD
        self.t0 = float(int(time.time())) if key is not None else T0
        self.t = self.t0
        for _ in range(80):
            self._feed(self.t)
            self.comp.tick(self.t)
            self.t += 0.05
            if self.comp.engage is Engage.REQUESTING:
                self.mode = modes.FlightMode.OFFBOARD
            if self.comp.engage is Engage.ENGAGED and self.t > self.t0 + 1.5:
                break
        assert self.comp.engage is Engage.ENGAGED, self.comp.engage
        self._feed(self.t)
        self.drain()
        self.base = {a: copy.deepcopy(getattr(self.comp, a)) for a in STATE}
        self.base_gcs = list(self.comp.gcs)

    def geo(self, vid: int, t: float) -> tuple[int, int, int]:
        n, e = SLOTS[vid]
        return ned_to_geodetic((n + CRUISE * (t - self.t0), e, -450.0), GeoPoint(30.0, 120.0, 0.0)).to_mavlink()

    def _feed(self, t: float) -> None:
        enc = modes.encode_mode(modes.AutopilotFamily.PX4, modes.VehicleClass.FIXED_WING, self.mode, armed=True)
        lat, lon, alt = self.geo(self.vid, t)
        boot = int(t * 1000) % 2**32
        for data in (self.ap_enc.message("HEARTBEAT", type=mav.MAV_TYPE_FIXED_WING, autopilot=mav.MAV_AUTOPILOT_PX4,
                                         base_mode=enc.base_mode, custom_mode=enc.custom_mode,
                                         system_status=mav.MAV_STATE_ACTIVE, mavlink_version=3),
                     self.ap_enc.message("LOCAL_POSITION_NED", time_boot_ms=boot, x=0.0, y=0.0, z=-450.0,
                                         vx=CRUISE, vy=0.0, vz=0.0),
                     self.ap_enc.message("GLOBAL_POSITION_INT", time_boot_ms=boot, lat=lat, lon=lon, alt=alt,
                                         relative_alt=alt, vx=int(CRUISE * 100), vy=0, vz=0, hdg=0)):
            self.comp.receive(Link.AUTOPILOT, data, t)
        lat, lon, alt = self.geo(self.other, t)
        self.comp.receive(Link.NETWORK, self.peer_state(t, lat, lon, alt), t, GCS)

    def peer_state(self, t: float, lat: int, lon: int, alt: int, **over) -> bytes:
        f = dict(time_usec=int(t * 1e6), lat=lat, lon=lon, alt=alt, vn=CRUISE, ve=0.0, vd=0.0, epoch=0,
                 vehicle_id=self.other, phase=0, flags=7)
        f.update(over)
        return self.encode_peer("FCFCA_PEER_STATE", f)

    def encode_peer(self, name: str, fields: dict) -> bytes:
        return self.peer_enc.message(name, now_unix_s=time.time() if self.key else None, **fields)

    def drain(self) -> list:
        """Decode what the companion queued for its autopilot and the formation network."""
        out = []
        p = Parser()
        for o in self.comp.take_outgoing():
            out += p.feed_datagram(o.data)
        self.comp.take_events()
        return out

    def snapshot(self):
        return fingerprint({a: getattr(self.comp, a) for a in STATE}), list(self.comp.gcs)

    def restore(self) -> None:
        for a, v in self.base.items():
            setattr(self.comp, a, copy.deepcopy(v))
        self.comp.gcs[:] = self.base_gcs
        self.drain()

    def deliver(self, data: bytes, link: str, addr: tuple[str, int] = GCS):
        """The companion receives one datagram; returns (state before, after)."""
        self.restore()
        before = self.snapshot()
        with cpu_bounded(RX_CPU_BOUND_S, f"receive of {len(data)} bytes on the {link} link"):
            if link == "net":
                self.comp.receive(Link.NETWORK, data, self.t, addr)
            else:
                self.comp.receive(Link.AUTOPILOT, data, self.t)
        after = self.snapshot()
        with cpu_bounded(RX_CPU_BOUND_S, "two ticks after an input"):
            for k in range(2):
                self.comp.tick(self.t + k * self.comp.period_s)
        check_outputs(self.drain())
        return before, after


def check_outputs(msgs) -> None:
    """Nothing non-finite leaves the companion."""
    for m in msgs:
        t = m.get_type()
        if t == "SET_POSITION_TARGET_LOCAL_NED":
            assert _finite(m.vx, m.vy, m.vz), f"non-finite setpoint {m}"
        elif t == "FCFCA_PEER_STATE":
            assert _finite(m.vn, m.ve, m.vd), f"non-finite peer state sent {m}"
        elif t == "FCFCA_STATUS":
            assert _finite(m.min_distance_m, m.scale, m.loop_dt_ms), f"non-finite status sent {m}"


# ---------------------------------------------------------------------- the oracle


def must_reject(rig: Rig, m, link: str) -> str | None:
    """Why the daemon must ignore ``m`` (decoded from the input), or None if it may act.

    These are the receive rules of docs/companion.md: a peer state only from another
    formation vehicle, with a position on the globe and finite velocities, newer than
    the one held; a command only for a new epoch, two distinct formation vehicles or
    all of them with finite targets; a plan only when it verifies; an ack or status
    only from a formation vehicle; autopilot data only from the autopilot's sysid,
    with a position on the globe (lat = lon = 0 is no fix) and finite local values.
    Judged against the state before the input (``rig.base``).
    """
    c = SimpleNamespace(**rig.base, id=rig.comp.id, ids=rig.comp.ids)
    t = m.get_type()
    if link == "ap":
        src = m.get_srcSystem()
        if t == "HEARTBEAT":
            if modes.detect_autopilot(m.autopilot) is None or modes.vehicle_class_from_mav_type(m.type) is None:
                return "not an autopilot heartbeat"
            return None if src == c.ap_sysid else "heartbeat from another sysid"
        if t in ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED") and src != c.ap_sysid:
            return "telemetry from another sysid"
        if t == "GLOBAL_POSITION_INT":
            if not (-90e7 <= m.lat <= 90e7 and -180e7 <= m.lon <= 180e7):
                return "position off the globe"
            if m.lat == 0 and m.lon == 0:
                return "no fix"
            return None
        if t == "LOCAL_POSITION_NED":
            return None if _finite(m.z, m.vx, m.vy, m.vz) else "non-finite local position"
        return "nothing the companion takes from its autopilot"
    if t == "FCFCA_PEER_STATE":
        if m.vehicle_id == c.id or m.vehicle_id not in c.ids:
            return "not another vehicle of the formation"
        if not (-90e7 <= m.lat <= 90e7 and -180e7 <= m.lon <= 180e7) or not _finite(m.vn, m.ve, m.vd):
            return "impossible state"
        prev = c.peers.get(m.vehicle_id)
        # not newer, but not far older either: a state more than PEER_CLOCK_STEP_S older is
        # the peer's clock stepping back onto its autopilot's time, taken (and stale at once)
        t_s = m.time_usec * 1e-6
        return ("not newer" if prev is not None and prev.t_s - PEER_CLOCK_STEP_S < t_s <= prev.t_s else None)
    if t == "FCFCA_FORMATION_COMMAND":
        if m.epoch in c.commands or m.epoch <= c.state.epoch:
            return "old epoch"
        if m.command == mav.FCFCA_COMMAND_SWAP:
            ok = m.swap_a in c.ids and m.swap_b in c.ids and m.swap_a != m.swap_b
            return None if ok else "not a swap of two formation vehicles"
        if m.command == mav.FCFCA_COMMAND_NEW_CONFIGURATION:
            n = m.count
            if sorted(m.vehicle_ids[:n]) != sorted(c.ids):
                return "ids do not match"
            return None if _finite(*m.target_n[:n], *m.target_e[:n]) else "non-finite targets"
        return "unknown command"
    if t == "FCFCA_PLAN":
        return None          # decided by what verify() answers: see test_plans_*
    if t == "FCFCA_PLAN_ACK":
        ok = (c.ann is not None and m.epoch == c.ann.epoch and m.digest == c.ann.digest
              and m.result == cs.AckResult.ACCEPTED and m.vehicle_id in c.ids)
        return None if ok else "not an accepted ack of the held plan"
    if t == "FCFCA_STATUS":
        if m.vehicle_id == c.id or m.vehicle_id not in c.ids:
            return "not another vehicle of the formation"
        return None
    return "not a formation-network message the companion acts on"


def assert_rejected_changes_nothing(rig: Rig, data: bytes, link: str, before, after) -> None:
    msgs = Parser().feed_datagram(data)      # what the input decodes to
    reasons = [must_reject(rig, m, link) for m in msgs]
    event("does not decode" if not msgs else "must be rejected" if all(reasons) else "may be acted on")
    if all(reasons):
        assert after == before, f"rejected input ({reasons}) changed the companion's state: {msgs}"


# ---------------------------------------------------------------------- inputs

NET_MESSAGES = ("FCFCA_PEER_STATE", "FCFCA_FORMATION_COMMAND", "FCFCA_PLAN", "FCFCA_PLAN_ACK", "FCFCA_STATUS",
                "HEARTBEAT", "STATUSTEXT", "COMMAND_LONG", "GLOBAL_POSITION_INT")
AP_MESSAGES = ("HEARTBEAT", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "COMMAND_ACK", "STATUSTEXT",
               "SYS_STATUS", "FCFCA_FORMATION_COMMAND")


def hints(rig: Rig) -> dict:
    """Plausible values mixed into the whole-range fields, so that inputs get past the
    first checks: formation vehicle ids, epochs near the current one, a position near
    the formation, the autopilot's own enums."""
    lat, lon, _ = rig.geo(rig.other, rig.t)
    ids = int_field(0, 255, (0, 1, 2, 200, 201, 255))
    return {
        "vehicle_id": ids, "swap_a": ids, "swap_b": ids, "coordinator": ids, "vehicle_ids": ids,
        "epoch": int_field(0, 2**32 - 1, (0, 1, 2, 3)), "count": int_field(0, 255, (0, 1, 2, 3, 8, 9)),
        "command": int_field(0, 255, (1, 2, 3)), "result": int_field(0, 255, (0, 1, 2, 3)),
        "lat": int_field(-2**31, 2**31 - 1, (lat, lat + 1000, 0, 900000000, 900000001)),
        "lon": int_field(-2**31, 2**31 - 1, (lon, lon - 1000, 0, 1800000000, -1800000001)),
        "time_usec": int_field(0, 2**64 - 1, (int(rig.t * 1e6), int(rig.t * 1e6) + 1, int(rig.t * 1e6) - 1)),
        "phase": int_field(0, 255, (0, 1, 2, 3, 4)), "flags": int_field(0, 255, (0, 7, 255)),
        "autopilot": int_field(0, 255, (mav.MAV_AUTOPILOT_PX4, mav.MAV_AUTOPILOT_ARDUPILOTMEGA)),
        "type": int_field(0, 255, (mav.MAV_TYPE_FIXED_WING, mav.MAV_TYPE_QUADROTOR, mav.MAV_TYPE_GCS)),
        "vn": float_field((CRUISE,)), "target_n": float_field((0.0, 100.0, -60.0)),
    }


def encode(enc: Encoder, name: str, fields: dict, signed: bool = False) -> bytes:
    return enc.encode(build(name, **fields), now_unix_s=time.time() if signed else None)


@st.composite
def net_input(draw, rig: Rig) -> bytes:
    kind = draw(st.sampled_from(("message", "message", "message", "mutated", "bytes")))
    if kind == "bytes":
        return draw(st.binary(max_size=300))
    name = draw(st.sampled_from(NET_MESSAGES))
    fields = draw(message_fields(name, hints(rig)))
    sysid = draw(st.sampled_from((AP_SYSID[rig.other], 200 + rig.vid, 255, AP_SYSID[rig.vid], 1)))
    data = encode(Encoder(sysid, draw(st.sampled_from((191, 190, 1)))), name, fields)
    return draw(mutate_packet(data)) if kind == "mutated" else data


@st.composite
def ap_input(draw, rig: Rig) -> bytes:
    kind = draw(st.sampled_from(("message", "message", "message", "mutated", "bytes")))
    if kind == "bytes":
        return draw(st.binary(max_size=300))
    name = draw(st.sampled_from(AP_MESSAGES))
    fields = draw(message_fields(name, hints(rig)))
    sysid = draw(st.sampled_from((AP_SYSID[rig.vid], AP_SYSID[rig.vid], AP_SYSID[rig.other], 255)))
    data = encode(Encoder(sysid, draw(st.sampled_from((1, 1, 191)))), name, fields)
    return draw(mutate_packet(data)) if kind == "mutated" else data


def genuine_plan(rig: Rig) -> cs.Announcement:
    """The plan the coordinator would announce for a swap of the two vehicles (epoch 1),
    starting in 5 s (so that it is still pending after the two ticks of ``deliver``)."""
    if not hasattr(rig, "_genuine"):
        c = rig.comp
        base = rig.base["state"]
        pos = np.array([SLOTS[v] for v in c.ids], float)
        rig._genuine, _, _ = cs.compute(base, c.gcfg, epoch=1, coordinator=0, ids=c.ids, positions_m=pos,
                                        targets_m=cs.swap_targets(base.targets_m, c.ids, 0, 1),
                                        stale=[False] * len(c.ids), t_snap_s=rig.t, t_start_s=rig.t + 5.0)
        assert rig._genuine.flown, rig._genuine
    return rig._genuine


@st.composite
def tampered_plan(draw, rig: Rig) -> bytes:
    """The genuine plan with one value replaced (or none), re-digested as an attacker
    can (the digest is no signature) or left with the genuine digest."""
    g = genuine_plan(rig)
    arrays = [g.positions_m.copy(), g.targets_m.copy(), g.deltas_m.copy()]
    status, epoch = int(g.status), g.epoch
    what = draw(st.sampled_from(("none", "value", "value", "value", "status", "epoch")))
    if what == "value":
        a = draw(st.integers(0, 2))
        arrays[a][draw(st.integers(0, len(g.ids) - 1)), draw(st.integers(0, 1))] = draw(
            float_field((0.0, 1.0, -1.0, 26.0, -60.0, 100.0)))
    elif what == "status":
        status = draw(int_field(0, 255, (0, 1, 2, 3)))
    elif what == "epoch":
        epoch = draw(int_field(0, 2**32 - 1, (0, 2)))
    p32 = [cs.f32(a) for a in arrays]
    digest = cs.plan_digest(epoch, g.ids, status, *p32) if draw(st.booleans()) or what == "none" else g.digest
    n = len(g.ids)
    pad = lambda a, k: [float(x) for x in a[:, k]] + [0.0] * (8 - n)  # noqa: E731
    fields = dict(t_snap_usec=int(g.t_snap_s * 1e6), t_start_usec=int(g.t_start_s * 1e6), digest=digest,
                  epoch=epoch, pos_n=pad(p32[0], 0), pos_e=pad(p32[0], 1), target_n=pad(p32[1], 0),
                  target_e=pad(p32[1], 1), delta_n=pad(p32[2], 0), delta_e=pad(p32[2], 1),
                  coordinator=0, status=status, count=n, vehicle_ids=list(g.ids) + [0] * (8 - n))
    return encode(Encoder(200, 191), "FCFCA_PLAN", fields)


@st.composite
def plan_input(draw, rig: Rig) -> tuple[bytes, bool]:
    """An FCFCA_PLAN with hostile content and (usually) the digest that matches it, or
    the genuine plan tampered with."""
    if draw(st.booleans()):
        return draw(tampered_plan(rig)), True
    n = draw(st.sampled_from((2, 2, 2, 0, 1, 3, 8)))
    ids = draw(st.sampled_from(((0, 1), (0, 1), (1, 0), (0, 2), (0, 0))))[:n] + (0,) * max(0, n - 2)
    pos = [[draw(float_field((0.0, -60.0, 30.0))) for _ in range(2)] for _ in range(n)]
    tgt = [[draw(float_field((0.0, 100.0, -60.0))) for _ in range(2)] for _ in range(n)]
    dlt = [[draw(float_field((0.0, 5.0, -5.0))) for _ in range(2)] for _ in range(n)]
    status = draw(int_field(0, 255, (0, 1, 2, 3)))
    epoch = draw(int_field(0, 2**32 - 1, (1, 2, 3)))
    p32 = [np.asarray(a, np.float32).reshape(n, 2).astype(np.float64) for a in (pos, tgt, dlt)]
    good_digest = draw(st.booleans()) or draw(st.booleans())
    digest = cs.plan_digest(epoch, ids, status, *p32) if good_digest else draw(int_field(0, 2**64 - 1))
    pad = lambda rows, k: [float(r[k]) for r in rows] + [0.0] * (8 - n)  # noqa: E731
    t_start = int((rig.t + draw(st.sampled_from((-5.0, 0.0, 0.02, 1.0, 1e9)))) * 1e6)
    fields = dict(t_snap_usec=int(rig.t * 1e6), t_start_usec=max(0, min(t_start, 2**64 - 1)), digest=digest,
                  epoch=epoch, pos_n=pad(pos, 0), pos_e=pad(pos, 1), target_n=pad(tgt, 0), target_e=pad(tgt, 1),
                  delta_n=pad(dlt, 0), delta_e=pad(dlt, 1), coordinator=draw(int_field(0, 255, (0, 1))),
                  status=status, count=n, vehicle_ids=list(ids) + [0] * (8 - n))
    return encode(Encoder(AP_SYSID[rig.other], 191), "FCFCA_PLAN", fields), good_digest


# ---------------------------------------------------------------------- rigs

@pytest.fixture(scope="module", params=[0, 1], ids=["coordinator", "follower"])
def rig(request):
    return Rig(request.param)


@pytest.fixture(scope="module")
def signed_rig():
    r = Rig(1, key=bytes(range(32)))
    # a genuine signed peer state the companion has accepted: sending it again is a replay
    lat, lon, alt = r.geo(r.other, r.t)
    r.replay = r.peer_state(r.t + 0.01, lat, lon, alt)
    ok = r.comp.net_parser.signing.stats.ok
    r.comp.receive(Link.NETWORK, r.replay, r.t + 0.01, GCS)
    assert r.comp.net_parser.signing.stats.ok == ok + 1
    assert r.comp.peers[r.other].t_s == pytest.approx(r.t + 0.01)
    r.base = {a: copy.deepcopy(getattr(r.comp, a)) for a in STATE}
    r.packets_ok = r.comp.net_parser.stats.packets_ok
    return r


# ---------------------------------------------------------------------- targets

@fuzz_settings(150)
@given(data=st.data())
def test_formation_network_input_never_crashes_and_rejected_input_changes_nothing(rig, data):
    blob = data.draw(net_input(rig), label="datagram")
    before, after = rig.deliver(blob, "net")
    assert_rejected_changes_nothing(rig, blob, "net", before, after)


@fuzz_settings(120)
@given(data=st.data())
def test_autopilot_input_never_crashes_and_rejected_input_changes_nothing(rig, data):
    blob = data.draw(ap_input(rig), label="datagram")
    before, after = rig.deliver(blob, "ap")
    assert_rejected_changes_nothing(rig, blob, "ap", before, after)


@fuzz_settings(100)
@given(data=st.data())
def test_plans_that_do_not_verify_change_nothing(rig, data):
    """A plan is held only if verify() accepts it; whatever it says, nothing crashes."""
    blob, _ = data.draw(plan_input(rig), label="plan")
    m = Parser().feed_datagram(blob)[0]
    c = rig.comp
    rig.restore()
    before_ann = fingerprint((c.ann, c.pending, c.state, c.acks))
    before, after = rig.deliver(blob, "net")
    ann = c.ann
    if ann is None or fingerprint((ann, c.pending, c.state, c.acks)) == before_ann:
        event("plan not held")
        return
    event("plan held" + (" and flown" if c.pending is not None else ""))
    # something was taken: it must be this plan, for a new epoch, and verify must accept it
    assert ann.epoch == m.epoch > rig.base["state"].epoch
    assert ann.digest == m.digest
    res, st_, _ = cs.verify(rig.base["state"], c.gcfg, ann, c.ids)
    assert res is cs.AckResult.ACCEPTED
    assert np.all(np.isfinite(ann.positions_m)) and np.all(np.isfinite(ann.targets_m))
    assert np.all(np.isfinite(ann.deltas_m))
    if c.pending is not None:        # what will be flown passed the exact check (DESIGN: no plan without it)
        flown = c.pending[1]
        ev = evaluate(ann.positions_m, flown.targets_m, flown.transition_m, c.gcfg.params, c.gcfg.mode)
        assert bool(ev.all_ok), f"an accepted plan fails the exact check: {ann}"


@fuzz_settings(100)
@given(data=st.data())
def test_signed_formation_ignores_unsigned_forged_and_replayed_input(signed_rig, data):
    """With a key, no unsigned or wrongly signed message changes anything at all."""
    rig = signed_rig
    how = data.draw(st.sampled_from(("unsigned", "wrong_key", "flipped", "replayed")), label="how")
    name = data.draw(st.sampled_from(NET_MESSAGES), label="message")
    fields = data.draw(message_fields(name, hints(rig)), label="fields")
    if how == "unsigned":
        blob = encode(Encoder(AP_SYSID[rig.other], 191), name, fields)
    elif how == "wrong_key":
        blob = encode(Encoder(AP_SYSID[rig.other], 191, signing_key=os.urandom(32), link_id=rig.other), name, fields,
                      signed=True)
    elif how == "flipped":
        good = bytearray(rig.encode_peer(name, fields))
        i = data.draw(st.integers(0, len(good) - 1), label="byte")
        good[i] ^= 1 << data.draw(st.integers(0, 7), label="bit")
        blob = bytes(good)
    else:
        blob = rig.replay
    sock = data.draw(st.sampled_from((GCS, STRANGER)), label="from")
    counted = lambda: (rig.comp.signing_rejected, rig.comp.net_parser.stats.garbage_bytes,  # noqa: E731
                       rig.comp.net_parser.stats.truncated_bytes)
    rejected = counted()
    before, after = rig.deliver(blob, "net", sock)
    assert after == before, f"{how} {name} changed the signed companion"
    # dropped by the signing check, or (a flipped start byte) as bytes that start no packet
    assert counted() != rejected, f"{how} {name} was not counted as rejected"
    assert rig.comp.net_parser.stats.packets_ok == rig.packets_ok, "a forged packet reached the decoder"


# ---------------------------------------------------------------------- what the fuzzers found
#
# Each entry is an input one of the targets above found to crash the daemon, put a
# non-finite value on a link, or change state although it must be rejected (see
# docs/fuzzing.md, "Findings"). (link, message, fields given relative to the rig).

NAN, INF = float("nan"), float("inf")


def _found(rig: Rig) -> dict[str, tuple[str, bytes]]:
    lat, lon, alt = rig.geo(rig.other, rig.t)
    mlat, mlon, malt = rig.geo(rig.vid, rig.t)
    boot = int(rig.t * 1000) % 2**32
    ap = Encoder(AP_SYSID[rig.vid], 1)
    peer = lambda **f: rig.peer_state(rig.t + 0.01, **{"lat": lat, "lon": lon, "alt": alt, **f})  # noqa: E731
    cmd = dict(epoch=7, target_n=[0.0, NAN] + [0.0] * 6, target_e=[0.0] * 8,
               command=mav.FCFCA_COMMAND_NEW_CONFIGURATION, count=2, vehicle_ids=[0, 1] + [0] * 6, swap_a=0, swap_b=0)
    nan_pos = np.array([[NAN, NAN], [NAN, NAN]])
    plan = dict(t_snap_usec=int(rig.t * 1e6), t_start_usec=int((rig.t - 5.0) * 1e6),
                digest=cs.plan_digest(1, (0, 1), 2, nan_pos, nan_pos, nan_pos), epoch=1,
                pos_n=[NAN] * 2 + [0.0] * 6, pos_e=[NAN] * 2 + [0.0] * 6, target_n=[NAN] * 2 + [0.0] * 6,
                target_e=[NAN] * 2 + [0.0] * 6, delta_n=[NAN] * 2 + [0.0] * 6, delta_e=[NAN] * 2 + [0.0] * 6,
                coordinator=0, status=2, count=2, vehicle_ids=[0, 1] + [0] * 6)
    return {
        # ParameterError from the guidance step on the next tick: the daemon died
        "peer state with NaN velocity": ("net", peer(vn=NAN)),
        # ValueError from geodetic_to_ned_m inside _receive: the daemon died
        "peer state off the globe": ("net", peer(lat=2**31 - 1)),
        "autopilot position off the globe": ("ap", ap.message(
            "GLOBAL_POSITION_INT", time_boot_ms=boot, lat=2**31 - 1, lon=mlon, alt=malt, relative_alt=malt,
            vx=2750, vy=0, vz=0, hdg=0)),
        # ArduPilot's no-fix 0/0 taken as a position thousands of km from the origin
        "autopilot no-fix 0/0": ("ap", ap.message(
            "GLOBAL_POSITION_INT", time_boot_ms=boot, lat=0, lon=0, alt=malt, relative_alt=malt,
            vx=2750, vy=0, vz=0, hdg=0)),
        # vz = NaN went out in SET_POSITION_TARGET_LOCAL_NED
        "autopilot NaN local position": ("ap", ap.message(
            "LOCAL_POSITION_NED", time_boot_ms=boot, x=NAN, y=NAN, z=NAN, vx=NAN, vy=NAN, vz=NAN)),
        # an infinite velocity became our own track's and went out in FCFCA_PEER_STATE
        "autopilot infinite local velocity": ("ap", ap.message(
            "LOCAL_POSITION_NED", time_boot_ms=boot, x=0.0, y=0.0, z=-450.0, vx=INF, vy=0.0, vz=0.0)),
        # another autopilot's heartbeat on the link changed our mode / armed state
        "heartbeat of another sysid": ("ap", Encoder(AP_SYSID[rig.other], 1).message(
            "HEARTBEAT", type=mav.MAV_TYPE_FIXED_WING, autopilot=mav.MAV_AUTOPILOT_PX4, base_mode=0,
            custom_mode=0, system_status=mav.MAV_STATE_ACTIVE, mavlink_version=3)),
        # stored, relayed to the peers and planned with NaN targets
        "command with NaN targets": ("net", rig.encode_peer("FCFCA_FORMATION_COMMAND", cmd)),
        # held as the plan of epoch 1: the genuine command of epoch 1 was then never planned
        "NaN plan with a valid digest": ("net", rig.encode_peer("FCFCA_PLAN", plan)),
    }


FOUND = ("peer state with NaN velocity", "peer state off the globe", "autopilot position off the globe",
         "autopilot no-fix 0/0", "autopilot NaN local position", "autopilot infinite local velocity",
         "heartbeat of another sysid", "command with NaN targets", "NaN plan with a valid digest")


@pytest.mark.parametrize("case", FOUND)
def test_fuzz_findings_stay_fixed(rig, case):
    link, blob = _found(rig)[case]
    before, after = rig.deliver(blob, link)
    assert after == before, f"{case}: changed the companion's state"
    assert rig.comp.engage is Engage.ENGAGED


@fuzz_settings(60)
@given(blob=st.binary(max_size=64))
@example(blob=bytes.fromhex("fd1c0000000101200000000000000000c07f0000c07f0000c07f0000c07f0000c07f0000c07fdf72"))
def test_raw_autopilot_datagrams(rig, blob):
    """Raw datagrams on the autopilot link; the @example is the shrunk input that sent
    vz = NaN to the autopilot (LOCAL_POSITION_NED of sysid 1, every float NaN)."""
    before, after = rig.deliver(blob, "ap")
    assert_rejected_changes_nothing(rig, blob, "ap", before, after)


# ---------------------------------------------------------------------- autopilot over TCP (a stream)

@pytest.fixture(scope="module")
def tcp_rig():
    """A companion core whose autopilot link is a byte stream (``tcp:``, serial): the stream parser."""
    cfg = with_network(parse_config(CONFIG.read_text(), str(CONFIG)), "127.0.0.1", 14600)
    return CompanionCore(cfg, 1, autopilot_stream=True)


HB = Encoder(2, 1).message("HEARTBEAT", type=mav.MAV_TYPE_FIXED_WING, autopilot=mav.MAV_AUTOPILOT_PX4,
                           base_mode=0, custom_mode=0, system_status=mav.MAV_STATE_ACTIVE, mavlink_version=3)


@fuzz_settings(60)
@given(garbage=st.lists(st.one_of(st.binary(max_size=80),
                                  st.sampled_from((b"\xfd", b"\xfe", b"\xfd\xff", b"\xfe\xff"))),
                        max_size=4).map(b"".join),
       cut=st.integers(0, 600))
def test_garbage_on_a_stream_autopilot_link_never_wedges_it(tcp_rig, garbage, cut):
    """After any garbage, the stream resynchronises: a HEARTBEAT is decoded within one
    maximum-length packet's worth (280 bytes) of valid ones, however the stream is cut
    into reads."""
    comp = tcp_rig
    ok = comp.ap_parser.stats.packets_ok
    data = garbage + HB * (280 // len(HB) + 2)
    comp.receive(Link.AUTOPILOT, data[:cut], T0)
    comp.receive(Link.AUTOPILOT, data[cut:], T0)
    assert comp.ap_parser.stats.packets_ok > ok, f"the stream never resynchronised after {garbage!r}"
    comp.take_outgoing()
    comp.take_events()


def test_the_cpu_bound_counts_this_process_cpu_not_the_wall():
    import pytest

    with pytest.raises(AssertionError, match="busy loop took .* s of CPU"):
        with cpu_bounded(0.01, "busy loop"):
            t = time.process_time()
            while time.process_time() - t < 0.05:
                pass
    with cpu_bounded(0.01, "a sleep"):         # waiting costs no CPU: a loaded machine's wait is not counted
        time.sleep(0.05)
