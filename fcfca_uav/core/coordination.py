"""Collision coordination: transition targets (26), their exact check, group cost (27)–(29).

A transition vector Δc_i moves v_i's target to c_i' = c_i + Δc_i, so every pair's
relative target becomes the transition target c'_ij = c'_j − c'_i (eq. 26 and
Fig. 3; a pair whose two vehicles carry the same Δc keeps c'_ij = c_ij). The
formation first flies toward the transition targets, then is *restored* to c.

Restoration is one formation-wide switch (a decision of this project): all vehicles
change from c' to c at the same moment, when every pair whose relative target
moved (c'_ij ≠ c_ij) is within k_c σ_ij of c'_ij. Because model (9) shrinks every
pair's error by the same factor m^t, that moment is a single fraction
λ_r = min_ij k_c σ_ij / ‖c'_ij − q_ij‖ of the initial errors, and every relative
path stays piecewise straight: from q_ij to R_ij = c'_ij − λ_r (c'_ij − q_ij), then
from R_ij to c_ij. A per-vehicle switch would bend the relative paths of pairs
whose vehicles switch at different times, and the check would no longer describe
what is flown.

Check modes:

``"safe"`` (default)
    Exact: both legs of every pair, [q_ij, R_ij] and [R_ij, c_ij], must stay more
    than d_sij from the origin. A leg that starts inside d_s and only opens the
    distance is accepted (the breach exists already; the leg does not deepen it).

``"paper"``
    Eq. (26) as the paper means it: no Theorem-1 collision on the transition leg
    q_ij → c'_ij nor on the restoration leg, the latter taken to start at the
    transition target c'_ij itself (not at the point actually reached) — the
    paper's Fig. 3. See :func:`constraints_26_literal` for the conjunction exactly
    as printed and why it cannot be used as a constraint.

Group cost of one pair: g_f = g_t + g_r with g_t = ‖c'_ij − q_ij‖ (28) and
g_r = ‖c_ij − c'_ij‖ (29). The group cost of a plan is the sum over the pairs that
were coordinated (the forecast collision and every cascaded one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from .forecast import pairwise, theorem1_paper
from .geometry import opening, segment_min_distance, segment_min_distance_xy
from .params import FormationParams

#: Two relative targets closer than this (metres) are the same target.
SAME_TARGET_TOL_M = 1e-9


class CheckMode(str, Enum):
    """Transition check; see the module docstring."""

    SAFE = "safe"
    PAPER = "paper"


@dataclass(frozen=True)
class Evaluation:
    """Exact check of one or a batch of plans.

    Arrays have shape (B, n, n) for a batch of B plans (B omitted for one plan).
    ``ok[b, i, j]`` says the pair passes the selected check; ``transition_clearance_m``
    and ``restoration_clearance_m`` are always the *exact* minimum distances of the
    two legs (so a paper-mode plan can be judged by what will really be flown);
    ``restoration_fraction`` is λ_r per plan.
    """

    ok: np.ndarray
    transition_clearance_m: np.ndarray
    restoration_clearance_m: np.ndarray
    restoration_fraction: np.ndarray
    reached_m: np.ndarray

    @property
    def clearance_m(self) -> np.ndarray:
        """Minimum of both legs, per pair."""
        return np.minimum(self.transition_clearance_m, self.restoration_clearance_m)

    @property
    def all_ok(self) -> np.ndarray:
        """Per plan: every pair passes."""
        return self.ok.all(axis=(-1, -2))


def evaluate(positions_m: np.ndarray, targets_m: np.ndarray, deltas_m: np.ndarray,
             params: FormationParams, mode: CheckMode | str = CheckMode.SAFE) -> Evaluation:
    """Check transition plans for every pair.

    ``positions_m`` and ``targets_m`` are (n, 2) [north, east] metres in the shared
    frame; ``deltas_m`` is (n, 2) for one plan or (B, n, 2) for a batch. A search
    that checks many plans of one problem builds :class:`CheckTables` once instead.
    """
    return CheckTables(positions_m, targets_m, params).evaluate(deltas_m, mode)


class CheckedPlan:
    """One plan's exact check as a search reads it: ``all_ok``, the worst failing
    pair (:func:`worst_failing_pair`), the per-pair fractions λ_ij
    (:meth:`CheckTables.fixed_fraction`), and the full :class:`Evaluation`, made
    when first asked for (a search step needs the first three only)."""

    __slots__ = ("all_ok", "fractions", "worst", "_ev", "_raw")

    def __init__(self, all_ok: bool, fractions, worst, ev: Evaluation | None, raw) -> None:
        self.all_ok = all_ok
        self.fractions = fractions
        self.worst = worst
        self._ev = ev
        self._raw = raw

    @property
    def evaluation(self) -> Evaluation:
        if self._ev is None:
            tables, res, lam_r = self._raw
            self._ev = tables._scalar_evaluation(res, lam_r)
            self._raw = None
        return self._ev

    def clearance(self, i: int, j: int) -> float:
        """The exact clearance of the pair (i, j) (both legs)."""
        return float(self.evaluation.clearance_m[i, j])


#: Formations up to this size check one plan with plain floats: on arrays this
#: small numpy's cost per call is most of the time. The arithmetic is the numpy
#: path's, operation for operation and in the same order (IEEE double, correctly
#: rounded +, −, ×, ÷ and √ in both), so both give the same bits (tested).
SCALAR_MAX_N = 10

_TOL2 = SAME_TARGET_TOL_M * SAME_TARGET_TOL_M


class CheckTables:
    """What the exact check of one problem's plans needs and no plan changes: the
    relative starts q_ij and targets c_ij by component, k_c σ_ij, d_s + margin.

    :meth:`evaluate` is :func:`evaluate`; :meth:`evaluate_fractions` also returns
    the per-pair fractions λ_ij that :class:`PairChecker` starts from
    (:meth:`fixed_fraction`)."""

    def __init__(self, positions_m, targets_m, params: FormationParams) -> None:
        pos = np.asarray(positions_m, dtype=float)
        tgt = np.asarray(targets_m, dtype=float)
        self.positions = pos
        self.targets = tgt
        self.params = params
        self.n = n = tgt.shape[0]
        self.qx = pos[None, :, 0] - pos[:, None, 0]
        self.qy = pos[None, :, 1] - pos[:, None, 1]
        self.cx = tgt[None, :, 0] - tgt[:, None, 0]
        self.cy = tgt[None, :, 1] - tgt[:, None, 1]
        self.r = params.formed_radius_m
        self.clear = params.clearance_required_m
        self._rows = None
        self._mover_cols: dict = {}
        # the plain-float path takes each pair once: it needs k_c σ_ij symmetric to the bit
        self.scalar = n <= SCALAR_MAX_N and bool(np.array_equal(self.r, self.r.T))

    # -- one plan, plain floats ---------------------------------------------------------
    def _scalar_rows(self):
        if self._rows is None:
            n = self.n
            qx, qy, cx, cy = self.qx.tolist(), self.qy.tolist(), self.cx.tolist(), self.cy.tolist()
            r, cl = self.r.tolist(), self.clear.tolist()
            self._rows = [(i, j, i * n + j, j * n + i, qx[i][j], qy[i][j], cx[i][j], cy[i][j], r[i][j],
                           cl[i][j], cl[j][i]) for i in range(n) for j in range(i + 1, n)]
            self._tx = self.targets[:, 0].tolist()
            self._ty = self.targets[:, 1].tolist()
            self._inf = [math.inf] * (n * n)
            self._true = [True] * (n * n)
            self._zero = [0.0] * (2 * n * n)
        return self._rows

    def _evaluate_scalar(self, d: np.ndarray):
        """:meth:`_evaluate_numpy` of one plan in ``"safe"`` mode, pair by pair (i < j;
        (j, i) is the mirror: every relative vector negated exactly, the same
        distances), with :func:`worst_failing_pair` found on the way."""
        rows = self._scalar_rows()
        n = self.n
        ax = list(map(float.__add__, self._tx, d[:, 0].tolist()))
        ay = list(map(float.__add__, self._ty, d[:, 1].tolist()))
        sqrt = math.sqrt
        lam_r = 1.0
        lams = []
        legs = []
        for (i, j, _, _, qx, qy, cx, cy, r, _, _) in rows:
            cpx = ax[j] - ax[i]
            cpy = ay[j] - ay[i]
            mx = cpx - cx
            my = cpy - cy
            ex = cpx - qx
            ey = cpy - qy
            e = sqrt(ex * ex + ey * ey)
            lam = 1.0
            if mx * mx + my * my > _TOL2 and e > r:
                lam = r / e
                if lam < lam_r:
                    lam_r = lam
            lams.append(lam)
            legs.append((cpx, cpy, ex, ey))
        worst = None
        worst_m = math.inf
        all_ok = True
        res = []
        for (i, j, _, _, qx, qy, cx, cy, _, c1, c2), (cpx, cpy, ex, ey) in zip(rows, legs):
            rx = cpx - lam_r * ex
            ry = cpy - lam_r * ey
            dx = rx - qx                      # transition leg [q, R]
            dy = ry - qy
            s1 = qx * dx + qy * dy
            den = dx * dx + dy * dy
            t = -s1 / (den if den > 0.0 else 1.0)
            t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
            px = qx + t * dx
            py = qy + t * dy
            tr = sqrt(px * px + py * py)
            dx = cx - rx                      # restoration leg [R, c]
            dy = cy - ry
            s2 = rx * dx + ry * dy
            den = dx * dx + dy * dy
            t = -s2 / (den if den > 0.0 else 1.0)
            t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
            px = rx + t * dx
            py = ry + t * dy
            rs = sqrt(px * px + py * py)
            ot = s1 >= 0.0
            orr = s2 >= 0.0
            good = (tr > c1 or ot) and (rs > c1 or orr)
            back = (tr > c2 or ot) and (rs > c2 or orr)
            if not good:
                m = tr if tr < rs else rs
                if m < worst_m or worst is None:
                    worst, worst_m = (i, j), m
            all_ok = all_ok and good and back
            res.append((tr, rs, good, back, rx, ry))
        return CheckedPlan(all_ok, lams, worst, None, (self, res, lam_r))

    def _scalar_evaluation(self, res, lam_r) -> Evaluation:
        """The :class:`Evaluation` of :meth:`_evaluate_scalar`'s pair results."""
        n = self.n
        trans = self._inf[:]
        rest = self._inf[:]
        ok = self._true[:]
        reached = self._zero[:]
        for (_, _, ij, ji, *_), (tr, rs, good, back, rx, ry) in zip(self._rows, res):
            trans[ij] = trans[ji] = tr
            rest[ij] = rest[ji] = rs
            ok[ij] = good
            ok[ji] = back
            reached[2 * ij] = rx
            reached[2 * ij + 1] = ry
            reached[2 * ji] = -rx
            reached[2 * ji + 1] = -ry
        return Evaluation(np.array(ok).reshape(n, n), np.array(trans).reshape(n, n),
                          np.array(rest).reshape(n, n), np.float64(lam_r), np.array(reached).reshape(n, n, 2))

    # -- any batch, numpy -----------------------------------------------------------------
    def _evaluate_numpy(self, deltas: np.ndarray, mode: CheckMode) -> tuple[Evaluation, np.ndarray]:
        """The check of a batch (B, n, 2); returns the batched evaluation and λ_ij (B, n, n)."""
        targets = self.targets
        n = self.n
        r = self.r
        qx, qy, cx, cy = self.qx, self.qy, self.cx, self.cy
        # c'_ij (B, n, n) by component
        ax = targets[None, :, 0] + deltas[:, :, 0]
        ay = targets[None, :, 1] + deltas[:, :, 1]
        cpx = ax[:, None, :] - ax[:, :, None]
        cpy = ay[:, None, :] - ay[:, :, None]
        mx = cpx - cx
        my = cpy - cy
        moved = mx * mx + my * my > _TOL2
        ex = cpx - qx
        ey = cpy - qy
        e = np.sqrt(ex * ex + ey * ey)
        big = moved & (e > r)
        lam = np.ones_like(e)
        np.divide(np.broadcast_to(r, e.shape), e, out=lam, where=big)
        lam_r = lam.min(axis=(-1, -2))                                    # (B,)
        lb = lam_r[:, None, None]
        rx = cpx - lb * ex
        ry = cpy - lb * ey
        trans = segment_min_distance_xy(qx, qy, rx, ry)
        rest = segment_min_distance_xy(rx, ry, cx, cy)
        reached = np.stack([rx, ry], axis=-1)
        clear = self.clear
        if mode is CheckMode.SAFE:
            open_t = qx * (rx - qx) + qy * (ry - qy) >= 0.0
            open_r = rx * (cx - rx) + ry * (cy - ry) >= 0.0
            ok = ((trans > clear) | open_t) & ((rest > clear) | open_r)
        else:
            q = np.stack([qx, qy], axis=-1)[None]
            c = np.stack([cx, cy], axis=-1)[None]
            cp = np.stack([cpx, cpy], axis=-1)
            ok, _, _, _ = check_legs(q, c, cp, lam_r[:, None, None], r, clear, mode)
        ok.reshape(ok.shape[0], -1)[:, ::n + 1] = True          # a vehicle and itself
        trans.reshape(trans.shape[0], -1)[:, ::n + 1] = np.inf
        rest.reshape(rest.shape[0], -1)[:, ::n + 1] = np.inf
        return Evaluation(ok, trans, rest, lam_r, reached), lam

    def check(self, deltas_m, mode: CheckMode | str = CheckMode.SAFE) -> CheckedPlan:
        """The exact check of one plan ((n, 2)) as a :class:`CheckedPlan`."""
        if mode is not CheckMode.SAFE:
            mode = CheckMode(mode)
        deltas = np.asarray(deltas_m, dtype=float)
        if self.scalar and mode is CheckMode.SAFE:
            return self._evaluate_scalar(deltas)
        ev, lam = self._evaluate_numpy(deltas[None], mode)
        ev = Evaluation(ev.ok[0], ev.transition_clearance_m[0], ev.restoration_clearance_m[0],
                        ev.restoration_fraction[0], ev.reached_m[0])
        return CheckedPlan(bool(ev.all_ok), lam[0], worst_failing_pair(ev), ev, None)

    def evaluate(self, deltas_m, mode: CheckMode | str = CheckMode.SAFE) -> Evaluation:
        """:func:`evaluate` of this problem's plans."""
        deltas = np.asarray(deltas_m, dtype=float)
        if deltas.ndim == 2:
            return self.check(deltas, mode).evaluation
        return self._evaluate_numpy(deltas, CheckMode(mode))[0]

    def mover_columns(self, mover: int):
        """(others, q_mx, q_my, c_mx, c_my, k_cσ_mx): the indices of the other vehicles
        and the mover's relative starts, targets and formed radii to them as (n-1, 1)
        columns (:class:`PairChecker`); made once per mover."""
        cols = self._mover_cols.get(mover)
        if cols is None:
            others = np.delete(np.arange(self.n), mover)
            cols = self._mover_cols[mover] = (
                others, self.qx[mover, others][:, None], self.qy[mover, others][:, None],
                self.cx[mover, others][:, None], self.cy[mover, others][:, None], self.r[mover, others][:, None])
        return cols

    def fixed_fraction(self, fractions, mover: int) -> float:
        """min(1, λ_ij over the pairs without ``mover``) of one plan's fractions (from
        :meth:`evaluate_fractions`): the part of λ_r that a new Δc of ``mover`` cannot
        change, as :class:`PairChecker` computes it."""
        if isinstance(fractions, list):
            out = 1.0
            for (i, j, *_), lam in zip(self._rows, fractions):
                if lam < out and i != mover and j != mover:
                    out = lam
            return out
        lam = np.asarray(fractions)
        keep = np.ones(self.n, dtype=bool)
        keep[mover] = False
        sub = lam[np.ix_(keep, keep)]
        return float(sub.min()) if sub.size else 1.0


_TRIU: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _triu(n: int):
    iu = _TRIU.get(n)
    if iu is None:
        iu = _TRIU[n] = np.triu_indices(n, k=1)
    return iu


def worst_failing_pair(ev: Evaluation) -> tuple[int, int] | None:
    """The failing pair (i < j) of one plan's evaluation with the smallest exact
    clearance; ties: the lowest (i, j) (``argmin`` keeps the first of equal values,
    and the upper triangle is listed in that order). None when every pair passes."""
    if ev.ok.all():
        return None
    iu = _triu(ev.ok.shape[0])
    bad = np.flatnonzero(~ev.ok[iu])
    if not bad.size:
        return None
    t = ev.transition_clearance_m[iu][bad]
    r = ev.restoration_clearance_m[iu][bad]
    sel = bad[int(np.argmin(np.minimum(t, r)))]
    return int(iu[0][sel]), int(iu[1][sel])


def pair_restoration_fraction(q, c, cp, formed_r) -> np.ndarray:
    """Per pair, the fraction λ_ij = k_cσ_ij / ‖c'_ij − q_ij‖ (≤ 1) of the initial error
    left when the pair reaches its transition target; 1 for pairs whose target did
    not move. The formation restores at λ_r, the minimum over pairs."""
    q = np.asarray(q, float)
    c = np.asarray(c, float)
    cp = np.asarray(cp, float)
    mx = cp[..., 0] - c[..., 0]
    my = cp[..., 1] - c[..., 1]
    moved = mx * mx + my * my > SAME_TARGET_TOL_M * SAME_TARGET_TOL_M
    ex = cp[..., 0] - q[..., 0]
    ey = cp[..., 1] - q[..., 1]
    e = np.sqrt(ex * ex + ey * ey)
    r = np.asarray(formed_r, float)
    big = moved & (e > r)
    lam = np.ones(np.broadcast(e, r).shape)
    np.divide(np.broadcast_to(r, lam.shape), e, out=lam, where=big)
    return lam


def check_legs(q, c, cp, lam_r, formed_r, d_s, mode: CheckMode):
    """Both legs of pairs (broadcasting): returns (ok, transition clearance,
    restoration clearance, reached point R = c' − λ_r (c' − q))."""
    q = np.asarray(q, float)
    c = np.asarray(c, float)
    cp = np.asarray(cp, float)
    lam = np.asarray(lam_r, float)
    qx, qy, cx, cy = q[..., 0], q[..., 1], c[..., 0], c[..., 1]
    rx = cp[..., 0] - lam * (cp[..., 0] - qx)
    ry = cp[..., 1] - lam * (cp[..., 1] - qy)
    trans = segment_min_distance_xy(qx, qy, rx, ry)
    rest = segment_min_distance_xy(rx, ry, cx, cy)
    reached = np.stack([rx, ry], axis=-1)
    if mode is CheckMode.SAFE:
        open_t = qx * (rx - qx) + qy * (ry - qy) >= 0.0
        open_r = rx * (cx - rx) + ry * (cy - ry) >= 0.0
        ok = ((trans > d_s) | open_t) & ((rest > d_s) | open_r)
    else:
        moved = np.linalg.norm(cp - c, axis=-1) > SAME_TARGET_TOL_M
        direct = ~theorem1_paper(q, c, formed_r, d_s)
        legs = ~theorem1_paper(q, cp, formed_r, d_s) & ~theorem1_paper(cp, c, formed_r, d_s)
        ok = np.where(moved, legs, direct)
    return ok, trans, rest, reached


def check_pair(positions_m, targets_m, base_deltas_m, mover: int, new_deltas_m: np.ndarray,
               pair: tuple[int, int], params: FormationParams, mode: CheckMode) -> np.ndarray:
    """The check of one pair for a batch of plans that differ only in Δc of ``mover``.

    Same result as ``evaluate(...).ok[:, k, l]`` on those plans. One call builds a
    :class:`PairChecker` (O(n²), the base plan's pairs); a search that checks many
    batches against one base plan should build the checker once and call it
    (O(n) per plan of the batch).
    """
    return PairChecker(positions_m, targets_m, base_deltas_m, mover, params, mode)(new_deltas_m, pair)


class PairChecker:
    """:func:`check_pair` with everything that does not depend on the mover's new
    Δc computed once: the base plan's restoration fraction over the pairs without
    the mover, and the mover's relative starts and targets. Each call is then O(n)
    per plan: only the pairs that involve the mover change λ_r.

    ``q_m``, ``c_m``: pairwise(positions), pairwise(targets) when the caller has
    them; ``lam_fixed``: that fraction when the caller has it
    (:meth:`CheckTables.fixed_fraction` of the base plan's evaluation)."""

    def __init__(self, positions_m, targets_m, base_deltas_m, mover: int, params: FormationParams,
                 mode: CheckMode, q_m: np.ndarray | None = None, c_m: np.ndarray | None = None,
                 lam_fixed: float | None = None, tables: CheckTables | None = None) -> None:
        tgt = np.asarray(targets_m, float)
        base = np.asarray(base_deltas_m, float)
        r = params.formed_radius_m
        self.mode = CheckMode(mode)
        self.mover = mover
        self.params = params
        if q_m is None:
            q_m = pairwise(positions_m)
        if c_m is None:
            c_m = pairwise(tgt)
        q, c = q_m, c_m
        if tables is None:
            tables = CheckTables(positions_m, tgt, params)
        # the mover's pairs as columns (n-1, 1): every array of a call is (n-1, B), B long
        others, self.q_mx, self.q_my, self.c_mx, self.c_my, self.r_m = tables.mover_columns(mover)
        if lam_fixed is None:
            sub = np.ix_(others, others)
            lam0 = pair_restoration_fraction(q[sub], c[sub], pairwise(tgt[others] + base[others]), r[sub])
            lam_fixed = float(lam0.min()) if lam0.size else 1.0
        self.lam_fixed = lam_fixed
        self.q = q
        self.c = c
        self.others = others
        abs_o = tgt[others] + base[others]                # (n-1, 2) others' transition targets
        self.abs_ox, self.abs_oy = abs_o[:, :1].copy(), abs_o[:, 1:].copy()
        self.tgt = tgt
        self.base = base

    def __call__(self, new_deltas_m: np.ndarray, pair: tuple[int, int]) -> np.ndarray:
        new = np.asarray(new_deltas_m, float)                          # (B, 2)
        m = self.mover
        nt = new.T
        tmx = self.tgt[m, 0] + nt[0]                                  # mover's transition target
        tmy = self.tgt[m, 1] + nt[1]
        k, l = pair
        p = self.params
        b = new.shape[0]
        if len(self.others):
            # c'_mx = (c_x + Δc_x) − (c_m + Δc_m), per other x: (n-1, B)
            cpx = self.abs_ox - tmx
            cpy = self.abs_oy - tmy
            mx = cpx - self.c_mx
            my = cpy - self.c_my
            mx *= mx
            my *= my
            mx += my
            moved = mx > _TOL2
            cpx -= self.q_mx                                          # e = c'_mx − q_mx
            cpy -= self.q_my
            cpx *= cpx
            cpy *= cpy
            cpx += cpy
            e = np.sqrt(cpx, out=cpx)
            big = e > self.r_m
            big &= moved
            lam = np.ones(e.shape)
            np.divide(self.r_m, e, out=lam, where=big)
            lam_r = np.minimum.reduce(lam, axis=0)
            np.minimum(lam_r, self.lam_fixed, out=lam_r)
        else:
            lam_r = np.full(b, self.lam_fixed)
        if k == m:
            cx = self.tgt[l, 0] + self.base[l, 0] - tmx
            cy = self.tgt[l, 1] + self.base[l, 1] - tmy
        elif l == m:
            cx = tmx - self.tgt[k, 0] - self.base[k, 0]
            cy = tmy - self.tgt[k, 1] - self.base[k, 1]
        else:
            cx = np.full(b, self.tgt[l, 0] + self.base[l, 0] - self.tgt[k, 0] - self.base[k, 0])
            cy = np.full(b, self.tgt[l, 1] + self.base[l, 1] - self.tgt[k, 1] - self.base[k, 1])
        if self.mode is not CheckMode.SAFE:
            ok, _, _, _ = check_legs(self.q[k, l][None], self.c[k, l][None], np.stack([cx, cy], axis=-1), lam_r,
                                     p.formed_radius_m[k, l], p.clearance_required_m[k, l], self.mode)
            return ok
        return _two_legs_ok(self.q[k, l], self.c[k, l], cx, cy, lam_r, p.clearance_required_m[k, l])

    def point_ok(self, new_m, pair: tuple[int, int]) -> bool:
        """``self(new_m[None], pair)[0]`` in ``"safe"`` mode for one Δc (plain floats, the
        same operations in the same order)."""
        return _point_ok(self.tgt, self.base, self.q, self.c, self.params, self.mover, self.lam_fixed,
                         new_m, pair)


class PairCheckers:
    """Several :class:`PairChecker` of one base plan (one per mover, ``"safe"`` mode)
    called as one: the rows of one batch belong to the movers in consecutive blocks.
    Each row gets its own mover's constants (the arrays of one call are (n-1, B) with
    the columns of each block taken from its checker), so every row goes through
    the operations its own checker would apply to it: the same verdicts, in one
    pass of numpy calls instead of one per mover."""

    def __init__(self, checkers: list[PairChecker]) -> None:
        if not checkers or any(ch.mode is not CheckMode.SAFE for ch in checkers):
            raise ValueError("PairCheckers needs safe-mode checkers")
        self.checkers = checkers
        self._cols: dict = {}
        self._stacked = None

    _NAMES = ("abs_ox", "abs_oy", "c_mx", "c_my", "q_mx", "q_my", "r_m")

    def _columns(self, sizes: tuple[int, ...]):
        c = self._cols.get(sizes)
        if c is None:
            if self._stacked is None:
                chs = self.checkers
                self._stacked = (
                    np.stack([np.concatenate([getattr(ch, name) for ch in chs], axis=1) for name in self._NAMES]),
                    np.array([[ch.tgt[ch.mover, 0] for ch in chs], [ch.tgt[ch.mover, 1] for ch in chs],
                              [ch.lam_fixed for ch in chs]]),
                    np.array([ch.tgt[ch.mover] for ch in chs]))
            cols, flat, tg = self._stacked
            rep = np.asarray(sizes)
            cc = np.repeat(cols, rep, axis=2)            # (7, n-1, B): each block its checker's columns
            ff = np.repeat(flat, rep, axis=1)            # (3, B)
            c = dict(zip(self._NAMES, cc))
            c["tgx"], c["tgy"], c["lamf"] = ff
            c["targets"] = np.repeat(tg, rep, axis=0)    # (B, 2)
            c["slices"] = []
            start = 0
            for b in sizes:
                c["slices"].append(slice(start, start + b))
                start += b
            if len(self._cols) > 16:
                self._cols.clear()
            self._cols[sizes] = c
        return c

    def _pair_columns(self, pair, sizes, cl):
        """Per-column constants of c'_kl (:meth:`__call__`), or None when a checker's
        mover is not in the pair."""
        key = ("pair", pair)
        pc = cl.get(key)
        if pc is None and key not in cl:
            k, l = pair
            rows = []
            for ch in self.checkers:
                m, tgt, base = ch.mover, ch.tgt, ch.base
                if k == m:
                    rows.append((tgt[l, 0] + base[l, 0], 0.0, tgt[l, 1] + base[l, 1], 0.0, -1.0))
                elif l == m:
                    rows.append((tgt[k, 0], base[k, 0], tgt[k, 1], base[k, 1], 1.0))
                else:
                    rows = None
                    break
            pc = None if rows is None else tuple(np.repeat(np.array(col, float), sizes) for col in zip(*rows))
            cl[key] = pc
        return pc

    def targets_rows(self, sizes: tuple[int, ...]) -> np.ndarray:
        """(B, 2): each row's mover's target c_m."""
        return self._columns(sizes)["targets"]

    def __call__(self, new_deltas_m: np.ndarray, sizes: tuple[int, ...], pair: tuple[int, int]) -> np.ndarray:
        """(B,) verdicts; ``sizes[i]`` consecutive rows of ``new_deltas_m`` (B, 2) are
        new Δc of ``checkers[i]``'s mover."""
        cl = self._columns(sizes)
        new = np.asarray(new_deltas_m, float)
        nt = new.T
        tmx = cl["tgx"] + nt[0]
        tmy = cl["tgy"] + nt[1]
        b = new.shape[0]
        k, l = pair
        ch0 = self.checkers[0]
        if len(ch0.others):
            cpx = cl["abs_ox"] - tmx
            cpy = cl["abs_oy"] - tmy
            mx = cpx - cl["c_mx"]
            my = cpy - cl["c_my"]
            mx *= mx
            my *= my
            mx += my
            moved = mx > _TOL2
            cpx -= cl["q_mx"]
            cpy -= cl["q_my"]
            cpx *= cpx
            cpy *= cpy
            cpx += cpy
            e = np.sqrt(cpx, out=cpx)
            r_m = cl["r_m"]
            big = e > r_m
            big &= moved
            lam = np.ones(e.shape)
            np.divide(r_m, e, out=lam, where=big)
            lam_r = np.minimum.reduce(lam, axis=0)
            np.minimum(lam_r, cl["lamf"], out=lam_r)
        else:
            lam_r = cl["lamf"].copy()
        pc = self._pair_columns(pair, sizes, cl)
        if pc is None:
            cx = np.empty(b)
            cy = np.empty(b)
            for ch, sl in zip(self.checkers, cl["slices"]):
                m, tgt, base = ch.mover, ch.tgt, ch.base
                cx[sl] = tgt[l, 0] + base[l, 0] - tgt[k, 0] - base[k, 0]
                cy[sl] = tgt[l, 1] + base[l, 1] - tgt[k, 1] - base[k, 1]
        else:
            # c'_kl of each column's own checker: (c_l + Δc_l) − t_m where k = m, and
            # (t_m − c_k) − Δc_k where l = m; one formula, ((t_m − a) − b)·s, with
            # s = −1, a = c_l + Δc_l, b = 0 or s = 1, a = c_k, b = Δc_k (x − 0 = x,
            # x − y = −(y − x) and ·(±1) are exact)
            ax_, bx_, ay_, by_, sg = pc
            cx = tmx - ax_
            cx -= bx_
            cx *= sg
            cy = tmy - ay_
            cy -= by_
            cy *= sg
        return _two_legs_ok(ch0.q[k, l], ch0.c[k, l], cx, cy, lam_r, ch0.params.clearance_required_m[k, l])


def _point_ok(tgt, base, q, c, params: FormationParams, m: int, lam_fixed: float, new_m, pair) -> bool:
    """:meth:`PairChecker.point_ok` from the arrays it needs (no checker built)."""
    sqrt = math.sqrt
    t = tgt.tolist()
    b = base.tolist()
    nx, ny = (float(v) for v in new_m)
    tmx = t[m][0] + nx
    tmy = t[m][1] + ny
    qm = q[m].tolist()
    cm = c[m].tolist()
    rm = params.formed_radius_m[m].tolist()
    lam_r = lam_fixed
    for x in range(len(t)):
        if x == m:
            continue
        cpx = (t[x][0] + b[x][0]) - tmx
        cpy = (t[x][1] + b[x][1]) - tmy
        mx = cpx - cm[x][0]
        my = cpy - cm[x][1]
        ex = cpx - qm[x][0]
        ey = cpy - qm[x][1]
        e = sqrt(ex * ex + ey * ey)
        r = rm[x]
        if mx * mx + my * my > _TOL2 and e > r:
            lam = r / e
            if lam < lam_r:
                lam_r = lam
    k, l = pair
    if k == m:
        cx = (t[l][0] + b[l][0]) - tmx
        cy = (t[l][1] + b[l][1]) - tmy
    elif l == m:
        cx = (tmx - t[k][0]) - b[k][0]
        cy = (tmy - t[k][1]) - b[k][1]
    else:
        cx = ((t[l][0] + b[l][0]) - t[k][0]) - b[k][0]
        cy = ((t[l][1] + b[l][1]) - t[k][1]) - b[k][1]
    qx, qy = float(q[k, l, 0]), float(q[k, l, 1])
    fx, fy = float(c[k, l, 0]), float(c[k, l, 1])
    d_s = float(params.clearance_required_m[k, l])
    rx = cx - lam_r * (cx - qx)
    ry = cy - lam_r * (cy - qy)
    dx = rx - qx
    dy = ry - qy
    s1 = qx * dx + qy * dy
    den = dx * dx + dy * dy
    u = -s1 / (den if den > 0.0 else 1.0)
    u = 0.0 if u < 0.0 else (1.0 if u > 1.0 else u)
    px = qx + u * dx
    py = qy + u * dy
    if not (sqrt(px * px + py * py) > d_s or s1 >= 0.0):
        return False
    dx = fx - rx
    dy = fy - ry
    s2 = rx * dx + ry * dy
    den = dx * dx + dy * dy
    u = -s2 / (den if den > 0.0 else 1.0)
    u = 0.0 if u < 0.0 else (1.0 if u > 1.0 else u)
    px = rx + u * dx
    py = ry + u * dy
    return sqrt(px * px + py * py) > d_s or s2 >= 0.0


def _two_legs_ok(q_kl, c_kl, cx: np.ndarray, cy: np.ndarray, lam_r, clearance_m: float) -> np.ndarray:
    """For ``b`` candidate transition points ``(cx, cy)`` of one pair's relative motion
    from ``q_kl`` to ``c_kl``: both legs, [q, R] and [R, c] with the restoration point
    R = c' − λ_r (c' − q), as the two rows of one array, through :func:`_legs_ok_rows`
    (the checker's batched path and the pair batch of two movers share it: the same
    operations in the same order, the same bits)."""
    b = cx.shape[0]
    qx, qy = float(q_kl[0]), float(q_kl[1])
    fx, fy = float(c_kl[0]), float(c_kl[1])
    ax, ay, bx, by = np.empty((2, b)), np.empty((2, b)), np.empty((2, b)), np.empty((2, b))
    rx, ry = bx[0], by[0]
    np.subtract(cx, qx, out=rx)                                   # R = c' − λ_r (c' − q)
    rx *= lam_r
    np.subtract(cx, rx, out=rx)
    np.subtract(cy, qy, out=ry)
    ry *= lam_r
    np.subtract(cy, ry, out=ry)
    ax[0] = qx
    ax[1] = rx
    ay[0] = qy
    ay[1] = ry
    bx[1] = fx
    by[1] = fy
    return _legs_ok_rows(ax, ay, bx, by, clearance_m)


def _legs_ok_rows(ax, ay, bx, by, d_s) -> np.ndarray:
    """The ``"safe"`` check of two legs per column, [a, b] in row 0 and row 1 (each
    more than ``d_s`` from the origin, or opening): the arithmetic of
    :func:`segment_min_distance_xy` and ``check_legs``, in place (new arrays only)."""
    dx = bx - ax
    dy = by - ay
    s = ax * dx                      # a·(b − a): ≥ 0 where the leg opens
    s += ay * dy
    den = dx * dx
    den += dy * dy
    t = np.negative(s)
    t /= den + (den == 0.0)          # den ≥ 0: where(den > 0, den, 1)
    np.maximum(t, 0.0, out=t)
    np.minimum(t, 1.0, out=t)
    dx *= t
    dx += ax
    dy *= t
    dy += ay
    dx *= dx
    dy *= dy
    dx += dy
    np.sqrt(dx, out=dx)
    ok = dx > d_s
    ok |= s >= 0.0
    return ok[0] & ok[1]


def pairwise_batch(x: np.ndarray) -> np.ndarray:
    """Batched :func:`pairwise`: ``out[b, i, j] = x[b, j] − x[b, i]``."""
    return x[:, None, :, :] - x[:, :, None, :]


#: Samples of the transition leg scanned by :func:`restoration_ratio`.
EARLY_RESTORATION_SAMPLES = 129


def restoration_ratio(positions_m, targets_m, deltas_m, params: FormationParams,
                      mode: CheckMode | str = CheckMode.SAFE,
                      samples: int = EARLY_RESTORATION_SAMPLES) -> float:
    """How early on the transition leg the formation may be restored, as ρ_e ≥ 1.

    The paper restores once the transition target is formed; it does not say when
    the restoration command is made otherwise. Waiting for c' costs most of the
    transition time: the approach to a target is exponential, and the last
    k_c σ of it is the slowest part. This project restores at the **earliest point
    of the checked transition leg from which the restoration leg is itself clear**
    (a decision, docs/core.md "Early restoration"):

    with R(λ) = c'_ij − λ (c'_ij − q_ij) the point reached when a fraction λ of the
    initial error is left (λ_r ≤ λ ≤ 1, λ_r the formation-wide fraction of
    :func:`evaluate`), λ_e is the largest λ such that for *every* sampled
    λ' ∈ [λ_r, λ] every pair's restoration leg [R(λ'), c_ij] passes the same check
    as the plan (clearance > d_s + margin, or opening). The transition leg up to
    R(λ_e) is part of the leg already checked, so the plan's guarantee is kept;
    requiring the whole interval (not just λ_e) keeps it when noise or a late
    switch restores a little after λ_e. ρ_e = λ_e / λ_r: with one common scale β
    every pair's error shrinks by the same factor, so the guidance restores when
    its progress ratio ρ (:func:`fcfca_uav.core.guidance.transition_progress`) falls
    to ρ_e. ``paper`` mode returns 1 (restore at the transition target, as printed).
    """
    mode = CheckMode(mode)
    if mode is not CheckMode.SAFE:
        return 1.0
    pos = np.asarray(positions_m, float)
    tgt = np.asarray(targets_m, float)
    d = np.asarray(deltas_m, float)
    q = pairwise(pos)
    c = pairwise(tgt)
    cp = pairwise(tgt + d)
    r = params.formed_radius_m
    moved = np.linalg.norm(cp - c, axis=-1) > SAME_TARGET_TOL_M
    if not moved.any():
        return 1.0
    lam_r = float(pair_restoration_fraction(q, c, cp, r).min())
    if not lam_r < 1.0:
        return 1.0
    lams = np.linspace(lam_r, 1.0, int(samples))                  # (S,)
    reached = cp[None] - lams[:, None, None, None] * (cp - q)[None]
    rest = segment_min_distance(reached, c[None])
    ok = (rest > params.clearance_required_m[None]) | opening(reached, c[None])
    ok |= np.eye(len(tgt), dtype=bool)[None]
    good = ok.all(axis=(-1, -2))
    bad = np.flatnonzero(~good)
    last = (bad[0] - 1) if bad.size else len(lams) - 1
    if last < 0:          # the plan's own restoration point fails: restore there (as checked)
        return 1.0
    return float(lams[last] / lam_r)


def pair_cost(q_ij: np.ndarray, c_ij: np.ndarray, cp_ij: np.ndarray) -> np.ndarray:
    """Group cost of one pair, g_f = ‖c'_ij − q_ij‖ + ‖c_ij − c'_ij‖ (eqs. 27–29)."""
    return np.linalg.norm(cp_ij - q_ij, axis=-1) + np.linalg.norm(c_ij - cp_ij, axis=-1)


def constraints_26_literal(q_ij, c_ij, cp_ij, formed_r: float, d_s: float) -> bool:
    """Constraints (26) exactly as printed, with the typo in (26)(b) fixed.

    Printed (26)(b) divides by ‖c_i'j − c_i'j‖, which is always zero; the evident
    intent, used here, is ‖c_ij − c_i'j‖. Every other term is as printed, including
    (26)(a)'s second inequality with c_ij (not c_i'j) in the numerator.

    As printed, (26) asks the four conditions of Theorem 1 to hold with (d)
    reversed: it requires each leg to be in Condition (III) *and* to clear d_s. A
    purely lateral transition vector makes c_ij·(c_ij − c_i'j) = 0, so (26)(b)'s
    second inequality fails for both of the paper's own published plans (Δc_1 =
    (0, 50) in the outfield swap, Δc_2 = (0, 1719.1) in the six-missile swap). That
    is why :data:`CheckMode.PAPER` uses "no Theorem-1 collision on either leg"
    instead; this function is kept for comparison and tests.
    """
    q = np.asarray(q_ij, float)
    c = np.asarray(c_ij, float)
    cp = np.asarray(cp_ij, float)

    def legs(start, target, numer_target):
        e = target - start
        ne = float(np.linalg.norm(e))
        ns2 = float(start @ start)
        if ne == 0.0 or ns2 == 0.0:
            return False
        return (float(np.linalg.norm(c - start)) > formed_r
                and float(numer_target @ e) / ne > formed_r
                and float(target @ start) / ns2 < 1.0
                and float(target @ target) - float(target @ e) ** 2 / ne ** 2 > d_s ** 2)

    a = legs(q, cp, c)
    # (26)(b): restoration from c'_ij to c_ij; first term ‖c_ij − c'_ij‖ > k_c σ.
    e = c - cp
    ne = float(np.linalg.norm(e))
    ncp2 = float(cp @ cp)
    b = (ne > formed_r and ncp2 > 0 and float(c @ e) / ne > formed_r
         and float(c @ cp) / ncp2 < 1.0
         and float(c @ c) - float(c @ e) ** 2 / ne ** 2 > d_s ** 2)
    return bool(a and b)


@dataclass(frozen=True)
class StagedEvaluation:
    """Exact check of a plan in stages (:func:`evaluate_stages`).

    ``leg_clearance_m`` is (L, n, n): the exact minimum distance of every pair on
    each of the L = len(stages) + 1 legs (the last leg ends at the final targets);
    ``leg_ok`` (L, n, n) the check per leg; ``fractions`` (L − 1,) the formation-wide
    fraction λ_s of the error left at each stage switch; ``switch_m`` (L − 1, n, n, 2)
    the relative positions where the switches happen.
    """

    ok: np.ndarray
    leg_ok: np.ndarray
    leg_clearance_m: np.ndarray
    fractions: np.ndarray
    switch_m: np.ndarray

    @property
    def all_ok(self) -> bool:
        return bool(self.ok.all())

    @property
    def clearance_m(self) -> np.ndarray:
        return self.leg_clearance_m.min(axis=0)


def evaluate_stages(positions_m: np.ndarray, stages_m, targets_m: np.ndarray,
                    params: FormationParams) -> StagedEvaluation:
    """The exact (``"safe"``) check of a plan that flies through intermediate
    formation targets T_1 … T_m (each (n, 2), absolute, in order) to ``targets_m``.

    The same rule as one transition, applied at every stage switch: the formation
    switches from T_s to the next configuration at one moment, when every pair
    whose relative target changes at that switch is within k_c σ_ij of T_s,ij.
    Under model (9) every pair's error shrinks by one common factor, so that
    moment is the fraction λ_s = min_ij k_c σ_ij / ‖T_s,ij − R_{s−1,ij}‖ of the
    leg's initial errors and the switch point is R_s = T_s − λ_s (T_s − R_{s−1})
    (R_0 = q). Every leg [R_{s−1}, R_s] and the last one [R_m, c] must keep each
    pair more than d_s + margin apart, or only open the distance (a pair already
    inside). With no stages this is :func:`evaluate` in ``"safe"`` mode with
    Δc = 0; with one stage T_1 = c + Δc it is :func:`evaluate` of that Δc
    (tested equal).
    """
    tgt = np.asarray(targets_m, dtype=float)
    n = tgt.shape[0]
    configs = [np.asarray(s, dtype=float) for s in stages_m] + [tgt]
    r = params.formed_radius_m
    clear = params.clearance_required_m
    eye = np.eye(n, dtype=bool)
    start = pairwise(positions_m)
    legs_ok, legs_clear, fracs, switches = [], [], [], []
    for s, cfg in enumerate(configs):
        rel = pairwise(cfg)
        if s + 1 < len(configs):
            nxt = pairwise(configs[s + 1])
            lam = float(pair_restoration_fraction(start, nxt, rel, r).min())
            end = rel - lam * (rel - start)
            fracs.append(lam)
            switches.append(end)
        else:
            end = rel
        d = segment_min_distance(start, end)
        ok = (d > clear) | opening(start, end) | eye
        legs_ok.append(ok)
        legs_clear.append(np.where(eye, np.inf, d))
        start = end
    leg_ok = np.array(legs_ok)
    return StagedEvaluation(leg_ok.all(axis=0), leg_ok, np.array(legs_clear), np.array(fracs),
                            np.array(switches).reshape(len(switches), n, n, 2))
