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
growing |offset| -- a target stops after the ring where its best J is below every later ring's
offset^2, so the pick is the whole grid's -- refined by one parabolic step; then a 0.5 deg grid.
Warm one-target solves instead descend J from the preferred swivel (finite differences on the joints
within m0 of a limit, a bounded Newton step, a line search on the full solution). Where no swivel is
feasible the least-violating clipped solution is refined with the Jacobian SR-inverse loop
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

One target (N = 1) is solved on Python floats -- the same choices as the batched path (first stage,
ring search, straight arm), agreeing with it to rounding -- since numpy's per-call overhead (~1 us)
would dominate a 6x7 problem; it falls back to the batched path only where the grid has no feasible
swivel. Long batches are solved in blocks of `_CHUNK` targets so the search arrays stay in cache.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .arm import ArmChain, arm_chain, arm_fk, arm_jacobian, manipulability, sr_inverse
from .rotations import rotation_log

__all__ = ["ArmIKResult", "solve_arm_ik", "natural_elbow_hint", "swivel_basis"]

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
_FD_STEP = math.radians(0.5)  # warm descent: finite-difference step
_MAX_STEP = math.radians(2.0)  # warm descent: largest swivel change per solve
_DESCENT_ITERS = 1


class _ScalarOps:
    """Float namespace: the formula code below runs on Python floats for one target."""

    sqrt = staticmethod(math.sqrt)
    sin = staticmethod(math.sin)
    cos = staticmethod(math.cos)
    atan2 = staticmethod(math.atan2)
    acos = staticmethod(math.acos)

    @staticmethod
    def minimum(a, b):
        return a if a < b else b

    @staticmethod
    def maximum(a, b):
        return a if a > b else b

    @staticmethod
    def where(c, a, b):
        return a if c else b


class _ArrayOps:
    """numpy namespace: the same formula code over batches (and candidate swivels)."""

    sqrt = staticmethod(np.sqrt)
    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    atan2 = staticmethod(np.arctan2)
    acos = staticmethod(np.arccos)
    minimum = staticmethod(np.minimum)
    maximum = staticmethod(np.maximum)
    where = staticmethod(np.where)


_TRUE1 = np.ones(1, dtype=bool)
_TRUE1.setflags(write=False)
_FALSE1 = np.zeros(1, dtype=bool)
_FALSE1.setflags(write=False)
_ZERO1 = np.zeros(1, dtype=int)
_ZERO1.setflags(write=False)

_S = _ScalarOps
_A = _ArrayOps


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
    U, F = g.U, g.F
    cq4 = xp.maximum(xp.minimum((d * d - g.U2F2) * g.i2UF, 1.0), g.cq4min)
    q4 = xp.acos(cq4)
    sq4 = xp.sqrt(xp.maximum(1.0 - cq4 * cq4, 0.0))
    c = (g.U2mF2 + d * d) / (2.0 * d)
    r = xp.sqrt(xp.maximum(U * U - c * c, 0.0))
    return q4, cq4, sq4, c, r


def _fk_components(xp, g, q1, q2, q3, q4, q5, q6, q7):
    """Right-arm FK in components: tip position (3) and hand rotation columns (x, y, z) (9)."""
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
    return (wx - H * hzx, wy - H * hzy, wz - H * hzz), (hxx, hxy, hxz, hyx, hyy, hyz, hzx, hzy, hzz)


def _pose_error_s(g, q, p, rt):
    """`_fk_components` + `_pose_error` for one arm on floats (math functions bound locally)."""
    cos, sin = math.cos, math.sin
    q1, q2, q3, q4, q5, q6, q7 = q
    c1, s1, c2, s2, c3, s3, c4, s4 = cos(q1), sin(q1), cos(q2), sin(q2), cos(q3), sin(q3), cos(q4), sin(q4)
    yx, yz = s1 * s2, -c1 * s2
    zx, zy, zz = -s1 * c2, s2, c1 * c2
    sxx, sxy, sxz = c3 * c1 + s3 * yx, s3 * c2, c3 * s1 + s3 * yz
    syx, syy, syz = -s3 * c1 + c3 * yx, c3 * c2, -s3 * s1 + c3 * yz
    exx, exy, exz = c4 * sxx + s4 * zx, c4 * sxy + s4 * zy, c4 * sxz + s4 * zz
    ezx, ezy, ezz = -s4 * sxx + c4 * zx, -s4 * sxy + c4 * zy, -s4 * sxz + c4 * zz
    U, F, H = g.U, g.F, g.H
    c5, s5, c6, s6, c7, s7 = cos(q5), sin(q5), cos(q6), sin(q6), cos(q7), sin(q7)
    ax_, ay_, az_ = c5 * exx + s5 * syx, c5 * exy + s5 * syy, c5 * exz + s5 * syz
    bx_, by_, bz_ = -s5 * exx + c5 * syx, -s5 * exy + c5 * syy, -s5 * exz + c5 * syz
    hyx, hyy, hyz = c6 * bx_ + s6 * ezx, c6 * by_ + s6 * ezy, c6 * bz_ + s6 * ezz
    zpx, zpy, zpz = -s6 * bx_ + c6 * ezx, -s6 * by_ + c6 * ezy, -s6 * bz_ + c6 * ezz
    hxx, hxy, hxz = c7 * ax_ + s7 * zpx, c7 * ay_ + s7 * zpy, c7 * az_ + s7 * zpz
    hzx, hzy, hzz = -s7 * ax_ + c7 * zpx, -s7 * ay_ + c7 * zpy, -s7 * az_ + c7 * zpz
    dx = -U * zx - F * ezx - H * hzx - p[0]
    dy = -U * zy - F * ezy - H * hzy - p[1]
    dz = -U * zz - F * ezz - H * hzz - p[2]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rt
    tr = (hxx * r00 + hxy * r10 + hxz * r20) + (hyx * r01 + hyy * r11 + hyz * r21) + (hzx * r02 + hzy * r12 + hzz * r22)
    ce = 0.5 * (tr - 1.0)
    return math.sqrt(dx * dx + dy * dy + dz * dz), math.acos(1.0 if ce > 1.0 else (-1.0 if ce < -1.0 else ce))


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
        self.U2F2 = U * U + F * F
        self.U2mF2 = U * U - F * F
        self.i2UF = 1.0 / (2.0 * U * F)
        self.lo = tuple(float(v) for v in chain.lower)
        self.hi = tuple(float(v) for v in chain.upper)
        self.lo_arr = np.asarray(chain.lower, float)
        self.hi_arr = np.asarray(chain.upper, float)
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


# ----------------------------------------------------------------------------- solver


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


def _barrier_s(lo, hi, im0, j, v):
    """Scalar joint-limit barrier b = (1 - m / m0)^2 for margin m = distance to the nearer limit < m0."""
    m = v - lo[j]
    m2 = hi[j] - v
    if m2 < m:
        m = m2
    t = 1.0 - m * im0[j]
    return t * t if t > 0.0 else 0.0


def _scalar_try(g, p, rt, phi_pref, pref_branch, tol_pos, tol_rot, warm=False):
    """Fast path for one target on floats.

    Cold: the preferred swivel is taken when it is feasible with every joint at least m0 from its
    limits (then it is the global minimum of the swivel cost, which is >= 0 and 0 there); otherwise
    None (the batched path searches a grid). Warm: from the preferred swivel (or, when that is
    infeasible, the nearest feasible swivel found by bisection), a bounded descent on
    J(phi) = wrap(phi - phi_pref)^2 + w_margin * sum_j b_j(phi) on the same shoulder branch: the
    elbow moves off the joint limits gradually, staying inside the feasible interval it is in.
    Returns None to fall back to the batched path."""
    S = _S
    px, py, pz = p
    H = g.H
    wx, wy, wz = px + H * rt[2], py + H * rt[5], pz + H * rt[8]
    dd = math.sqrt(wx * wx + wy * wy + wz * wz)
    far = dd > g.dmax
    if far:  # tip beyond reach (cold only): solve for the tip at reach on the line, hand turned least
        if warm:
            return None
        P = math.sqrt(px * px + py * py + pz * pz)
        rho = _soft_reach(S, dd, g.dmax, g.band)
        if not P > rho + H:
            return None
        ex, ey, ez = px / P, py / P, pz / P
        z1x, z1y, z1z = rt[2], rt[5], rt[8]
        kx, ky, kz = -(z1y * ez - z1z * ey), -(z1z * ex - z1x * ez), -(z1x * ey - z1y * ex)  # z1 x (-e)
        cth = -(z1x * ex + z1y * ey + z1z * ez)
        if cth <= -1.0 + 1e-9:
            return None
        f = 1.0 / (1.0 + cth)
        k2 = kx * kx + ky * ky + kz * kz
        Qm = (1.0 + (kx * kx - k2) * f, -kz + kx * ky * f, ky + kx * kz * f,
              kz + ky * kx * f, 1.0 + (ky * ky - k2) * f, -kx + ky * kz * f,
              -ky + kz * kx * f, kx + kz * ky * f, 1.0 + (kz * kz - k2) * f)
        p0, rt0 = p, rt
        rt = [Qm[3 * i] * rt0[j] + Qm[3 * i + 1] * rt0[3 + j] + Qm[3 * i + 2] * rt0[6 + j] for i in range(3) for j in range(3)]
        p = [(rho + H) * ex, (rho + H) * ey, (rho + H) * ez]
        wx, wy, wz = rho * ex, rho * ey, rho * ez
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
    kb = (nx * _T0x + ny * _T0y + nz * _T0z) / max(1.0 + nx * _B0x + ny * _B0y + nz * _B0z, 1e-9)
    ax_, ay_, az_ = _T0x - kb * (_B0x + nx), _T0y - kb * (_B0y + ny), _T0z - kb * (_B0z + nz)
    basis = (ax_, ay_, az_, ny * az_ - nz * ay_, nz * ax_ - nx * az_, nx * ay_ - ny * ax_)
    if phi_pref is None:
        phi_pref = 0.0
    elif not isinstance(phi_pref, float):  # an elbow vector
        hx, hy, hz = phi_pref
        phi_pref = math.atan2(hx * basis[3] + hy * basis[4] + hz * basis[5], hx * basis[0] + hy * basis[1] + hz * basis[2])
    lo, hi, im0 = g.lo, g.hi, g.im0
    n = (nx, ny, nz)

    (uxc, uxa, uxb), (uyc, uya, uyb), (uzc, uza, uzb), (xxc, xxa, xxb), (xyc, xya, xyb), (xzc, xza, xzb), \
        (m01c, m01a, m01b), (m11c, m11a, m11b), (m21c, m21a, m21b), (m20c, m20a, m20b), (m22c, m22a, m22b) = \
        _scalar_coeffs(g, (nx, ny, nz), basis, c, r, cq4, sq4, rt)
    atan2, sqrt, cos, sin = math.atan2, math.sqrt, math.cos, math.sin
    lo0, lo1, lo2, lo4, lo5, lo6 = lo[0], lo[1], lo[2], lo[4], lo[5], lo[6]
    hi0, hi1, hi2, hi4, hi5, hi6 = hi[0], hi[1], hi[2], hi[4], hi[5], hi[6]
    m00, m01, m02, _, m04, m05, m06 = g.m0
    im00, im01, im02, _, im04, im05, im06 = im0

    def attempt(phi, br=0):
        """(q, branch, barrier) at swivel phi on branch br (0: the preferred feasible one), or None."""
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
            co = _scalar_coeffs(g, n, basis, c, r, cq4, sq4, rt)
            if phi_pref != 0.0:
                cp_, sp_ = cos(phi_pref), sin(phi_pref)
                co = tuple((C, A * cp_ + B * sp_, B * cp_ - A * sp_) for C, A, B in co)
            found = _search_scalar(g, co, 0.0, _COLD_PEN2)
            if found is not None:
                qg, o = found
                q = tuple(lo[j] if v < lo[j] else (hi[j] if v > hi[j] else v)
                          for j, v in enumerate((qg[0], qg[1], qg[2], q4, qg[3], qg[4], qg[5])))
                phi = phi_pref + o
            elif far:
                q = _straight_arm_s(g, p0, rt0)
            else:
                return None
        if far:
            pe, re = _pose_error_s(g, q, p0, rt0)
        else:
            pe, re = _pose_error_s(g, q, p, rt)
            if not (pe < tol_pos and re < tol_rot):
                return None
        if phi > _PI:
            phi -= _TWO_PI
        elif phi < -_PI:
            phi += _TWO_PI
        return q, phi, pe, re
    first = attempt(phi)
    if first is not None and first[2] == 0.0:
        q = first[0]
    else:
        if first is None:  # nearest feasible swivel, bisected toward the preferred one
            prev_off = {1.0: 0.0, -1.0: 0.0}
            for off in _WARM_OFFSETS[1:]:
                first = attempt(phi_pref + off)
                if first is not None:
                    sgn = 1.0 if off > 0.0 else -1.0
                    a, b = prev_off[sgn], off
                    for _ in range(4):
                        mid = 0.5 * (a + b)
                        fm = attempt(phi_pref + mid)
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

        def cost(ph, b):
            e = ph - phi_pref
            return e * e + wm * b

        j0 = cost(phi, b0)
        h, dmax = _FD_STEP, _MAX_STEP
        for _ in range(_DESCENT_ITERS):
            if b0 == 0.0 and phi == phi_pref:
                break
            # finite differences of J on the joints with a barrier term only (the others are >= m0
            # from their limits: their terms stay 0 and they stay feasible over +-h, bar fast spins
            # near q2 = +-90 deg, which the line search below still checks on the full solution)
            act = _ACT_JOINTS[act_mask]
            jm = cost(phi - h, partial(phi - h, br, act))
            jp = cost(phi + h, partial(phi + h, br, act))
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
                    jt = cost(phi + step, at[2])
                    if jt < j0:
                        phi, q, b0, act_mask, j0, moved = phi + step, at[0], at[2], at[3], jt, True
                        break
                step *= 0.5
            if not moved or abs(step) < 1e-4:
                break
    pe, re = _pose_error_s(g, q, p, rt)
    if not (pe < tol_pos and re < tol_rot):
        return None
    if phi > _PI:
        phi -= _TWO_PI
    elif phi < -_PI:
        phi += _TWO_PI
    return q, phi, pe, re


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


_WARM_OFFSETS = tuple(math.radians(v) for v in (0.0, 0.25, -0.25, 0.5, -0.5, 1.0, -1.0, 2.0, -2.0, 3.0, -3.0, 4.5, -4.5,
                                                6.5, -6.5, 9.0, -9.0, 12.0, -12.0))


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
_CHUNK = 1200  # largest batch solved at once
_COLD_PEN2 = 0.05  # branch-2 penalty of an unseeded solve
_COLD_PEN = np.array([[0.0, _COLD_PEN2]])
_GRID = _rings(np.radians(np.arange(-180.0, 180.0, 5.0)), (20.0, 40.0, 60.0, 90.0, 130.0))  # the cold search (parabolic refinement)
_FINE = _rings(np.radians(np.arange(-180.0, 180.0, 0.5)), ())
_ZERO = _rings(np.zeros(1), ())
_GRID_S = tuple((tuple(zip(r.off.tolist(), np.cos(r.off).tolist(), np.sin(r.off).tolist(), r.d2.tolist())), r.bound_next)
                for r in _GRID)
_COEF_ORDER = (0, 1, 2, 0, 1, 2, 4, 5, 6)  # joint of each row of the 9-row joint array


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


def _search(g, K, phi_pref, pen, rings, refine=False, need_margin=False):
    """Candidate swivels phi_pref + o, o over `rings` (both branches): the feasible one of least cost
    J = o^2 + w_margin * barrier + branch penalty (see _MARGIN), else the least violating. A target
    stops after the ring where its best J is below every later ring's o^2 (so the answer is that of
    the whole grid). refine: one parabolic step on J about the pick (uniform 5 deg grid).

    K (11, M, 3) coefficients with phi_pref absorbed; pen (M, 2). Returns q (M, 7) without q4 (the
    4th column is left 0), phi (M,), feasible (M,), violation (M,) (0 where feasible). need_margin:
    count as feasible only picks with zero barrier (the fast first stage)."""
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
        C = ring.off.size
        V = (Ka.reshape(11 * m, 3) @ ring.T).reshape(11, m, C)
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
    if not ok.all():  # least violating over the whole grid
        nf = np.flatnonzero(~ok)
        offs = np.concatenate([ring.off for ring in rings])
        Kf = K[:, nf]
        V = (Kf.reshape(11 * nf.size, 3) @ np.concatenate([ring.T for ring in rings], axis=1)).reshape(11, nf.size, -1)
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
    b2 = br == 1
    out = np.empty((M, 7))
    out[:, 0] = np.where(b2, q[3], q[0])
    out[:, 1] = np.where(b2, q[4], q[1])
    out[:, 2] = np.where(b2, q[5], q[2])
    out[:, 3] = 0.0
    out[:, 4:] = q[6:].T
    phi = phi_pref + o
    phi = (phi + _PI) % _TWO_PI - _PI
    return out, phi, ok, viol


def _position_first(g, p, rt, w, dd, nvec):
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
    the limits where the line is outside them); the hand is R0 Rz(rho) with R0 = R1 R2 and the roll
    rho = q3 + q5, so trace(R_t^T R0 Rz(rho)) = (M00 + M11) cos rho + (M01 - M10) sin rho + M22
    (M = R_t^T R0) is largest at rho* = atan2(M01 - M10, M00 + M11), taken to the nearer end of
    [lo3 + lo5, hi3 + hi5] when outside; rho is split between q3 and q5 in proportion to their ranges.
    Of the two branches, the smaller clipping, then the smaller orientation error, wins."""
    lo, hi = g.lo_arr, g.hi_arr
    m = p.shape[0]
    u = p / np.maximum(np.linalg.norm(p, axis=1, keepdims=True), 1e-12)
    q1a = np.arctan2(u[:, 0], -u[:, 2])
    q2a = np.arctan2(-u[:, 1], np.hypot(u[:, 0], u[:, 2]))
    rlo, rhi = lo[2] + lo[4], hi[2] + hi[4]
    rmid, rhalf = 0.5 * (rlo + rhi), 0.5 * (rhi - rlo)
    share = (hi[2] - lo[2]) / (rhi - rlo)
    best = None
    for q1, q2 in ((q1a, q2a), (np.where(q1a > 0.0, q1a - _PI, q1a + _PI), _PI - q2a)):
        c1, c2 = np.clip(q1, lo[0], hi[0]), np.clip(q2, lo[1], hi[1])
        clip = np.abs(c1 - q1) + np.abs(c2 - q2)
        z = np.zeros(m)
        _, cols = _fk_components(_A, g, c1, c2, z, z, z, z, z)
        x0, y0, z0 = np.stack(cols[0:3], 1), np.stack(cols[3:6], 1), np.stack(cols[6:9], 1)
        t = lambda i, col: np.sum(rt[:, :, i] * col, axis=1)  # noqa: E731  M_ij = R_t[:, i] . R0[:, j]
        a_, b_ = t(0, x0) + t(1, y0), t(0, y0) - t(1, x0)
        rho = np.arctan2(b_, a_)
        off = (rho - rmid + _PI) % _TWO_PI - _PI
        rho = rmid + np.where(np.abs(off) <= rhalf, off, np.sign(off) * rhalf)
        ce = 0.5 * (a_ * np.cos(rho) + b_ * np.sin(rho) + t(2, z0) - 1.0)
        err = np.arccos(np.clip(ce, -1.0, 1.0))
        q3 = lo[2] + (rho - rlo) * share
        q = np.stack([c1, c2, q3, z, rho - q3, z, z], axis=1)
        q = np.clip(q, lo, hi)
        key = clip * 1e3 + err
        if best is None:
            best, best_key = q, key
        else:
            take = key < best_key - 1e-12
            best = np.where(take[:, None], q, best)
    return best


def _straight_arm_s(g, p, rt):
    """`_straight_arm` for one target on floats (p (3), rt row-major (9)) -> q (7)."""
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


def _sr_loop(g, q, p, rt, q_ref, rot_w, tol_pos, tol_rot, max_iter, lam0, w0, null_gain):
    """Limit-clipped SR-inverse loop (right-arm frame). Keeps each target's best iterate."""
    chain = g.right
    lo, hi = g.lo_arr, g.hi_arr
    m = q.shape[0]
    best_q = q.copy()
    best_score = np.full(m, np.inf)
    iters = np.zeros(m, dtype=int)
    active = np.ones(m, dtype=bool)
    eye7 = np.eye(7)
    for it in range(max_iter + 1):
        fk = arm_fk(chain, q)
        ep = p - fk.points[:, 3]
        er = rotation_log(rt @ np.swapaxes(fk.tip_rot, 1, 2))
        pe = np.linalg.norm(ep, axis=1)
        re = np.linalg.norm(er, axis=1)
        score = pe + rot_w * 0.1 * re
        better = active & (score < best_score)
        best_q[better] = q[better]
        best_score[better] = score[better]
        done = (pe < 0.5 * tol_pos) & (re < 0.5 * tol_rot)
        active &= ~done
        if it == max_iter or not active.any():
            break
        iters[active] += 1
        J = arm_jacobian(chain, q)
        W = np.concatenate([np.ones((m, 3)), np.repeat(rot_w[:, None], 3, axis=1)], axis=1)
        Jw = J * W[:, :, None]
        e = np.concatenate([ep, er], axis=1) * W
        w = manipulability(Jw)
        lam = np.where(w < w0, lam0 * (1.0 - w / w0) ** 2, 0.0) + 1e-6
        Js = sr_inverse(Jw, lam)
        dq = np.einsum("nij,nj->ni", Js, e)
        proj = eye7 - Js @ Jw
        dq += null_gain * np.einsum("nij,nj->ni", proj, q_ref - q)
        dq = np.where(active[:, None], dq, 0.0)
        q = np.clip(q + dq, lo, hi)
    return best_q, iters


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
    soft_reach: float = 0.01,
    lambda0: float = 0.02,
    w0: float = 0.02,
    null_gain: float = 0.05,
) -> ArmIKResult:
    """Solve the arm for hand-tip targets (shoulder frame): positions (N, 3), rotations (N, 3, 3).

    Preferred swivel, first given wins: swivel_seed (N,) (warm: the previous answer's swivel), the
    elbow of q_seed (N, 7) (warm), elbow_hint (N, 3) (a vector the elbow should point toward, e.g.
    an elbow position; only its part perpendicular to the shoulder -> wrist axis matters), else the
    natural elbow (swivel 0). q_seed also picks the shoulder branch. See the module docstring."""
    g = _geom(chain, soft_reach)
    mirror = chain.side == "left"
    # ---- fast path: one target on floats (numpy's per-call cost would dominate)
    if (type(target_pos) is np.ndarray and type(target_rot) is np.ndarray and target_pos.size == 3
            and target_rot.size == 9 and elbow_hint is None):
        p = target_pos.ravel().tolist()
        rt = target_rot.ravel().tolist()
        if math.isfinite(sum(p) + sum(rt)):
            if mirror:
                p[1] = -p[1]
                rt[1], rt[3], rt[5], rt[7] = -rt[1], -rt[3], -rt[5], -rt[7]
            pref_branch = 1
            phi = None
            if q_seed is not None:
                if type(q_seed) is np.ndarray:
                    q1s, q2s = float(q_seed.item(0)), float(q_seed.item(1))
                else:
                    q1s, q2s = np.asarray(q_seed, dtype=float).ravel()[:2].tolist()
                c2 = math.cos(q2s)
                pref_branch = 1 if c2 >= 0.0 else 2
                phi = (math.sin(q1s) * c2, -math.sin(q2s), -math.cos(q1s) * c2)
            if swivel_seed is not None:
                phi = float(swivel_seed.item(0) if type(swivel_seed) is np.ndarray else
                            np.asarray(swivel_seed, dtype=float).ravel()[0])
            out = _scalar_try(g, p, rt, phi, pref_branch, tol_pos, tol_rot, q_seed is not None or swivel_seed is not None)
            if out is not None:
                q, phi, pe, re = out
                buf = np.array((*q, phi, pe, re))
                res = object.__new__(ArmIKResult)  # frozen dataclass: fill its fields without __init__
                res.__dict__.update(q=buf[None, :7], swivel=buf[7:8], pos_err=buf[8:9], rot_err=buf[9:10],
                                    reachable=_TRUE1 if pe < tol_pos and re < tol_rot else _FALSE1,
                                    within_limits=_TRUE1, iterations=_ZERO1)
                return res
    p_in = np.asarray(target_pos, dtype=float).reshape(-1, 3)
    r_in = np.asarray(target_rot, dtype=float).reshape(-1, 3, 3)
    n_t = p_in.shape[0]
    if r_in.shape[0] != n_t:
        raise ValueError("target_pos and target_rot must have the same batch size")
    if n_t > _CHUNK:  # blocks that keep the (9, M, C) search arrays in cache; targets are independent
        kw = dict(elbow_hint=None, tol_pos=tol_pos, tol_rot=tol_rot, max_iter=max_iter, soft_reach=soft_reach,
                  lambda0=lambda0, w0=w0, null_gain=null_gain)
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
        p2, r2, w2 = _position_first(g, p[far], rt[far], w[far], dd[far], None)
        p_solve[far], rt_solve[far], w = p2, r2, w.copy()
        w[far] = w2
        dd = np.linalg.norm(w, axis=1)
    small = dd < 1e-9
    nvec = np.where(small[:, None], np.array(_DEFAULT_DIR), w / np.where(small, 1.0, dd)[:, None])
    d = np.where(far, dd, _soft_reach(_A, dd, g.dmax, g.band))
    d = np.maximum(d, g.dmin)
    q4, cq4, sq4, c, r = _arm_geometry(_A, g, d)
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
    q_sh, phi, ok, viol = _search(g, K, phi_pref, pen, _ZERO, need_margin=True)

    def stages(cand, Kc, q4c):
        """Retry the grid, then the fine grid, on targets `cand` (coefficients Kc, elbow q4c)."""
        for rings in (_GRID, _FINE):
            keep = ~ok[cand] & ~(far[cand] & (rings is _FINE))
            redo = cand[keep]
            if redo.size == 0:
                break
            q2_, phi2, ok2, viol2 = _search(g, Kc[:, keep], phi_pref[redo], pen[redo], rings, refine=rings is _GRID)
            better = ok2 | (viol2 < viol[redo])
            idx = redo[better]
            q_sh[idx], phi[idx], ok[idx], viol[idx] = q2_[better], phi2[better], ok2[better], viol2[better]
            q4[idx] = q4c[keep][better]

    rest = np.flatnonzero(~ok)
    if rest.size:
        stages(rest, K[:, rest], q4[rest])
    # inside the soft band a slightly bent elbow may be infeasible where the exact reach is not
    rest = np.flatnonzero(~ok & ~far & (dd > g.dmax - g.band))
    if rest.size:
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
    within = np.all((q >= g.lo_arr) & (q <= g.hi_arr), axis=1)
    reachable = (pe < tol_pos) & (re < tol_rot) & ~bad_in
    if bad_in.any():
        pe = np.where(bad_in, np.inf, pe)
        re = np.where(bad_in, np.inf, re)
    return ArmIKResult(q, phi, pe, re, reachable, within, iters)
