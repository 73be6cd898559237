"""Targets beyond reach, batched (right-arm frame): the position-first target that moves the wrist
onto the reachable radius, and the straight arm along the shoulder -> target line with the hand
rolled toward the target orientation, in closed form (core.arm_ik's module doc; one target on
floats: core.arm_ik_far)."""

from __future__ import annotations

import numpy as np

from .arm_swivel import _A, _PI, _TWO_PI, _fk_components, _soft_reach, swivel_basis


def _position_first(g, p, rt, w, dd):
    """Targets whose wrist centre is beyond reach: move the wrist onto the reachable radius rho on the
    sphere |w' - p| = hand (tip exact, hand turned minimally), or, if the tip itself is beyond
    rho + hand, put the straight arm along the shoulder -> target line. Returns new (p, R, w)."""
    H = g.H
    rho = _soft_reach(_A, dd, g.dmax, g.band)[:, None]
    P = np.linalg.norm(p, axis=1, keepdims=True)
    ph = p / np.maximum(P, 1e-12)
    e2 = w - np.sum(w * ph, 1, keepdims=True) * ph
    ne2 = np.linalg.norm(e2, axis=1, keepdims=True)
    fallback = swivel_basis(ph)[0]
    e2 = np.where(ne2 > 1e-9, e2 / np.maximum(ne2, 1e-12), fallback)
    alpha = np.minimum((rho * rho + P * P - H * H) / (2.0 * np.maximum(P, 1e-12)), rho)
    beta = np.sqrt(np.maximum(rho * rho - alpha * alpha, 0.0))
    w2 = alpha * ph + beta * e2
    p2 = np.where(P > rho + H, (rho + H) * ph, p)
    # hand z axis: R_z = (w - p) / H; rotate R_t minimally so that R_z -> (w2 - p2) / H
    z1 = rt[:, :, 2]
    z2 = (w2 - p2) / H
    z2 = z2 / np.linalg.norm(z2, axis=1, keepdims=True)
    k = np.cross(z1, z2)
    cth = np.sum(z1 * z2, axis=1)
    kx = np.zeros((p.shape[0], 3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx[:, 1, 0], kx[:, 2, 0], kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    den = np.where(cth > -1.0 + 1e-9, 1.0 + cth, 1.0)[:, None, None]
    Q = np.eye(3) + kx + kx @ kx / den
    anti = cth <= -1.0 + 1e-9  # opposite: half turn about e2 x z1
    if np.any(anti):
        ax = np.cross(e2[anti], z1[anti])
        ax /= np.maximum(np.linalg.norm(ax, axis=1, keepdims=True), 1e-12)
        Q[anti] = 2.0 * ax[:, :, None] * ax[:, None, :] - np.eye(3)
    r2 = Q @ rt
    return p2, r2, w2


def _straight_arm(g, p, rt):
    """Straight arm (q4 = q6 = q7 = 0) along the shoulder -> target line, tip at full reach, the hand
    rolled toward the target orientation (right-arm frame, (M, 3), (M, 3, 3) -> q (M, 7)).

    u = p / |p| = (sin q1 cos q2, -sin q2, -cos q1 cos q2) (both shoulder branches, q1, q2 clipped to
    the limits where the line is outside them), the roll as `_straight_arm_at`. Of the two branches,
    the smaller clipping, then the smaller orientation error, wins (one target on floats:
    core.arm_ik_scalar._straight_arm_s)."""
    lo, hi = g.lo_arr, g.hi_arr
    u = p / np.maximum(np.linalg.norm(p, axis=1, keepdims=True), 1e-12)
    q1a = np.arctan2(u[:, 0], -u[:, 2])
    q2a = np.arctan2(-u[:, 1], np.hypot(u[:, 0], u[:, 2]))
    best = None
    for q1, q2 in ((q1a, q2a), (np.where(q1a > 0.0, q1a - _PI, q1a + _PI), _PI - q2a)):
        c1, c2 = np.clip(q1, lo[0], hi[0]), np.clip(q2, lo[1], hi[1])
        clip = np.abs(c1 - q1) + np.abs(c2 - q2)
        q, err = _straight_arm_at(g, c1, c2, rt)
        key = clip * 1e3 + err
        if best is None:
            best, best_key = q, key
        else:
            take = key < best_key - 1e-12
            best = np.where(take[:, None], q, best)
    return best


def _straight_arm_at(g, c1, c2, rt):
    """The straight arm at shoulder angles c1, c2 (M,) (inside the limits) with the hand rolled toward
    the target orientation rt (M, 3, 3), right-arm frame: q (M, 7) and the orientation error (M,) rad.

    The hand is R0 Rz(rho) with R0 = R1 R2 and the roll rho = q3 + q5, so trace(R_t^T R0 Rz(rho)) =
    (M00 + M11) cos rho + (M01 - M10) sin rho + M22 (M = R_t^T R0) is largest at
    rho* = atan2(M01 - M10, M00 + M11), taken to the nearer end of [lo3 + lo5, hi3 + hi5] when
    outside; rho is split between q3 and q5 in proportion to their ranges."""
    lo, hi = g.lo_arr, g.hi_arr
    rlo, rhi = lo[2] + lo[4], hi[2] + hi[4]
    rmid, rhalf = 0.5 * (rlo + rhi), 0.5 * (rhi - rlo)
    share = (hi[2] - lo[2]) / (rhi - rlo)
    z = np.zeros(c1.shape[0])
    _, cols = _fk_components(_A, g, c1, c2, z, z, z, z, z)
    x0, y0, z0 = np.stack(cols[0:3], 1), np.stack(cols[3:6], 1), np.stack(cols[6:9], 1)
    t = lambda i, col: np.sum(rt[:, :, i] * col, axis=1)  # noqa: E731  M_ij = R_t[:, i] . R0[:, j]
    a_, b_ = t(0, x0) + t(1, y0), t(0, y0) - t(1, x0)
    rho = np.arctan2(b_, a_)
    off = (rho - rmid + _PI) % _TWO_PI - _PI
    rho = rmid + np.where(np.abs(off) <= rhalf, off, np.sign(off) * rhalf)
    ce = 0.5 * (a_ * np.cos(rho) + b_ * np.sin(rho) + t(2, z0) - 1.0)
    q3 = lo[2] + (rho - rlo) * share
    q = np.clip(np.stack([c1, c2, q3, z, rho - q3, z, z], axis=1), lo, hi)
    return q, np.arccos(np.clip(ce, -1.0, 1.0))
