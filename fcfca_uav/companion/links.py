"""Sockets of the companion: the autopilot link and the formation network.

The only module of the companion that opens sockets. Both links are UDP datagram
links carrying MAVLink 2; parsing and encoding happen in :mod:`fcfca_uav.mavlink.codec`.

Autopilot URLs (as pymavlink / MAVSDK spell them):

* ``udpout:HOST:PORT`` or ``udp:HOST:PORT`` -- send to the autopilot at HOST:PORT
  from an ephemeral port (the autopilot answers the address it hears from);
* ``udpin:HOST:PORT`` / ``udp://HOST:PORT`` -- listen on HOST:PORT and answer the
  address the autopilot sends from (MAVSDK's ``udp://:14540``);
* ``tcp:HOST:PORT`` -- connect to a TCP server (a stream, parsed as such), e.g.
  ArduPilot SITL's own serial0 port ``tcp:127.0.0.1:5760`` (5760 + 10 x its ``-I``);
* ``serial:DEVICE:BAUD`` -- a serial port, the way a companion computer is wired to
  its flight controller (pyserial). DEVICE as the user names it: ``ttyACM0`` or
  ``ttyUSB0`` mean ``/dev/ttyACM0`` / ``/dev/ttyUSB0``, ``/dev/serial/by-id/...`` is
  taken as given, ``COM3`` on Windows. BAUD must match the autopilot's
  ``SERIALn_BAUD`` (ArduPilot: 57 = 57600, 921 = 921600).
"""

from __future__ import annotations

import errno
import os
import random
import socket
from dataclasses import dataclass


class LinkError(OSError):
    """An endpoint that cannot be opened; the message names it."""


@dataclass(frozen=True)
class AutopilotUrl:
    kind: str   # "udpout" | "udpin" | "tcp" | "serial"
    host: str
    port: int
    text: str
    device: str = ""   # serial: the device path
    baud: int = 0      # serial: bits per second


#: baud rates a serial URL may name (the POSIX termios rates pyserial sets everywhere)
SERIAL_BAUDS = frozenset({1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000,
                          576000, 921600, 1000000, 1500000, 2000000})


def serial_device_path(name: str) -> str:
    """The device a user means by ``name``: ``ttyACM0`` -> ``/dev/ttyACM0``; a path or a
    Windows ``COMn`` is kept."""
    if name.startswith("/") or name.upper().startswith("COM"):
        return name
    return "/dev/" + name


def _parse_serial(url: str, rest: str) -> AutopilotUrl:
    device, sep, baud = rest.rpartition(":")
    if not sep or not device:
        raise LinkError(f"--autopilot {url!r}: expected serial:DEVICE:BAUD (e.g. serial:ttyACM0:921600)")
    if not baud.isdigit() or int(baud) not in SERIAL_BAUDS:
        raise LinkError(f"--autopilot {url!r}: bad baud rate {baud!r} (one of "
                        f"{', '.join(str(b) for b in sorted(SERIAL_BAUDS))})")
    return AutopilotUrl("serial", "", 0, url, device=serial_device_path(device), baud=int(baud))


def parse_autopilot_url(url: str) -> AutopilotUrl:
    text = url
    if url.startswith("udp://"):
        kind, rest = "udpin", url[len("udp://"):]
    elif url.startswith("tcp://"):
        kind, rest = "tcp", url[len("tcp://"):]
    else:
        scheme, sep, rest = url.partition(":")
        if sep and scheme == "serial":
            return _parse_serial(url, rest)
        if not sep or scheme not in ("udp", "udpout", "udpin", "tcp"):
            raise LinkError(f"--autopilot {url!r}: expected udpout:HOST:PORT, udpin:HOST:PORT, "
                            f"udp://HOST:PORT, tcp:HOST:PORT or serial:DEVICE:BAUD")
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
        self.stream = u.kind in ("tcp", "serial")
        self.serial = None
        if u.kind == "serial":
            self._open_serial(u)
            self.send_errors = 0
            return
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

    def _open_serial(self, u: AutopilotUrl) -> None:
        import serial  # pyserial; imported here so UDP-only users never need it

        if not os.path.exists(u.device):
            raise LinkError(f"--autopilot {u.text}: no serial device {u.device} (is the flight controller "
                            f"plugged in? ls /dev/ttyACM* /dev/ttyUSB* /dev/serial/by-id/)")
        try:
            self.serial = serial.Serial(u.device, u.baud, timeout=0, write_timeout=0.5)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f"--autopilot {u.text}: cannot open {u.device} at {u.baud} baud ({exc})") from None
        self.sock = None

    def fileno(self) -> int:
        if self.serial is not None:
            return self.serial.fileno()
        return self.sock.fileno()

    def send(self, data: bytes) -> bool:
        if self.serial is not None:
            try:
                self.serial.write(data)
                return True
            except Exception:          # pyserial's SerialTimeoutException / SerialException / OSError
                self.send_errors += 1
                return False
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

    def receive(self, max_n: int | None = None) -> list[bytes]:
        """What is readable now: every datagram, or at most ``max_n`` (the rest waits in
        the socket for the next call)."""
        if self.serial is not None:
            return self._receive_serial()
        out = []
        while max_n is None or len(out) < max_n:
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
        return out

    def _receive_serial(self) -> list[bytes]:
        import serial

        out = []
        try:
            while True:
                data = self.serial.read(self.serial.in_waiting or 1)
                if not data:
                    return out
                out.append(data)
        except (serial.SerialException, OSError) as exc:
            raise LinkError(f"--autopilot {self.url.text}: serial device {self.url.device} failed ({exc})") from None

    def close(self) -> None:
        if self.serial is not None:
            self.serial.close()
            return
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

    def receive(self, max_n: int | None = None) -> list[tuple[bytes, tuple[str, int]]]:
        """What is readable now: every datagram, or at most ``max_n``."""
        out = []
        while max_n is None or len(out) < max_n:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionRefusedError:
                continue
            out.append((data, addr))
        return out

    def close(self) -> None:
        self.sock.close()
