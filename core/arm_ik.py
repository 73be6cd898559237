"""Arm IK: analytic swivel-angle seed (Tolani, Goswami & Badler 2000) + SR-inverse refinement.

The S-R-W human arm (spherical shoulder, elbow, spherical wrist) has, for a reachable 6-DoF hand
target, a one-parameter family of exact solutions: the elbow lies on a circle about the
shoulder -> wrist axis, parameterised by the swivel angle phi.

    wrist centre     w = p_t - R_t (0, 0, -hand)              d = |w|,  n = w / d
    elbow flexion    d^2 = a^2 + b^2 + 2 a b cos q4            (a = upper, b = fore)
    elbow circle     e(phi) = c n + r (cos phi a(n) + sin phi b(n)),  c = (a^2 - b^2 + d^2) / 2d,
                     r = sqrt(a^2 - c^2)
    shoulder frame   R_s = R1 R2 R3 = [x_s, y_s, z_s]:  z_s = -e / a  (the upper arm hangs along -z),
                     x_s = (r n - c m) / a (in the bending plane, towards the forearm), y_s = z_s x x_s
    shoulder angles  u = -z_s = (sin q1 cos q2, -sin q2, -cos q1 cos q2); two branches:
                     (q1, q2, q3) and (q1 + pi, pi - q2, q3 + pi), the second reaching abduction > 90 deg
    wrist angles     (R_s R4)^T R_t = Rz(q5) Rx(q6) Ry(-q7), one branch (|q6| < 90 deg)

(a(n), b(n)) is the swivel basis: a(n) is the parallel transport of a fixed "elbow down" tangent t0
from the front-lateral direction b0 to n along the great circle,

    a(n) = t0 - (n . t0) / (1 + b0 . n) (b0 + n),     b(n) = n x a(n),

continuous everywhere except n = -b0, a back-medial direction no wrist can reach (it is 21 deg from
the nearest reachable one). phi = 0 is the natural elbow (`natural_elbow_hint`): down for hands in
front or at the side, rotating smoothly to down-and-back as the hand comes low in front or crosses
the body, and forward-outward overhead.

Every swivel quantity is C + A cos phi + B sin phi with per-target coefficients (u, x_s and the five
entries of (R_s R4)^T R_t the wrist angles need), so a candidate set of swivels costs one small matrix
product [C A B] [1; cos o; sin o] and the arctangents. The solver picks, among the swivels whose
seven joints all lie inside the limits, the one of least cost J = wrap(phi - phi_pref)^2 +
w sum_j (1 - m_j / m0)_+^2 (m_j the margin of joint j to its nearer limit) plus a small branch
penalty: the preferred swivel alone first (warm: the previous swivel or the seed's elbow; cold: the
elbow hint), accepted when it has full margins; then the 5 deg grid of offsets, evaluated in rings of
growing |offset| and refined by one parabolic step; then a 0.5 deg grid (core.arm_ik_batch).
Warm one-target solves instead descend J from the preferred swivel (core.arm_ik_scalar). Where no
swivel is feasible the least-violating clipped solution is refined with the Jacobian SR-inverse loop
(Nakamura & Hanafusa 1986), limit-clipped each step, damping lam = lam0 (1 - w / w0)^2 below
manipulability w0, with a null-space pull toward the seed.

Reach: the wrist distance is softly clamped in the last 1 % of the reach with a sharp knee
d' = k + s t / (1 + t^8)^(1/8) (t = (d - k) / s), so it deviates by at most 0.47 mm at full reach
(reachable targets stay inside the 1 mm tolerance) and the arm straightens smoothly beyond.
Targets whose wrist centre lies beyond reach are solved position first: the wrist is moved on the
sphere of radius `hand` about the target to the reachable radius (tip exactly on target, hand turned
as little as needed), or, when the tip itself is out of reach, the straight arm points along the
shoulder -> target line with the tip at full reach and the hand rolled as close to the target
orientation as that allows: that turned target is solved like any other, and when no swivel meets
it, the straight arm (q4 = q6 = q7 = 0) along the line is taken in closed form, its roll q3 + q5 the
maximiser of trace(R_t^T R0 Rz(rho)) within the limits (`_straight_arm`): no iterative loop. Such
targets are flagged reachable=False; nothing returns NaN.

One target (N = 1) is solved on Python floats with the batched path's choices, falling back to the
batched path where that finds no feasible swivel (core.arm_ik_scalar). Long batches are solved in
blocks of `_CHUNK` targets so the search arrays stay in cache.

Modules: core.arm_swivel -- the formula pieces on floats or numpy, the chain constants (`_Geom`),
`swivel_basis`, `natural_elbow_hint`; core.arm_ik_batch -- the coefficient/ring search over a batch;
core.arm_ik_scalar -- the one-target float path's swivel search; core.arm_ik_one -- one target on
floats in bounded time (the live loop's `solve_arm_ik_one`, `ArmTargetOne`); core.arm_ik_beyond --
the beyond-reach fallbacks, batched; here -- `ArmIKResult`, the SR-inverse loop and `solve_arm_ik`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .arm import ArmChain, arm_fk
from .arm_ik_beyond import _position_first, _straight_arm
from .arm_ik_batch import (_FINE, _GRID, _LOCAL, _NARROW, _NARROW_VIOL, _ZERO, _absorb, _coeff_array, _gimbal_offset,
                           _search, _search_fine, _shoulder_off_limits, _wrist_violation)
from .arm_ik_one import _solve_one
from .arm_swivel import (_A, _COLD_PEN2, _DEFAULT_DIR, _PI, _TWO_PI, _arm_geometry, _basis,
                         _fk_components, _geom, _pose_error, _soft_reach, _wrist_hopeless, natural_elbow_hint,
                         swivel_basis)

__all__ = ["ArmIKResult", "solve_arm_ik", "natural_elbow_hint", "swivel_basis"]

_TRUE1 = np.ones(1, dtype=bool)
_TRUE1.setflags(write=False)
_FALSE1 = np.zeros(1, dtype=bool)
_FALSE1.setflags(write=False)
_ZERO1 = np.zeros(1, dtype=int)
_ZERO1.setflags(write=False)

_CHUNK = 1200  # largest batch solved at once
_FINE_VIOL = 0.2  # rad: least grid violation beyond which the fine grid is not searched ...
_GIMBAL_UY = math.cos(math.radians(15.0))  # ... unless the upper arm comes within 15 deg of the gimbal
_BOUNDED_SEEDED_ITERS = 6  # a seeded `solve_arm_ik` of one target (the batch walk's warm solves)
_COS_150 = math.cos(math.radians(150.0))


@dataclass(frozen=True, eq=False)
class ArmIKResult:
    """IK answer for a batch of N targets.

    q (N, 7) rad, always inside the limits; swivel (N,) rad (elbow angle about the shoulder -> wrist
    axis in the swivel basis, 0 = natural elbow); pos_err (N,) m and rot_err (N,) rad of the
    achieved tip pose; reachable (N,) bool: pose met within the tolerances; within_limits (N,) bool;
    iterations (N,) int: SR-inverse iterations used (0 when the analytic solution was exact)."""

    q: np.ndarray
    swivel: np.ndarray
    pos_err: np.ndarray
    rot_err: np.ndarray
    reachable: np.ndarray
    within_limits: np.ndarray
    iterations: np.ndarray

    @property
    def success(self) -> np.ndarray:
        """Position < tolerance, orientation < tolerance, and joints inside limits."""
        return self.reachable & self.within_limits


def _rotation_vector(e):
    """log of rotation matrices e (M, 3, 3) as rotation vectors (M, 3) (`rotation_log` to rounding,
    a tenth of its numpy calls: the SR loop's per-iteration cost): the skew part's direction times
    the angle, the axis from the symmetric part beyond 150 deg, where the skew part vanishes."""
    v = 0.5 * np.stack([e[:, 2, 1] - e[:, 1, 2], e[:, 0, 2] - e[:, 2, 0], e[:, 1, 0] - e[:, 0, 1]], axis=1)
    c = 0.5 * (e[:, 0, 0] + e[:, 1, 1] + e[:, 2, 2] - 1.0)
    s = np.linalg.norm(v, axis=1)
    ang = np.arctan2(s, c)
    out = v * np.where(s > 1e-12, ang / np.maximum(s, 1e-300), 1.0)[:, None]
    big = c < _COS_150
    if big.any():   # (e + e^T) / 2 = c I + (1 - c) a a^T: the axis from its largest diagonal entry
        eb, cb, vb = e[big], c[big], v[big]
        b = (0.5 * (eb + np.swapaxes(eb, 1, 2)) - cb[:, None, None] * np.eye(3)) / (1.0 - cb)[:, None, None]
        d = np.maximum(np.diagonal(b, axis1=1, axis2=2), 0.0)
        k = np.argmax(d, axis=1)
        rows = np.arange(k.size)
        ax = b[rows, k] / np.sqrt(d[rows, k])[:, None]
        ax[rows, k] = np.sqrt(d[rows, k])
        ax *= np.where(np.sum(ax * vb, axis=1) < 0.0, -1.0, 1.0)[:, None]
        out[big] = ax / np.linalg.norm(ax, axis=1, keepdims=True) * ang[big][:, None]
    return out


def _sr_loop(g, q, p, rt, q_ref, rot_w, tol_pos, tol_rot, max_iter, lam0, w0, null_gain):
    """Limit-clipped SR-inverse loop (right-arm frame). Keeps each target's best iterate.

    dq = J* e + k (I - J* J)(q_ref - q) with J* = J^T A^-1, A = J J^T + lam I, computed as
    J^T A^-1 (e - k J (q_ref - q)) + k (q_ref - q): one 6 x 6 solve with one right-hand side. Only
    the targets still short of the tolerances are carried to the next iteration."""
    chain = g.right
    lo, hi = g.lo_arr, g.hi_arr
    m = q.shape[0]
    best_q = q.copy()
    best_score = np.full(m, np.inf)
    iters = np.zeros(m, dtype=int)
    lanes = np.arange(m)                 # the targets still iterating, and their rows below
    w6 = np.concatenate([np.ones((m, 3)), np.repeat(rot_w[:, None], 3, axis=1)], axis=1)
    eye6 = np.eye(6)
    for it in range(max_iter + 1):
        fk = arm_fk(chain, q)
        tip = fk.points[:, 3]
        ep = p - tip
        er = _rotation_vector(rt @ np.swapaxes(fk.tip_rot, 1, 2))
        pe = np.linalg.norm(ep, axis=1)
        re = np.linalg.norm(er, axis=1)
        score = pe + rot_w * 0.1 * re
        better = score < best_score[lanes]
        best_q[lanes[better]] = q[better]
        best_score[lanes[better]] = score[better]
        go = ~((pe < 0.5 * tol_pos) & (re < 0.5 * tol_rot))
        if it == max_iter or not go.any():
            break
        if not go.all():
            lanes, q, p, rt, q_ref, rot_w, w6 = lanes[go], q[go], p[go], rt[go], q_ref[go], rot_w[go], w6[go]
            fk_z, lever = fk.joint_axes[go], tip[go][:, None, :] - fk.origins[go]
            ep, er = ep[go], er[go]
        else:
            fk_z, lever = fk.joint_axes, tip[:, None, :] - fk.origins
        iters[lanes] += 1
        # the geometric Jacobian (`arm_jacobian`) of this iteration's FK, rows weighted
        jw = np.concatenate([np.swapaxes(np.cross(fk_z, lever), 1, 2), np.swapaxes(fk_z, 1, 2)], axis=1)
        jw *= w6[:, :, None]
        a = jw @ np.swapaxes(jw, 1, 2)
        w = np.sqrt(np.maximum(np.linalg.det(a), 0.0))          # manipulability
        lam = np.where(w < w0, lam0 * (1.0 - w / w0) ** 2, 0.0) + 1e-6
        a += lam[:, None, None] * eye6
        pull = null_gain * (q_ref - q)
        rhs = np.concatenate([ep, er], axis=1) * w6 - np.einsum("nij,nj->ni", jw, pull)
        y = np.linalg.solve(a, rhs[:, :, None])[:, :, 0]
        dq = np.einsum("nji,nj->ni", jw, y) + pull
        q = np.clip(q + dq, lo, hi)
    return best_q, iters


# Restart configurations (fractions of each joint's range), fixed so answers are reproducible.
_RESTARTS = np.random.default_rng(0).uniform(0.05, 0.95, (16, 7))


def _mirror_rot(rt: np.ndarray) -> np.ndarray:
    return rt * np.array([[1.0, -1.0, 1.0], [-1.0, 1.0, -1.0], [1.0, -1.0, 1.0]])


def solve_arm_ik(
    chain: ArmChain,
    target_pos: np.ndarray,
    target_rot: np.ndarray,
    q_seed: np.ndarray | None = None,
    swivel_seed: np.ndarray | None = None,
    elbow_hint: np.ndarray | None = None,
    *,
    tol_pos: float = 1e-3,
    tol_rot: float = math.radians(1.0),
    max_iter: int = 60,
    restarts: bool = True,
    at_swivel: bool = False,
    soft_reach: float = 0.01,
    lambda0: float = 0.02,
    w0: float = 0.02,
    null_gain: float = 0.05,
) -> ArmIKResult:
    """Solve the arm for hand-tip targets (shoulder frame): positions (N, 3), rotations (N, 3, 3).

    Preferred swivel, first given wins: swivel_seed (N,) (warm: the previous answer's swivel), the
    elbow of q_seed (N, 7) (warm), elbow_hint (N, 3) (a vector the elbow should point toward, e.g.
    an elbow position; only its part perpendicular to the shoulder -> wrist axis matters), else the
    natural elbow (swivel 0). q_seed also picks the shoulder branch. Where no swivel meets a target,
    at most `max_iter` SR-inverse iterations refine it, then, if `restarts` and the target is still
    missed though within reach, 16 restarts of the loop from spread-out configurations (the costly
    part: ~100 ms a target). `at_swivel`: the preferred swivel is taken wherever all joints are
    inside their limits there, margins or not, and no other swivel is searched (a given swivel
    sequence solved as it is; elsewhere the answer is the least violating clipped one). See the
    module docstring."""
    # ---- fast path: one target on floats (numpy's per-call cost would dominate); a seeded one is
    # the live loop's warm solve, bounded in cost like `solve_arm_ik_one`
    if (type(target_pos) is np.ndarray and type(target_rot) is np.ndarray and target_pos.size == 3
            and target_rot.size == 9 and elbow_hint is None):
        out = _solve_one(chain, target_pos.ravel().tolist(), target_rot.ravel().tolist(), q_seed,
                         None if swivel_seed is None else float(np.asarray(swivel_seed, dtype=float).ravel()[0]),
                         tol_pos, tol_rot, soft_reach, bounded=_BOUNDED_SEEDED_ITERS if q_seed is not None else 0)
        if out is not None:
            q, phi, pe, re, _ = out
            buf = np.array((*q, phi, pe, re))
            res = object.__new__(ArmIKResult)  # frozen dataclass: fill its fields without __init__
            res.__dict__.update(q=buf[None, :7], swivel=buf[7:8], pos_err=buf[8:9], rot_err=buf[9:10],
                                reachable=_TRUE1 if pe < tol_pos and re < tol_rot else _FALSE1,
                                within_limits=_TRUE1, iterations=_ZERO1)
            return res
    g = _geom(chain, soft_reach)
    mirror = chain.side == "left"
    p_in = np.asarray(target_pos, dtype=float).reshape(-1, 3)
    r_in = np.asarray(target_rot, dtype=float).reshape(-1, 3, 3)
    n_t = p_in.shape[0]
    if r_in.shape[0] != n_t:
        raise ValueError("target_pos and target_rot must have the same batch size")
    if n_t > _CHUNK:  # blocks that keep the (9, M, C) search arrays in cache; targets are independent
        kw = dict(elbow_hint=None, tol_pos=tol_pos, tol_rot=tol_rot, max_iter=max_iter, restarts=restarts,
                  at_swivel=at_swivel, soft_reach=soft_reach, lambda0=lambda0, w0=w0, null_gain=null_gain)
        parts = []
        for s in range(0, n_t, _CHUNK):
            sl = slice(s, s + _CHUNK)
            pick = lambda a, w: None if a is None else (  # noqa: E731
                np.broadcast_to(np.asarray(a, dtype=float).reshape(-1, w), (n_t, w))[sl] if w > 1 else
                np.broadcast_to(np.asarray(a, dtype=float).reshape(-1), (n_t,))[sl])
            kw["elbow_hint"] = pick(elbow_hint, 3)
            parts.append(solve_arm_ik(chain, p_in[sl], r_in[sl], pick(q_seed, 7), pick(swivel_seed, 1), **kw))
        return ArmIKResult(*(np.concatenate([getattr(r, f) for r in parts]) for f in
                             ("q", "swivel", "pos_err", "rot_err", "reachable", "within_limits", "iterations")))
    qs = None if q_seed is None else np.asarray(q_seed, dtype=float).reshape(-1, 7)
    ss = None if swivel_seed is None else np.asarray(swivel_seed, dtype=float).reshape(-1)
    eh = None if elbow_hint is None else np.asarray(elbow_hint, dtype=float).reshape(-1, 3)

    # ---- batched path
    p = p_in.copy()
    rt = r_in.copy()
    bad_in = ~(np.isfinite(p).all(1) & np.isfinite(rt).reshape(n_t, 9).all(1))
    if bad_in.any():
        p[bad_in] = 0.0
        rt[bad_in] = np.eye(3)
    if mirror:
        p[:, 1] *= -1.0
        rt = _mirror_rot(rt)
    H = g.H
    w = p + H * rt[:, :, 2]
    dd = np.linalg.norm(w, axis=1)
    far = dd > g.dmax
    p_solve, rt_solve = p, rt
    line = np.zeros(n_t, dtype=bool)  # the tip itself is beyond reach: the arm along the line
    if far.any():
        line[far] = np.linalg.norm(p[far], axis=1) > _soft_reach(_A, dd[far], g.dmax, g.band) + H
        p_solve, rt_solve = p.copy(), rt.copy()
        p2, r2, w2 = _position_first(g, p[far], rt[far], w[far], dd[far])
        p_solve[far], rt_solve[far], w = p2, r2, w.copy()
        w[far] = w2
        dd = np.linalg.norm(w, axis=1)
    small = dd < 1e-9
    nvec = np.where(small[:, None], np.array(_DEFAULT_DIR), w / np.where(small, 1.0, dd)[:, None])
    d = np.where(far, dd, _soft_reach(_A, dd, g.dmax, g.band))
    d = np.maximum(d, g.dmin)
    q4, cq4, sq4, c, r = _arm_geometry(_A, g, d)
    # no swivel bends the wrist that far: the finer grids and the restarts cannot help
    hopeless = _wrist_hopeless(_A, g, d, c, r, -np.sum(nvec * rt_solve[:, :, 2], axis=1))
    nx, ny, nz = nvec[:, 0], nvec[:, 1], nvec[:, 2]
    basis = _basis(_A, nx, ny, nz)

    # preferred swivel and branch
    if ss is not None:
        phi_pref = np.broadcast_to(ss, (n_t,)).astype(float)
    else:
        hvec = None
        if qs is not None:
            qsb = np.broadcast_to(qs, (n_t, 7))
            c2 = np.cos(qsb[:, 1])
            hvec = np.stack([np.sin(qsb[:, 0]) * c2, -np.sin(qsb[:, 1]), -np.cos(qsb[:, 0]) * c2], axis=1)
        elif eh is not None:
            hvec = np.broadcast_to(eh, (n_t, 3)) * (1.0, -1.0, 1.0) if mirror else np.broadcast_to(eh, (n_t, 3))
        if hvec is None:
            phi_pref = np.zeros(n_t)
        else:
            ax, ay, az, bx, by, bz = basis
            phi_pref = np.arctan2(hvec[:, 0] * bx + hvec[:, 1] * by + hvec[:, 2] * bz,
                                  hvec[:, 0] * ax + hvec[:, 1] * ay + hvec[:, 2] * az)
    pen = np.zeros((n_t, 2))
    if qs is not None:
        b2 = np.cos(np.broadcast_to(qs, (n_t, 7))[:, 1]) < 0.0
        pen[:, 0] = np.where(b2, 0.1, 0.0)
        pen[:, 1] = np.where(b2, 0.0, 0.1)
    else:
        pen[:, 1] = _COLD_PEN2

    rtv = tuple(rt_solve[:, i // 3, i % 3] for i in range(9))
    nvc = (nx, ny, nz)
    K = _coeff_array(g, nvc, basis, c, r, cq4, sq4, rtv, phi_pref)
    # stage 1: the preferred swivel alone (with full margins); stage 2: the 5 deg grid; stage 3: fine grid
    q_sh, phi, ok, viol = _search(g, K, phi_pref, pen, _ZERO, need_margin=not at_swivel)

    def stages(cand, Kc, q4c):
        """Retry the grid, then the fine grid, then a 0.0025 deg grid about the swivel where the
        upper arm passes closest to the shoulder's gimbal (a feasible interval there can be narrower
        than the fine grid's step), on targets `cand` (coefficients Kc, elbow q4c). The fine grid
        skips targets the 5 deg grid leaves more than `_FINE_VIOL` outside the limits (summed over
        the joints) whose upper arm stays over 15 deg from the gimbal at every swivel: there the
        joint angles turn at most a few times as fast as the swivel, so no feasible interval hides
        between grid points 5 deg apart; the gimbal's grid skips every target whose upper arm
        stays over 15 deg from it. Where the fine grid finds none, a 0.0025 deg grid about its
        least violating point, if that is close (`_NARROW`): near a corner of the limits a feasible
        interval can be narrower than the fine grid's step. The finer grids look for a feasible
        swivel only: where none is, the 5 deg grid's least violating pick stays the SR loop's start
        (their own second pass over every swivel cost more than the loop), as it does for a tip
        beyond reach, whose fallback is the straight arm."""
        uy = Kc[1]       # u_y = C + A cos o + B sin o; q2 = +-90 deg where |u_y| = 1
        gimbal = np.abs(uy[:, 0]) + np.hypot(uy[:, 1], uy[:, 2]) > _GIMBAL_UY
        near = np.full(cand.size, np.nan)  # the fine grid's least violating offset where it found none
        for rings in (_GRID, _FINE, _NARROW, _LOCAL):
            keep = ~ok[cand]
            if rings is _NARROW:
                keep &= np.isfinite(near)
            elif rings is not _GRID:
                keep &= ~far[cand] & ~hopeless[cand] & (gimbal if rings is _LOCAL else
                                                        (viol[cand] < _FINE_VIOL) | gimbal)
            if rings is _LOCAL and keep.any():
                # the wrist's angles turn slowly with the swivel even there: a wrist more than
                # _NARROW_VIOL outside its limits at the gimbal's swivel stays outside over +-0.25 deg
                o = _gimbal_offset(Kc[:, keep])
                close = _wrist_violation(g, Kc[:, keep], o) < _NARROW_VIOL
                keep[keep], o = close, o[close]
            redo = cand[keep]
            if redo.size == 0:
                continue
            Kr, centre = Kc[:, keep], phi_pref[redo]
            if rings is _LOCAL or rings is _NARROW:
                o = o if rings is _LOCAL else near[keep]
                centre = phi_pref[redo] + o
                Kr = Kr.copy()
                _absorb(Kr, o)
            if rings is _FINE:
                q2_, phi2, ok2, viol2, near[keep] = _search_fine(g, Kr, centre, pen[redo], gimbal[keep], _FINE_VIOL)
            else:
                q2_, phi2, ok2, viol2 = _search(g, Kr, centre, pen[redo], rings, refine=rings is _GRID,
                                                fallback=~line[redo] & (rings is _GRID))
            better = ok2 | (viol2 < viol[redo])
            idx = redo[better]
            q_sh[idx], phi[idx], ok[idx], viol[idx] = q2_[better], phi2[better], ok2[better], viol2[better]
            q4[idx] = q4c[keep][better]

    rest = np.flatnonzero(~ok)
    if rest.size and not at_swivel:
        # a tip beyond reach whose shoulder is off its limits at every swivel: the straight arm
        # below, no search (the grid would find nothing feasible and keeps no fallback for it)
        lr = rest[line[rest]]
        if lr.size:
            off = np.zeros(n_t, dtype=bool)
            off[lr] = _shoulder_off_limits(g, K[:, lr])
            rest = rest[~off[rest]]
        stages(rest, K[:, rest], q4[rest])
    # inside the soft band a slightly bent elbow may be infeasible where the exact reach is not
    rest = np.flatnonzero(~ok & ~far & (dd > g.dmax - g.band))
    if rest.size and not at_swivel:
        q4r, cq4r, sq4r, cr, rr = _arm_geometry(_A, g, np.minimum(dd[rest], g.dmax))
        sub = lambda a: a[rest]  # noqa: E731
        Kr = _coeff_array(g, tuple(map(sub, nvc)), tuple(map(sub, basis)), cr, rr, cq4r, sq4r,
                          tuple(map(sub, rtv)), phi_pref[rest])
        stages(rest, Kr, q4r)
    q = q_sh
    q[:, 3] = q4
    # tip beyond reach and no swivel meets the turned hand: the straight arm, closed form
    sa = np.flatnonzero(line & ~ok)
    if sa.size:
        q[sa] = _straight_arm(g, p[sa], rt[sa])
        phi[sa] = (phi_pref[sa] + _PI) % _TWO_PI - _PI
    q = np.minimum(np.maximum(q, g.lo_arr), g.hi_arr)

    # verify against the original target
    tip, cols = _fk_components(_A, g, *q.T)
    pe, re = _pose_error(_A, tip, cols, p.T, tuple(rt[:, i // 3, i % 3] for i in range(9)))
    iters = np.zeros(n_t, dtype=int)
    hit = (pe < tol_pos) & (re < tol_rot)
    # refine: infeasible swivels (clipped), and anything reachable that is not met
    loop = ~hit & (~ok | ~far) & ~bad_in & ~line
    if loop.any() and max_iter > 0:
        idx = np.flatnonzero(loop)
        rot_w = np.where(far[idx], 0.1, 1.0)
        q_ref = q[idx].copy()
        ql, it = _sr_loop(g, q[idx].copy(), p[idx], rt[idx], q_ref, rot_w, tol_pos, tol_rot, max_iter,
                          lambda0, w0, null_gain)
        iters[idx] = it
        q[idx] = ql
        tip, cols = _fk_components(_A, g, *q.T)
        pe, re = _pose_error(_A, tip, cols, p.T, tuple(rt[:, i // 3, i % 3] for i in range(9)))
        # swivel of the refined arms
        elbow = np.stack([np.sin(q[idx, 0]) * np.cos(q[idx, 1]), -np.sin(q[idx, 1]), -np.cos(q[idx, 0]) * np.cos(q[idx, 1])], 1)
        wr = np.stack([t[idx] for t in tip], 1) + H * np.stack([t[idx] for t in cols[6:]], 1)
        nw = wr / np.maximum(np.linalg.norm(wr, axis=1, keepdims=True), 1e-12)
        ax, ay, az, bx, by, bz = _basis(_A, nw[:, 0], nw[:, 1], nw[:, 2])
        phi[idx] = np.arctan2(elbow[:, 0] * bx + elbow[:, 1] * by + elbow[:, 2] * bz,
                              elbow[:, 0] * ax + elbow[:, 1] * ay + elbow[:, 2] * az)
    # Still missed though reachable: the analytic pick sat in a joint-limit corner (rare since the
    # gimbal stage above). Restart the loop from fixed spread-out configurations, as random restarts lift
    # a limit-respecting loop out of such minima (shared/bench/IK_ANCHORS.md), keeping the best.
    miss = ~((pe < tol_pos) & (re < tol_rot)) & ~far & ~bad_in & ~line & ~hopeless
    if restarts and miss.any() and max_iter > 0:
        idx = np.flatnonzero(miss)
        k = _RESTARTS.shape[0]
        seeds = (g.lo_arr + _RESTARTS * (g.hi_arr - g.lo_arr))[None].repeat(idx.size, 0).reshape(-1, 7)
        rep = np.repeat(idx, k)
        ql, it = _sr_loop(g, seeds.copy(), p[rep], rt[rep], seeds.copy(), np.ones(rep.size), tol_pos, tol_rot,
                          max_iter, lambda0, w0, null_gain)
        tip_s, cols_s = _fk_components(_A, g, *ql.T)
        pe_s, re_s = _pose_error(_A, tip_s, cols_s, p[rep].T, tuple(rt[rep, i // 3, i % 3] for i in range(9)))
        score = (pe_s + 0.1 * re_s).reshape(idx.size, k)
        pick = np.argmin(score, axis=1)
        flat = np.arange(idx.size) * k + pick
        better = score[np.arange(idx.size), pick] < pe[idx] + 0.1 * re[idx]
        j = idx[better]
        q[j], pe[j], re[j] = ql[flat[better]], pe_s[flat[better]], re_s[flat[better]]
        iters[j] += it[flat[better]]
    within = np.all((q >= g.lo_arr) & (q <= g.hi_arr), axis=1)
    reachable = (pe < tol_pos) & (re < tol_rot) & ~bad_in
    if bad_in.any():
        pe = np.where(bad_in, np.inf, pe)
        re = np.where(bad_in, np.inf, re)
    return ArmIKResult(q, phi, pe, re, reachable, within, iters)
