"""A received plan accepted in the loop on its exact check, recomputed off the loop
(fcfca_uav/companion/offloop.py): the same decision and the same numbers flown as the
full verification, the recompute's finding an event, the worker a real process at
the lowest CPU priority."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fcfca_uav.companion import consensus as cs
from fcfca_uav.companion import offloop
from fcfca_uav.companion.config import load_config, parse_config
from fcfca_uav.companion.core import CompanionCore
from fcfca_uav.core.guidance import Algorithm, Phase, initial_state
from fcfca_lab.scenario import load_scenario
from fcfca_lab.scenario.fullstack import companion_config

from test_component import GCS, T0, Rig, command_new_configuration, engage, positions_at, send_plan

ROOT = Path(__file__).resolve().parents[2]


def _plan(name: str, noise_m: float = 0.0, seed: int = 0):
    sc = load_scenario(ROOT / "scenarios" / name)
    cfg = parse_config(companion_config(sc, Algorithm.FCFCA, 15600, sc.events[0].targets_m), name)
    gc = cfg.guidance_config()
    state = initial_state(cfg.initial_slots_m)
    x = np.asarray(cfg.initial_slots_m, float) + np.random.default_rng(seed).normal(0.0, noise_m, (sc.n, 2))
    ann, st, _ = cs.compute(state, gc, epoch=1, coordinator=cfg.ids[0], ids=cfg.ids, positions_m=x,
                            targets_m=sc.events[0].targets_m, stale=[False] * sc.n, t_snap_s=10.0, t_start_s=11.0)
    return cfg, gc, state, ann, st


@pytest.mark.parametrize("name,noise", [("six_missile_swap.toml", 0.0), ("six_missile_swap.toml", 20.0),
                                        ("grid16_shuffle.toml", 0.0), ("grid16_shuffle.toml", 0.3),
                                        ("outfield_swap.toml", 2.0)])
def test_the_exact_check_accepts_what_the_recompute_accepts_and_flies_the_same_numbers(name, noise):
    cfg, gc, state, ann, st = _plan(name, noise)
    assert ann.flown
    full = cs.verify(state, gc, ann, cfg.ids)
    quick = cs.verify(state, gc, ann, cfg.ids, recompute=False)
    assert full[0] is quick[0] is cs.AckResult.ACCEPTED
    assert full[2].startswith("recomputed: identical") and quick[2] == "announced plan passes the exact check"
    a, b = full[1], quick[1]
    assert a.phase is b.phase is Phase.TRANSITION and a.epoch == b.epoch == 1
    for f in ("targets_m", "transition_m", "leg_origin_m"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert a.restore_ratio == b.restore_ratio and a.stage == b.stage == 0
    assert len(a.stages_m) == len(b.stages_m) and all(np.array_equal(p, q) for p, q in zip(a.stages_m, b.stages_m))


def test_a_plan_that_fails_the_exact_check_is_verified_in_full_and_a_tampered_one_refused():
    cfg, gc, state, ann, _ = _plan("six_missile_swap.toml")
    # every vehicle's first leg onto one point: the exact check fails, and the recompute
    # (run in the loop, as before) does not reproduce it -> refused either way
    legs = np.zeros_like(ann.deltas_m)
    legs[:] = ann.final_m[0] - ann.final_m
    bad = replace(ann, deltas_m=legs)
    bad = replace(bad, digest=cs.announcement_digest(bad))
    res, st, note = cs.verify(state, gc, bad, cfg.ids, recompute=False)
    assert res is cs.AckResult.MISMATCH and st is None and note.startswith("recomputed plan differs")
    assert cs.verify(state, gc, replace(ann, digest=ann.digest ^ 1), cfg.ids, recompute=False)[0] \
        is cs.AckResult.MISMATCH


class BackgroundRig(Rig):
    def __init__(self, submit) -> None:
        super().__init__()
        self.comp = CompanionCore(self.cfg, self.vid, extra_gcs=(GCS,), background=submit)


def _three_plan(rig, t):
    x = np.array([[0.0, 0.0], [-60.0, 0.0], [0.0, 80.0]])
    ann, _, _ = cs.compute(rig.comp.state, rig.comp.gcfg, epoch=1, coordinator=0, ids=(0, 1, 2), positions_m=x,
                           targets_m=[[0, 0], [100, 0], [0, 80]], stale=[False] * 3, t_snap_s=t, t_start_s=t + 0.5)
    assert ann.status is cs.PlanStatus.TRANSITION
    return ann


def test_a_core_with_a_worker_acks_on_the_exact_check_and_says_what_the_recompute_found():
    rig = BackgroundRig(offloop.InlineRunner().submit)
    t = engage(rig, T0)
    ann = _three_plan(rig, t)
    send_plan(rig, ann)
    send_plan(rig, ann)                      # a repeat: acked again, recomputed once
    got = rig.events("plan_received")
    assert [g["note"] for g in got] == ["announced plan passes the exact check"]
    acks = [m for m in rig.peer_received() if m.get_type() == "FCFCA_PLAN_ACK"]
    assert len(acks) == 2 and {m.result for m in acks} == {cs.AckResult.ACCEPTED}
    for _ in range(20):
        rig.step(t, positions_at(t))
        t += 0.05
    rec = rig.events("plan_recomputed")
    assert len(rec) == 1 and rec[0]["result"] == "identical" and rec[0]["ack"] == "accepted"
    assert rec[0]["digest"] == f"{ann.digest:016x}" and rec[0]["note"] == "recomputed: identical"
    assert rig.comp.state.epoch == 1 and rig.comp.state.phase is Phase.TRANSITION
    np.testing.assert_array_equal(rig.comp.state.transition_m, ann.deltas_m)


def test_a_recompute_that_differs_or_fails_is_said_and_the_checked_plan_flies_on():
    def differs(fn, *args):
        return offloop.InlineRunner().submit(lambda *a: ("accepted", "recomputed plan differs; announced plan "
                                                                    "passes the exact check"), *args)

    def broken(fn, *args):
        return offloop.InlineRunner().submit(lambda *a: 1 / 0, *args)

    for submit, result in ((differs, "differs"), (broken, "error")):
        rig = BackgroundRig(submit)
        t = engage(rig, T0)
        ann = _three_plan(rig, t)
        send_plan(rig, ann)
        for _ in range(20):
            rig.step(t, positions_at(t))
            t += 0.05
        rec = rig.events("plan_recomputed")
        assert len(rec) == 1 and rec[0]["result"] == result, rec
        texts = [m.text for m in rig.peer_received() if m.get_type() == "STATUSTEXT"]
        assert any(f"recompute {result}" in x for x in texts), texts
        assert rig.comp.state.epoch == 1 and rig.comp.state.phase is Phase.TRANSITION


def test_the_worker_is_a_process_at_the_lowest_priority_and_reports_each_job():
    cfg, gc, state, ann, _ = _plan("grid16_shuffle.toml")
    w = offloop.LowPriorityWorker()
    try:
        jobs = [w.submit(offloop._recompute, state, gc, ann, cfg.ids), w.submit(divmod, 1, 0)]
        assert w.pid is not None and w.pid != os.getpid()
        assert os.getpriority(os.PRIO_PROCESS, w.pid) == offloop.WORKER_NICE
        import time
        end = time.monotonic() + 120.0      # a bound for a loaded machine, not a measurement
        while not all(j.done() for j in jobs) and time.monotonic() < end:
            time.sleep(0.05)
        assert jobs[0].result() == ("accepted", "recomputed: identical (4 stages)")
        with pytest.raises(offloop.WorkerError, match="ZeroDivisionError"):
            jobs[1].result()
        pid = w.pid
    finally:
        w.close()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_a_dead_worker_finishes_its_jobs_with_the_reason():
    w = offloop.LowPriorityWorker()
    try:
        job = w.submit(os.getpid)
        import time
        end = time.monotonic() + 120.0
        while not job.done() and time.monotonic() < end:
            time.sleep(0.05)
        assert job.result() == w.pid
        w._proc.kill()
        w._proc.wait(5)
        late = w.submit(os.getpid)
        end = time.monotonic() + 10.0
        while not late.done() and time.monotonic() < end:
            time.sleep(0.05)
        with pytest.raises(offloop.WorkerError, match="worker"):
            late.result()
    finally:
        w.close()


class PlannerRig(Rig):
    def __init__(self, submit) -> None:
        super().__init__(vid=0)
        self.comp = CompanionCore(self.cfg, self.vid, extra_gcs=(GCS,), planner=submit)


def test_the_coordinator_plans_off_the_loop_and_announces_what_the_loop_would_have():
    plain, off = Rig(vid=0), PlannerRig(offloop.InlineRunner().submit)
    t = engage(plain, T0)
    assert engage(off, T0) == t
    for rig in (plain, off):
        command_new_configuration(rig, t)
        rig.step(t, positions_at(t))
    assert plain.comp.ann is not None and plain.comp.ann.epoch == 1
    assert off.comp.ann is None and off.comp.planning.pending(1)     # computing
    off.step(t + 0.05, positions_at(t + 0.05))
    a, b = plain.comp.ann, off.comp.ann
    assert b is not None and b.digest == a.digest and b.t_start_s == a.t_start_s
    got = off.events("planned_off_loop")
    assert len(got) == 1 and got[0]["epoch"] == 1 and got[0]["late_s"] == 0.0
    assert [e["digest"] for e in off.events("plan_announced")] == [f"{a.digest:016x}"]
    assert [e["epoch"] for e in off.events("plan")] == [e["epoch"] for e in plain.events("plan")]
    for _ in range(30):
        t += 0.05
        off.step(t, positions_at(t))
    assert off.comp.state.epoch == 1 and len(off.events("plan_announced")) == 1


def test_a_failed_planner_is_said_and_the_loop_plans_instead():
    def broken(fn, *args):
        return offloop.InlineRunner().submit(lambda *a: 1 / 0, *args)

    rig = PlannerRig(broken)
    t = engage(rig, T0)
    command_new_configuration(rig, t)
    rig.step(t, positions_at(t))
    t += 0.05
    rig.step(t, positions_at(t))
    assert rig.events("planner_failed") and "ZeroDivisionError" in rig.events("planner_failed")[0]["reason"]
    t += 0.05
    rig.step(t, positions_at(t))
    assert rig.comp.ann is not None and rig.comp.ann.epoch == 1 and rig.comp.planning is None


class HeldRunner:
    """Runs each job at once but reports it done only when the test releases it (a
    worker that took as long as the test says)."""

    def __init__(self) -> None:
        self.inline = offloop.InlineRunner()
        self.held: list = []

    def submit(self, fn, *args):
        job = self.inline.submit(fn, *args)
        job._finished = False
        self.held.append(job)
        return job

    def release(self) -> None:
        for job in self.held:
            job._finished = True
        self.held = []


def test_a_plan_that_comes_back_after_its_start_is_discarded_and_planned_again():
    """The worker's plan was predicted to a start (now + plan_lead_s); one that comes
    back a plan lead after that start begins from where the vehicles no longer are: it
    is discarded and planned again from a fresh snapshot, and after PLAN_LATE_TRIES
    such plans the coordinator plans that epoch in its loop."""
    from fcfca_uav.companion.core import PLAN_LATE_TRIES
    runner = HeldRunner()
    rig = PlannerRig(runner.submit)
    t = engage(rig, T0)
    runner.release()                                   # the warm-up job
    command_new_configuration(rig, t)
    rig.step(t, positions_at(t))
    lead = rig.comp.s.plan_lead_s
    for k in range(PLAN_LATE_TRIES):
        if k:
            t += 0.05
            rig.step(t, positions_at(t))               # planned again off the loop
        assert rig.comp.planning.pending(1) and rig.comp.ann is None
        t += 2.0 * lead + 0.1                          # the worker took that long
        runner.release()
        rig.step(t, positions_at(t))
        assert [e["tries"] for e in rig.events("plan_discarded")] == list(range(1, k + 2))
        assert rig.events("plan_discarded")[-1]["late_s"] > lead
    # the last discard's tick plans in the loop, from that tick's snapshot
    assert rig.comp.ann is not None and rig.comp.ann.epoch == 1
    assert rig.comp.ann.t_start_s == pytest.approx(t + lead)
    assert not rig.events("planned_off_loop")
    # a worker in time is announced as before
    runner2 = HeldRunner()
    rig2 = PlannerRig(runner2.submit)
    t = engage(rig2, T0)
    runner2.release()
    command_new_configuration(rig2, t)
    rig2.step(t, positions_at(t))
    t += 0.5 * lead
    runner2.release()
    rig2.step(t, positions_at(t))
    assert rig2.comp.ann is not None and not rig2.events("plan_discarded")
    assert rig2.events("planned_off_loop")[0]["late_s"] == 0.0


def test_a_worker_whose_daemon_is_killed_mid_job_ends_without_finishing_it(tmp_path):
    """SIGKILL of the daemon while its worker runs a long job: the orphan ends within a
    few of its parent checks, not when the job would have finished (600 s here)."""
    import signal
    import subprocess
    import sys
    import time

    import psutil

    script = tmp_path / "daemon.py"
    script.write_text(
        "import sys, time\n"
        "from fcfca_uav.companion import offloop\n"
        "w = offloop.LowPriorityWorker()\n"
        "w.submit(time.sleep, 600.0)\n"
        "print(w.pid, flush=True)\n"
        "time.sleep(600.0)\n")
    daemon = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        worker_pid = int(daemon.stdout.readline())
        worker = psutil.Process(worker_pid)
        end = time.monotonic() + 30.0                      # the child's exec can lag its pid by a moment
        while not worker.cmdline() and time.monotonic() < end:
            time.sleep(0.01)
        assert worker.ppid() == daemon.pid and "fcfca_uav.companion.offloop" in worker.cmdline()
        time.sleep(2 * offloop.PARENT_POLL_S)              # the job is running: the worker is in time.sleep
        assert worker.is_running() and worker.status() != psutil.STATUS_ZOMBIE
        daemon.send_signal(signal.SIGKILL)
        daemon.wait(10)
        end = time.monotonic() + 60.0                      # a bound for a loaded machine, not a measurement
        while time.monotonic() < end:
            try:
                if worker.status() == psutil.STATUS_ZOMBIE:
                    break
            except psutil.NoSuchProcess:
                break
            time.sleep(0.05)
        else:
            worker.kill()
            raise AssertionError("the orphaned worker still ran its job 60 s after its daemon was killed")
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait(5)


def test_the_parent_watch_goes_on_while_the_parent_lives():
    t = offloop.exit_with_parent(os.getppid(), period_s=0.01)    # this process's own parent: alive
    import time

    time.sleep(0.05)
    assert t.is_alive()                                   # still watching, nothing ended
