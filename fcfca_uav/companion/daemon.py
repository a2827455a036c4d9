"""The companion daemon: one process per UAV, one single-threaded loop.

The daemon owns the sockets (:mod:`fcfca_uav.companion.links`), the loop, the clock
(:mod:`fcfca_uav.companion.clock`) and the files (tlog, event log, key file); every
decision is the no-I/O :class:`~fcfca_uav.companion.core.CompanionCore`'s. Each loop
turn hands what arrived on either link to the core, ticks it once a period (``rate_hz``
on the formation clock), sends what it queued and writes what it said. A setpoint is
only ever sent right after it was computed from inputs younger than the timeouts: if
the loop stalls, or the process dies, the stream stops and the autopilot's own
offboard-loss failsafe takes over (never stale setpoints).

Time: the loop ticks on the formation clock
(:class:`~fcfca_uav.companion.clock.FormationClock`, which follows the autopilot's own
time when it tells it), so a starved simulator and its companions keep one time. It
measures its own lateness -- how late each tick runs against its period, and the time
from reading its inputs to sending -- and hands it to the core, which holds on the
checked path beyond ``late_hold_s`` (:mod:`fcfca_uav.companion.failsafe`).

Input: each loop turn reads at most :data:`MAX_DATAGRAMS_PER_TURN` datagrams from each
link, then ticks if a tick is due: a flood on one link (garbage on the formation
network) waits in its socket, whose kernel buffer drops the excess, instead of holding
the tick back until the flood pauses (it used to drain both links completely first).

Logs: a tlog of every MAVLink packet in and out on both links (flushed per record) and
an event log (:class:`~fcfca_uav.companion.eventlog.EventLog`, one JSON line per event of the core).
"""

from __future__ import annotations

import logging
import math
import select
import sys
import time

from fcfca_uav.core.guidance import GuidanceConfig
from fcfca_uav.mavlink.tlog import TlogWriter, packet_length

from . import provisioning as prov
from .clock import Clock, FormationClock
from .config import CompanionConfig
from .core import CompanionCore, Event, Link
from .engage import Engage
from .eventlog import EventLog
from .links import AutopilotLink, FormationNetwork
from .offloop import LowPriorityWorker, Worker

log = logging.getLogger("fcfca_uav.companion")

#: At most this many datagrams are read from each link per loop turn before a due tick
#: (64, then 16, still let a 5000/s flood on the formation network, each packet verified and
#: written to the tlog, take 11, then 16, of 20 setpoints a second at 3x real time).
MAX_DATAGRAMS_PER_TURN = 4

__all__ = ["Companion", "EventLog", "StartupError", "Engage"]


class StartupError(RuntimeError):
    """The daemon cannot start (endpoint unreachable...); the message names it."""


class Companion:
    """The daemon for vehicle ``vehicle_id`` of the formation in ``cfg``: the core
    (:attr:`core`) behind the two links."""

    def __init__(self, cfg: CompanionConfig, vehicle_id: int, autopilot_url: str, *,
                 clock: Clock | FormationClock | None = None, tlog: TlogWriter | None = None,
                 events: EventLog | None = None, net_loss: float = 0.0, net_seed: int = 0,
                 extra_gcs: tuple[tuple[str, int], ...] = (), key: bytes | None = None,
                 key_file: str | None = None, accept_provisioning: bool = False,
                 autopilot_key: bytes | None = None, gcfg: GuidanceConfig | None = None) -> None:
        self.cfg = cfg
        self.id = vehicle_id
        self.clock = clock or FormationClock(cfg.companion.time_scale)
        self.tlog = tlog
        self.events = events or EventLog(None, vehicle_id)
        self.key_file = key_file
        index = cfg.index_of(vehicle_id)
        me = cfg.vehicles[index]
        host = cfg.network.host
        peers = [(host, v.network_port) for v in cfg.vehicles if v.id != vehicle_id]
        self.ap = AutopilotLink(autopilot_url)
        try:
            self.net = FormationNetwork(host, me.network_port, peers, list(cfg.network.gcs) + list(extra_gcs),
                                        net_loss, net_seed, f"vehicle {vehicle_id}")
        except Exception:
            self.ap.close()
            raise
        self.worker = LowPriorityWorker()      # a received plan's recompute, off the loop (offloop.py)
        self.planner = Worker()                # the coordinator's planning, off the loop
        self.core = CompanionCore(cfg, vehicle_id, gcfg=gcfg, extra_gcs=extra_gcs, key=key, key_file=key_file,
                                  accept_provisioning=accept_provisioning, autopilot_key=autopilot_key,
                                  autopilot_stream=self.ap.stream, key_store=self._store_key,
                                  cpu_clock=time.perf_counter, unix_clock=self.clock.wall_s,
                                  background=self.worker.submit, planner=self.planner.submit)
        self._stop = False
        self._clock_steps = 0
        self._clock_step_t = -math.inf

    # the core's view, for the CLI's banners
    @property
    def family(self):
        return self.core.family

    @property
    def vclass(self):
        return self.core.vclass

    @property
    def ap_sysid(self):
        return self.core.ap_sysid

    @property
    def index(self) -> int:
        return self.core.index

    @property
    def period_s(self) -> float:
        return self.core.period_s

    # ------------------------------------------------------------------ files
    def _store_key(self, key: bytes | None) -> None:
        if key is None:
            prov.remove_key_file(self.key_file)
        else:
            prov.write_key_file(self.key_file, key)

    def _log_packets(self, data: bytes) -> None:
        if self.tlog is None:
            return
        t_us = int(self.clock.wall_s() * 1e6)
        off = 0
        while off < len(data):
            n = packet_length(data, off)
            if n is None or off + n > len(data):
                break
            self.tlog.write(data[off:off + n], t_us)
            off += n

    def _write(self, ev: Event) -> None:
        self.events.write(ev.t_s, ev.name, **ev.details)
        d = ev.details
        if ev.name == "engage" and d.get("to") == Engage.ENGAGED.value:
            mode = self.core.ap_mode
            print(f"FCFCA_COMPANION_ENGAGED id={self.id} mode={mode.value if mode else '?'}", flush=True)
        elif ev.name == "readiness" and d.get("kind") != "state":
            print(f"fcfca-companion: {d['text']}", file=sys.stderr, flush=True)   # what a person must see
        elif ev.name == "provisioning_accepted":
            log.warning("vehicle %s: formation signing key %s by %s (key file %s, fingerprint %s)", self.id,
                        {"set": "provisioned", "rotate": "rotated", "disable": "REMOVED"}[d["action"]],
                        d["by"], d["key_file"], d["key_fingerprint"])
            if d["action"] == prov.Action.DISABLE.value:
                print(f"WARNING: formation network is UNAUTHENTICATED (signing disabled by SETUP_SIGNING from "
                      f"{d['by']}): any host on the network can command vehicle {self.id}",
                      file=sys.stderr, flush=True)
        elif ev.name == "provisioning_refused":
            log.warning("vehicle %s: SETUP_SIGNING from %s refused: %s", self.id, d["by"], d["reason"])

    # ------------------------------------------------------------------ I/O
    def flush(self) -> None:
        """Send what the core queued and write what it said."""
        for out in self.core.take_outgoing():
            if out.link is Link.AUTOPILOT:
                if self.ap.send(out.data):
                    self._log_packets(out.data)
            else:
                for addr in out.to:
                    self.net.send_to(out.data, addr)
                self._log_packets(out.data)
        for ev in self.core.take_events():
            self._write(ev)

    def _receive(self, now: float, max_n: int | None = None) -> bool:
        """Hand what is readable on both links to the core (formation time ``now``), at
        most ``max_n`` datagrams from each; the autopilot's time samples go to the clock.
        True when a link had more than ``max_n`` waiting (read again soon)."""
        rx_wall = self.clock.wall_s()
        ap = self.ap.receive(max_n)
        for data in ap:
            self._log_packets(data)
            self.core.receive(Link.AUTOPILOT, data, now)
        observe = getattr(self.clock, "observe", None)
        for unix_us, boot_ms in self.core.take_time_samples():
            if observe is not None:
                ev = observe(unix_us, boot_ms, rx_wall)
                if ev is not None:
                    self._clock_event(now, ev)
        net = self.net.receive(max_n)
        for data, addr in net:
            self._log_packets(data)
            self.core.receive(Link.NETWORK, data, now, addr)
        self.flush()
        return max_n is not None and (len(ap) >= max_n or len(net) >= max_n)

    def _clock_event(self, now: float, ev: tuple[str, dict]) -> None:
        """The clock's events; its steps back after a silence at most once a second (counted)."""
        name, det = ev
        if name == "autopilot_clock" and "reason" in det:
            self._clock_steps += 1
            if now - self._clock_step_t < 1.0:
                return
            self._clock_step_t = now
            det = {**det, "steps": self._clock_steps}
        self.events.write(now, name, **det)

    def tick(self, now: float, still_fresh=None, late_s: float = 0.0, latency_s=None) -> None:
        self.core.tick(now, still_fresh, late_s=late_s, latency_s=latency_s)
        self.flush()

    # ------------------------------------------------------------------ run
    def stop(self) -> None:
        self._stop = True

    def wait_for_autopilot(self, timeout_wall_s: float, clock_wait_s: float = 15.0,
                           no_time_wait_s: float = 5.0) -> None:
        """Send heartbeats until the autopilot's HEARTBEAT arrives; StartupError names the URL.
        Then wait for the autopilot's time (SYSTEM_TIME,
        :class:`~fcfca_uav.companion.clock.FormationClock`) to be taken or refused, so that
        the clock's one step to it comes before anything time-stamped is sent: at most
        ``no_time_wait_s`` wall seconds if no SYSTEM_TIME comes at all, ``clock_wait_s`` if
        it does (a starved simulator sends its 1 Hz SYSTEM_TIME slowly)."""
        deadline = time.monotonic() + timeout_wall_s
        last_hb = -math.inf
        clock_deadline = None
        while not self._stop:
            if self.core.family is not None:
                src = getattr(self.clock, "source", None)
                if src is None or src.value == "autopilot" or getattr(self.clock.ap, "rejected", None):
                    break
                if clock_deadline is None:
                    clock_deadline = time.monotonic()
                waited = time.monotonic() - clock_deadline
                if waited > clock_wait_s or (waited > no_time_wait_s and not self.clock.ap.seen):
                    break
            if time.monotonic() - last_hb >= 0.5:
                last_hb = time.monotonic()
                self.core.boot_heartbeat(self.clock.now_s())
                self.flush()
            if self.core.family is None and time.monotonic() > deadline:
                raise StartupError(f"vehicle {self.id}: no PX4 or ArduPilot HEARTBEAT from the autopilot at "
                                   f"{self.ap.url.text} within {timeout_wall_s:g} s")
            select.select([self.ap, self.net], [], [], 0.05)
            self._receive(self.clock.now_s())

    def run(self) -> None:
        """The loop, until :meth:`stop` (signal handler) is called. Ticks are scheduled on
        the formation clock, one period apart; a tick more than two periods late is
        logged (``loop_stall``) and the schedule restarts from it."""
        period_s = self.core.period_s
        next_tick = self.clock.now_s()
        last_tick_mono = None
        pace = self.clock.scale
        more = False
        while not self._stop:
            timeout = 0.0 if more else max(0.0, self.clock.to_wall_s(next_tick - self.clock.now_s()))
            try:
                select.select([self.ap, self.net], [], [], min(timeout, 0.5))
            except InterruptedError:
                pass
            now = self.clock.now_s()
            read_wall = time.monotonic()
            more = self._receive(now, MAX_DATAGRAMS_PER_TURN)
            now = self.clock.now_s()
            if next_tick - now > 2 * period_s:
                next_tick = now                # the clock stepped back to the autopilot's time
            if now >= next_tick:
                # late against the schedule on the formation clock, and against the loop's
                # own monotonic clock: after a stall the clock follows the autopilot's time
                # from datagrams that waited in the socket, which hides the stall's length
                late = now - next_tick
                mono = time.monotonic()
                # wall seconds count at the pace the autopilot's time ran up to the last tick
                # (a starved simulator flies slower than time_scale: its vehicles' time is
                # what passed; measured before this turn, so a stall's burst does not lower it)
                rate = pace
                if last_tick_mono is not None:
                    late = max(late, (mono - last_tick_mono) * rate - period_s)
                last_tick_mono = mono
                if late > 2 * period_s:
                    self.events.write(now, "loop_stall", late_ms=round(late * 1e3, 1))
                    # what waited in the sockets during the stall first (the autopilot's
                    # mode, the newest positions): a stall's tick must not act on the
                    # first few datagrams of it
                    self._receive(self.clock.now_s())
                    now = self.clock.now_s()
                    next_tick = now
                self.tick(now, still_fresh=lambda: self.clock.now_s() - now <= period_s, late_s=late,
                          latency_s=lambda: (time.monotonic() - read_wall) * rate)
                next_tick += period_s
                pace = getattr(self.clock, "rate", lambda: self.clock.scale)()

    def close(self, now: float | None = None) -> None:
        self.flush()
        self.events.write(self.clock.now_s() if now is None else now, "stopped", **self.core.summary())
        self.ap.close()
        self.net.close()
        self.worker.close()
        self.planner.close()
        if self.tlog is not None:
            self.tlog.close()
        self.events.close()
