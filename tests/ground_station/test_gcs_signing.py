"""``fcfca-gcs --key``: the station signs what it sends, accepts only packets signed with
the formation key, counts the rest per link and raises an alert (no fleet needed)."""

from __future__ import annotations

import os
import socket
import time

from fcfca_uav.mavlink.codec import Encoder, Parser
from fcfca_uav.mavlink.signing import Verifier
from ground_station.links import UdpLink
from ground_station.model import AlertKind, FleetModel, ModelConfig
from ground_station.station import Station

from gcs_helpers import free_port, run_until

HB = dict(type=18, autopilot=8, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3)


def test_signed_station_drops_and_counts_unsigned_forged_and_replayed():
    key = os.urandom(32)
    g = free_port()
    st = Station([UdpLink(f"udpin:127.0.0.1:{g}", name="gcs")], FleetModel(ModelConfig()), key=key)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind(("127.0.0.1", 0))
    tx.settimeout(2.0)
    try:
        genuine = Encoder(200, 191, signing_key=key)
        good = genuine.message("HEARTBEAT", now_unix_s=time.time(), **HB)
        tx.sendto(good, ("127.0.0.1", g))
        snap = run_until(st, lambda s: st.model.messages >= 1, 3.0, "signed heartbeat ingested")
        assert not [a for a in snap.alerts if a.kind is AlertKind.SIGNING_REJECTED]
        n = st.model.messages
        tx.sendto(Encoder(201, 191).message("HEARTBEAT", **HB), ("127.0.0.1", g))                  # unsigned
        tx.sendto(Encoder(201, 191, signing_key=os.urandom(32)).message("HEARTBEAT", now_unix_s=time.time(), **HB),
                  ("127.0.0.1", g))                                                              # wrong key
        tx.sendto(good, ("127.0.0.1", g))                                                        # replayed
        snap = run_until(st, lambda s: s.links[0]["signing_rejected"] >= 3, 3.0, "three rejections counted")
        assert st.model.messages == n                          # none of them reached the model
        assert snap.links[0]["last_rejection"] == "signing: replayed"
        alerts = [a for a in snap.alerts if a.kind is AlertKind.SIGNING_REJECTED]
        assert alerts and alerts[0].subject == "gcs" and "3 packets" in alerts[0].message
        # what the station sends is signed with the key (heard by the sender's socket)
        st.send("HEARTBEAT", **HB)
        p = Parser(signing=Verifier(key, require_signed=True))
        data, _ = tx.recvfrom(65536)
        while not p.feed_datagram(data, time.time()):
            data, _ = tx.recvfrom(65536)
        assert p.signing.stats.ok >= 1 and p.signing.stats.rejected == 0
    finally:
        tx.close()
        st.close()


def test_one_datagram_with_a_rejected_then_a_good_packet_is_counted_not_a_crash():
    """A rejected packet followed by a genuine one in the same datagram: the station
    counts the one, ingests the other and names the rejection (it used to index an
    error list the good packet's decode had cleared, and the station died)."""
    key = os.urandom(32)
    g = free_port()
    st = Station([UdpLink(f"udpin:127.0.0.1:{g}", name="gcs")], FleetModel(ModelConfig()), key=key)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        now = time.time()
        bad = Encoder(201, 191).message("HEARTBEAT", **HB)
        good = Encoder(200, 191, signing_key=key).message("HEARTBEAT", now_unix_s=now, **HB)
        tx.sendto(bad + good, ("127.0.0.1", g))
        snap = run_until(st, lambda s: st.model.messages >= 1, 3.0, "the genuine heartbeat ingested")
        assert st.model.messages == 1
        assert snap.links[0]["signing_rejected"] == 1
        assert snap.links[0]["last_rejection"] == "signing: unsigned"
    finally:
        tx.close()
        st.close()


def test_a_genuine_packet_replayed_from_another_port_is_a_replay():
    """Replay protection is per signed stream, not per sender address: the same
    signed packet re-sent from a second socket is dropped and counted as replayed."""
    key = os.urandom(32)
    g = free_port()
    st = Station([UdpLink(f"udpin:127.0.0.1:{g}", name="gcs")], FleetModel(ModelConfig()), key=key)
    a, b = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    try:
        good = Encoder(200, 191, signing_key=key).message("HEARTBEAT", now_unix_s=time.time(), **HB)
        a.sendto(good, ("127.0.0.1", g))
        run_until(st, lambda s: st.model.messages >= 1, 3.0, "genuine heartbeat ingested")
        b.sendto(good, ("127.0.0.1", g))
        snap = run_until(st, lambda s: s.links[0]["signing_rejected"] >= 1, 3.0, "replay counted")
        assert st.model.messages == 1
        assert snap.links[0]["last_rejection"] == "signing: replayed"
    finally:
        a.close()
        b.close()
        st.close()


def test_a_flood_from_many_ports_keeps_the_parser_table_bounded():
    from ground_station.station import MAX_SENDERS

    g = free_port()
    st = Station([UdpLink(f"udpin:127.0.0.1:{g}", name="gcs")], FleetModel(ModelConfig()), key=os.urandom(32))
    try:
        for _ in range(MAX_SENDERS + 40):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.sendto(b"\xfd\x09garbage", ("127.0.0.1", g))
            st.step(0.0)
        run_until(st, lambda s: True, 0.2, "drain")
        assert len(st._parsers) <= MAX_SENDERS
    finally:
        st.close()
