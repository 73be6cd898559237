"""Beyond reach on Python floats, for the one-target path (core.arm_ik_scalar, core.arm_ik_one):
`core.arm_ik`'s position-first target (`_position_first_s`: the wrist moved onto the reachable
radius, the hand turned by the least rotation toward it) and the straight arm of last resort along
the shoulder -> target line (`_line`, `_straight_arm_s`), agreeing with the batched path to rounding.
"""

from __future__ import annotations

import math

from .arm_swivel import _PI, _S, _TWO_PI, _basis, _fk_components, _soft_reach


def _line(g, p, dd):
    """The tip target p itself is beyond reach (wrist distance dd > dmax): the straight arm along
    the shoulder -> target line is the answer of last resort."""
    return math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]) > _soft_reach(_S, dd, g.dmax, g.band) + g.H


def _position_first_s(g, p, rt, w, dd):
    """`core.arm_ik_beyond._position_first` for one target on floats: the wrist w (beyond reach, at distance
    dd) moved onto the reachable radius rho on the sphere |w' - p| = hand, or, when the tip itself
    is beyond rho + hand, the tip at rho + hand on the shoulder -> target line; the hand turned by
    the least rotation taking its z axis to (w' - p') / hand. Returns (p', R' row-major, w')."""
    H = g.H
    rho = _soft_reach(_S, dd, g.dmax, g.band)
    P = math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
    Pd = max(P, 1e-12)
    hx, hy, hz = p[0] / Pd, p[1] / Pd, p[2] / Pd
    if P > rho + H:   # the tip beyond reach: on the line, the hand's z axis along -line
        w2 = (rho * hx, rho * hy, rho * hz)
        p2 = [(rho + H) * hx, (rho + H) * hy, (rho + H) * hz]
        z2x, z2y, z2z = -hx, -hy, -hz
    else:
        wx, wy, wz = w
        wh = wx * hx + wy * hy + wz * hz
        ex, ey, ez = wx - wh * hx, wy - wh * hy, wz - wh * hz
        ne = math.sqrt(ex * ex + ey * ey + ez * ez)
        if ne > 1e-9:
            ex, ey, ez = ex / ne, ey / ne, ez / ne
        else:
            ex, ey, ez, _, _, _ = _basis(_S, hx, hy, hz)
        alpha = min((rho * rho + P * P - H * H) / (2.0 * Pd), rho)
        beta = math.sqrt(max(rho * rho - alpha * alpha, 0.0))
        w2 = (alpha * hx + beta * ex, alpha * hy + beta * ey, alpha * hz + beta * ez)
        p2 = p
        z2x, z2y, z2z = (w2[0] - p2[0]) / H, (w2[1] - p2[1]) / H, (w2[2] - p2[2]) / H
        nz = math.sqrt(z2x * z2x + z2y * z2y + z2z * z2z)
        z2x, z2y, z2z = z2x / nz, z2y / nz, z2z / nz
    z1x, z1y, z1z = rt[2], rt[5], rt[8]
    kx, ky, kz = z1y * z2z - z1z * z2y, z1z * z2x - z1x * z2z, z1x * z2y - z1y * z2x
    cth = z1x * z2x + z1y * z2y + z1z * z2z
    if cth > -1.0 + 1e-9:   # Q = I + [k]x + [k]x^2 / (1 + cos)
        f = 1.0 / (1.0 + cth)
        k2 = kx * kx + ky * ky + kz * kz
        Q = (1.0 + (kx * kx - k2) * f, -kz + kx * ky * f, ky + kx * kz * f,
             kz + ky * kx * f, 1.0 + (ky * ky - k2) * f, -kx + ky * kz * f,
             -ky + kz * kx * f, kx + kz * ky * f, 1.0 + (kz * kz - k2) * f)
    else:                   # opposite: a half turn about an axis normal to z1
        ex, ey, ez, _, _, _ = _basis(_S, z1x, z1y, z1z)
        ax, ay, az = ey * z1z - ez * z1y, ez * z1x - ex * z1z, ex * z1y - ey * z1x
        na = math.sqrt(ax * ax + ay * ay + az * az) or 1.0
        ax, ay, az = ax / na, ay / na, az / na
        Q = (2 * ax * ax - 1, 2 * ax * ay, 2 * ax * az, 2 * ay * ax, 2 * ay * ay - 1, 2 * ay * az,
             2 * az * ax, 2 * az * ay, 2 * az * az - 1)
    rt2 = [Q[3 * i] * rt[j] + Q[3 * i + 1] * rt[3 + j] + Q[3 * i + 2] * rt[6 + j] for i in range(3) for j in range(3)]
    return p2, rt2, w2


def _straight_arm_s(g, p, rt):
    """`core.arm_ik_beyond._straight_arm` for one target on floats (p (3), rt row-major (9)) -> q (7)."""
    lo, hi = g.lo, g.hi
    P = math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
    ux, uy, uz = p[0] / P, p[1] / P, p[2] / P
    q1a = math.atan2(ux, -uz)
    q2a = math.atan2(-uy, math.hypot(ux, uz))
    rlo, rhi = lo[2] + lo[4], hi[2] + hi[4]
    rmid, rhalf = 0.5 * (rlo + rhi), 0.5 * (rhi - rlo)
    share = (hi[2] - lo[2]) / (rhi - rlo)
    best, best_key = None, math.inf
    for q1, q2 in ((q1a, q2a), (q1a - _PI if q1a > 0.0 else q1a + _PI, _PI - q2a)):
        c1 = min(max(q1, lo[0]), hi[0])
        c2 = min(max(q2, lo[1]), hi[1])
        clip = abs(c1 - q1) + abs(c2 - q2)
        _, cols = _fk_components(_S, g, c1, c2, 0.0, 0.0, 0.0, 0.0, 0.0)
        x0, y0, z0 = cols[0:3], cols[3:6], cols[6:9]
        t = lambda i, col: rt[i] * col[0] + rt[3 + i] * col[1] + rt[6 + i] * col[2]  # noqa: E731
        a_, b_ = t(0, x0) + t(1, y0), t(0, y0) - t(1, x0)
        rho = math.atan2(b_, a_)
        off = (rho - rmid + _PI) % _TWO_PI - _PI
        rho = rmid + (off if abs(off) <= rhalf else math.copysign(rhalf, off))
        ce = 0.5 * (a_ * math.cos(rho) + b_ * math.sin(rho) + t(2, z0) - 1.0)
        err = math.acos(min(max(ce, -1.0), 1.0))
        q3 = lo[2] + (rho - rlo) * share
        q = (c1, c2, q3, 0.0, rho - q3, 0.0, 0.0)
        q = tuple(min(max(v, lo[j]), hi[j]) for j, v in enumerate(q))
        key = clip * 1e3 + err
        if best is None or key < best_key - 1e-12:
            best, best_key = q, key
    return best
