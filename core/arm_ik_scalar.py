"""One-target path of core.arm_ik on Python floats: numpy's ~1 us per call would dominate a 6x7 problem.

Cold, `_scalar_try` makes the batched path's choices -- the preferred swivel with full margins, else
the ring search over the same 5 deg grid (`_search_scalar`, `_eval_scalar`: `_search`, `_joint_rows`
and `_scores` of core.arm_ik_batch on floats), else the straight arm (core.arm_ik_far) -- agreeing
with it to rounding. Warm, it descends J from the preferred swivel: finite differences on the joints
within m0 of a limit, a bounded Newton step, a line search on the full solution. It returns None, and
`solve_arm_ik` takes the batched path, where it finds no feasible swivel or misses the tolerances.
"""

from __future__ import annotations

import math

from .arm_ik_batch import _GRID, _GRID_STEP
from .arm_ik_far import _line, _position_first_s, _straight_arm_s
from .arm_swivel import (_B0x, _B0y, _B0z, _COLD_PEN2, _PI, _S, _T0x, _T0y, _T0z, _TWO_PI, _arm_frames,
                         _scalar_coeffs, _soft_reach, _unmirror, _wrist_hopeless)

_FD_STEP = math.radians(0.5)  # warm descent: finite-difference step
_MAX_STEP = math.radians(2.0)  # warm descent: largest swivel change per solve
_DESCENT_ITERS = 1
_WARM_OFFSETS = tuple(math.radians(v) for v in (0.0, 0.25, -0.25, 0.5, -0.5, 1.0, -1.0, 2.0, -2.0, 3.0, -3.0, 4.5, -4.5,
                                                6.5, -6.5, 9.0, -9.0, 12.0, -12.0))
_WIDE_OFFSETS = tuple(math.radians(s * v) for v in range(15, 181, 8) for s in (1.0, -1.0))
# the rings of `_GRID` as float tuples: ((o, cos o, sin o, o^2), ...), bound of the later rings
_GRID_S = tuple((tuple(zip(r.off.tolist(), r.T[1].tolist(), r.T[2].tolist(), r.d2.tolist())), r.bound_next)
                for r in _GRID)


def _pose_error_s(g, q, p, rt):
    """Position and orientation error of the arm at q for the target (p (3), rt row-major (9)),
    with the frames of `_arm_frames`: (pos_err, rot_err, frames)."""
    frames, (tx, ty, tz) = _arm_frames(_S, g, *q)
    dx, dy, dz = tx - p[0], ty - p[1], tz - p[2]
    h = frames[2]
    tr = (h[0] * rt[0] + h[3] * rt[3] + h[6] * rt[6]) + (h[1] * rt[1] + h[4] * rt[4] + h[7] * rt[7]) \
        + (h[2] * rt[2] + h[5] * rt[5] + h[8] * rt[8])
    ce = 0.5 * (tr - 1.0)
    return (math.sqrt(dx * dx + dy * dy + dz * dz), math.acos(1.0 if ce > 1.0 else (-1.0 if ce < -1.0 else ce)),
            frames)


def _scalar_prep(g, p, rt, mirror=False):
    """The per-target set-up of `_scalar_try` for the (right-arm) target p (3), rt row-major (9): the
    wrist's distance and direction, the swivel circle's basis, the coefficients of every joint angle
    in (cos phi, sin phi) (`_scalar_coeffs`), `attempt` / `partial`, the arm at one swivel, and
    `frames_at`, its segments' frames (in the left arm's own frame where `mirror`: a mirrored
    left-arm target); or
    None where the float path defers (wrist inside dmin, or no swivel bends the wrist that far).
    It depends on the target alone, so one frame's solves of one target share it (core.arm_ik's
    `ArmTargetOne`: the live solve and its swivel spring's)."""
    S = _S
    px, py, pz = p
    H = g.H
    wx, wy, wz = px + H * rt[2], py + H * rt[5], pz + H * rt[8]
    dd = math.sqrt(wx * wx + wy * wy + wz * wz)
    far = dd > g.dmax
    p0, rt0, dd0 = p, rt, dd
    if far:  # wrist beyond reach: the position-first target of core.arm_ik_beyond._position_first
        p, rt, (wx, wy, wz) = _position_first_s(g, p, rt, (wx, wy, wz), dd)
        dd = math.sqrt(wx * wx + wy * wy + wz * wz)
        d = dd if dd > g.dmin else g.dmin
    elif dd < g.dmin:
        return None
    elif dd > g.dmax - g.band:
        d = _soft_reach(S, dd, g.dmax, g.band)
    else:
        d = dd
    nx, ny, nz = wx / dd, wy / dd, wz / dd
    # _arm_geometry and _basis on floats, inlined
    cq4 = (d * d - g.U2F2) * g.i2UF
    cq4 = g.cq4min if cq4 < g.cq4min else (1.0 if cq4 > 1.0 else cq4)
    q4 = math.acos(cq4)
    sq4 = math.sqrt(max(1.0 - cq4 * cq4, 0.0))
    c = (g.U2mF2 + d * d) / (2.0 * d)
    r = math.sqrt(max(g.U * g.U - c * c, 0.0))
    if _wrist_hopeless(S, g, d, c, r, -(nx * rt[2] + ny * rt[5] + nz * rt[8])) and not far:
        return None     # no swivel bends the wrist that far (beyond reach: the straight arm below)
    kb = (nx * _T0x + ny * _T0y + nz * _T0z) / max(1.0 + nx * _B0x + ny * _B0y + nz * _B0z, 1e-9)
    ax_, ay_, az_ = _T0x - kb * (_B0x + nx), _T0y - kb * (_B0y + ny), _T0z - kb * (_B0z + nz)
    basis = (ax_, ay_, az_, ny * az_ - nz * ay_, nz * ax_ - nx * az_, nx * ay_ - ny * ax_)
    lo, hi, im0 = g.lo, g.hi, g.im0
    coeffs = _scalar_coeffs(g, (nx, ny, nz), basis, c, r, cq4, sq4, rt)
    (uxc, uxa, uxb), (uyc, uya, uyb), (uzc, uza, uzb), (xxc, xxa, xxb), (xyc, xya, xyb), (xzc, xza, xzb), \
        (m01c, m01a, m01b), (m11c, m11a, m11b), (m21c, m21a, m21b), (m20c, m20a, m20b), (m22c, m22a, m22b) = \
        coeffs
    atan2, sqrt, cos, sin = math.atan2, math.sqrt, math.cos, math.sin
    lo0, lo1, lo2, lo4, lo5, lo6, hi0, hi1, hi2, hi4, hi5, hi6, m00, m01, m02, m04, m05, m06, \
        im00, im01, im02, im04, im05, im06 = g.barrier_consts

    def attempt(phi, br=0, pref_branch=1):
        """(q, branch, barrier) at swivel phi on branch br (0: the feasible one, pref_branch where
        both are), or None."""
        cp, sp = cos(phi), sin(phi)
        m21 = m21c + m21a * cp + m21b * sp
        m20 = m20c + m20a * cp + m20b * sp
        m22 = m22c + m22a * cp + m22b * sp
        q6 = atan2(m21, sqrt(m20 * m20 + m22 * m22))
        if not lo5 <= q6 <= hi5:
            return None
        q7 = atan2(m20, m22)
        if not lo6 <= q7 <= hi6:
            return None
        q5 = atan2(-(m01c + m01a * cp + m01b * sp), m11c + m11a * cp + m11b * sp)
        if not lo4 <= q5 <= hi4:
            return None
        ux = uxc + uxa * cp + uxb * sp
        uy = uyc + uya * cp + uyb * sp
        uz = uzc + uza * cp + uzb * sp
        hyp = sqrt(ux * ux + uz * uz)
        q2 = atan2(-uy, hyp)
        q1 = atan2(ux, -uz)
        if hyp > 0.0:  # (cos q1, sin q1)
            c1, s1 = -uz / hyp, ux / hyp
        else:
            c1, s1 = cos(q1), sin(q1)
        xx = xxc + xxa * cp + xxb * sp
        xy = xyc + xya * cp + xyb * sp
        xz = xzc + xza * cp + xzb * sp
        q3 = atan2(-(xx * s1 - xz * c1) * uy + xy * hyp, xx * c1 + xz * s1)
        if br != 2:
            ok1 = lo0 <= q1 <= hi0 and lo1 <= q2 <= hi1 and lo2 <= q3 <= hi2
        if br != 1:
            q1b = q1 - _PI if q1 > 0.0 else q1 + _PI
            q2b = _PI - q2
            q3b = q3 - _PI if q3 > 0.0 else q3 + _PI
            ok2 = lo0 <= q1b <= hi0 and lo1 <= q2b <= hi1 and lo2 <= q3b <= hi2
        if br == 0:
            br = 1 if ok1 and (pref_branch == 1 or not ok2) else (2 if ok2 else 0)
        elif not (ok1 if br == 1 else ok2):
            return None
        if br == 0:
            return None
        if br == 2:
            q1, q2, q3 = q1b, q2b, q3b
        # Barrier over the six non-elbow joints, unrolled on purpose: this runs for every candidate
        # swivel of a one-target solve, and a loop over tuples costs more than the arithmetic.
        b = 0.0
        act = 0
        m = q1 - lo0 if q1 - lo0 < hi0 - q1 else hi0 - q1
        if m < m00:
            t = 1.0 - m * im00
            b += t * t
            act |= 1
        m = q2 - lo1 if q2 - lo1 < hi1 - q2 else hi1 - q2
        if m < m01:
            t = 1.0 - m * im01
            b += t * t
            act |= 2
        m = q3 - lo2 if q3 - lo2 < hi2 - q3 else hi2 - q3
        if m < m02:
            t = 1.0 - m * im02
            b += t * t
            act |= 4
        m = q5 - lo4 if q5 - lo4 < hi4 - q5 else hi4 - q5
        if m < m04:
            t = 1.0 - m * im04
            b += t * t
            act |= 8
        m = q6 - lo5 if q6 - lo5 < hi5 - q6 else hi5 - q6
        if m < m05:
            t = 1.0 - m * im05
            b += t * t
            act |= 16
        m = q7 - lo6 if q7 - lo6 < hi6 - q7 else hi6 - q7
        if m < m06:
            t = 1.0 - m * im06
            b += t * t
            act |= 32
        return (q1, q2, q3, q4, q5, q6, q7), br, b, act

    def partial(phi, br, act):
        """Barrier sum over the joints `act` at swivel phi on branch br (inf where one is outside)."""
        cp, sp = cos(phi), sin(phi)
        b = 0.0
        for j in act:
            if j >= 4:
                if j == 4:
                    v = -atan2(m01c + m01a * cp + m01b * sp, m11c + m11a * cp + m11b * sp)
                else:
                    m20 = m20c + m20a * cp + m20b * sp
                    m22 = m22c + m22a * cp + m22b * sp
                    if j == 5:
                        v = atan2(m21c + m21a * cp + m21b * sp, sqrt(m20 * m20 + m22 * m22))
                    else:
                        v = atan2(m20, m22)
            else:
                ux = uxc + uxa * cp + uxb * sp
                uy = uyc + uya * cp + uyb * sp
                uz = uzc + uza * cp + uzb * sp
                if j == 1:
                    v = atan2(-uy, sqrt(ux * ux + uz * uz))
                    if br == 2:
                        v = _PI - v
                else:
                    q1 = atan2(ux, -uz)
                    if j == 0:
                        v = q1
                    else:
                        c1, s1 = cos(q1), sin(q1)
                        xx = xxc + xxa * cp + xxb * sp
                        xy = xyc + xya * cp + xyb * sp
                        xz = xzc + xza * cp + xzb * sp
                        v = atan2(-(xx * s1 - xz * c1) * uy + xy * sqrt(ux * ux + uz * uz), xx * c1 + xz * s1)
                    if br == 2:
                        v = v - _PI if v > 0.0 else v + _PI
            m = v - lo[j]
            m2 = hi[j] - v
            if m < 0.0 or m2 < 0.0:
                return math.inf
            t = 1.0 - (m if m < m2 else m2) * im0[j]
            if t > 0.0:
                b += t * t
        return b

    def frames_at(phi):
        """The upper arm's, forearm's and hand's rotations (row-major 9-tuples) of `attempt`'s arm at
        swivel phi, without FK: R1 R2 R3 has columns (x, z x x, -u) on either shoulder branch, the
        forearm's is that turned by q4 about its y axis, and the hand's is the target's, which the
        wrist angles meet exactly. A left arm's are M R M, M = diag(1, -1, 1)."""
        cp, sp = cos(phi), sin(phi)
        zx, zy, zz = -(uxc + uxa * cp + uxb * sp), -(uyc + uya * cp + uyb * sp), -(uzc + uza * cp + uzb * sp)
        xx, xy, xz = xxc + xxa * cp + xxb * sp, xyc + xya * cp + xyb * sp, xzc + xza * cp + xzb * sp
        yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
        fx, fy, fz = cq4 * xx + sq4 * zx, cq4 * xy + sq4 * zy, cq4 * xz + sq4 * zz
        gx, gy, gz = cq4 * zx - sq4 * xx, cq4 * zy - sq4 * xy, cq4 * zz - sq4 * xz
        if mirror:
            return ((xx, -yx, zx, -xy, yy, -zy, xz, -yz, zz), (fx, -yx, gx, -fy, yy, -gy, fz, -yz, gz), hand)
        return (xx, yx, zx, xy, yy, zy, xz, yz, zz), (fx, yx, gx, fy, yy, gy, fz, yz, gz), hand

    # The tip of every swivel's arm is at d n - H z_t, the hand at R_t: the errors are the target's.
    hand = (rt[0], -rt[1], rt[2], -rt[3], rt[4], -rt[5], rt[6], -rt[7], rt[8]) if mirror else tuple(rt)
    if far:   # measured against the target itself, which the turned one only approaches
        ex, ey, ez = d * nx - H * rt[2] - p0[0], d * ny - H * rt[5] - p0[1], d * nz - H * rt[8] - p0[2]
        ce = 0.5 * (sum(a * b for a, b in zip(rt, rt0)) - 1.0)
        errors = (math.sqrt(ex * ex + ey * ey + ez * ez), math.acos(1.0 if ce > 1.0 else (-1.0 if ce < -1.0 else ce)))
    else:
        errors = (dd - d, 0.0)
    return far, p, rt, p0, rt0, dd0, basis, coeffs, q4, attempt, partial, frames_at, errors, mirror


def _at_swivel_s(prep, phi, branch, tol_pos, tol_rot):
    """The arm meeting the target of `_scalar_prep` (prep) with its elbow at exactly swivel phi, on
    shoulder branch `branch` (1: cos q2 >= 0, 2): (q, phi (`_wrapped`), pos_err, rot_err,
    frames of `frames_at`), or None where a joint is outside its limits there or the target is
    missed by the tolerances."""
    if prep is None:
        return None
    pe, re = prep[12]
    if not (pe < tol_pos and re < tol_rot):
        return None
    found = prep[9](phi, branch)
    if found is None:
        return None
    return found[0], _wrapped(phi), pe, re, prep[11](phi)


def _scalar_try(g, prep, phi_pref, pref_branch, tol_pos, tol_rot, warm=False, offsets=None):
    """Fast path for one target on floats.

    Cold: the preferred swivel is taken when it is feasible with every joint at least m0 from its
    limits (then it is the global minimum of the swivel cost, which is >= 0 and 0 there); otherwise
    the ring search over the 5 deg grid (`_search_scalar`). Warm: from the preferred swivel (or,
    when that is infeasible, the nearest feasible swivel found by bisection), a bounded descent on
    J(phi) = wrap(phi - phi_pref)^2 + w_margin * sum_j b_j(phi) on the same shoulder branch: the
    elbow moves off the joint limits gradually, staying inside the feasible interval it is in.
    `offsets` (warm): the swivel offsets tried, nearest first, where the preferred one is
    infeasible (default: within 12 deg; `_WIDE_OFFSETS` the rest of the circle).
    prep: the target's `_scalar_prep` (None: defer).
    Returns (q, phi, pos_err, rot_err, frames of `_arm_frames`, in the left arm's own frame where
    prep is a mirrored one), or None to fall back to the batched path."""
    if prep is None:
        return None
    far, p, rt, p0, rt0, dd0, basis, coeffs, q4, attempt, partial, frames_at, (pe, re), mirror = prep
    lo, hi = g.lo, g.hi
    if phi_pref is None:
        phi_pref = 0.0
    elif not isinstance(phi_pref, float):  # an elbow vector
        hx, hy, hz = phi_pref
        phi_pref = math.atan2(hx * basis[3] + hy * basis[4] + hz * basis[5], hx * basis[0] + hy * basis[1] + hz * basis[2])
    phi = phi_pref
    if not warm:
        # the batched path's choice for one target: the preferred swivel when its cheaper branch has
        # full margins, else the ring search over the 5 deg grid (the same numpy code, M = 1)
        a1, a2 = attempt(phi, 1), attempt(phi, 2)
        wm = g.w_margin
        c1 = wm * a1[2] if a1 is not None else math.inf
        c2 = _COLD_PEN2 + wm * a2[2] if a2 is not None else math.inf
        first = a2 if c2 < c1 else a1
        if first is not None and first[2] == 0.0:
            q = first[0]
        else:
            co = coeffs
            if phi_pref != 0.0:
                cp_, sp_ = math.cos(phi_pref), math.sin(phi_pref)
                co = tuple((C, A * cp_ + B * sp_, B * cp_ - A * sp_) for C, A, B in co)
            found = _search_scalar(g, co, 0.0, _COLD_PEN2)
            if found is not None:
                qg, o = found
                q = tuple(lo[j] if v < lo[j] else (hi[j] if v > hi[j] else v)
                          for j, v in enumerate((qg[0], qg[1], qg[2], q4, qg[3], qg[4], qg[5])))
                phi = phi_pref + o
            elif far and _line(g, p0, dd0):
                q = _straight_arm_s(g, p0, rt0)
            else:
                return None
        if far:
            pe, re, frames = _pose_error_s(g, q, p0, rt0)
        else:
            pe, re, frames = _pose_error_s(g, q, p, rt)
            if not (pe < tol_pos and re < tol_rot):
                return None
        return q, _wrapped(phi), pe, re, _unmirror(frames) if mirror else frames
    if not (far or (pe < tol_pos and re < tol_rot)):
        return None     # every swivel's arm misses the target by as much (the soft reach)
    first = attempt(phi, 0, pref_branch)
    if first is not None and first[2] == 0.0:
        q = first[0]
    else:
        if first is None:  # nearest feasible swivel, bisected toward the preferred one
            prev_off = {1.0: 0.0, -1.0: 0.0}
            for off in offsets or _WARM_OFFSETS[1:]:
                first = attempt(phi_pref + off, 0, pref_branch)
                if first is not None:
                    sgn = 1.0 if off > 0.0 else -1.0
                    a, b = prev_off[sgn], off
                    for _ in range(4):
                        mid = 0.5 * (a + b)
                        fm = attempt(phi_pref + mid, 0, pref_branch)
                        if fm is None:
                            a = mid
                        else:
                            b, first = mid, fm
                    phi = phi_pref + b
                    break
                prev_off[1.0 if off >= 0.0 else -1.0] = off
            if first is None:
                return None
        q, br, b0, act_mask = first
        wm = g.w_margin
        e = phi - phi_pref      # J = e^2 + w_margin * barrier, e the swivel's offset (inlined)
        j0 = e * e + wm * b0
        h, dmax = _FD_STEP, _MAX_STEP
        for _ in range(_DESCENT_ITERS):
            if b0 == 0.0 and phi == phi_pref:
                break
            # finite differences of J on the joints with a barrier term only (the others are >= m0
            # from their limits: their terms stay 0 and they stay feasible over +-h, bar fast spins
            # near q2 = +-90 deg, which the line search below still checks on the full solution)
            act = _ACT_JOINTS[act_mask]
            e = phi - h - phi_pref
            jm = e * e + wm * partial(phi - h, br, act)
            e = phi + h - phi_pref
            jp = e * e + wm * partial(phi + h, br, act)
            if jm == math.inf and jp == math.inf:
                break
            if jm == math.inf or jp == math.inf:
                step = h if jp < j0 else (-h if jm < j0 else 0.0)
            else:
                grad = (jp - jm) / (2.0 * h)
                curv = (jp - 2.0 * j0 + jm) / (h * h)
                step = -grad / curv if curv > 0.0 else (-dmax if grad > 0.0 else dmax)
            step = max(-dmax, min(dmax, step))
            moved = False
            for _ in range(3):
                if abs(step) < 1e-6:
                    break
                at = attempt(phi + step, br)
                if at is not None:
                    e = phi + step - phi_pref
                    jt = e * e + wm * at[2]
                    if jt < j0:
                        phi, q, b0, act_mask, j0, moved = phi + step, at[0], at[2], at[3], jt, True
                        break
                step *= 0.5
            if not moved or abs(step) < 1e-4:
                break
    return q, _wrapped(phi), pe, re, frames_at(phi)


def _wrapped(phi):
    """A swivel within a turn of [-pi, pi] brought into it."""
    return phi - _TWO_PI if phi > _PI else (phi + _TWO_PI if phi < -_PI else phi)


_ACT_JOINTS = tuple(tuple(j for bit, j in zip((1, 2, 4, 8, 16, 32), (0, 1, 2, 4, 5, 6)) if mask & bit)
                    for mask in range(64))  # joints of a bit mask of the barrier-active ones


def _eval_scalar(g, k, co, so):
    """One swivel column on floats, as `_joint_rows` + `_scores`: (q (9), feasible 1, feasible 2,
    barrier 1, barrier 2), or None when the wrist is outside its limits (both branches infeasible)."""
    (uxc, uxa, uxb), (uyc, uya, uyb), (uzc, uza, uzb), (xxc, xxa, xxb), (xyc, xya, xyb), (xzc, xza, xzb), \
        (m01c, m01a, m01b), (m11c, m11a, m11b), (m21c, m21a, m21b), (m20c, m20a, m20b), (m22c, m22a, m22b) = k
    mid, hr, im0, ft = g.mid, g.hr, g.im0, g.feas_t
    m20 = m20c + m20a * co + m20b * so
    m22 = m22c + m22a * co + m22b * so
    m21 = m21c + m21a * co + m21b * so
    s = math.sqrt(m20 * m20 + m22 * m22)
    q6 = math.atan(m21 / s) if s > 0.0 else math.copysign(0.5 * _PI, m21)
    t6 = (abs(q6 - mid[5]) - hr[5]) * im0[5] + 1.0
    if not t6 <= ft:
        return None
    q7 = math.atan2(m20, m22)
    t7 = (abs(q7 - mid[6]) - hr[6]) * im0[6] + 1.0
    if not t7 <= ft:
        return None
    q5 = -math.atan2(m01c + m01a * co + m01b * so, m11c + m11a * co + m11b * so)
    t5 = (abs(q5 - mid[4]) - hr[4]) * im0[4] + 1.0
    if not t5 <= ft:
        return None
    bw = (t5 * t5 if t5 > 0.0 else 0.0) + (t6 * t6 if t6 > 0.0 else 0.0) + (t7 * t7 if t7 > 0.0 else 0.0)
    ux = uxc + uxa * co + uxb * so
    uy = uyc + uya * co + uyb * so
    uz = uzc + uza * co + uzb * so
    xx = xxc + xxa * co + xxb * so
    xy = xyc + xya * co + xyb * so
    xz = xzc + xza * co + xzb * so
    hyp2 = ux * ux + uz * uz
    hyp = math.sqrt(hyp2)
    q2 = -math.atan(uy / hyp) if hyp > 0.0 else -math.copysign(0.5 * _PI, uy)
    q1 = math.atan2(ux, -uz)
    if hyp2 * xy == 0.0:
        c1, s1 = math.cos(q1), math.sin(q1)
        q3 = math.atan2((xx * s1 - xz * c1) * -uy, xx * c1 + xz * s1)
    else:
        q3 = math.atan2(-((xx * ux + xz * uz) * uy) + hyp2 * xy, xz * ux - xx * uz)
    q1b = q1 - math.copysign(_PI, q1)
    q2b = _PI - q2
    q3b = q3 - math.copysign(_PI, q3)
    res = []
    for a_, b_, c_ in ((q1, q2, q3), (q1b, q2b, q3b)):
        ta = (abs(a_ - mid[0]) - hr[0]) * im0[0] + 1.0
        tb = (abs(b_ - mid[1]) - hr[1]) * im0[1] + 1.0
        tc = (abs(c_ - mid[2]) - hr[2]) * im0[2] + 1.0
        if ta <= ft and tb <= ft and tc <= ft:
            res.append((ta * ta if ta > 0.0 else 0.0) + (tb * tb if tb > 0.0 else 0.0)
                       + (tc * tc if tc > 0.0 else 0.0) + bw)
        else:
            res.append(None)
    return (q1, q2, q3, q1b, q2b, q3b, q5, q6, q7), res[0], res[1]


def _search_scalar(g, k, pen1, pen2):
    """`_search` (rings over the 5 deg grid, exact early stop, parabolic refinement) for one target on
    floats; k: the 11 coefficient triples with the preferred swivel absorbed. Returns (q1, q2, q3,
    q5, q6, q7) and the offset, or None when no grid swivel is feasible."""
    wm = g.w_margin
    pen_min = pen1 if pen1 < pen2 else pen2
    best_c, best_o, best_b = math.inf, 0.0, 0
    for cols, bound in _GRID_S:
        c1 = c2 = math.inf
        o1 = o2 = 0.0
        for o, co, so, d2 in cols:
            e = _eval_scalar(g, k, co, so)
            if e is None:
                continue
            if e[1] is not None:
                cc = wm * e[1] + d2
                if cc < c1:
                    c1, o1 = cc, o
            if e[2] is not None:
                cc = wm * e[2] + d2
                if cc < c2:
                    c2, o2 = cc, o
        c1 += pen1
        c2 += pen2
        ck, ok_, bk = (c2, o2, 1) if c2 < c1 else (c1, o1, 0)
        if ck < best_c:
            best_c, best_o, best_b = ck, ok_, bk
        if bound == math.inf or best_c < bound + pen_min:
            break
    if best_c == math.inf:
        return None
    o, br = best_o, best_b
    pen = pen2 if br else pen1
    h = _GRID_STEP

    def cost_at(x):
        e = _eval_scalar(g, k, math.cos(x), math.sin(x))
        if e is None or e[1 + br] is None:
            return math.inf, e
        return x * x + wm * e[1 + br] + pen, e

    _, e0 = cost_at(o)
    q = e0[0]
    cm, _ = cost_at(o - h)
    cp, _ = cost_at(o + h)
    if cm != math.inf and cp != math.inf:
        den = cm - 2.0 * best_c + cp
        if den > 0.0:
            delta = 0.5 * h * (cm - cp) / den
            delta = -0.5 * h if delta < -0.5 * h else (0.5 * h if delta > 0.5 * h else delta)
            ct, et = cost_at(o + delta)
            if ct < best_c:
                q, o = et[0], o + delta
    if br:
        return (q[3], q[4], q[5], q[6], q[7], q[8]), o
    return (q[0], q[1], q[2], q[6], q[7], q[8]), o
