"""A received plan: accepted in the loop on its exact check, recomputed off the loop.

Every companion used to recompute a received plan in its loop
(:func:`fcfca_uav.companion.consensus.verify`: the planner run again on the announced
snapshot, the digests compared) before it acknowledged it. The recomputation costs
what the coordinator's planning costs -- 0.7 to 0.9 s of CPU for the nine fixed-wings of
``scenarios/three_way_rotation.toml`` -- and every receiver ran it at the same moment,
the moment the plan arrived: eight companions and the fleet on a 2-core machine went
4 to 10 formation seconds without a tick, their setpoint streams stopped and every
autopilot's offboard-loss failsafe fired (PX4's ``COM_OF_LOSS_T``, 1 s). On a real
formation each companion has its own computer, but a loop blocked for the planner's
time is the same silence: the stream must not wait for a planner.

Decision (and why):

* A receiver decides in its loop on the **exact check of every announced leg**
  (``consensus.verify(..., recompute=False)``: the shape and digest checks, then
  :func:`~fcfca_uav.core.coordination.evaluate` /
  :func:`~fcfca_uav.core.coordination.evaluate_stages` on the announced float32
  snapshot, legs and slots: under 1 ms at 16 vehicles). That is what the recompute
  path already decided with: a recomputed plan that differed was flown when the
  announced one passed the exact check, so the decision and the numbers flown are
  the same; only the time it takes moves. A plan that fails the exact check goes
  through the full verification in the loop as before (the recompute may reproduce
  it): no plan the old receiver accepted is refused.
* The **recomputation** still runs (it catches a planner bug or a numerics skew
  between builds), off the loop: in a worker process at the lowest CPU priority
  (:class:`LowPriorityWorker`, ``nice 19``), so a loop at normal priority is never
  starved by it. Its finding is an event, ``plan_recomputed`` (``identical``, or
  ``differs`` and a STATUSTEXT warning: the formation flies the announced plan, which
  passed the exact check, and a person should know the builds differ).
* Without a worker (:class:`~fcfca_uav.companion.core.CompanionCore` built without
  ``background``: unit tests, the in-process runner, which have no real time) the
  receiver verifies in full at once, as before, and its notes are unchanged.
"""

from __future__ import annotations

import itertools
import os
import pickle
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from . import consensus as cs

__all__ = ["Worker", "LowPriorityWorker", "Job", "Recomputes", "Planning", "WorkerError"]

#: the worker's CPU priority (``nice``): the lowest
WORKER_NICE = 19
#: how often a worker looks whether the daemon that started it still lives
PARENT_POLL_S = 0.5


class WorkerError(RuntimeError):
    """The background worker could not run a job (it died or could not start); the reason."""


def _frame(obj) -> bytes:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    return struct.pack(">I", len(data)) + data


def _read_exact(f, n: int) -> bytes | None:
    out = b""
    while len(out) < n:
        chunk = f.read(n - len(out))
        if not chunk:
            return None
        out += chunk
    return out


def exit_with_parent(parent_pid: int, period_s: float = PARENT_POLL_S) -> threading.Thread:
    """Watch, in a daemon thread, that the process ``parent_pid`` is still this one's
    parent, and end this process at once when it is not (the daemon was SIGKILLed or
    crashed: the orphan is re-parented). :func:`serve` sees a closed pipe only between
    jobs; a job takes up to a planner's time (seconds at nice 19 on a loaded machine), and
    an orphan should not spend them on a formation that no longer listens."""
    def watch() -> None:
        while True:
            time.sleep(period_s)
            if os.getppid() != parent_pid:
                os._exit(0)

    t = threading.Thread(target=watch, name="parent-watch", daemon=True)
    t.start()
    return t


def serve(fin, fout) -> None:
    """The worker process (``python -m fcfca_uav.companion.offloop [PARENT_PID]``): run
    each ``(job id, fn, args)`` read from ``fin``, write ``(job id, ok, result or reason,
    cpu s)`` to ``fout``; return when ``fin`` closes (the daemon stopped or died).
    ``__main__`` also ends the worker mid-job if its daemon is gone
    (:func:`exit_with_parent`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)      # the daemon stops it (a terminal's ^C)
    while True:
        head = _read_exact(fin, 4)
        body = _read_exact(fin, struct.unpack(">I", head)[0]) if head is not None else None
        if body is None:
            return
        job, fn, args = pickle.loads(body)
        t = time.process_time()
        try:
            out = (job, True, fn(*args), time.process_time() - t)
        except Exception as exc:  # noqa: BLE001 - any failure of the job is reported, never raised here
            out = (job, False, f"{type(exc).__name__}: {exc}", time.process_time() - t)
        try:
            fout.write(_frame(out))
            fout.flush()
        except (BrokenPipeError, OSError):
            return


class Job:
    """One job of a worker: :meth:`done` without blocking, then :meth:`result`."""

    def __init__(self, worker: "LowPriorityWorker | None", job_id: int, value=None, error: str | None = None,
                 cpu_s: float = 0.0, finished: bool = False) -> None:
        self._worker = worker
        self.id = job_id
        self._value, self._error, self.cpu_s, self._finished = value, error, cpu_s, finished

    def _finish(self, ok: bool, value, cpu_s: float) -> None:
        self._finished = True
        self.cpu_s = cpu_s
        if ok:
            self._value = value
        else:
            self._error = str(value)

    def done(self) -> bool:
        if not self._finished and self._worker is not None:
            self._worker.poll()
        return self._finished

    def result(self):
        """The job's value; :class:`WorkerError` with the reason if it failed."""
        if not self.done():
            raise WorkerError("the job has not finished")
        if self._error is not None:
            raise WorkerError(self._error)
        return self._value


class Worker:
    """One worker process at CPU priority ``nice`` (``python -m
    fcfca_uav.companion.offloop``, started at the first job: it inherits none of the
    daemon's sockets) that runs jobs in order. :meth:`submit` and :meth:`poll` never
    block (the pipes are non-blocking; what the pipe cannot take yet waits in a
    buffer). If the worker cannot start or dies, its jobs finish with the reason;
    nothing else changes."""

    def __init__(self, nice: int = 0) -> None:
        self.nice = int(nice)
        self._proc: subprocess.Popen | None = None
        self._jobs: dict[int, Job] = {}
        self._ids = itertools.count(1)
        self._out = b""
        self._in = b""
        self.failed: str | None = None

    def _start(self) -> None:
        proc = subprocess.Popen([sys.executable, "-m", "fcfca_uav.companion.offloop", str(os.getpid())],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, close_fds=True)
        try:
            # at once, before its imports: they run at the worker's priority too
            if self.nice:
                os.setpriority(os.PRIO_PROCESS, proc.pid, self.nice)
        except (OSError, AttributeError):
            pass
        os.set_blocking(proc.stdin.fileno(), False)
        os.set_blocking(proc.stdout.fileno(), False)
        self._proc = proc

    def _fail(self, why: str) -> None:
        self.failed = why
        for job in self._jobs.values():
            job._finish(False, why, 0.0)
        self._jobs.clear()

    def _flush(self) -> None:
        while self._out:
            try:
                n = os.write(self._proc.stdin.fileno(), self._out)
            except BlockingIOError:
                return
            self._out = self._out[n:]

    def submit(self, fn: Callable, *args) -> Job:
        job = Job(self, next(self._ids))
        if self.failed is None:
            try:
                if self._proc is None:
                    self._start()
                self._out += _frame((job.id, fn, args))
                self._jobs[job.id] = job
                self._flush()
                return job
            except (OSError, ValueError, pickle.PicklingError) as exc:
                self._fail(f"the recompute worker could not start or died: {exc}")
                self._jobs.pop(job.id, None)
        job._finish(False, self.failed, 0.0)
        return job

    def poll(self) -> None:
        """Collect the jobs finished (and send what waits for the pipe), without blocking."""
        if self._proc is None or self.failed is not None:
            return
        try:
            self._flush()
            while True:
                try:
                    chunk = os.read(self._proc.stdout.fileno(), 1 << 16)
                except BlockingIOError:
                    break
                if not chunk:
                    self._fail(f"the recompute worker exited ({self._proc.poll()})")
                    return
                self._in += chunk
            while len(self._in) >= 4:
                n = struct.unpack(">I", self._in[:4])[0]
                if len(self._in) < 4 + n:
                    break
                job_id, ok, value, cpu_s = pickle.loads(self._in[4:4 + n])
                self._in = self._in[4 + n:]
                job = self._jobs.pop(job_id, None)
                if job is not None:
                    job._finish(ok, value, cpu_s)
        except OSError as exc:
            self._fail(f"the recompute worker died: {exc}")

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def close(self) -> None:
        """Stop the worker (a job running is abandoned)."""
        if self._proc is None:
            return
        proc, self._proc = self._proc, None
        try:
            proc.stdin.close()
        except OSError:
            pass
        try:
            proc.wait(0.5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(2.0)
        proc.stdout.close()


class LowPriorityWorker(Worker):
    """A :class:`Worker` at ``nice 19``: the recomputes of received plans."""

    def __init__(self) -> None:
        super().__init__(WORKER_NICE)


class InlineRunner:
    """Runs each job at once in the caller (for tests of :class:`Recomputes`)."""

    def __init__(self) -> None:
        self._ids = itertools.count(1)

    def submit(self, fn: Callable, *args) -> Job:
        t = time.process_time()
        try:
            v, ok = fn(*args), True
        except Exception as exc:  # noqa: BLE001 - reported as the job's error
            v, ok = f"{type(exc).__name__}: {exc}", False
        job = Job(None, next(self._ids))
        job._finish(ok, v, time.process_time() - t)
        return job


def _recompute(state, config, ann: cs.Announcement, ids, stale=()) -> tuple[str, str]:
    """The worker's job: the full verification, its ack result's name and its note."""
    result, _st, note = cs.verify(state, config, ann, ids, stale=stale)
    return result.name.lower(), note


@dataclass
class _Pending:
    ann: cs.Announcement
    job: Job
    t_s: float


class Recomputes:
    """The recomputations of received plans running off the loop (one per plan)."""

    def __init__(self, submit: Callable[..., Job]) -> None:
        self.submit = submit
        self._pending: list[_Pending] = []
        self._seen: set[tuple[int, int]] = set()

    def start(self, state, config, ann: cs.Announcement, ids, now_s: float, stale=()) -> None:
        """Recompute ``ann`` (accepted on its exact check) as :func:`consensus.verify` does
        (``stale``: the vehicles the receiver saw stale when the plan came)."""
        key = (ann.epoch, ann.digest)
        if key in self._seen:
            return
        self._seen.add(key)
        self._pending.append(_Pending(ann, self.submit(_recompute, state, config, ann, tuple(ids), tuple(stale)), now_s))

    @property
    def running(self) -> int:
        return len(self._pending)

    def finished(self, now_s: float) -> list[tuple[str, dict]]:
        """The ``plan_recomputed`` events of the recomputations finished since the last call."""
        out, keep = [], []
        for p in self._pending:
            if not p.job.done():
                keep.append(p)
                continue
            det = {"epoch": p.ann.epoch, "digest": f"{p.ann.digest:016x}", "cpu_ms": round(p.job.cpu_s * 1e3, 1),
                   "after_s": round(now_s - p.t_s, 3)}
            try:
                ack, note = p.job.result()
                same = note.startswith("recomputed: identical")
                det.update(result="identical" if same else "differs", ack=ack, note=note)
            except WorkerError as exc:
                det.update(result="error", note=str(exc))
            out.append(("plan_recomputed", det))
        self._pending = keep
        return out



class Planning:
    """The coordinator's plan of an epoch computed off the loop (one at a time): the
    snapshot and everything the plan is made from are taken in the loop, the
    planner (:func:`fcfca_uav.companion.consensus.compute`) runs in the worker, and
    the loop announces its answer when it comes back."""

    def __init__(self, submit: Callable[..., Job]) -> None:
        self.submit = submit
        self.epoch: int | None = None
        self._job: Job | None = None
        self._ctx: dict = {}

    def pending(self, epoch: int) -> bool:
        """A plan of ``epoch`` is being computed."""
        return self._job is not None and self.epoch == epoch

    def start(self, state, config, ctx: dict, **kw) -> None:
        """``consensus.compute(state, config, **kw)`` (its epoch is ``kw["epoch"]``);
        ``ctx`` comes back with the answer."""
        self.epoch, self._ctx = kw["epoch"], ctx
        self._job = self.submit(_compute, state, config, kw)

    def finished(self):
        """``(epoch, ann, state, events, ctx, cpu_s)`` once the plan came back, else None;
        ``ann`` None with the reason as ``events`` when the worker failed."""
        if self._job is None or not self._job.done():
            return None
        job, self._job = self._job, None
        try:
            ann, st, ev = job.result()
        except WorkerError as exc:
            return self.epoch, None, None, str(exc), self._ctx, job.cpu_s
        return self.epoch, ann, st, ev, self._ctx, job.cpu_s


def _compute(state, config, kw: dict):
    """The worker's job: the coordinator's plan (:func:`consensus.compute`)."""
    return cs.compute(state, config, **kw)


if __name__ == "__main__":
    if len(sys.argv) > 1:
        exit_with_parent(int(sys.argv[1]))
    serve(sys.stdin.buffer, sys.stdout.buffer)
