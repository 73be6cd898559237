"""Batched swivel search of core.arm_ik: coefficients, joint angles and costs of candidate swivels.

Every swivel quantity is C + A cos phi + B sin phi with per-target coefficients (`_coeff_array`,
(11, M, 3)), so a ring of candidate offsets o from the preferred swivel costs one small matrix product
[C A B] [1; cos o; sin o], then the arctangents (`_joint_rows`) and the limit margins (`_scores`).
`_search` evaluates the rings in growing |offset| -- a target stops after the ring where its best J
is below every later ring's offset^2, so the pick is the whole grid's -- and refines the 5 deg grid
(`_GRID`) by one parabolic step; `_ZERO` is the preferred swivel alone, `_FINE` the 0.5 deg grid,
`_LOCAL` a 0.0025 deg grid about the shoulder's gimbal (`_gimbal_offset`), `_NARROW` one about the
fine grid's least violating point (a feasible interval near a corner of the limits can lie between
two fine grid points).
"""

from __future__ import annotations

import math

import numpy as np

from .arm_swivel import _PI, _TWO_PI, _scalar_coeffs


class _Ring:
    """A set of swivel offsets evaluated together: T = [1; cos o; sin o] (3, C), o^2, and the least
    o^2 of every later ring (the search stops for a target once its best cost is below it)."""

    def __init__(self, offsets, bound_next):
        self.off = np.asarray(offsets, float)
        self.T = np.stack([np.ones_like(self.off), np.cos(self.off), np.sin(self.off)])
        self.d2 = self.off * self.off
        self.bound_next = bound_next


def _rings(offsets, edges_deg):
    """Split `offsets` into rings by |o| (ascending, the negative one first at equal |o|)."""
    o = np.asarray(offsets, float)
    o = o[np.lexsort((o, np.abs(o)))]
    cuts = [0] + [int(np.searchsorted(np.abs(o), math.radians(e), side="right")) for e in edges_deg] + [o.size]
    parts = [o[a:b] for a, b in zip(cuts[:-1], cuts[1:]) if b > a]
    return tuple(_Ring(p, (parts[i + 1][0] ** 2 if i + 1 < len(parts) else math.inf)) for i, p in enumerate(parts))


_GRID_STEP = math.radians(5.0)
_FAR = 10.0  # rad: pushes an angle outside every limit
_GRID = _rings(np.radians(np.arange(-180.0, 180.0, 5.0)), (20.0, 40.0, 60.0, 90.0, 130.0))  # the cold search (parabolic refinement)
_FINE = _rings(np.radians(np.arange(-180.0, 180.0, 0.5)), ())
_ZERO = _rings(np.zeros(1), ())
# about one swivel (`_gimbal_offset`), 0.0025 deg apart
_LOCAL = _rings(np.radians(np.arange(-0.25, 0.25 + 1e-9, 0.0025)), ())
# about the fine grid's least violating point, over both its neighbouring steps, 0.0025 deg apart, where
# that point is less than _NARROW_VIOL (rad, summed over the joints) outside the limits: one within
# 0.25 deg of a feasible interval is less, unless a joint turns over ten times as fast as the swivel
_NARROW = _rings(np.radians(np.arange(-0.5, 0.5 + 1e-9, 0.0025)), ())
_NARROW_VIOL = 0.05


_BLAS_MNK = 1 << 18  # largest m n k of one product: OpenBLAS runs larger ones on its threads


def _at_swivels(K, T):
    """Swivel quantities (11, M, C) of coefficients K (11, M, 3) at the swivels T = [1; cos o;
    sin o] (3, C): one matrix product per block of rows small enough for OpenBLAS to keep it on
    the calling thread (beyond ~2^19 multiply-adds it splits a product over threads that then
    spin-wait: ~20 times the time of the one-thread product on a loaded two-core machine)."""
    rows = K.reshape(-1, 3)
    out = np.empty((rows.shape[0], T.shape[1]))
    step = max(1, _BLAS_MNK // (3 * T.shape[1]))
    for a in range(0, rows.shape[0], step):
        np.matmul(rows[a:a + step], T, out=out[a:a + step])
    return out.reshape(K.shape[0], K.shape[1], T.shape[1])


def _gimbal_offset(K):
    """Per target, the swivel offset (M,) where the upper arm passes closest to the shoulder's
    gimbal (q2 = 90 deg: u = -z_s nearest (0, -1, 0), ux^2 + uz^2 least), to ~0.01 deg: the least
    on the fine grid, then on a 0.01 deg grid about it. There q1 and q3 sweep through their ranges
    within a fraction of a degree of swivel, so a feasible interval can lie between grid points."""
    def least(offsets):                     # offsets (M, C) -> the one with the least ux^2 + uz^2
        co, so = np.cos(offsets), np.sin(offsets)
        ux = K[0, :, 0:1] + K[0, :, 1:2] * co + K[0, :, 2:3] * so
        uz = K[2, :, 0:1] + K[2, :, 1:2] * co + K[2, :, 2:3] * so
        return offsets[np.arange(offsets.shape[0]), np.argmin(ux * ux + uz * uz, axis=1)]
    m = K.shape[1]
    o = least(np.broadcast_to(np.concatenate([r.off for r in _FINE]), (m, sum(r.off.size for r in _FINE))))
    return least(o[:, None] + np.radians(np.arange(-0.5, 0.5 + 1e-9, 0.01)))


def _shoulder_off_limits(g, K, tol=1e-9):
    """Targets (M,) no swivel can meet because, on each shoulder branch, q1 or q2 lies outside its
    limits at every swivel (a proof, no search: the grid would find no feasible swivel there).

    The upper arm u = C + A cos o + B sin o (K's first three rows) traces a circle on the unit
    sphere, the rim of a cap of angular radius eps = atan2(|A|, |C|) about C / |C|. q2 = -asin(u_y)
    spans -asin(C_y -+ hypot(A_y, B_y)) (branch 2: pi - q2). q1 = atan2(u_x, -u_z), the longitude
    about the y axis, spans q1(C) -+ delta, sin delta = sin eps / sin theta (theta the cap centre's
    angle from the nearer of +-y), where the cap leaves both poles out (branch 2: q1 + pi)."""
    lo, hi = g.lo, g.hi
    cx, cy, cz = K[0, :, 0], K[1, :, 0], K[2, :, 0]
    s_lo = -cy - np.hypot(K[1, :, 1], K[1, :, 2])          # sin q2 = -u_y over the swivels
    s_hi = s_lo + 2.0 * np.hypot(K[1, :, 1], K[1, :, 2])
    eps = np.arctan2(np.sqrt(np.sum(K[0:3, :, 1] ** 2, axis=0)), np.sqrt(cx * cx + cy * cy + cz * cz))
    theta = np.arctan2(np.hypot(cx, cz), np.abs(cy))
    capped = eps < theta
    delta = np.arcsin(np.minimum(np.sin(eps) / np.where(capped, np.sin(theta), 1.0), 1.0))
    q1c = np.arctan2(cx, -cz)
    l1, h1 = max(lo[0], -_PI), min(hi[0], _PI)              # q1 is an atan2 value: an arc of (-pi, pi]
    m1, w1 = 0.5 * (l1 + h1), 0.5 * (h1 - l1)
    proven = np.ones(K.shape[1], dtype=bool)
    # q2 of branch 1 lies in [-pi/2, pi/2]; branch 2's is pi - q2, so q2 in [pi - hi, pi - lo]
    for q2_lo, q2_hi, q1_shift in ((lo[1], hi[1], 0.0), (_PI - hi[1], _PI - lo[1], _PI)):
        a, b = max(q2_lo, -0.5 * _PI), min(q2_hi, 0.5 * _PI)
        if a > b:
            continue                                        # this branch is never feasible
        miss2 = (s_hi < math.sin(a) - tol) | (s_lo > math.sin(b) + tol)
        miss1 = capped & (np.abs((q1c + q1_shift - m1 + _PI) % _TWO_PI - _PI) > w1 + delta + tol)
        proven &= miss1 | miss2
    return proven


def _coeff_array(g, n, basis, c, r, cq4, sq4, rt, phi_pref=None):
    """(11, M, 3) coefficients (C, A, B) of the swivel quantities of `_scalar_coeffs` (each
    C + A cos phi + B sin phi), numpy. With phi_pref (M,) absorbed: C + A' cos o + B' sin o at
    phi = phi_pref + o (A' = A cos p + B sin p, B' = B cos p - A sin p)."""
    t = _scalar_coeffs(g, n, basis, c, r, cq4, sq4, rt)
    K = np.empty((11, c.shape[0], 3))
    for i, trip in enumerate(t):
        K[i, :, 0], K[i, :, 1], K[i, :, 2] = trip
    if phi_pref is not None and np.any(phi_pref != 0.0):
        _absorb(K, phi_pref)
    return K


def _absorb(K, phi_pref):
    cp, sp = np.cos(phi_pref), np.sin(phi_pref)
    A = K[:, :, 1].copy()
    B = K[:, :, 2]
    K[:, :, 1] = A * cp + B * sp
    K[:, :, 2] = B * cp - A * sp


def _joint_rows(V, exact=False):
    """Swivel quantities V (11, M, C) -> joint angles (9, M, C): q1, q2, q3 (branch 1), q1b, q2b,
    q3b (branch 2), q5, q6, q7. q6 and q2 have a non-negative cosine argument: arctan of the ratio.
    Unless `exact`, q5, q7 and q3 / q3b (whose limits lie inside +-90 deg) are arctan of the ratio
    too, pushed _FAR outside the limits where the cosine argument has the wrong sign (so feasibility
    and barrier are unchanged; the fallback's violation distances need `exact`)."""
    ux, uy, uz, xx, xy, xz, m01, m11, m21, m20, m22 = V
    Q = np.empty((9,) + ux.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = m20 * m20
        s += m22 * m22
        np.sqrt(s, out=s)
        np.divide(m21, s, out=s)
        np.arctan(s, out=Q[7])
        h = ux * ux
        h += uz * uz
        np.sqrt(h, out=h)
        np.divide(uy, h, out=h)
        np.arctan(h, out=h)
        np.negative(h, out=Q[1])
        if exact:
            np.arctan2(m20, m22, out=Q[8])
            np.arctan2(m01, m11, out=Q[6])
            np.negative(Q[6], out=Q[6])
        else:
            np.divide(m20, m22, out=Q[8])
            np.arctan(Q[8], out=Q[8])
            np.add(Q[8], _FAR, out=Q[8], where=m22 <= 0.0)
            np.divide(m01, m11, out=Q[6])
            np.arctan(Q[6], out=Q[6])
            np.negative(Q[6], out=Q[6])
            np.add(Q[6], _FAR, out=Q[6], where=m11 <= 0.0)
        if exact:
            np.negative(uz, out=h)
            np.arctan2(ux, h, out=Q[0])
        else:  # half-angle form: q1 = 2 atan(u_x / (hypot(u_x, u_z) - u_z))
            np.multiply(ux, ux, out=h)
            h += uz * uz
            np.sqrt(h, out=h)
            h -= uz
            np.divide(ux, h, out=Q[0])
            np.arctan(Q[0], out=Q[0])
            Q[0] *= 2.0
            np.copyto(Q[0], _PI, where=h == 0.0)  # u_x = 0, u_z > 0: q1 = pi (0 / 0 above)
        # q3 = atan2(x_s . Y, x_s . X) (X, Y: R1 R2's axes), both multiplied by hypot(u_x, u_z) >= 0;
        # the numerator is not simplified with x_s . u = 0 (that would lose precision near q2 = +-90 deg)
        np.multiply(xz, ux, out=h)
        h -= xx * uz
        num = xx * ux
        num += xz * uz
        num *= uy
        np.negative(num, out=num)
        hy2 = ux * ux
        hy2 += uz * uz
        hy2 *= xy
        num += hy2
        if exact:
            np.arctan2(num, h, out=Q[2])
            np.copysign(_PI, Q[2], out=Q[5])
            np.subtract(Q[2], Q[5], out=Q[5])
        else:
            np.divide(num, h, out=num)
            np.arctan(num, out=Q[2])
            Q[5] = Q[2]
            np.add(Q[2], _FAR, out=Q[2], where=h <= 0.0)
            np.add(Q[5], _FAR, out=Q[5], where=h > 0.0)
    gimbal = hy2 == 0.0
    if gimbal.any():  # u_x = u_z = 0 exactly (q2 = +-90 deg, e.g. a straight arm): X, Y from q1 itself
        q1g, s2 = Q[0][gimbal], -uy[gimbal]
        c1, s1 = np.cos(q1g), np.sin(q1g)
        q3g = np.arctan2((xx[gimbal] * s1 - xz[gimbal] * c1) * s2, xx[gimbal] * c1 + xz[gimbal] * s1)
        Q[2][gimbal] = q3g
        Q[5][gimbal] = q3g - np.copysign(_PI, q3g)
    np.copysign(_PI, Q[0], out=Q[3])
    np.subtract(Q[0], Q[3], out=Q[3])
    np.subtract(_PI, Q[1], out=Q[4])
    return Q


def _scores(g, Q):
    """Joint angles (9, M, C) -> (feasible, barrier), each (2, M, C), of both branches.
    t_j = 1 - m_j / m0_j with m_j = half range - |q_j - mid| the margin to the nearer limit:
    feasible iff every t_j <= 1, barrier = sum_j max(t_j, 0)^2."""
    t = Q - g.mid9
    np.abs(t, out=t)
    t -= g.hr9
    t *= g.im9
    t += 1.0
    tw = np.maximum(np.maximum(t[6], t[7]), t[8])
    feas = np.empty((2,) + tw.shape, dtype=bool)
    np.less_equal(np.maximum(np.maximum(np.maximum(t[0], t[1]), t[2]), tw), g.feas_t, out=feas[0])
    np.less_equal(np.maximum(np.maximum(np.maximum(t[3], t[4]), t[5]), tw), g.feas_t, out=feas[1])
    np.maximum(t, 0.0, out=t)
    t *= t
    bw = t[6] + t[7] + t[8]
    bar = np.empty((2,) + tw.shape)
    np.add(t[0] + t[1] + t[2], bw, out=bar[0])
    np.add(t[3] + t[4] + t[5], bw, out=bar[1])
    return feas, bar


def _violation_rows(g, Q):
    """Sum of the distances outside the limits (2, M, C) of both branches (the fallback pick)."""
    v = np.maximum(np.abs(Q - g.mid9) - g.hr9, 0.0)
    vw = v[6] + v[7] + v[8]
    return np.stack([v[0] + v[1] + v[2] + vw, v[3] + v[4] + v[5] + vw])


def _eval_at(g, K, off):
    """Joint angles (9, M, C'), feasibility and barrier (2, M, C') at per-target offsets off (M, C')."""
    co, so = np.cos(off), np.sin(off)
    V = K[:, :, 0:1] + K[:, :, 1:2] * co + K[:, :, 2:3] * so
    Q = _joint_rows(V, exact=True)  # few columns; the fallback picks need true angles
    feas, bar = _scores(g, Q)
    return Q, feas, bar


def _wrist_violation(g, K, off):
    """The wrist's distance outside its limits (q5, q6, q7 summed, exact angles) at offsets off (M,)."""
    Q, _, _ = _eval_at(g, K, off[:, None])
    return np.sum(np.maximum(np.abs(Q[6:, :, 0] - g.mid9[6:, :, 0]) - g.hr9[6:, :, 0], 0.0), axis=0)


def _search(g, K, phi_pref, pen, rings, refine=False, need_margin=False, fallback=None):
    """Candidate swivels phi_pref + o, o over `rings` (both branches): the feasible one of least cost
    J = o^2 + w_margin * barrier + branch penalty (see _MARGIN), else the least violating. A target
    stops after the ring where its best J is below every later ring's o^2 (so the answer is that of
    the whole grid). refine: one parabolic step on J about the pick (uniform 5 deg grid).

    K (11, M, 3) coefficients with phi_pref absorbed; pen (M, 2). Returns q (M, 7) without q4 (the
    4th column is left 0), phi (M,), feasible (M,), violation (M,) (0 where feasible). need_margin:
    count as feasible only picks with zero barrier (the fast first stage). fallback (M,) bool: the
    targets whose least violating pick is wanted where none is feasible (default all; the others
    get violation inf, their answer replaced by the caller: the grid's second pass over every swivel
    is the costly part for targets no swivel meets)."""
    M = K.shape[1]
    wm = g.w_margin
    best_c = np.full(M, np.inf)
    best_o = np.zeros(M)
    best_b = np.zeros(M, dtype=np.intp)
    pen_min = pen.min(axis=1)
    act = None  # None: all targets
    for ring in rings:
        Ka = K if act is None else K[:, act]
        m = Ka.shape[1]
        V = _at_swivels(Ka, ring.T)
        feas, bar = _scores(g, _joint_rows(V, g.wide))
        bar *= wm
        bar += ring.d2
        np.putmask(bar, ~feas, np.inf)
        pa = pen if act is None else pen[act]
        k1 = np.argmin(bar[0], axis=1)
        k2 = np.argmin(bar[1], axis=1)
        rr = np.arange(m)
        c1 = bar[0, rr, k1] + pa[:, 0]
        c2 = bar[1, rr, k2] + pa[:, 1]
        b2 = c2 < c1
        ck = np.where(b2, c2, c1)
        kk = np.where(b2, k2, k1)
        idx = rr if act is None else act
        up = ck < best_c[idx]
        iu = idx[up]
        best_c[iu], best_o[iu], best_b[iu] = ck[up], ring.off[kk[up]], b2[up]
        if ring.bound_next == math.inf:
            break
        cont = ~(best_c[idx] < ring.bound_next + pen_min[idx])
        act = idx[cont]
        if act.size == 0:
            break
    ok = np.isfinite(best_c)
    o, br = best_o, best_b
    viol = np.zeros(M)
    viol[~ok] = np.inf
    nf = np.flatnonzero(~ok if fallback is None else ~ok & fallback)
    if nf.size:  # least violating over the whole grid
        offs = np.concatenate([ring.off for ring in rings])
        Kf = K[:, nf]
        V = _at_swivels(Kf, np.concatenate([ring.T for ring in rings], axis=1))
        vs = _violation_rows(g, _joint_rows(V, exact=True)) + 1e-6 * offs * offs
        vs = np.concatenate([vs[0], vs[1]], axis=1)
        kv = np.argmin(vs, axis=1)
        viol[nf] = vs[np.arange(nf.size), kv]
        o[nf], br[nf] = offs[kv % offs.size], kv // offs.size
    rows = np.arange(M)
    if refine and ok.any():
        h = _GRID_STEP
        o3 = np.stack([o, o - h, o + h], axis=1)
        Q3, f3, b3 = _eval_at(g, K, o3)
        fb, bb = f3[br, rows], b3[br, rows]  # (M, 3)
        c3 = np.where(fb, o3 * o3 + wm * bb + pen[rows, br][:, None], np.inf)
        fin = ok & np.isfinite(c3[:, 1]) & np.isfinite(c3[:, 2])
        c0, cm, cp = (np.where(fin, x, 0.0) for x in (best_c, c3[:, 1], c3[:, 2]))
        den = cm - 2.0 * c0 + cp
        good = fin & (den > 0.0)
        q = Q3[:, :, 0]
        if need_margin:
            ok &= bb[:, 0] == 0.0
        if good.any():
            ig = np.flatnonzero(good)
            delta = np.clip(0.5 * h * (cm[ig] - cp[ig]) / den[ig], -0.5 * h, 0.5 * h)
            ot = o[ig] + delta
            Qt, ft, bt = _eval_at(g, K[:, ig], ot[:, None])
            bri = br[ig]
            r_ = np.arange(ig.size)
            ct = ot * ot + wm * bt[bri, r_, 0] + pen[ig, bri]
            acc = ft[bri, r_, 0] & (ct < c0[ig])
            ia = ig[acc]
            q[:, ia] = Qt[:, acc, 0]
            o[ia] = ot[acc]
    else:
        Q1, f1, b1 = _eval_at(g, K, o[:, None])
        q = Q1[:, :, 0]
        if need_margin:
            ok &= b1[br, rows, 0] == 0.0
    phi = phi_pref + o
    phi = (phi + _PI) % _TWO_PI - _PI
    return _branch_q(q, br == 1), phi, ok, viol


def _branch_q(q, b2):
    """Joint rows (9, M) of both branches at the picks -> q (M, 7) of the picked branch (b2: the
    second), q4 left 0."""
    out = np.empty((q.shape[1], 7))
    out[:, 0] = np.where(b2, q[3], q[0])
    out[:, 1] = np.where(b2, q[4], q[1])
    out[:, 2] = np.where(b2, q[5], q[2])
    out[:, 3] = 0.0
    out[:, 4:] = q[6:].T
    return out


_NEAR = np.radians(np.arange(-2.5, 2.5 + 1e-9, 0.5))   # the fine grid's points about one 5 deg grid point


_NEAR_GIMBAL_UY = math.cos(math.radians(17.5))  # |u_y| beyond: the upper arm within 17.5 deg of the gimbal


def _grid_violation(g, K, gimbal):
    """Per target (M,) and 5 deg grid offset (`_GRID`, rings' order) the distance outside the limits
    (exact angles), summed over the joints, the least of the two branches; over the wrist's joints
    alone at the grid points where the upper arm of a target that comes near the gimbal (`gimbal`
    (M,)) is within 17.5 deg of it, where the shoulder's angles sweep through their ranges between
    grid points but the wrist's do not. The upper arm turns at most as fast as the swivel, so within
    2.5 deg of a grid point further from the gimbal it stays over 15 deg away: there the shoulder's
    angles turn as slowly as on a target that never comes near it. (M, C)."""
    T = np.concatenate([ring.T for ring in _GRID], axis=1)
    V = _at_swivels(K, T)
    v = np.maximum(np.abs(_joint_rows(V, exact=True) - g.mid9) - g.hr9, 0.0)
    wrist = v[6] + v[7] + v[8]
    whole = np.minimum(v[0] + v[1] + v[2], v[3] + v[4] + v[5]) + wrist
    return np.where(gimbal[:, None] & (np.abs(V[1]) > _NEAR_GIMBAL_UY), wrist, whole)


def _search_fine(g, K, phi_pref, pen, gimbal, viol_max):
    """The fine grid (`_FINE`, feasible picks only) at its points within 2.5 deg of the 5 deg grid
    points less than `viol_max` outside the limits (`_grid_violation`: the wrist's alone where the
    upper arm comes near the gimbal, `gimbal` (M,)): the joint angles counted there turn at most a
    few times as fast as the swivel, so no feasible swivel lies within 2.5 deg of a grid point
    further outside (the argument by which the fine grid skips whole targets). Returns as `_search`,
    and the offset (M,) of the least violating point searched where none is feasible and it is less
    than `_NARROW_VIOL` outside (nan elsewhere)."""
    M = K.shape[1]
    out, phi = np.zeros((M, 7)), phi_pref.copy()
    ok, viol, near = np.zeros(M, dtype=bool), np.full(M, np.inf), np.full(M, np.nan)
    sel = _grid_violation(g, K, gimbal) < viol_max
    cnt = sel.sum(axis=1)
    idx = np.flatnonzero(cnt)
    if idx.size:
        rows, cols = np.nonzero(sel[idx])           # by target, then in the grid's order
        offs = np.concatenate([ring.off for ring in _GRID])
        starts = np.concatenate([[0], np.cumsum(cnt[idx])[:-1]])
        out[idx], phi[idx], ok[idx], viol[idx], near[idx] = _search_near(g, K[:, idx], phi_pref[idx], pen[idx],
                                                                           rows, offs[cols], starts)
    return out, phi, ok, viol, near


def _segment_argmin(v, starts):
    """Per segment of v's last axis (segments begin at `starts`, ascending, the first at 0): the
    least value and the index of its first occurrence (np.argmin's pick; a segment holding a nan
    has the least value nan, its index then meaningless)."""
    n = v.shape[-1]
    least = np.minimum.reduceat(v, starts, axis=-1)
    seg = np.zeros(n, dtype=np.intp)
    seg[starts[1:]] = 1
    seg = np.cumsum(seg)
    at = np.where(v == least[..., seg], np.arange(n), n)
    return least, np.minimum(np.minimum.reduceat(at, starts, axis=-1), n - 1)


def _search_near(g, K, phi_pref, pen, target, centres, starts):
    """The fine grid's search (`_search` over `_FINE`, feasible picks only) restricted to its points
    within 2.5 deg of given 5 deg grid offsets: pairs of a target (`target` (P,), ascending; the
    first pair of target i at `starts[i]`) and a grid offset (`centres` (P,)). Same cost J and
    branch choice; returns q (M, 7) without q4, phi (M,), feasible (M,), violation (M,) (0 where
    feasible, else inf) and, where none is feasible, the offset of the least violating point (M,)
    where that is less than `_NARROW_VIOL` outside (nan elsewhere; unless g.wide an angle of the
    wrong cosine sign counts _FAR outside)."""
    M, k = K.shape[1], _NEAR.size
    off = centres[:, None] + _NEAR                              # (P, k)
    Kp = K[:, target]
    V = (Kp[:, :, 0:1] + Kp[:, :, 1:2] * np.cos(off) + Kp[:, :, 2:3] * np.sin(off)).reshape(11, 1, -1)
    off = off.reshape(-1)                                       # target by target, as the pairs
    Qa = _joint_rows(V, g.wide)                                 # (9, 1, P k): one row of them all
    feas, bar = _scores(g, Qa)
    feas, bar = feas[:, 0], bar[:, 0]
    bar *= g.w_margin
    bar += off * off
    np.putmask(bar, ~feas, np.inf)
    cut = starts * k
    least, at = _segment_argmin(bar, cut)
    c1, c2 = least[0] + pen[:, 0], least[1] + pen[:, 1]
    br = (c2 < c1).astype(np.intp)
    o = off[np.where(br == 1, at[1], at[0])]
    ok = np.isfinite(np.minimum(c1, c2))
    near = np.full(M, np.nan)
    nf = np.flatnonzero(~ok)
    if nf.size:
        pick = ~ok[np.repeat(target, k)]
        vs = _violation_rows(g, Qa[:, :, pick])
        vs = np.minimum(vs[0, 0], vs[1, 0])
        cnt = np.diff(np.append(cut, off.size))[nf]
        lv, kv = _segment_argmin(vs, np.concatenate([[0], np.cumsum(cnt)[:-1]]))
        close = lv < _NARROW_VIOL
        near[nf[close]] = off[pick][kv[close]]
    Q, _, _ = _eval_at(g, K, o[:, None])
    phi = (phi_pref + o + _PI) % _TWO_PI - _PI
    return _branch_q(Q[:, :, 0], br == 1), phi, ok, np.where(ok, 0.0, np.inf), near
