"""Launcher for ArduPilot's own SITL binaries (``arducopter``, ``arduplane``).

These are not simulators of ours: they are ArduPilot's C++ flight code with its
built-in physics, the autopilot a real vehicle flies. The launcher only starts and
stops them; it models nothing.

Each instance gets its own ``-I N`` (which also moves its TCP ports to 5760 + 10 N),
its own working directory (ArduPilot writes ``eeprom.bin`` and logs there), its own
system id (``--sysid``), a home offset from a common home, and its MAVLink links as
``--serial0 udpclient:HOST:PORT`` (the companion's link) and optionally
``--serial1 udpclient:...`` (a ground station). Without ``serial0`` the autopilot
serves TCP on 5760 + 10 N and binds every interface, so tests keep to udpclient
unless they test the TCP link.

The binaries are found in, in order: the ``binary_dir`` argument, ``$FCFCA_ARDUPILOT_SITL``,
``../shared/ardupilot-sitl`` beside the repository.

:class:`Fleet` stops every instance with SIGTERM (then SIGKILL after a grace period)
and is a context manager, so a failing test leaves no process behind.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

__all__ = [
    "Airframe",
    "SitlNotFound",
    "SitlError",
    "InstanceSpec",
    "Instance",
    "Fleet",
    "find_binary_dir",
    "offset_home",
    "free_instances",
    "ENV_VAR",
]

ENV_VAR = "FCFCA_ARDUPILOT_SITL"
REPO = Path(__file__).resolve().parents[1]
DEFAULT_DIR = REPO.parent / "shared" / "ardupilot-sitl"
#: ArduPilot's own SITL test field (CMAC, Canberra): lat, lon, alt MSL m, heading deg
CMAC_HOME = (-35.363261, 149.165230, 584.0, 0.0)


class Airframe(str, Enum):
    COPTER = "copter"
    PLANE = "plane"

    @property
    def binary(self) -> str:
        return {"copter": "arducopter", "plane": "arduplane"}[self.value]

    @property
    def model(self) -> str:
        return {"copter": "+", "plane": "plane"}[self.value]

    @property
    def defaults(self) -> str:
        return {"copter": "copter.parm", "plane": "plane.parm"}[self.value]


class SitlNotFound(FileNotFoundError):
    """The ArduPilot SITL binaries are not where the launcher looked (the message says where)."""


class SitlError(RuntimeError):
    """An instance exited early or could not be started; the message names it."""


def find_binary_dir(binary_dir: str | os.PathLike | None = None,
                    airframes: tuple[Airframe, ...] = (Airframe.COPTER, Airframe.PLANE)) -> Path:
    """The directory holding the binaries and their default parameter files."""
    env = os.environ.get(ENV_VAR)
    if binary_dir is not None:
        how, d = "binary_dir", Path(binary_dir)
    elif env:
        how, d = f"${ENV_VAR}", Path(env)
    else:
        how, d = "default", DEFAULT_DIR
    missing = [a.binary for a in airframes if not os.access(d / a.binary, os.X_OK)]
    missing += [a.defaults for a in airframes if not (d / a.defaults).is_file()]
    if missing:
        raise SitlNotFound(f"ArduPilot SITL not found in {d} ({how}): missing {', '.join(missing)}; "
                           f"set {ENV_VAR} or pass the binary directory")
    return d.resolve()


def offset_home(home: tuple[float, float, float, float], north_m: float, east_m: float
                ) -> tuple[float, float, float, float]:
    """``home`` (lat deg, lon deg, alt m, heading deg) moved ``north_m``/``east_m`` metres
    (spherical, R = 6378100 m as ArduPilot; exact enough for starting points metres apart)."""
    lat, lon, alt, hdg = home
    r = 6378100.0
    dlat = math.degrees(north_m / r)
    dlon = math.degrees(east_m / (r * math.cos(math.radians(lat))))
    return lat + dlat, lon + dlon, alt, hdg


def _port_free(kind: int, port: int) -> bool:
    s = socket.socket(socket.AF_INET, kind)
    try:
        s.bind(("0.0.0.0", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def free_instances(n: int, start: int = 10, stop: int = 200) -> list[int]:
    """``n`` instance numbers whose fixed ports are free now: ArduPilot SITL instance I
    serves TCP on 5760 + 10 I (serial0; serial1 and serial2 on +2, +3, measured) and reads RC
    input on UDP 5501 + 10 I.
    Several test runs on one machine then do not collide (a race remains between this
    check and the start, as with any port probe)."""
    out: list[int] = []
    for i in range(start, stop):
        if all(_port_free(socket.SOCK_STREAM, 5760 + 10 * i + k) for k in (0, 2, 3)) and \
                _port_free(socket.SOCK_DGRAM, 5501 + 10 * i):
            out.append(i)
            if len(out) == n:
                return out
    raise SitlError(f"no {n} free ArduPilot SITL instance numbers in {start}..{stop - 1}")


@dataclass(frozen=True)
class InstanceSpec:
    """One ArduPilot SITL instance.

    ``serial0_udp_port``: the autopilot sends serial0 to 127.0.0.1:PORT (None = TCP server
    on 5760 + 10 ``instance``). ``serial1_udp_port``: a second MAVLink link, e.g. a
    ground station; ``serial2_udp_port``: a third. ``extra_params``: NAME -> value written to a defaults file chained
    after the airframe's own.
    """

    airframe: Airframe
    instance: int
    sysid: int
    serial0_udp_port: int | None = None
    serial1_udp_port: int | None = None
    serial2_udp_port: int | None = None
    home_offset_ne_m: tuple[float, float] = (0.0, 0.0)
    home: tuple[float, float, float, float] = CMAC_HOME
    speedup: float = 1.0
    extra_params: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.airframe, Airframe):
            object.__setattr__(self, "airframe", Airframe(self.airframe))
        if not 0 <= self.instance <= 200:
            raise ValueError(f"instance: must be in 0..200, got {self.instance}")
        if not 1 <= self.sysid <= 254:
            raise ValueError(f"sysid: must be in 1..254, got {self.sysid}")
        if not (math.isfinite(self.speedup) and self.speedup > 0):
            raise ValueError(f"speedup: must be > 0, got {self.speedup}")
        for name in ("serial0_udp_port", "serial1_udp_port", "serial2_udp_port"):
            p = getattr(self, name)
            if p is not None and not 0 < p <= 65535:
                raise ValueError(f"{name}: must be in 1..65535, got {p}")

    @property
    def tcp_port(self) -> int:
        """ArduPilot's serial0 TCP server port when ``serial0_udp_port`` is None."""
        return 5760 + 10 * self.instance

    def argv(self, binary_dir: Path, extra_defaults: Path | None) -> list[str]:
        lat, lon, alt, hdg = offset_home(self.home, *self.home_offset_ne_m)
        defaults = str(binary_dir / self.airframe.defaults)
        if extra_defaults is not None:
            defaults += "," + str(extra_defaults)
        argv = [str(binary_dir / self.airframe.binary), "--model", self.airframe.model,
                "--speedup", f"{self.speedup:g}", f"-I{self.instance}", "-w",
                "--sysid", str(self.sysid), "--home", f"{lat:.8f},{lon:.8f},{alt:g},{hdg:g}",
                "--defaults", defaults]
        if self.serial0_udp_port is not None:
            argv += ["--serial0", f"udpclient:127.0.0.1:{self.serial0_udp_port}"]
        if self.serial1_udp_port is not None:
            argv += ["--serial1", f"udpclient:127.0.0.1:{self.serial1_udp_port}"]
        if self.serial2_udp_port is not None:
            argv += ["--serial2", f"udpclient:127.0.0.1:{self.serial2_udp_port}"]
        return argv


class Instance:
    """A running ArduPilot SITL process."""

    def __init__(self, spec: InstanceSpec, proc: subprocess.Popen, workdir: Path, t_start_wall_s: float) -> None:
        self.spec = spec
        self.proc = proc
        self.workdir = workdir
        #: time.monotonic() just before the process was started
        self.t_start_wall_s = t_start_wall_s

    @property
    def label(self) -> str:
        return f"{self.spec.airframe.binary} -I{self.spec.instance} sysid {self.spec.sysid}"

    def alive(self) -> bool:
        return self.proc.poll() is None

    def check_alive(self) -> None:
        if not self.alive():
            raise SitlError(f"{self.label} exited with code {self.proc.returncode}; "
                            f"its output: {self.workdir / 'sitl.out'}")

    def stop(self, grace_s: float = 5.0) -> int:
        """SIGTERM to the process, SIGKILL if it has not gone after ``grace_s``; its exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


class Fleet:
    """Starts instances and stops them all on :meth:`stop` or leaving the ``with`` block.

    ``workdir``: parent of each instance's own directory (``ap<I>``); a temporary
    directory, removed at stop, when None.
    """

    def __init__(self, specs: list[InstanceSpec], binary_dir: str | os.PathLike | None = None,
                 workdir: str | os.PathLike | None = None) -> None:
        seen: dict[int, int] = {}
        for k, s in enumerate(specs):
            if s.instance in seen:
                raise ValueError(f"instance {s.instance} is used by specs {seen[s.instance]} and {k}: "
                                 f"each ArduPilot SITL needs its own -I")
            seen[s.instance] = k
        self.specs = list(specs)
        self.binary_dir = find_binary_dir(binary_dir, tuple({s.airframe for s in specs}))
        self._tmp: tempfile.TemporaryDirectory | None = None
        if workdir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="fcfca-ardupilot-")
            self.workdir = Path(self._tmp.name)
        else:
            self.workdir = Path(workdir)
        self.instances: list[Instance] = []

    def start(self) -> list[Instance]:
        try:
            for s in self.specs:
                d = self.workdir / f"ap{s.instance}"
                d.mkdir(parents=True, exist_ok=True)
                extra = None
                if s.extra_params:
                    extra = d / "extra.parm"
                    extra.write_text("".join(f"{k} {v:g}\n" for k, v in s.extra_params.items()))
                out = open(d / "sitl.out", "wb")
                t0 = time.monotonic()
                proc = subprocess.Popen(s.argv(self.binary_dir, extra), cwd=d, stdout=out,
                                        stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                        start_new_session=True)
                out.close()
                self.instances.append(Instance(s, proc, d, t0))
        except BaseException:
            self.stop()
            raise
        return self.instances

    def stop(self) -> list[int]:
        codes = [i.stop() for i in self.instances]
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
        return codes

    def __enter__(self) -> "Fleet":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
