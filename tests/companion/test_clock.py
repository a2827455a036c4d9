"""The companion's clock pieces (pure, time passed in)."""

from __future__ import annotations

import numpy as np
import pytest

from fcfca_uav.companion.clock import Clock, SampleTimer


def test_sample_timer_removes_receive_jitter():
    rng = np.random.default_rng(3)
    offset = 5000.0                                   # formation clock - autopilot boot clock
    timer = SampleTimer(window_s=10.0)
    errs = []
    for k in range(300):                              # 30 s of 10 Hz samples
        boot = 100.0 + 0.1 * k
        delay = 0.001 + rng.exponential(0.02)         # 1 ms wire + load-dependent wait
        t = timer.observe(boot + offset + delay, boot)
        errs.append(t - (boot + offset))
    errs = np.array(errs[20:])
    assert np.all(errs >= 0) and np.all(errs <= 0.004)          # stamped within 4 ms of the truth
    raw = 0.001 + rng.exponential(0.02, 1000)
    assert np.percentile(raw, 90) > 0.04                         # what stamping at receipt would give


def test_sample_timer_resets_on_reboot_and_never_stamps_the_future():
    timer = SampleTimer()
    assert timer.observe(1000.0, 500.0) == 1000.0
    assert timer.observe(1000.1, 500.1) == pytest.approx(1000.1)
    t = timer.observe(1000.3, 0.2)                    # autopilot rebooted: boot time back to 0.2 s
    assert t == pytest.approx(1000.3)
    assert timer.observe(1000.35, 0.3) <= 1000.35


def test_clock_scale_is_validated():
    with pytest.raises(ValueError, match="time_scale"):
        Clock(0.0)
    c = Clock(4.0)
    assert c.to_wall_s(1.0) == 0.25
    assert abs(c.now_s() / 4.0 - c.wall_s()) < 0.01


from fcfca_uav.companion.clock import MAX_AHEAD_S, AutopilotTime, ClockSource, FormationClock  # noqa: E402


class FakeWall:
    def __init__(self, t: float) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def _sim(clock: FormationClock, wall: FakeWall, unix0: float, k: float, t_sim: float, *, system_time: bool):
    """One autopilot sample at simulated time ``t_sim`` of a simulator whose Unix time is
    ``unix0 + t_sim / k`` (sitl_harness at speedup k), received now."""
    boot_ms = int(round(t_sim * 1000))
    unix_us = int(round((unix0 + t_sim / k) * 1e6)) if system_time else None
    return clock.observe(unix_us, boot_ms, wall())


def test_formation_clock_follows_a_starved_simulator_not_the_wall_clock():
    k, unix0 = 4.0, 1.8e9
    wall = FakeWall(unix0 + 0.5)                  # the simulator already 2 simulated s behind the wall clock
    c = FormationClock(k, wall)
    assert c.source is ClockSource.WALL and c.now_s() == pytest.approx(k * wall.t)
    ev = None
    for t_sim in (0.0, 1.0):                      # two SYSTEM_TIME one boot second apart: trusted
        ev = _sim(c, wall, unix0, k, t_sim, system_time=True) or ev
        wall.t += 0.25
    assert c.source is ClockSource.AUTOPILOT and ev[0] == "autopilot_clock" and ev[1]["step_s"] < 0
    # from now on the simulator runs at half its speedup: formation time follows it
    t_sim = 1.0
    for _ in range(200):
        wall.t += 0.05
        t_sim += 0.05 * k / 2                     # 0.1 simulated s per 0.05 wall s
        _sim(c, wall, unix0, k, t_sim, system_time=abs(t_sim % 1.0) < 1e-6)
        now = c.now_s()
        assert now - k * (unix0 + t_sim / k) == pytest.approx(0.0, abs=1e-6)
    # ... and runs at k x wall between samples, never back, at most MAX_AHEAD_S ahead and waiting
    seen = [c.now_s()]
    for _ in range(5):
        wall.t += 0.01
        seen.append(c.now_s())
    assert np.all(np.diff(seen) > 0) and seen[-1] - seen[0] == pytest.approx(0.05 * k)
    t_sim += 0.1                                  # the next sample: the simulator went on slower
    _sim(c, wall, unix0, k, t_sim, system_time=False)
    assert c.now_s() == pytest.approx(seen[-1])   # waits (monotonic) for the autopilot to catch up


def test_two_companions_of_one_fleet_tell_the_same_time():
    k, unix0 = 2.0, 1.8e9
    walls = [FakeWall(unix0 + 3.0), FakeWall(unix0 + 3.0)]
    clocks = [FormationClock(k, w) for w in walls]
    for step in range(60):                        # the two get each sample with different delays
        t_sim = 0.1 * step
        for j, (c, w) in enumerate(zip(clocks, walls)):
            w.t = unix0 + 3.0 + 0.05 * step + (0.003 if j else 0.011)
            _sim(c, w, unix0, k, t_sim, system_time=step % 10 == 0)
    a, b = (c.now_s() for c in clocks)
    assert abs(a - b) < 0.02 * k                  # within the receive-delay difference


def test_after_a_silence_the_clock_steps_back_to_the_autopilot_time():
    k, unix0 = 2.0, 1.8e9
    wall = FakeWall(unix0)
    c = FormationClock(k, wall)
    for t_sim in (0.0, 1.0, 2.0):
        _sim(c, wall, unix0, k, t_sim, system_time=True)
        wall.t += 0.5
    t_now = c.now_s()
    wall.t += 1.5                                 # the simulator stalls 1.5 wall s: the clock runs on
    assert c.now_s() == pytest.approx(t_now + 3.0)
    ev = _sim(c, wall, unix0, k, 2.6, system_time=False)
    assert ev[0] == "autopilot_clock" and ev[1]["step_s"] < -MAX_AHEAD_S
    assert c.now_s() == pytest.approx(k * (unix0 + 2.6 / k))


def test_an_autopilot_whose_unix_time_runs_at_another_scale_is_not_followed():
    """ArduPilot SITL at --speedup 2 keeps GPS time at simulated speed: its Unix time runs
    with its boot clock, not at 1/time_scale of it. The wall clock is followed."""
    at = AutopilotTime(2.0)
    assert at.system_time(1_800_000_000_000_000, 10_000) is None
    ev = at.system_time(1_800_000_001_000_000, 11_000)
    assert ev[0] == "autopilot_clock_ignored" and "time_scale 2" in ev[1]["reason"]
    assert at.formation_s(11_000) is None
    # 0 = no time yet (before a GPS fix)
    assert AutopilotTime(1.0).system_time(0, 5000) is None
    # a real vehicle at scale 1: trusted, and a reboot re-learns it
    rv = AutopilotTime(1.0)
    rv.system_time(1_800_000_000_000_000, 10_000)
    assert rv.system_time(1_800_000_001_000_000, 11_000)[0] == "autopilot_clock"
    assert rv.formation_s(11_500) == pytest.approx(1_800_000_001.5)
    assert rv.system_time(1_800_000_002_000_000, 500)[1]["reason"] == "reboot"
    assert rv.formation_s(600) is None


def test_the_clock_measures_the_pace_of_a_starved_simulator():
    """FormationClock.rate: time_scale on the wall clock and until a second of samples,
    then the autopilot's formation seconds per wall second (the daemon's lateness counts
    wall gaps at it), never above time_scale and at least PACE_MIN of it."""
    from fcfca_uav.companion.clock import PACE_MIN
    k, unix0 = 2.0, 1.8e9
    wall = FakeWall(unix0)
    c = FormationClock(k, wall)
    assert c.rate() == k                              # the wall clock: the nominal scale
    t_sim = 0.0
    for _ in range(3):                                # trusted after two SYSTEM_TIME a second apart
        _sim(c, wall, unix0, k, t_sim, system_time=True)
        wall.t += 0.5
        t_sim += 1.0
    assert c.source is ClockSource.AUTOPILOT
    for _ in range(100):                              # the simulator at 0.6x of its speedup
        wall.t += 0.05
        t_sim += 0.05 * k * 0.6
        _sim(c, wall, unix0, k, t_sim, system_time=False)
    assert c.rate() == pytest.approx(0.6 * k, rel=0.02)
    for _ in range(100):                              # stalled almost to a stop: the floor
        wall.t += 0.05
        t_sim += 0.0005
        _sim(c, wall, unix0, k, t_sim, system_time=False)
    assert c.rate() == pytest.approx(PACE_MIN * k)
    for _ in range(120):                              # back at full speed: never above the scale
        wall.t += 0.05
        t_sim += 0.05 * k
        _sim(c, wall, unix0, k, t_sim, system_time=False)
    assert c.rate() == pytest.approx(k, rel=0.02)
