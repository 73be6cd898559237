"""Bounded-cost arm IK for one target the analytic swivel search has no answer for (core.arm_ik).

Out of reach, beyond the wrist's limits, at the shoulder's gimbal, behind the back: where no swivel
puts all seven joints inside their limits, a fixed number of task-priority SR-inverse steps on
Python floats, from the previous frame's answer (warm) or a bent-arm rest (cold). Position first,
orientation in what position leaves free (Nakamura, Hanafusa & Yoshikawa 1987; Chiaverini 1997):

    dq = J_p* e_p + B* (e_r - J_r J_p* e_p),   B = J_r (I - J_p^+ J_p),
    J* = J^T (J J^T + lam I)^-1                 (3 x 3 systems only, in closed form)

(the projector nearly undamped, lam_n = 1e-8: a damped one lets the orientation task leak into
the position task's space and stalls the hand short of a target it could reach).

e_p = p_t - tip, e_r = log(R_t R^T) (world rotation vector), each clamped (|e_p| <= 0.15 m,
|e_r| <= 0.6 rad) so a far target gives a bounded step toward it; lam_p, lam_r constant, so the
straight arm pointing at a target beyond reach is a fixed point, not a singularity. A joint at a
limit whose step points outward is frozen (its column zeroed) and the step recomputed; the step is
scaled down to at most 0.1 rad in any joint, so the arm moves at a bounded speed. The best
iterate (position error, then orientation) is kept: the answer is bounded now and converges over
the following frames from its warm start, continuous in the target (no elbow flip).
"""

from __future__ import annotations

import math

from .arm_swivel import _S, _basis

# (axis index, sign) of each joint of the right arm in its moving frame (core.arm.RIGHT_AXES)
_AXES = ((1, -1.0), (0, -1.0), (2, 1.0), (1, -1.0), (2, 1.0), (0, 1.0), (1, -1.0))
_LAM_P = 2.5e-3   # m^2: damping of the position task (singular values below ~5 cm are damped)
_LAM_R = 1e-2     # damping of the orientation task
_LAM_N = 1e-8     # m^2: regularisation of the position task's null-space projector
_MAX_EP = 0.15    # m: largest position error one step aims at
_MAX_ER = 0.6     # rad: largest orientation error one step aims at
_MAX_DQ = 0.1     # rad: largest joint change of one step (2 steps a live frame: <= 11.5 deg a frame)
_COLD_SEED = (0.4, 0.3, 0.0, 1.2, 0.0, 0.0, 0.0)  # a bent arm in front, no previous answer


def _solve3(a, b, lam):
    """(A + lam I)^-1 b for a symmetric 3 x 3 A given as (a00, a01, a02, a11, a12, a22), b (3)."""
    a00, a01, a02, a11, a12, a22 = a
    a00 += lam
    a11 += lam
    a22 += lam
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    b0, b1, b2 = b
    k = 1.0 / det
    return ((c00 * b0 + c01 * b1 + c02 * b2) * k, (c01 * b0 + c11 * b1 + c12 * b2) * k,
            (c02 * b0 + c12 * b1 + c22 * b2) * k)


def _priority_step(jv, jw, ep, er):
    """dq = J_p* e_p + B* (e_r - J_r J_p* e_p), B = J_r - (J_r J_p^T)(J_p J_p^T + lam_n)^-1 J_p, from
    the Jacobian's columns: linear jv (7 x 3), angular jw (7 x 3)."""
    a00 = a01 = a02 = a11 = a12 = a22 = 0.0
    c00 = c01 = c02 = c10 = c11 = c12 = c20 = c21 = c22 = 0.0     # C = J_r J_p^T
    for (vx, vy, vz), (wx, wy, wz) in zip(jv, jw):
        a00 += vx * vx
        a01 += vx * vy
        a02 += vx * vz
        a11 += vy * vy
        a12 += vy * vz
        a22 += vz * vz
        c00 += wx * vx
        c01 += wx * vy
        c02 += wx * vz
        c10 += wy * vx
        c11 += wy * vy
        c12 += wy * vz
        c20 += wz * vx
        c21 += wz * vy
        c22 += wz * vz
    a = (a00, a01, a02, a11, a12, a22)
    y0, y1, y2 = _solve3(a, ep, _LAM_P)
    dq = [vx * y0 + vy * y1 + vz * y2 for vx, vy, vz in jv]
    # the projector I - J_p^+ J_p nearly undamped: a damped one would let the orientation task leak
    # into the position task's space and stall the position short of the target
    d0, d1, d2 = (_solve3(a, (c00, c01, c02), _LAM_N), _solve3(a, (c10, c11, c12), _LAM_N),
                  _solve3(a, (c20, c21, c22), _LAM_N))
    r0, r1, r2 = er
    b = []
    b00 = b01 = b02 = b11 = b12 = b22 = 0.0
    for (vx, vy, vz), (wx, wy, wz), dqi in zip(jv, jw, dq):
        r0 -= wx * dqi
        r1 -= wy * dqi
        r2 -= wz * dqi
        bx = wx - (d0[0] * vx + d0[1] * vy + d0[2] * vz)
        by = wy - (d1[0] * vx + d1[1] * vy + d1[2] * vz)
        bz = wz - (d2[0] * vx + d2[1] * vy + d2[2] * vz)
        b.append((bx, by, bz))
        b00 += bx * bx
        b01 += bx * by
        b02 += bx * bz
        b11 += by * by
        b12 += by * bz
        b22 += bz * bz
    z0, z1, z2 = _solve3((b00, b01, b02, b11, b12, b22), (r0, r1, r2), _LAM_R)
    return [dqi + bx * z0 + by * z1 + bz * z2 for dqi, (bx, by, bz) in zip(dq, b)]


def fk_axes(g, q):
    """Right-arm FK on floats: (joint axes z_i in the shoulder frame (7 x 3), elbow, wrist, tip,
    the hand frame's columns (x, y, z), and the upper arm's and forearm's frame columns)."""
    U, Fo, H = g.U, g.F, g.H
    X, Y, Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
    axes = []
    elbow = wrist = None
    for i, (k, sg) in enumerate(_AXES):
        th = sg * q[i]
        c, s = math.cos(th), math.sin(th)
        if k == 0:
            axes.append((sg * X[0], sg * X[1], sg * X[2]))
            Y, Z = ((c * Y[0] + s * Z[0], c * Y[1] + s * Z[1], c * Y[2] + s * Z[2]),
                    (c * Z[0] - s * Y[0], c * Z[1] - s * Y[1], c * Z[2] - s * Y[2]))
        elif k == 1:
            axes.append((sg * Y[0], sg * Y[1], sg * Y[2]))
            X, Z = ((c * X[0] - s * Z[0], c * X[1] - s * Z[1], c * X[2] - s * Z[2]),
                    (s * X[0] + c * Z[0], s * X[1] + c * Z[1], s * X[2] + c * Z[2]))
        else:
            axes.append((sg * Z[0], sg * Z[1], sg * Z[2]))
            X, Y = ((c * X[0] + s * Y[0], c * X[1] + s * Y[1], c * X[2] + s * Y[2]),
                    (c * Y[0] - s * X[0], c * Y[1] - s * X[1], c * Y[2] - s * X[2]))
        if i == 2:
            elbow = (-U * Z[0], -U * Z[1], -U * Z[2])
            upper = (X, Y, Z)
        elif i == 3:
            wrist = (elbow[0] - Fo * Z[0], elbow[1] - Fo * Z[1], elbow[2] - Fo * Z[2])
            fore = (X, Y, Z)
    tip = (wrist[0] - H * Z[0], wrist[1] - H * Z[1], wrist[2] - H * Z[2])
    return axes, elbow, wrist, tip, (X, Y, Z), (upper, fore)


def _rot_error(rt, cols):
    """log(R_t R^T) as a rotation vector (world frame); R given by its columns."""
    X, Y, Z = cols
    # E = R_t R^T: E_ab = sum_k rt[a][k] R[b][k], R[b][k] the b-th component of column k
    e = [[rt[3 * a] * X[b] + rt[3 * a + 1] * Y[b] + rt[3 * a + 2] * Z[b] for b in range(3)] for a in range(3)]
    vx, vy, vz = 0.5 * (e[2][1] - e[1][2]), 0.5 * (e[0][2] - e[2][0]), 0.5 * (e[1][0] - e[0][1])
    ce = 0.5 * (e[0][0] + e[1][1] + e[2][2] - 1.0)
    ce = 1.0 if ce > 1.0 else (-1.0 if ce < -1.0 else ce)
    ang = math.acos(ce)
    sn = math.sqrt(vx * vx + vy * vy + vz * vz)
    if ang < 1e-6:
        return (vx, vy, vz), ang
    if sn > 1e-6 and ce > -0.99:
        k = ang / sn
        return (vx * k, vy * k, vz * k), ang
    # near a half turn: the axis from the largest diagonal entry of (E + I) / 2 = a a^T (1 - c) + c I
    d = [max((e[i][i] - ce) / (1.0 - ce), 0.0) for i in range(3)]
    i = max(range(3), key=d.__getitem__)
    a = [0.0, 0.0, 0.0]
    a[i] = math.sqrt(d[i])
    for j in range(3):
        if j != i:
            a[j] = 0.5 * (e[i][j] + e[j][i]) / ((1.0 - ce) * a[i])
    if a[0] * vx + a[1] * vy + a[2] * vz < 0.0:
        a = [-a[0], -a[1], -a[2]]
    n = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    return (a[0] * ang / n, a[1] * ang / n, a[2] * ang / n), ang


def bounded_solve(g, p, rt, q0, iters, straight=False):
    """At most `iters` task-priority SR-inverse steps (module docstring) toward the tip target p (3),
    rt (row-major 9) of the right arm from q0 (7 floats inside the limits, or None: a bent-arm
    rest). `straight`: the tip target is beyond reach, so no step bends the elbow further (with the
    shoulder on a limit face, bending it swings the tip a little nearer the target, and the arm
    would settle crooked there and carry the bend on when it leaves the limit). Returns (q (7),
    pos_err, rot_err) of the best iterate, q inside the limits; whether the steps stalled: the
    last one cut the error (position, else orientation) by less than a fifth, a limit corner or the
    best the limits allow rather than convergence still under way; the best iterate's swivel and
    its upper arm's, forearm's and hand's frames (row-major 9-tuples)."""
    lo, hi = g.lo, g.hi
    q = list(_COLD_SEED if q0 is None else q0)
    q = [lo[j] if v < lo[j] else (hi[j] if v > hi[j] else v) for j, v in enumerate(q)]
    best = None
    prev = None
    stalled = False
    for it in range(iters + 1):
        axes, elbow, wrist, tip, cols, segs = fk_axes(g, q)
        ex, ey, ez = p[0] - tip[0], p[1] - tip[1], p[2] - tip[2]
        pe = math.sqrt(ex * ex + ey * ey + ez * ez)
        er, re = _rot_error(rt, cols)
        score = (pe, re) if pe > 1e-4 else (0.0, re)   # position first; within 0.1 mm, orientation
        if best is None or score < best[0]:
            best = (score, tuple(q), pe, re, wrist, segs + (cols,))
        if prev is not None:
            stalled = (score[0] > 0.8 * prev[0]) if prev[0] > 0.0 else (score[1] > 0.8 * prev[1])
        prev = score
        if it == iters or (pe < 1e-5 and re < 1e-5):
            break
        if pe > _MAX_EP:
            k = _MAX_EP / pe
            ex, ey, ez = ex * k, ey * k, ez * k
        if re > _MAX_ER:
            k = _MAX_ER / re
            er = (er[0] * k, er[1] * k, er[2] * k)
        # Jacobian columns: linear z_i x (tip - o_i), angular z_i
        jv = []
        for i, (zx, zy, zz) in enumerate(axes):
            o = (0.0, 0.0, 0.0) if i < 3 else (elbow if i == 3 else wrist)
            lx, ly, lz = tip[0] - o[0], tip[1] - o[1], tip[2] - o[2]
            jv.append((zy * lz - zz * ly, zz * lx - zx * lz, zx * ly - zy * lx))
        # joints at a limit the position error pushes further out are frozen before the step (their
        # columns zeroed), and any other the step would push out, after it (the step recomputed)
        frozen = [i for i in range(7) if (q[i] <= lo[i] or q[i] >= hi[i]) and
                  (jv[i][0] * ex + jv[i][1] * ey + jv[i][2] * ez) * (1.0 if q[i] >= hi[i] else -1.0) > 0.0]
        zero = (0.0, 0.0, 0.0)
        for _ in range(2):
            if frozen:
                dq = _priority_step([zero if i in frozen else v for i, v in enumerate(jv)],
                                    [zero if i in frozen else v for i, v in enumerate(axes)], (ex, ey, ez), er)
            else:
                dq = _priority_step(jv, axes, (ex, ey, ez), er)
            out = [i for i in range(7) if i not in frozen and
                   ((q[i] <= lo[i] and dq[i] < 0.0) or (q[i] >= hi[i] and dq[i] > 0.0) or
                    (i == 3 and straight and dq[i] > 0.0))]
            if not out:
                break
            frozen += out
        big = max(abs(v) for v in dq)
        k = _MAX_DQ / big if big > _MAX_DQ else 1.0   # a bounded joint step (the direction kept)
        for i in range(7):
            v = q[i] + k * dq[i]
            q[i] = lo[i] if v < lo[i] else (hi[i] if v > hi[i] else v)
    _, qb, pe, re, wrist, segs = best
    frames = tuple((x[0], y[0], z[0], x[1], y[1], z[1], x[2], y[2], z[2]) for x, y, z in segs)
    return qb, pe, re, stalled, _swivel(qb, wrist), frames


def swivel_of(g, q):
    """The swivel angle of the right arm at q: the elbow direction in the swivel basis of the wrist
    direction (core.arm_ik's docstring)."""
    return _swivel(q, fk_axes(g, q)[2])


def _swivel(q, wrist):
    """`swivel_of` with the arm's wrist position known."""
    q1, q2 = q[0], q[1]
    c2 = math.cos(q2)
    ux, uy, uz = math.sin(q1) * c2, -math.sin(q2), -math.cos(q1) * c2
    d = math.sqrt(wrist[0] ** 2 + wrist[1] ** 2 + wrist[2] ** 2)
    nx, ny, nz = (wrist[0] / d, wrist[1] / d, wrist[2] / d) if d > 1e-12 else (0.0, 0.0, -1.0)
    ax, ay, az, bx, by, bz = _basis(_S, nx, ny, nz)
    return math.atan2(ux * bx + uy * by + uz * bz, ux * ax + uy * ay + uz * az)
