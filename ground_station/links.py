"""UDP links of the ground station: the only sockets of ``ground_station``.

A link is named by a URL, as MAVProxy and pymavlink name them:

* ``udpin:HOST:PORT`` -- bind HOST:PORT and listen (vehicles send to it: the
  simulator's and PX4's ``gcs`` links send to 14550); replies go to every address
  heard from;
* ``udpout:HOST:PORT`` -- send to HOST:PORT from an OS-chosen port (the station's
  heartbeat makes the other end learn the address), listen for its replies there.

:func:`parse_link_url` raises :class:`LinkError` naming the URL.
"""

from __future__ import annotations

import ipaddress
import selectors
import socket
from dataclasses import dataclass

__all__ = ["LinkError", "LinkUrl", "parse_link_url", "UdpLink", "LinkSet"]


class LinkError(ValueError):
    """A bad link URL or a socket that cannot be opened; the message names the link."""


@dataclass(frozen=True)
class LinkUrl:
    mode: str  # "udpin" or "udpout"
    host: str
    port: int

    @property
    def text(self) -> str:
        return f"{self.mode}:{self.host}:{self.port}"


def parse_link_url(url: str) -> LinkUrl:
    parts = url.split(":")
    if len(parts) != 3 or parts[0] not in ("udpin", "udpout"):
        raise LinkError(f"--link {url!r}: expected udpin:HOST:PORT or udpout:HOST:PORT")
    mode, host, port_text = parts
    try:
        ipaddress.ip_address(host)
    except ValueError:
        if host != "localhost":
            raise LinkError(f"--link {url!r}: HOST must be an IPv4 address or localhost") from None
        host = "127.0.0.1"
    try:
        port = int(port_text)
    except ValueError:
        raise LinkError(f"--link {url!r}: PORT must be an integer, got {port_text!r}") from None
    if not (0 < port <= 65535) and not (mode == "udpin" and port == 0):
        raise LinkError(f"--link {url!r}: PORT must be in 1..65535")
    return LinkUrl(mode, host, port)


class UdpLink:
    """One UDP socket and the addresses it talks to."""

    def __init__(self, url: str | LinkUrl, name: str | None = None) -> None:
        self.url = url if isinstance(url, LinkUrl) else parse_link_url(url)
        self.name = name or self.url.text
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.peers: dict[tuple[str, int], None] = {}
        try:
            if self.url.mode == "udpin":
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 0)
                self.sock.bind((self.url.host, self.url.port))
            else:
                self.sock.bind(("0.0.0.0" if self.url.host != "127.0.0.1" else "127.0.0.1", 0))
                self.peers[(self.url.host, self.url.port)] = None
        except OSError as exc:
            self.sock.close()
            raise LinkError(f"link {self.name}: cannot open: {exc}") from None
        self.send_errors = 0
        self.datagrams_in = 0

    @property
    def local_port(self) -> int:
        return int(self.sock.getsockname()[1])

    def recv_all(self) -> list[tuple[bytes, tuple[str, int]]]:
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable from an earlier send; not fatal
                break
            self.peers.setdefault(addr, None)
            self.datagrams_in += 1
            out.append((data, addr))
        return out

    def send(self, data: bytes, to: tuple[str, int] | None = None) -> int:
        """Send to ``to`` or to every known peer; returns how many sends succeeded."""
        n = 0
        for addr in ([to] if to else list(self.peers)):
            try:
                self.sock.sendto(data, addr)
                n += 1
            except OSError:
                self.send_errors += 1
        return n

    def close(self) -> None:
        self.sock.close()


class LinkSet:
    """Several links polled together."""

    def __init__(self, links: list[UdpLink]) -> None:
        names = [lk.name for lk in links]
        if len(set(names)) != len(names):
            raise LinkError(f"link names must be unique, got {names}")
        self.links = links
        self._sel = selectors.DefaultSelector()
        for lk in links:
            self._sel.register(lk.sock, selectors.EVENT_READ, lk)

    def poll(self, timeout_s: float) -> list[tuple[UdpLink, bytes, tuple[str, int]]]:
        out = []
        for key, _ in self._sel.select(max(0.0, timeout_s)):
            lk: UdpLink = key.data
            for data, addr in lk.recv_all():
                out.append((lk, data, addr))
        return out

    def close(self) -> None:
        self._sel.close()
        for lk in self.links:
            lk.close()

    def __enter__(self) -> "LinkSet":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
