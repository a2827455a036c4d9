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
