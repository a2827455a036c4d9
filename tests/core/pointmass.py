"""Fly the guidance step on point masses: each vehicle's velocity follows its command
within its acceleration limit (first order), no wind, no noise unless given."""

from __future__ import annotations

import numpy as np

from fcfca_uav.core import guidance as g


def fly(cfg: g.GuidanceConfig, start_m: np.ndarray, slots_m: np.ndarray, targets_m: np.ndarray,
        dt_s: float = 0.1, max_t_s: float = 600.0, hold_s: float = 2.0, noise_m: float = 0.0, seed: int = 0):
    """New configuration ``targets_m`` at t = 0 from positions ``start_m`` (slots
    ``slots_m``); returns (state, minimum pair distance (n, n), forming time or None, events)."""
    rng = np.random.default_rng(seed)
    n = len(start_m)
    st = g.initial_state(slots_m)
    vref = np.asarray(cfg.ref_velocity_mps, float)
    pos = np.array(start_m, float) + cfg.reference_m(0.0)[None]
    vel = np.repeat(vref[None], n, axis=0)
    amax = np.asarray(cfg.max_accel_mps2)[:, None]
    out = g.new_configuration(st, cfg, pos, 0.0, targets_m)
    st = out.state
    events = list(out.events)
    dmin = np.full((n, n), np.inf)
    off = ~np.eye(n, dtype=bool)
    formed_at = None
    t = 0.0
    while t < max_t_s:
        seen = pos + (rng.normal(0.0, noise_m, pos.shape) if noise_m > 0 else 0.0)
        o = g.step(st, cfg, seen, t, dt_s)
        st = o.state
        events.extend(o.events)
        if st.phase is g.Phase.FORMED and formed_at is None:
            formed_at = t
        if formed_at is not None and t - formed_at >= hold_s:
            break
        dv = o.velocity_cmd_mps - vel
        lim = amax * dt_s
        nv = np.linalg.norm(dv, axis=1, keepdims=True)
        dv = np.where(nv > lim, dv * lim / np.maximum(nv, 1e-12), dv)
        vel = vel + dv
        pos = pos + vel * dt_s
        t += dt_s
        d = np.linalg.norm(pos[None] - pos[:, None], axis=-1)
        dmin = np.minimum(dmin, np.where(off, d, np.inf))
    return st, dmin, formed_at, events
