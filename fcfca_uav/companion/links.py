"""Sockets of the companion: the autopilot link and the formation network.

The only module of the companion that opens sockets. Both links are UDP datagram
links carrying MAVLink 2; parsing and encoding happen in :mod:`fcfca_uav.mavlink.codec`.

Autopilot URLs (as pymavlink / MAVSDK spell them):

* ``udpout:HOST:PORT`` or ``udp:HOST:PORT`` -- send to the autopilot at HOST:PORT
  from an ephemeral port (the autopilot answers the address it hears from);
* ``udpin:HOST:PORT`` / ``udp://HOST:PORT`` -- listen on HOST:PORT and answer the
  address the autopilot sends from (MAVSDK's ``udp://:14540``);
* ``tcp:HOST:PORT`` -- connect to a TCP server (a stream, parsed as such).
"""

from __future__ import annotations

import errno
import random
import socket
from dataclasses import dataclass


class LinkError(OSError):
    """An endpoint that cannot be opened; the message names it."""


@dataclass(frozen=True)
class AutopilotUrl:
    kind: str   # "udpout" | "udpin" | "tcp"
    host: str
    port: int
    text: str


def parse_autopilot_url(url: str) -> AutopilotUrl:
    text = url
    if url.startswith("udp://"):
        kind, rest = "udpin", url[len("udp://"):]
    elif url.startswith("tcp://"):
        kind, rest = "tcp", url[len("tcp://"):]
    else:
        scheme, sep, rest = url.partition(":")
        if not sep or scheme not in ("udp", "udpout", "udpin", "tcp"):
            raise LinkError(f"--autopilot {url!r}: expected udpout:HOST:PORT, udpin:HOST:PORT, "
                            f"udp://HOST:PORT or tcp:HOST:PORT")
        kind = "udpout" if scheme == "udp" else scheme
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) <= 65535:
        raise LinkError(f"--autopilot {url!r}: bad or missing port")
    if not host:
        host = "0.0.0.0" if kind == "udpin" else "127.0.0.1"
    return AutopilotUrl(kind, host, int(port), text)


class AutopilotLink:
    """One MAVLink connection to the autopilot (non-blocking)."""

    def __init__(self, url: str) -> None:
        self.url = parse_autopilot_url(url)
        u = self.url
        self._remote: tuple[str, int] | None = None
        self.stream = u.kind == "tcp"
        try:
            if u.kind == "tcp":
                self.sock = socket.create_connection((u.host, u.port), timeout=3.0)
                self.sock.setblocking(False)
            else:
                self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                if u.kind == "udpin":
                    self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                    self.sock.bind((u.host, u.port))
                else:
                    self.sock.bind(("0.0.0.0" if u.host not in ("127.0.0.1", "localhost") else "127.0.0.1", 0))
                    self._remote = (socket.gethostbyname(u.host), u.port)
                self.sock.setblocking(False)
        except OSError as exc:
            raise LinkError(f"--autopilot {u.text}: cannot open ({exc.strerror or exc})") from None
        self.send_errors = 0

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, data: bytes) -> bool:
        try:
            if self.stream:
                self.sock.sendall(data)
            elif self._remote is not None:
                self.sock.sendto(data, self._remote)
            else:
                return False          # udpin: nobody heard from yet
            return True
        except OSError:
            self.send_errors += 1     # e.g. ECONNREFUSED from an earlier ICMP; counted
            return False

    def receive(self) -> list[bytes]:
        out = []
        while True:
            try:
                if self.stream:
                    data = self.sock.recv(65536)
                    if not data:
                        raise LinkError(f"--autopilot {self.url.text}: connection closed")
                else:
                    data, addr = self.sock.recvfrom(65536)
                    if self.url.kind == "udpin":
                        self._remote = addr
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionRefusedError:
                continue              # ICMP port unreachable for an earlier send
            except OSError as exc:
                if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                    return out
                raise
            out.append(data)

    def close(self) -> None:
        self.sock.close()


class FormationNetwork:
    """The formation network socket: bound to this vehicle's port, sends to every peer
    and ground station. ``loss`` drops each outgoing datagram per destination with that
    probability (seeded): fault injection for tests, 0 in flight."""

    def __init__(self, host: str, port: int, peers: list[tuple[str, int]],
                 gcs: list[tuple[str, int]], loss: float = 0.0, seed: int = 0,
                 vehicle_label: str = "") -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise LinkError(f"{vehicle_label}: cannot bind the formation network port {host}:{port} "
                            f"({exc.strerror or exc})") from None
        self.sock.setblocking(False)
        self.peers = list(peers)
        self.gcs = list(gcs)
        if not 0.0 <= loss < 1.0:
            raise ValueError(f"--net-loss must be in [0, 1), got {loss}")
        self.loss = loss
        self._rng = random.Random(seed)
        self.sent = 0
        self.dropped = 0

    def fileno(self) -> int:
        return self.sock.fileno()

    def add_gcs(self, addr: tuple[str, int]) -> bool:
        if addr in self.gcs or addr in self.peers:
            return False
        self.gcs.append(addr)
        return True

    def send_all(self, data: bytes) -> None:
        for addr in self.peers + self.gcs:
            self.send_to(data, addr)

    def send_to(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.loss and self._rng.random() < self.loss:
            self.dropped += 1
            return
        try:
            self.sock.sendto(data, addr)
            self.sent += 1
        except OSError:
            pass                     # a peer not up yet (ICMP); UDP is best effort

    def receive(self) -> list[tuple[bytes, tuple[str, int]]]:
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionRefusedError:
                continue
            out.append((data, addr))

    def close(self) -> None:
        self.sock.close()
