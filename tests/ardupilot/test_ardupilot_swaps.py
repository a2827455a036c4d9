"""Two ArduCopter SITL vehicles (ArduPilot's own flight code) flown by two unchanged
``fcfca-companion`` processes: readiness takes each from boot to airborne in GUIDED,
``fcfca-gcs command swap 0 1`` swaps them, and the separation is measured from
ArduPilot's own telemetry (the vehicles' ground-station links, not the companions).
Then a companion is killed mid-transition and what its vehicle does is measured.

Configuration: scenarios/ardupilot/copter_swap.toml.
"""

from __future__ import annotations

import json
import math
import signal
import time
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import binaries_or_skip, report, speedup
from stack import ROOT, ApStack

from fcfca_uav.mavlink.codec import mav
from fcfca_uav.mavlink.tlog import read_messages
from sitl_harness.ardupilot_sitl import Airframe

pytestmark = [pytest.mark.e2e, pytest.mark.ardupilot]

CONFIG = ROOT / "scenarios" / "ardupilot" / "copter_swap.toml"
D_S_M = 10.0
GUIDED = 4                     # ArduCopter custom_mode


@pytest.fixture(scope="module")
def copters(tmp_path_factory):
    binaries_or_skip()
    k = speedup("copter", 2.0)
    st = ApStack(tmp_path_factory.mktemp("copters"), CONFIG, Airframe.COPTER, k)
    try:
        st.start()
        t0 = time.monotonic()
        st.wait_engaged(300)
        st.t_engaged = time.monotonic() - t0
        yield SimpleNamespace(st=st, k=k)
    finally:
        st.stop()


def _formed_after(st: ApStack, vid: int, epoch: int) -> float | None:
    got = [t for t, d in st.events(vid, "formed") if d.get("epoch") == epoch]
    return got[0] if got else None


def test_two_arducopters_take_off_themselves_and_swap_without_a_breach(copters):
    st, k = copters.st, copters.k
    v0, v1 = st.vehicles
    # readiness did it all: telemetry requested (ArduPilot sends none unasked), armed, took off
    for v in st.vehicles:
        texts = [d["text"] for _, d in st.events(v.vid, "readiness")]
        assert any("requesting GLOBAL_POSITION_INT" in t for t in texts), texts[:5]
        assert any("airborne and ready to join" in t for t in texts), texts[-5:]
        assert any("fcfca-companion: vehicle" in line for line in v.companion.err)   # said on stderr
        assert "autopilot=ardupilot vehicle=multirotor sysid=" + str(v.sysid) in v.companion.out[0]
        (strategy,) = [d["strategy"] for _, d in st.events(v.vid, "setpoint_strategy")]
        assert strategy.startswith("ArduCopter GUIDED")
        # it sends under its vehicle's sysid with compid 191, and ArduPilot obeys it
        ids = {(m.get_srcSystem(), m.get_srcComponent()) for _, m in read_messages((st.tmp / f"v{v.vid}.tlog")
               .read_bytes()) if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"}
        assert ids == {(v.sysid, 191)}
    st.wait(lambda: len(st.gcs.of("GLOBAL_POSITION_INT", 1)) > 20 and len(st.gcs.of("GLOBAL_POSITION_INT", 2)) > 20,
            30, "telemetry on the ground-station links")
    st.sleep_sim(4.0)
    t_cmd = time.monotonic()
    c = st.command("swap", "0", "1", epoch=1)
    assert c.returncode == 0, c.stderr
    answers = json.loads(c.stdout)
    st.wait(lambda: _formed_after(st, 0, 1) and _formed_after(st, 1, 1), 120, "formed after the swap")
    st.sleep_sim(3.0)
    t_end = time.monotonic()
    ann = st.events(0, "plan_announced")[0][1]
    assert ann["status"] == "transition", ann
    dmin, t_min = st.min_distance(t_cmd, t_end)
    a, b = st.track(v0, t_end - 1.0), st.track(v1, t_end - 1.0)
    # swapped: each on the other's slot (vehicle 0 at -40 m north, vehicle 1 at 0)
    assert abs(a[-1, 1] + 40.0) < 3.0 and abs(a[-1, 2]) < 3.0, a[-1]
    assert abs(b[-1, 1]) < 3.0 and abs(b[-1, 2]) < 3.0, b[-1]
    assert dmin > D_S_M
    t_formed = max(_formed_after(st, 0, 1), _formed_after(st, 1, 1))
    t_cmd_formation = next(t for t, d in st.events(0, "command") if d.get("epoch") == 1)
    report("arducopter swap", speedup=k, engaged_after_wall_s=round(st.t_engaged, 1),
           min_distance_m=round(dmin, 2), d_s_m=D_S_M, deltas_m=ann["deltas_m"],
           formed_after_command_s=round(t_formed - t_cmd_formation, 1),
           final_v0_ne_m=[round(float(x), 1) for x in a[-1, 1:3]],
           final_v1_ne_m=[round(float(x), 1) for x in b[-1, 1:3]], gcs_command=answers.get("result", "?"))


def test_a_companion_killed_mid_transition_leaves_its_arducopter_on_the_checked_path(copters):
    """What ArduCopter does when the companion dies mid-transition, measured: with position
    + velocity setpoints it moves the last target on along the last velocity until
    GUID_TIMEOUT (3 s), then holds; the stop lies on the line of the checked path."""
    st, k = copters.st, copters.k
    v0, v1 = st.vehicles
    if _formed_after(st, 0, 1) is None:
        pytest.skip("the swap test did not fly")
    c = st.command("swap", "0", "1", epoch=2)
    assert c.returncode == 0, c.stderr
    st.wait(lambda: any(d.get("epoch") == 2 and d.get("phase") == "transition" for _, d in st.events(1, "plan_started")),
            60, "vehicle 1's transition started")
    st.sleep_sim(2.0)                                      # well into the transition
    t_kill = time.monotonic()
    v1.companion.stop(signal.SIGKILL)
    st.sleep_sim(14.0)                                     # GUID_TIMEOUT (3 s) and more
    # the last setpoint its companion sent (its tlog holds it: flushed per record)
    data = (st.tmp / "v1.tlog").read_bytes()
    sps = [m for _, m in read_messages(data) if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    last = sps[-1]
    assert last.type_mask == 0x0DC0                        # position + velocity
    p_sp = np.array([last.x, last.y])
    v_sp = np.array([last.vx, last.vy])
    # the vehicle's own LOCAL_POSITION_NED (its local frame, the one the setpoint is in)
    lp = st.gcs.of("LOCAL_POSITION_NED", v1.sysid, t_kill)
    assert len(lp) > 20
    pos = np.array([(m.x, m.y) for _, m in lp])
    spd = np.array([math.hypot(m.vx, m.vy) for _, m in lp])
    ts = np.array([t for t, _ in lp])
    speed_sp = float(np.hypot(*v_sp))
    u = v_sp / speed_sp if speed_sp > 0.1 else np.array([1.0, 0.0])
    off_line = np.abs((pos[:, 0] - p_sp[0]) * u[1] - (pos[:, 1] - p_sp[1]) * u[0])
    stopped = np.nonzero(spd < 0.3)[0]
    assert stopped.size, f"still moving: {spd[-5:]}"
    t_stop_s = (ts[stopped[0]] - t_kill) * k
    past_last_m = float((pos[-1] - p_sp) @ u)
    flown_m = float(np.sum(np.hypot(*np.diff(pos, axis=0).T)))
    hb = [m for _, m in st.gcs.of("HEARTBEAT", v1.sysid, t_kill)]
    # the vehicle stopped within GUID_TIMEOUT and its deceleration, on the path line
    assert t_stop_s < 10.0
    assert float(off_line[-1]) < 2.0
    assert hb and hb[-1].custom_mode == GUIDED and hb[-1].base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    # the surviving companion saw its peer go stale
    st.wait(lambda: st.events(0, "peer_stale"), 10, "peer 1 stale on companion 0")
    d_after, _ = st.min_distance(t_kill)
    report("arducopter companion killed mid-transition", speedup=k, last_setpoint_speed_mps=round(speed_sp, 2),
           stopped_after_s=round(t_stop_s, 1), flown_after_kill_m=round(flown_m, 1),
           stop_past_last_setpoint_m=round(past_last_m, 1), stop_off_path_line_m=round(float(off_line[-1]), 2),
           max_off_path_line_m=round(float(off_line.max()), 2), mode_after="GUIDED (holding)",
           min_distance_after_kill_m=round(d_after, 2))
