"""``fcfca-gcs serve``: the live map of the formation in a browser (aiohttp).

One page (``static/index.html``), its script and the vendored uPlot are served from the
package itself; nothing is fetched from the network at run time. The page opens one
websocket (``/ws``) and receives:

* live: ``{"type": "hello", ...}`` then a frame (:mod:`ground_station.web.frames`) every
  ``FRAME_S``; commands go to ``POST /api/command`` (JSON ``{"swap": [A, B]}`` or
  ``{"formation_text": ..., "filename": ...}``) and run through the station's own
  command path (:func:`ground_station.command.run_command`: signed when the station has
  a key, repeated until every companion answered); their progress and the companions'
  answers ride on the frames;
* replay: ``hello`` then one ``{"type": "replay", "frames": [...], "forecasts": [...]}``
  with every frame of the log (one per ``FRAME_S`` of log time, computed by feeding the
  log to the same model as ``watch``), and the forecast re-run of each configuration;
  the page's slider then moves through them without asking the server again.

Threads: the station (links, model, commands) runs in one thread, as ``watch`` runs it;
the web server's event loop takes snapshots under one lock (``Station.step`` and the
model's ingest run under it, so a snapshot never sees a half-ingested message).

Map background: a picture with its geodetic bounds (``--map-image``, ``--map-bounds``) or
a local tile directory (``--tiles DIR``, ``DIR/Z/X/Y.png``, one zoom level drawn), both
served by this server: the page needs no network.

Security: the server binds 127.0.0.1 unless ``--bind`` is given. With ``--bind`` a random
token (printed at start, in the page's address) is required for the page, the map
image and tiles, the websocket and every command (query ``token=`` or header ``X-FCFCA-Token``);
the vendored library files under ``/static/`` are public. Commands also need a JSON body
and, when the browser sends an ``Origin``, one equal to the server's own address: a
form on another site cannot post one.
"""

from __future__ import annotations

import asyncio
import hmac
from html import escape as html_escape
import json
import math
import queue
import secrets
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from aiohttp import WSMsgType, web

from fcfca_uav.core import ParameterError
from fcfca_uav.mavlink.frames import GeoPoint, geodetic_to_ned_m_many

from ..command import build_command, run_command
from ..logs import load_log
from ..model import FleetModel, ModelConfig
from ..params import StationParams, load_formation
from ..replay import forecast_rerun, stream
from .frames import FrameBuilder, forecast_markers

__all__ = ["FRAME_S", "MapImage", "TileDir", "WebOptions", "LiveSource", "ReplaySource", "make_app", "run_server",
           "new_token", "parse_map_bounds"]

STATIC = Path(__file__).with_name("static")
#: Seconds between frames (live) and of log time between replay frames.
FRAME_S = 0.25
MAX_FORMATION_BYTES = 256 * 1024
#: Frames of pair distances kept for a page that opens late (5 min at FRAME_S).
HISTORY_FRAMES = 1200


def new_token() -> str:
    return secrets.token_urlsafe(18)


@dataclass(frozen=True)
class MapImage:
    """A background picture and the geodetic box it covers (south, west, north, east)."""

    path: Path
    south_deg: float
    west_deg: float
    north_deg: float
    east_deg: float

    def corners_ne_m(self, origin: GeoPoint) -> dict[str, list[float]]:
        ned = geodetic_to_ned_m_many([self.south_deg, self.north_deg], [self.west_deg, self.east_deg],
                                     [origin.alt_m, origin.alt_m], origin)
        return {"sw_ne_m": [round(float(ned[0, 0]), 2), round(float(ned[0, 1]), 2)],
                "ne_ne_m": [round(float(ned[1, 0]), 2), round(float(ned[1, 1]), 2)]}


def parse_map_bounds(text: str) -> tuple[float, float, float, float]:
    """``S,W,N,E`` in degrees; ParameterError naming ``--map-bounds`` otherwise."""
    parts = text.split(",")
    try:
        s, w, n, e = (float(p) for p in parts)
    except ValueError:
        raise ParameterError("--map-bounds", f"expected SOUTH,WEST,NORTH,EAST in degrees, got {text!r}") from None
    if not all(math.isfinite(x) for x in (s, w, n, e)) or not (-90 <= s < n <= 90) or not (-180 <= w < e <= 180):
        raise ParameterError("--map-bounds", f"need -90 <= SOUTH < NORTH <= 90 and -180 <= WEST < EAST <= 180, "
                                             f"got {text!r}")
    return s, w, n, e


@dataclass(frozen=True)
class TileDir:
    """A local slippy-map tile directory ``DIR/Z/X/Y.png`` (Web Mercator, as OpenStreetMap
    and most tile tools write them); the page draws one zoom level, ``zoom``."""

    path: Path
    zoom: int
    ext: str = "png"

    @staticmethod
    def open(path: Path, zoom: int | None) -> "TileDir":
        if not path.is_dir():
            raise ParameterError("--tiles", f"{path}: no such directory")
        zooms = sorted(int(p.name) for p in path.iterdir() if p.is_dir() and p.name.isdigit())
        if not zooms:
            raise ParameterError("--tiles", f"{path}: no zoom directories (expected DIR/Z/X/Y.png)")
        if zoom is None:
            zoom = zooms[-1]
        elif zoom not in zooms:
            raise ParameterError("--tiles-zoom", f"{path} has zoom levels {zooms}, not {zoom}")
        exts = {f.suffix.lstrip(".") for f in (path / str(zoom)).glob("*/*") if f.suffix in (".png", ".jpg", ".jpeg")}
        if not exts:
            raise ParameterError("--tiles", f"{path / str(zoom)}: no X/Y.png or X/Y.jpg tiles")
        return TileDir(path, zoom, "png" if "png" in exts else sorted(exts)[0])

    def file(self, z: str, x: str, y: str) -> Path | None:
        if not (z.isdigit() and x.isdigit() and y.isdigit()) or int(z) != self.zoom:
            return None  # digits only: no path outside the directory
        f = self.path / z / x / f"{y}.{self.ext}"
        return f if f.is_file() else None


@dataclass(frozen=True)
class WebOptions:
    host: str = "127.0.0.1"
    port: int = 8765
    token: str | None = None
    map_image: MapImage | None = None
    tiles: TileDir | None = None
    title: str = "fcfca-gcs"


class _LockedStation:
    """The station as :func:`run_command` drives it, every step under the source's lock."""

    def __init__(self, station, lock: threading.Lock, stop: threading.Event) -> None:
        self._st, self._lock, self._stop = station, lock, stop
        self.model, self.clock, self.key = station.model, station.clock, station.key

    def step(self, timeout_s: float = 0.05) -> int:
        if self._stop.is_set():
            raise _Stopped()
        with self._lock:
            return self._st.step(min(timeout_s, 0.02))

    def send(self, msg_name: str, **fields) -> int:
        with self._lock:
            return self._st.send(msg_name, **fields)

    def run_for(self, duration_s: float, on_tick=None, tick_s: float = 0.25) -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            self.step(0.02)
            if on_tick is not None:
                on_tick(self.clock())


class _Stopped(Exception):
    pass


@dataclass
class _Job:
    id: int
    what: str
    formation: Any = None
    swap: tuple[int, int] | None = None
    state: str = "queued"
    epoch: int | None = None
    result: dict[str, Any] | None = None
    error: str | None = None
    t_s: float = 0.0
    expected: list[int] = field(default_factory=list)

    def as_dict(self, model: FleetModel | None) -> dict[str, Any]:
        acks = self.result["acks"] if self.result else (
            {str(k): v for k, v in sorted(model.answers(self.epoch).items())} if model and self.epoch else {})
        return {"id": self.id, "what": self.what, "state": self.state, "epoch": self.epoch, "acks": acks,
                "expected": self.expected, "error": self.error, "t_s": round(self.t_s, 3),
                "all_accepted": None if self.result is None else self.result["all_accepted"],
                "sent": None if self.result is None else self.result["sent"]}


class LiveSource:
    """The station's thread, its frames and its commands."""

    mode = "live"

    def __init__(self, station, builder: FrameBuilder, command_timeout_s: float = 10.0) -> None:
        self.station = station
        self.builder = builder
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.jobs: list[_Job] = []
        self._queue: queue.Queue[_Job] = queue.Queue()
        self._thread: threading.Thread | None = None
        self.command_timeout_s = command_timeout_s
        self.error: str | None = None
        #: (t_s, [[a, b, horizontal_m or None when not fresh], ...]) per frame, for a page opened late
        self.history: deque = deque(maxlen=HISTORY_FRAMES)

    @property
    def signed(self) -> bool:
        return self.station.key is not None

    def hello(self) -> dict[str, Any]:
        return {"type": "hello", "mode": self.mode, "d_s_m": self.station.model.config.d_s_m,
                "signed": self.signed}

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="station", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self.stop.set()
        if self._thread is not None:
            self._thread.join(5)
        self.station.close()

    def _run(self) -> None:
        proxy = _LockedStation(self.station, self.lock, self.stop)
        try:
            while not self.stop.is_set():
                try:
                    job = self._queue.get_nowait()
                except queue.Empty:
                    proxy.step(0.02)
                    continue
                self._run_job(job, proxy)
        except _Stopped:
            pass
        except Exception as exc:  # shown on the page and on stderr rather than a silent dead thread
            self.error = f"station loop stopped: {exc!r}"
            raise

    def _run_job(self, job: _Job, proxy: _LockedStation) -> None:
        model = self.station.model
        # the epoch rule of run_command (newer than any heard, never below Unix seconds),
        # fixed here so the page can show the answers as they come
        job.epoch = max(model.max_epoch + 1, int(math.floor(time.time())))
        job.state = "sending"
        try:
            res = run_command(proxy, formation=job.formation, swap=job.swap, epoch=job.epoch, listen_s=0.0,
                              timeout_s=self.command_timeout_s)
        except (ParameterError, OSError) as exc:  # shown on the page; the station loop goes on
            job.state, job.error = "failed", str(exc)
            return
        job.expected = res.expected
        job.result = res.as_dict()
        job.state = "done"

    def submit(self, body: dict[str, Any]) -> _Job:
        """Validate a command from the page and queue it; ParameterError names what is wrong."""
        if any(j.state in ("queued", "sending") for j in self.jobs):
            raise ParameterError("command", "another command is still waiting for the companions' answers")
        if "swap" in body:
            sw = body["swap"]
            if not isinstance(sw, list) or len(sw) != 2 or not all(isinstance(x, int) and not isinstance(x, bool)
                                                                   for x in sw):
                raise ParameterError("swap", f"must be two vehicle ids, got {sw!r}")
            build_command(1, swap=(sw[0], sw[1]))
            job = _Job(len(self.jobs) + 1, f"swap {sw[0]} \u2194 {sw[1]}", swap=(sw[0], sw[1]))
            job.expected = sorted(set(self.station.model.companions) | {sw[0], sw[1]})
        elif "formation_text" in body:
            text, name = body.get("formation_text"), body.get("filename") or "formation.toml"
            if not isinstance(text, str) or not isinstance(name, str):
                raise ParameterError("formation_text", "must be the text of a formation file")
            if len(text.encode()) > MAX_FORMATION_BYTES:
                raise ParameterError(name, f"larger than {MAX_FORMATION_BYTES // 1024} KiB: not a formation file")
            try:
                form = load_formation(text, name)
                build_command(1, formation=form)
            except ParameterError as exc:  # the file's name first: the key alone does not say which file
                raise ParameterError(name, str(exc)) from None
            job = _Job(len(self.jobs) + 1, f"configuration {name} ({len(form.ids)} vehicles)", formation=form)
            job.expected = [int(i) for i in form.ids]
        else:
            raise ParameterError("command", "expected {\"swap\": [A, B]} or {\"formation_text\": ...}")
        job.t_s = self.station.clock()
        self.jobs.append(job)
        self._queue.put(job)
        return job

    def frame(self) -> dict[str, Any]:
        with self.lock:
            now = self.station.clock()
            f = self.builder.frame(self.station.model.snapshot(now), now)
            f["commands"] = [j.as_dict(self.station.model) for j in self.jobs[-6:]]
        f["error"] = self.error
        self.history.append((f["t_s"], [[p["a"], p["b"], p["horizontal_m"] if p["fresh"] else None]
                                        for p in f["pairs"]]))
        return f


class ReplaySource:
    """Every frame of a log, and the forecast re-run of each configuration."""

    mode = "replay"

    def __init__(self, data: bytes, params: StationParams, stale_s: float = 3.0, name: str = "") -> None:
        log = load_log(data)
        self.name = name
        self.d_s_m = params.d_s_m
        self.t0_s, self.t_end_s = log.t0_s, log.t_end_s
        self.forecasts = forecast_markers(forecast_rerun(log, params), log.t0_s)
        model = FleetModel(ModelConfig(d_s_m=params.d_s_m, stale_s=stale_s))
        builder = FrameBuilder(model, origin=log.origin)
        self.frames: list[dict[str, Any]] = []

        def tick(t: float) -> None:
            f = builder.frame(model.snapshot(t), t)
            for v in f["vehicles"]:
                v.pop("trail_ne_m")  # the page draws trails from the frames before
            self.frames.append(f)

        stream(data, model, speed=0.0, on_tick=tick, tick_s=FRAME_S)

    def hello(self) -> dict[str, Any]:
        return {"type": "hello", "mode": self.mode, "d_s_m": self.d_s_m, "signed": False, "log": self.name,
                "t0_s": self.t0_s, "t_end_s": self.t_end_s}

    def start(self) -> None:
        pass

    def close(self) -> None:
        pass


def _token_ok(request: web.Request, token: str | None) -> bool:
    if token is None:
        return True
    given = request.query.get("token") or request.headers.get("X-FCFCA-Token") or ""
    return hmac.compare_digest(given.encode(), token.encode())


def make_app(source, options: WebOptions) -> web.Application:
    """The aiohttp application over a live or replay ``source``."""
    sockets: set[web.WebSocketResponse] = set()

    @web.middleware
    async def guard(request: web.Request, handler):
        if not request.path.startswith("/static/") and not _token_ok(request, options.token):
            return web.json_response({"error": "token required: open the address printed by fcfca-gcs serve"},
                                     status=403)
        return await handler(request)

    def with_map(f: dict[str, Any]) -> dict[str, Any]:
        if options.map_image is not None and f.get("origin"):
            f["map"] = options.map_image.corners_ne_m(GeoPoint(*f["origin"]))
        return f

    async def index(request: web.Request) -> web.Response:
        html = (STATIC / "index.html").read_text().replace("{{TITLE}}", html_escape(options.title))
        return web.Response(text=html, content_type="text/html", headers={"Cache-Control": "no-store"})

    async def map_image(request: web.Request) -> web.StreamResponse:
        if options.map_image is None:
            raise web.HTTPNotFound(text="no --map-image given")
        return web.FileResponse(options.map_image.path)

    async def tile(request: web.Request) -> web.StreamResponse:
        f = options.tiles.file(request.match_info["z"], request.match_info["x"], request.match_info["y"]) \
            if options.tiles is not None else None
        if f is None:
            raise web.HTTPNotFound(text="no such tile")
        return web.FileResponse(f)

    async def ws(request: web.Request) -> web.WebSocketResponse:
        sock = web.WebSocketResponse(heartbeat=20.0, max_msg_size=1 << 20)
        await sock.prepare(request)
        hello = source.hello()
        hello["map"] = options.map_image is not None
        hello["tiles"] = None if options.tiles is None else {"zoom": options.tiles.zoom}
        await sock.send_json(hello)
        if source.mode == "replay":
            frames = [with_map(dict(f)) for f in source.frames]
            await sock.send_str(json.dumps({"type": "replay", "frames": frames, "forecasts": source.forecasts}))
        else:
            await sock.send_str(json.dumps({"type": "history", "points": list(source.history)}))
            await sock.send_str(json.dumps({"type": "frame", "frame": with_map(source.frame())}))
        sockets.add(sock)
        try:
            async for msg in sock:
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            sockets.discard(sock)
        return sock

    async def command(request: web.Request) -> web.Response:
        if source.mode != "live":
            return web.json_response({"error": "a replay sends no commands"}, status=409)
        origin = request.headers.get("Origin")
        if origin is not None and origin != f"{request.scheme}://{request.host}":
            return web.json_response({"error": f"Origin {origin} is not this station's page"}, status=403)
        if request.content_type != "application/json":
            return web.json_response({"error": "the command must be sent as application/json"}, status=415)
        try:
            body = await request.json()
        except (ValueError, UnicodeDecodeError):
            return web.json_response({"error": "the body is not JSON"}, status=400)
        if not isinstance(body, dict):
            return web.json_response({"error": "the body must be a JSON object"}, status=400)
        try:
            job = source.submit(body)
        except ParameterError as exc:
            return web.json_response({"error": str(exc)}, status=400)
        return web.json_response({"id": job.id, "what": job.what, "expected": job.expected,
                                  "signed": source.signed}, status=202)

    async def broadcast(app: web.Application) -> None:
        loop = asyncio.get_running_loop()
        while True:
            await asyncio.sleep(FRAME_S)
            f = await loop.run_in_executor(None, source.frame)  # also when nobody looks: the history
            if not sockets:
                continue
            text = json.dumps({"type": "frame", "frame": with_map(f)})
            for sock in list(sockets):
                try:
                    await sock.send_str(text)
                except (ConnectionResetError, RuntimeError):
                    sockets.discard(sock)

    async def on_startup(app: web.Application) -> None:
        if source.mode == "live":
            app["broadcast"] = asyncio.create_task(broadcast(app))

    async def on_shutdown(app: web.Application) -> None:
        task = app.get("broadcast")
        if task is not None:
            task.cancel()
        for sock in list(sockets):
            await sock.close()

    app = web.Application(middlewares=[guard], client_max_size=MAX_FORMATION_BYTES * 2)
    app.router.add_get("/", index)
    app.router.add_get("/ws", ws)
    app.router.add_get("/map/image", map_image)
    app.router.add_get("/tiles/{z}/{x}/{y}", tile)
    app.router.add_post("/api/command", command)
    app.router.add_static("/static/", STATIC, show_index=False)
    app.on_startup.append(on_startup)
    app.on_shutdown.append(on_shutdown)
    return app


def run_server(source, options: WebOptions, announce: Callable[[str], None]) -> None:
    """Serve until SIGINT / SIGTERM; ``announce(url)`` once listening (the real port)."""

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, stop.set)
            except (NotImplementedError, RuntimeError):
                pass
        runner = web.AppRunner(make_app(source, options), access_log=None)
        await runner.setup()
        site = web.TCPSite(runner, options.host, options.port)
        await site.start()
        port = runner.addresses[0][1]
        url = f"http://{options.host}:{port}/" + (f"?token={options.token}" if options.token else "")
        source.start()
        announce(url)
        try:
            await stop.wait()
        finally:
            await runner.cleanup()

    try:
        asyncio.run(main())
    finally:
        source.close()
