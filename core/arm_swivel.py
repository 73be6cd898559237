"""Swivel geometry of the S-R-W arm for core.arm_ik: formula pieces, chain constants, swivel basis.

The formula pieces take a namespace `xp` first -- `_S` (Python floats, one target) or `_A` (numpy,
batches and candidate swivels) -- and vectors as components, so the one-target path
(core.arm_ik_scalar) and the batched search (core.arm_ik_batch) share the same formulas. The method
(wrist centre, elbow circle, shoulder and wrist angles, swivel cost J) is in core.arm_ik's docstring.
"""

from __future__ import annotations

import math

import numpy as np

from .arm import ArmChain, arm_chain
from .rotations import ArrayOps, FloatOps

_PI = math.pi
_TWO_PI = 2.0 * math.pi
# Swivel basis: b0 front-lateral (right arm), t0 "elbow down" tangent at b0.
_B0 = np.array([0.61286621, -0.78535879, 0.0872157])
_B0 = _B0 / np.linalg.norm(_B0)
_T0 = np.array([0.0, 0.0, -1.0]) - (-_B0[2]) * _B0
_T0 = _T0 / np.linalg.norm(_T0)
_B0x, _B0y, _B0z = (float(v) for v in _B0)
_T0x, _T0y, _T0z = (float(v) for v in _T0)
_SOFT_POW = 8.0
_DEFAULT_DIR = (0.0, 0.0, -1.0)  # wrist direction used when the wrist target is at the shoulder
# Swivel cost J(phi) = wrap(phi - phi_pref)^2 + _W_MARGIN * sum_j (1 - m_j / m0_j)_+^2, m_j the margin of
# joint j to its nearer limit (the elbow, fixed by the target, is left out).
_MARGIN = tuple(math.radians(v) for v in (20.0,) * 7)
_W_MARGIN = 2.0
_COLD_PEN2 = 0.05  # branch-2 penalty of an unseeded solve
_COEF_ORDER = (0, 1, 2, 0, 1, 2, 4, 5, 6)  # joint of each row of the 9-row joint array (core.arm_ik_batch)


# The formula code below runs on Python floats for one target (_S) and on numpy over batches and
# candidate swivels (_A): the component namespaces of core.rotations.
_S = FloatOps
_A = ArrayOps


# ----------------------------------------------------------------------------- formula pieces
# Each takes the namespace xp (floats or numpy) first; vectors are passed as components.


def _basis(xp, nx, ny, nz):
    """Swivel basis a(n) (parallel transport of t0 from b0), b(n) = n x a(n)."""
    k = (nx * _T0x + ny * _T0y + nz * _T0z) / xp.maximum(1.0 + nx * _B0x + ny * _B0y + nz * _B0z, 1e-9)
    ax = _T0x - k * (_B0x + nx)
    ay = _T0y - k * (_B0y + ny)
    az = _T0z - k * (_B0z + nz)
    return ax, ay, az, ny * az - nz * ay, nz * ax - nx * az, nx * ay - ny * ax


def _soft_reach(xp, d, dmax, band):
    """Sharp-knee soft clamp: identity below k = dmax - band, k + band t / (1 + t^8)^(1/8) above."""
    knee = dmax - band
    t = xp.maximum(d - knee, 0.0) / band
    soft = knee + band * t / (1.0 + t**_SOFT_POW) ** (1.0 / _SOFT_POW)
    return xp.where(d > knee, soft, d)


def _arm_geometry(xp, g, d):
    """q4, its sine/cosine, and the elbow circle (c, r) for wrist distance d (already clamped)."""
    U = g.U
    cq4 = xp.maximum(xp.minimum((d * d - g.U2F2) * g.i2UF, 1.0), g.cq4min)
    q4 = xp.acos(cq4)
    sq4 = xp.sqrt(xp.maximum(1.0 - cq4 * cq4, 0.0))
    c = (g.U2mF2 + d * d) / (2.0 * d)
    r = xp.sqrt(xp.maximum(U * U - c * c, 0.0))
    return q4, cq4, sq4, c, r


def _arm_frames(xp, g, q1, q2, q3, q4, q5, q6, q7):
    """Right-arm FK in components: the upper arm's, forearm's and hand's rotations R1R2R3, R1...R4,
    R1...R7 (row-major 9-tuples) and the hand tip (3)."""
    c1, s1, c2, s2 = xp.cos(q1), xp.sin(q1), xp.cos(q2), xp.sin(q2)
    c3, s3, c4, s4 = xp.cos(q3), xp.sin(q3), xp.cos(q4), xp.sin(q4)
    # R1 R2 columns: X = (c1, 0, s1), Y = (s1 s2, c2, -c1 s2), Z = (-s1 c2, s2, c1 c2)
    yx, yz = s1 * s2, -c1 * s2
    zx, zy, zz = -s1 * c2, s2, c1 * c2
    # R_s = R1 R2 R3: x = c3 X + s3 Y, y = -s3 X + c3 Y, z = Z
    sxx, sxy, sxz = c3 * c1 + s3 * yx, s3 * c2, c3 * s1 + s3 * yz
    syx, syy, syz = -s3 * c1 + c3 * yx, c3 * c2, -s3 * s1 + c3 * yz
    # E = R_s R4: E_x = c4 x + s4 z, E_y = y, E_z = -s4 x + c4 z
    exx, exy, exz = c4 * sxx + s4 * zx, c4 * sxy + s4 * zy, c4 * sxz + s4 * zz
    ezx, ezy, ezz = -s4 * sxx + c4 * zx, -s4 * sxy + c4 * zy, -s4 * sxz + c4 * zz
    wx = -g.U * zx - g.F * ezx
    wy = -g.U * zy - g.F * ezy
    wz = -g.U * zz - g.F * ezz
    c5, s5, c6, s6, c7, s7 = xp.cos(q5), xp.sin(q5), xp.cos(q6), xp.sin(q6), xp.cos(q7), xp.sin(q7)
    # R5 = Rz: a = c5 Ex + s5 Ey, b = -s5 Ex + c5 Ey, Ez
    ax_, ay_, az_ = c5 * exx + s5 * syx, c5 * exy + s5 * syy, c5 * exz + s5 * syz
    bx_, by_, bz_ = -s5 * exx + c5 * syx, -s5 * exy + c5 * syy, -s5 * exz + c5 * syz
    # R6 = Rx: y' = c6 b + s6 Ez, z' = -s6 b + c6 Ez
    hyx, hyy, hyz = c6 * bx_ + s6 * ezx, c6 * by_ + s6 * ezy, c6 * bz_ + s6 * ezz
    zpx, zpy, zpz = -s6 * bx_ + c6 * ezx, -s6 * by_ + c6 * ezy, -s6 * bz_ + c6 * ezz
    # R7 = Ry(-q7): x'' = c7 a + s7 z', z'' = -s7 a + c7 z'
    hxx, hxy, hxz = c7 * ax_ + s7 * zpx, c7 * ay_ + s7 * zpy, c7 * az_ + s7 * zpz
    hzx, hzy, hzz = -s7 * ax_ + c7 * zpx, -s7 * ay_ + c7 * zpy, -s7 * az_ + c7 * zpz
    H = g.H
    return (((sxx, syx, zx, sxy, syy, zy, sxz, syz, zz), (exx, syx, ezx, exy, syy, ezy, exz, syz, ezz),
             (hxx, hyx, hzx, hxy, hyy, hzy, hxz, hyz, hzz)), (wx - H * hzx, wy - H * hzy, wz - H * hzz))


def _wrist_hopeless(xp, g, d, c, r, nh):
    """No swivel can bend the wrist far enough: the hand's direction h (wrist -> tip, -R_t z) makes
    more than the wrist's largest bend with the forearm f(phi) = ((d - c) n - r m(phi)) / fore for
    every swivel. The bend of R5 R6 R7 has cos = cos q6 cos q7, so it needs f . h >= g.wrist_cmin =
    cos(max |q6|) cos(max |q7|); max over phi of f . h = ((d - c) nh + r sqrt(1 - nh^2)) / fore,
    nh = n . h. A cheap test before any swivel search (it misses pronation and shoulder limits)."""
    best = ((d - c) * nh + r * xp.sqrt(xp.maximum(1.0 - nh * nh, 0.0))) * g.iF
    return best < g.wrist_cmin - 1e-9


def _unmirror(frames: tuple) -> tuple:
    """Right-arm frames of a mirrored (left) solve back in the left arm's frame: M R M, M = diag(1, -1, 1)."""
    a, b, c = frames
    return ((a[0], -a[1], a[2], -a[3], a[4], -a[5], a[6], -a[7], a[8]),
            (b[0], -b[1], b[2], -b[3], b[4], -b[5], b[6], -b[7], b[8]),
            (c[0], -c[1], c[2], -c[3], c[4], -c[5], c[6], -c[7], c[8]))


def _fk_components(xp, g, q1, q2, q3, q4, q5, q6, q7):
    """Right-arm FK in components: tip position (3) and hand rotation columns (x, y, z) (9)."""
    (_, _, h), tip = _arm_frames(xp, g, q1, q2, q3, q4, q5, q6, q7)
    return tip, (h[0], h[3], h[6], h[1], h[4], h[7], h[2], h[5], h[8])


def _pose_error(xp, tip, cols, p, rt):
    """Position error |tip - p| and rotation angle of R_t^T R (from the trace)."""
    dx, dy, dz = tip[0] - p[0], tip[1] - p[1], tip[2] - p[2]
    pe = xp.sqrt(dx * dx + dy * dy + dz * dz)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rt
    hxx, hxy, hxz, hyx, hyy, hyz, hzx, hzy, hzz = cols
    tr = (hxx * r00 + hxy * r10 + hxz * r20) + (hyx * r01 + hyy * r11 + hyz * r21) + (hzx * r02 + hzy * r12 + hzz * r22)
    ce = xp.maximum(xp.minimum(0.5 * (tr - 1.0), 1.0), -1.0)
    return pe, xp.acos(ce)


# ----------------------------------------------------------------------------- chain constants


class _Geom:
    """Per-chain constants of the right-arm (canonical) problem."""

    def __init__(self, chain: ArmChain, soft_reach: float):
        U, F, H = chain.upper_len, chain.fore_len, chain.hand_len
        self.U, self.F, self.H = U, F, H
        self.iU = 1.0 / U
        self.iF = 1.0 / F
        self.U2F2 = U * U + F * F
        self.U2mF2 = U * U - F * F
        self.i2UF = 1.0 / (2.0 * U * F)
        self.lo = tuple(float(v) for v in chain.lower)
        self.hi = tuple(float(v) for v in chain.upper)
        self.lo_arr = np.asarray(chain.lower, float)
        self.hi_arr = np.asarray(chain.upper, float)
        self.wrist_cmin = (math.cos(max(abs(self.lo[5]), abs(self.hi[5]))) *
                           math.cos(max(abs(self.lo[6]), abs(self.hi[6]))))
        self.cq4min = math.cos(self.hi[3])
        self.cq4max = math.cos(self.lo[3])
        self.dmax = math.sqrt(self.U2F2 + 2 * U * F * self.cq4max)
        self.dmin = math.sqrt(self.U2F2 + 2 * U * F * self.cq4min)
        self.band = max(soft_reach, 1e-9) * self.dmax
        self.m0 = _MARGIN
        self.im0 = tuple(1.0 / m for m in _MARGIN)
        self.im0_arr = np.asarray(self.im0)
        self.w_margin = _W_MARGIN
        rows = list(_COEF_ORDER)
        self.mid9 = (0.5 * (self.lo_arr + self.hi_arr))[rows][:, None, None]
        self.hr9 = (0.5 * (self.hi_arr - self.lo_arr))[rows][:, None, None]
        self.im9 = self.im0_arr[rows][:, None, None]
        self.feas_t = 1.0 + 1e-12 * min(self.im0)
        # q3, q5, q7 limits inside +-90 deg: `_joint_rows` may use arctan of ratios for them
        self.wide = not all(-0.5 * math.pi <= self.lo[j] and self.hi[j] <= 0.5 * math.pi for j in (2, 4, 6))
        self.mid = tuple(0.5 * (a + b) for a, b in zip(self.lo, self.hi))
        self.hr = tuple(0.5 * (b - a) for a, b in zip(self.lo, self.hi))
        self.right = arm_chain("right", U, F, H) if chain.side != "right" else chain
        # the six non-elbow joints' lower and upper limits, margins and their inverses, in the order
        # core.arm_ik_scalar's `attempt` unpacks them once per target
        self.barrier_consts = tuple(v[j] for v in (self.lo, self.hi, self.m0, self.im0) for j in (0, 1, 2, 4, 5, 6))


_GEOM_CACHE: dict = {}
_GEOM_LAST: list = [None]  # the last chain's constants (one-target calls come in runs)


def _geom(chain: ArmChain, soft_reach: float) -> _Geom:
    last = _GEOM_LAST[0]
    if last is not None and last.chain is chain and last.soft_reach == soft_reach:
        return last
    key = (id(chain), soft_reach)
    g = _GEOM_CACHE.get(key)
    if g is None or g.chain is not chain:
        g = _Geom(chain, soft_reach)
        g.chain = chain
        if len(_GEOM_CACHE) > 64:
            _GEOM_CACHE.clear()
        _GEOM_CACHE[key] = g
    g.soft_reach = soft_reach
    _GEOM_LAST[0] = g
    return g


# ----------------------------------------------------------------------------- public helpers


def swivel_basis(wrist_dir: np.ndarray, side: str = "right") -> tuple[np.ndarray, np.ndarray]:
    """Swivel basis (a, b), each (N, 3), for unit shoulder -> wrist directions (N, 3) of `side`."""
    n = np.asarray(wrist_dir, float).reshape(-1, 3)
    if side == "left":
        n = n * (1.0, -1.0, 1.0)
    ax, ay, az, bx, by, bz = _basis(_A, n[:, 0], n[:, 1], n[:, 2])
    a, b = np.stack([ax, ay, az], -1), np.stack([bx, by, bz], -1)
    if side == "left":
        a, b = a * (1.0, -1.0, 1.0), b * (-1.0, 1.0, -1.0)  # b = n x a flips under the mirror
    return a, b


def natural_elbow_hint(chain: ArmChain, wrist_pos: np.ndarray) -> np.ndarray:
    """Natural elbow direction (N, 3), unit, perpendicular to the shoulder -> wrist axis, in the
    shoulder (chest) frame: the swivel basis vector a(n), i.e. swivel 0.

    a(n) = t0 - (n . t0) / (1 + b0 . n) (b0 + n): "elbow down" at the front-lateral direction b0,
    carried along great circles, so the elbow is down for hands in front or at the side, swings
    down-and-back for hands low in front, stays down as the hand crosses the body, and points
    forward-outward overhead. Continuous in the wrist position (the one singular direction, -b0,
    is back-medial where no wrist can be)."""
    w = np.asarray(wrist_pos, float).reshape(-1, 3)
    d = np.linalg.norm(w, axis=-1, keepdims=True)
    n = np.where(d > 1e-9, w / np.where(d > 1e-9, d, 1.0), np.array(_DEFAULT_DIR))
    return swivel_basis(n, chain.side)[0]


# ----------------------------------------------------------------------------- swivel coefficients


def _scalar_coeffs(g, n, basis, c, r, cq4, sq4, rt):
    """Per-target coefficients of the swivel solution on floats: every quantity of the swivel
    solution is C + A cos(phi) + B sin(phi) (m = cos a + sin b; u, x linear in m; y_s = n x m =
    cos b - sin a; the wrist products are dot products of those with columns of R_t). Returns 11
    triples (C, A, B): u (3), x (3), m01, m11, m21, m20, m22."""
    nx, ny, nz = n
    ax, ay, az, bx, by, bz = basis
    iU = g.iU
    cu, ru = c * iU, r * iU
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rt
    # u = cu n + ru m, x = ru n - cu m; E_x = cq4 x - sq4 u, E_z = -sq4 x - cq4 u (C: n part, A/B: a/b part)
    exn, exm = cq4 * ru - sq4 * cu, -cq4 * cu - sq4 * ru
    ezn, ezm = -sq4 * ru - cq4 * cu, sq4 * cu - cq4 * ru
    n1 = nx * r01 + ny * r11 + nz * r21
    a1 = ax * r01 + ay * r11 + az * r21
    b1 = bx * r01 + by * r11 + bz * r21
    n0 = nx * r00 + ny * r10 + nz * r20
    a0 = ax * r00 + ay * r10 + az * r20
    b0 = bx * r00 + by * r10 + bz * r20
    n2 = nx * r02 + ny * r12 + nz * r22
    a2 = ax * r02 + ay * r12 + az * r22
    b2 = bx * r02 + by * r12 + bz * r22
    return ((cu * nx, ru * ax, ru * bx), (cu * ny, ru * ay, ru * by), (cu * nz, ru * az, ru * bz),
            (ru * nx, -cu * ax, -cu * bx), (ru * ny, -cu * ay, -cu * by), (ru * nz, -cu * az, -cu * bz),
            (exn * n1, exm * a1, exm * b1), (0.0, b1, -a1), (ezn * n1, ezm * a1, ezm * b1),
            (ezn * n0, ezm * a0, ezm * b0), (ezn * n2, ezm * a2, ezm * b2))

