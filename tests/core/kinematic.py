"""A point-mass flight for guidance tests: velocity follows the command under an
acceleration limit. Independent of the guidance code it exercises."""

from __future__ import annotations

import numpy as np

from fcfca_uav.core import guidance as g


def fly(cfg: g.GuidanceConfig, start_m, new_targets_m, *, dt_s=0.02, t_end_s=300.0, accel_mps2=None,
        noise_m=0.0, seed=0, plan_at_s=0.0, drift_mps=None):
    """``drift_mps``: optional (n, 2) velocity disturbance the vehicles cannot see
    coming (wind, a biased autopilot), added to what they fly after the plan."""
    rng = np.random.default_rng(seed)
    n = cfg.params.n
    amax = np.asarray(accel_mps2 if accel_mps2 is not None else cfg.max_accel_mps2, float)
    pos = cfg.reference_m(0.0)[None] + np.asarray(start_m, float)
    vel = np.repeat(np.asarray(cfg.ref_velocity_mps, float)[None], n, axis=0)
    st = g.initial_state(start_m)
    t = 0.0
    planned = False
    dmin = np.full((n, n), np.inf)
    events, speeds, formed_at = [], [], None
    while t < t_end_s:
        if not planned and t >= plan_at_s:
            out = g.new_configuration(st, cfg, pos, t, new_targets_m)
            st, planned = out.state, True
            events += [(e, round(t, 2)) for e, _ in out.events]
        out = g.step(st, cfg, pos, t, dt_s)
        st = out.state
        events += [(e, round(t, 2)) for e, _ in out.events]
        if planned and formed_at is None and st.phase is g.Phase.FORMED:
            formed_at = t
        dv = out.velocity_cmd_mps - vel
        nrm = np.linalg.norm(dv, axis=1)
        lim = amax * dt_s
        dv *= np.where(nrm > lim, lim / np.maximum(nrm, 1e-12), 1.0)[:, None]
        vel = vel + dv
        drift = np.asarray(drift_mps, float) if (drift_mps is not None and planned) else 0.0
        pos = pos + (vel + drift) * dt_s + (rng.normal(0.0, noise_m, pos.shape) if noise_m else 0.0)
        t += dt_s
        d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
        np.fill_diagonal(d, np.inf)
        dmin = np.minimum(dmin, d)
        speeds.append(np.linalg.norm(out.velocity_cmd_mps, axis=1))
        if formed_at is not None and t > formed_at + 1.0:
            break
    return dict(dmin=dmin, events=events, formed_at=formed_at, state=st, speeds=np.array(speeds))
