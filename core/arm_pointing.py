"""The straight arm toward targets beyond reach whose direction lies outside the shoulder's range,
kept on the best direction about where the arm already is (a batch of frames; core.arm_continuity).

Beyond reach the arm is straight along the shoulder -> target line. Where that line is outside the
shoulder's limits the batched solver clips each shoulder branch's angles and takes the branch that
clips less (core.arm_ik_beyond._straight_arm); as the target moves, the two branches' clipped answers, at
opposite corners of the limits, take turns, and the arm swings between them through directions far
from the target. Here the arm direction u(q1, q2) = (sin q1 cos q2, -sin q2, -cos q1 cos q2) nearest
the target direction t within the limits is found exactly per frame: the local maxima of u . t over
the box of (q1, q2) are the exact answer inside it (either branch) and, on each edge, the edge's
maximum where the gradient points out of the box (one angle at its limit, the other the peak of a
sinusoid). Frame after frame the arm keeps the local maximum nearest its previous angles, as the live
loop's bounded steps do from its previous answer, on the same shoulder branch where the line is
inside the limits on both (the batched solver picks the branch per frame by the hand's roll). Only
where the tool teleported does it take the best maximum: leaving a maximum for a better one means
swinging through directions further off, which the live loop does not do either.
"""

from __future__ import annotations

import math

import numpy as np

from .arm_swivel import _PI, _TWO_PI

_SAME = 0.5     # rad: a candidate moving less than this in a frame is the same maximum


def _direction(q1, q2):
    c2 = np.cos(q2)
    return np.stack([np.sin(q1) * c2, -np.sin(q2), -np.cos(q1) * c2], axis=-1)


def _edge_points(peak, lo, hi):
    """A sinusoid's peak on an edge [lo, hi] (wrapped about its middle; clipped) and the two ends
    (M, 3), and whether the peak is inside (M,)."""
    mid = 0.5 * (lo + hi)
    wrapped = (peak - mid + _PI) % _TWO_PI - _PI + mid
    inside = (wrapped >= lo) & (wrapped <= hi)
    return np.stack([np.clip(wrapped, lo, hi), np.full_like(peak, lo), np.full_like(peak, hi)], 1), inside


def pointing_maxima(lo, hi, t):
    """Local maxima of u(q1, q2) . t over the limits lo, hi (2,) for unit directions t (M, 3):
    shoulder angles (M, K, 2) inside the limits and a mask (M, K) of the candidates that are maxima
    (K = 14: the two branches' exact answers, clipped, then per edge q2 = lo, hi, q1 = lo, hi the
    peak along it and its two ends, each a maximum where the gradient points out of the box)."""
    tx, ty, tz = t[:, 0], t[:, 1], t[:, 2]
    q1a = np.arctan2(tx, -tz)
    q2a = np.arctan2(-ty, np.hypot(tx, tz))
    q1b, q2b = np.where(q1a > 0.0, q1a - _PI, q1a + _PI), _PI - q2a
    cands, ok = [], []
    for a, b in ((q1a, q2a), (q1b, q2b)):       # clipped where outside (then no maximum)
        cands.append(np.stack([np.clip(a, lo[0], hi[0]), np.clip(b, lo[1], hi[1])], 1))
        ok.append((a >= lo[0]) & (a <= hi[0]) & (b >= lo[1]) & (b <= hi[1]))
    # d(u . t)/dq1 = cos q2 (tx cos q1 + tz sin q1), d(u . t)/dq2 = -sin q2 (tx sin q1 - tz cos q1) - ty cos q2
    tx_, ty_, tz_ = tx[:, None], ty[:, None], tz[:, None]
    ends = np.array([0.0, -1.0, 1.0])          # the outward sign along the edge at peak, lo, hi
    phi = np.arctan2(tz, tx)                    # tx sin q1 - tz cos q1 = R sin(q1 - phi)
    for c, out in ((lo[1], -1.0), (hi[1], 1.0)):
        q1, inside = _edge_points(phi + np.sign(np.cos(c)) * 0.5 * _PI, lo[0], hi[0])
        s1, c1 = np.sin(q1), np.cos(q1)
        along = np.where(ends == 0.0, inside[:, None], math.cos(c) * (tx_ * c1 + tz_ * s1) * ends >= 0.0)
        normal = -math.sin(c) * (tx_ * s1 - tz_ * c1) - ty_ * math.cos(c)
        cands += list(np.stack([q1, np.full_like(q1, c)], 2).transpose(1, 0, 2))
        ok += list((along & (normal * out >= 0.0)).T)
    for c, out in ((lo[0], -1.0), (hi[0], 1.0)):
        a_ = tx * math.sin(c) - tz * math.cos(c)          # u . t = a cos q2 - ty sin q2 = R cos(q2 + psi)
        q2, inside = _edge_points(-np.arctan2(ty, a_), lo[1], hi[1])
        s2, c2 = np.sin(q2), np.cos(q2)
        along = np.where(ends == 0.0, inside[:, None], (-s2 * a_[:, None] - ty_ * c2) * ends >= 0.0)
        normal = c2 * (tx_ * math.cos(c) + tz_ * math.sin(c))
        cands += list(np.stack([np.full_like(q2, c), q2], 2).transpose(1, 0, 2))
        ok += list((along & (normal * out >= 0.0)).T)
    return np.stack(cands, 1), np.stack(ok, 1)


def pointing_track(lo, hi, p, before, begin, fresh) -> np.ndarray:
    """Shoulder angles (M, 2) toward targets p (M, 3) (right-arm frame) within the limits lo, hi (2,),
    frame after frame the local maximum of the pointing nearest the previous frame's angles, or
    nearest `before` (M, 2) at the frames that `begin` (M,) a run (the frame before them is not
    one of these); the best maximum instead where `fresh` (M,) (the tool teleported: nothing to
    continue). A candidate that stays a maximum and moves less than `_SAME` a frame is followed in
    bulk; where it does not, the nearest is picked again."""
    m_all = p.shape[0]
    t = p / np.maximum(np.linalg.norm(p, axis=1, keepdims=True), 1e-12)
    cands, ok = pointing_maxima(lo, hi, t)
    dots = np.einsum("mkc,mc->mk", _direction(cands[..., 0], cands[..., 1]), t)
    best = np.argmax(dots, axis=1)
    ok[np.arange(m_all), best] = True                          # the best is always a maximum
    follows = ok[1:] & (np.abs(np.diff(cands, axis=0)).max(axis=2) < _SAME) & ~(fresh | begin)[1:, None]
    stops = [np.flatnonzero(~f) for f in follows.T]       # per candidate: frames - 1 it does not follow
    pick = np.empty(m_all, dtype=int)
    begin_l, fresh_l = begin.tolist(), fresh.tolist()
    q1 = q2 = 0.0
    m = 0
    while m < m_all:
        if fresh_l[m]:
            k = int(best[m])
        else:
            if begin_l[m]:
                q1, q2 = before[m].tolist()
            cm, om = cands[m].tolist(), ok[m].tolist()
            k = min((j for j in range(len(om)) if om[j]), key=lambda j: abs(cm[j][0] - q1) + abs(cm[j][1] - q2))
        j = np.searchsorted(stops[k], m)
        e = int(stops[k][j]) + 1 if j < stops[k].size else m_all
        pick[m:e] = k
        q1, q2 = cands[e - 1, k].tolist()
        m = e
    return cands[np.arange(m_all), pick]
