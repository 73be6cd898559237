"""Rotation math over batches: unit quaternions stored scalar-last (x, y, z, w), 3x3 matrices.

Every function takes arrays with any leading batch shape and broadcasts over it, so one call serves
one frame live or a whole session offline. Pure numpy, no state.
"""

from __future__ import annotations

import math

import numpy as np

IDENTITY_QUAT = np.array([0.0, 0.0, 0.0, 1.0])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with a non-negative scalar part (the canonical one of the pair ±q)."""
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    q = q / np.where(n > 0.0, n, 1.0)
    return np.where(q[..., 3:4] < 0.0, -q, q)


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion)."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def _bilinear_tensors() -> tuple[np.ndarray, np.ndarray]:
    """Constant tensors that make the Hamilton product and the rotation matrix one matmul each.

    (a ⊗ b)_k = Σ_ij a_i b_j M_ijk and R(q)_kl = Σ_ij q_i q_j T_ijkl (for unit q), so both are an
    outer product followed by a (16 → 4) or (16 → 9) matrix product: two numpy calls instead of
    dozens, which is what a one-frame live call pays for.
    """
    e = np.eye(4)

    def mul(a, b):
        ax, ay, az, aw = a
        bx, by, bz, bw = b
        return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                         aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])

    def mat(q):  # homogeneous form, equal to the rotation matrix for |q| = 1
        x, y, z, w = q
        return np.array([[w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
                         [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
                         [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z]])

    m = np.array([[mul(e[i], e[j]) for j in range(4)] for i in range(4)]).reshape(16, 4)
    t = np.array([[(mat(e[i] + e[j]) - mat(e[i]) - mat(e[j])) / 2 if i != j else mat(e[i])
                   for j in range(4)] for i in range(4)]).reshape(16, 9)
    return m, t


_MUL16, _MAT16 = _bilinear_tensors()


def _outer16(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a[..., :, None] * b[..., None, :]).reshape(np.broadcast_shapes(a.shape, b.shape)[:-1] + (16,))


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b (apply b, then a)."""
    return _outer16(np.asarray(a, dtype=float), np.asarray(b, dtype=float)) @ _MUL16


_LEVI_CIVITA = np.zeros((3, 3, 3))
_LEVI_CIVITA[0, 1, 2] = _LEVI_CIVITA[1, 2, 0] = _LEVI_CIVITA[2, 0, 1] = 1.0
_LEVI_CIVITA[0, 2, 1] = _LEVI_CIVITA[2, 1, 0] = _LEVI_CIVITA[1, 0, 2] = -1.0


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b over the last axis, (a × b)_i = ε_ijk a_j b_k: one call, where np.cross makes many."""
    return np.einsum("ijk,...j,...k->...i", _LEVI_CIVITA, a, b)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v by unit quaternions q: v' = v + 2w(u×v) + 2u×(u×v)."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    u = q[..., :3]
    t = 2.0 * cross(u, v)
    return v + q[..., 3:4] * t + cross(u, t)


def quat_from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Quaternion of a rotation by `angle` (rad) about unit `axis`."""
    axis = np.asarray(axis, dtype=float)
    half = 0.5 * np.asarray(angle, dtype=float)[..., None]
    return np.concatenate([axis * np.sin(half), np.cos(half)], axis=-1)


def quat_from_rotvec(rv: np.ndarray) -> np.ndarray:
    """Exponential map: rotation vector (axis × angle) to quaternion."""
    rv = np.asarray(rv, dtype=float)
    angle = np.linalg.norm(rv, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(a/2)/a → 1/2 as a → 0 (Taylor: 1/2 - a²/48).
    small = angle < 1e-8
    k = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / np.where(small, 1.0, angle))
    return np.concatenate([rv * k, np.cos(half)], axis=-1)


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Logarithm map: quaternion to rotation vector with angle in [0, π]."""
    q = quat_normalize(q)
    s = np.linalg.norm(q[..., :3], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., 3:4])
    small = s < 1e-8
    k = np.where(small, 2.0, angle / np.where(small, 1.0, s))
    return q[..., :3] * k


def quat_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (rad, in [0, π]) of the rotation taking a to b."""
    d = np.abs(np.sum(np.asarray(a, float) * np.asarray(b, float), axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def quat_slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation from a (t=0) to b (t=1) along the shorter arc."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    t = np.asarray(t, dtype=float)[..., None]
    d = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(d < 0.0, -b, b)
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    sin_t = np.sin(theta)
    near = sin_t < 1e-6
    safe = np.where(near, 1.0, sin_t)
    wa = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    wb = np.where(near, t, np.sin(t * theta) / safe)
    out = wa * a + wb * b
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (…, 3, 3) of unit quaternions (…, 4)."""
    q = np.asarray(q, dtype=float)
    return (_outer16(q, q) @ _MAT16).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Unit quaternion (w ≥ 0) of rotation matrices, by Shepperd's method (stable for any angle)."""
    m = np.asarray(m, dtype=float)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    # Four candidate formulas; each is well conditioned when its pivot is the largest.
    cands = np.stack(
        [
            np.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1], 1 + trace], -1),
            np.stack([1 + m00 - m11 - m22, m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 2, 1] - m[..., 1, 2]], -1),
            np.stack([m[..., 0, 1] + m[..., 1, 0], 1 - m00 + m11 - m22, m[..., 1, 2] + m[..., 2, 1], m[..., 0, 2] - m[..., 2, 0]], -1),
            np.stack([m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], 1 - m00 - m11 + m22, m[..., 1, 0] - m[..., 0, 1]], -1),
        ],
        axis=-2,
    )
    pivots = np.stack([trace, m00, m11, m22], axis=-1)
    best = np.argmax(pivots, axis=-1)
    q = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    return quat_normalize(q)


def axis_rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues: matrices (…, 3, 3) rotating by `angle` about fixed unit `axis` (3,)."""
    axis = np.asarray(axis, dtype=float)
    angle = np.asarray(angle, dtype=float)
    k = np.array(
        [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]]
    )
    s = np.sin(angle)[..., None, None]
    c = np.cos(angle)[..., None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def axes_rotations(axes: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Rodrigues for K fixed unit axes (K, 3) at once: matrices (…, K, 3, 3) for angles (…, K)."""
    axes = np.asarray(axes, dtype=float)
    k = np.zeros(axes.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -axes[..., 2], axes[..., 1], -axes[..., 0]
    k = k - np.swapaxes(k, -1, -2)
    angles = np.asarray(angles, dtype=float)[..., None, None]
    return np.eye(3) + np.sin(angles) * k + (1.0 - np.cos(angles)) * (k @ k)


def rotation_log(m: np.ndarray) -> np.ndarray:
    """Rotation vector of matrices (…, 3, 3), robust near 0 and π."""
    return quat_to_rotvec(matrix_to_quat(m))


def look_rotation(forward: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Matrix whose x column is `forward` and whose z column is `up` made orthogonal to it."""
    f = np.asarray(forward, dtype=float)
    f = f / np.linalg.norm(f, axis=-1, keepdims=True)
    u = np.asarray(up, dtype=float)
    u = u - np.sum(u * f, axis=-1, keepdims=True) * f
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    left = cross(u, f)
    return np.stack([f, left, u], axis=-1)


# ----------------------------------------------------------------------------------------------
# Component formulas: vectors and matrices passed as tuples of components, each a float (one
# frame, evaluated with `math`) or an array (N,) (a batch, evaluated with numpy). The same code
# serves both: numpy's per-call overhead would dominate one frame's few dozen flops.
# A 3x3 matrix is a 9-tuple, row-major (m00, m01, m02, m10, ..., m22).


class FloatOps:
    """Float namespace for the component formulas (one frame)."""

    import math as _m
    sqrt = staticmethod(_m.sqrt)
    sin = staticmethod(_m.sin)
    cos = staticmethod(_m.cos)
    acos = staticmethod(_m.acos)
    exp = staticmethod(_m.exp)
    atan2 = staticmethod(_m.atan2)
    del _m

    @staticmethod
    def minimum(a, b):
        return a if a < b else b

    @staticmethod
    def maximum(a, b):
        return a if a > b else b

    @staticmethod
    def clip(a, lo, hi):
        return lo if a < lo else (hi if a > hi else a)

    @staticmethod
    def where(c, a, b):
        return a if c else b


class ArrayOps:
    """numpy namespace for the component formulas (a batch)."""

    sqrt = staticmethod(np.sqrt)
    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    acos = staticmethod(np.arccos)
    exp = staticmethod(np.exp)
    atan2 = staticmethod(np.arctan2)
    minimum = staticmethod(np.minimum)
    maximum = staticmethod(np.maximum)
    where = staticmethod(np.where)

    @staticmethod
    def clip(a, lo, hi):
        return np.minimum(np.maximum(a, lo), hi)


def c_matmul(a, b):
    """a b for 3x3 component tuples."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8,
            a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8,
            a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8)


def c_tmatmul(a, b):
    """aᵀ b for 3x3 component tuples."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (a0 * b0 + a3 * b3 + a6 * b6, a0 * b1 + a3 * b4 + a6 * b7, a0 * b2 + a3 * b5 + a6 * b8,
            a1 * b0 + a4 * b3 + a7 * b6, a1 * b1 + a4 * b4 + a7 * b7, a1 * b2 + a4 * b5 + a7 * b8,
            a2 * b0 + a5 * b3 + a8 * b6, a2 * b1 + a5 * b4 + a8 * b7, a2 * b2 + a5 * b5 + a8 * b8)


def c_matvec(m, v):
    """m v for a 3x3 component tuple and a 3-vector."""
    x, y, z = v
    return (m[0] * x + m[1] * y + m[2] * z, m[3] * x + m[4] * y + m[5] * z, m[6] * x + m[7] * y + m[8] * z)


def c_tmatvec(m, v):
    """mᵀ v for a 3x3 component tuple and a 3-vector."""
    x, y, z = v
    return (m[0] * x + m[3] * y + m[6] * z, m[1] * x + m[4] * y + m[7] * z, m[2] * x + m[5] * y + m[8] * z)


def c_quat_to_matrix(x, y, z, w):
    """Rotation matrix components of a unit quaternion (x, y, z, w)."""
    xx, yy, zz, ww = x * x, y * y, z * z, w * w
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    return (ww + xx - yy - zz, 2.0 * (xy - wz), 2.0 * (xz + wy),
            2.0 * (xy + wz), ww - xx + yy - zz, 2.0 * (yz - wx),
            2.0 * (xz - wy), 2.0 * (yz + wx), ww - xx - yy + zz)


def c_quat_mul(a, b):
    """Hamilton product a ⊗ b of component 4-tuples (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def c_quat_slerp(xp, a, b, t):
    """`quat_slerp` on component 4-tuples: shorter arc, linear weights where sin θ < 1e-6."""
    d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
    if xp is FloatOps:          # the same steps with float branches instead of where/clip calls
        sgn = -1.0 if d < 0.0 else 1.0
        d *= sgn
        theta = math.acos(1.0 if d > 1.0 else d)
        sin_t = math.sin(theta)
        if sin_t < 1e-6:
            wa, wb = 1.0 - t, t * sgn
        else:
            wa, wb = math.sin((1.0 - t) * theta) / sin_t, math.sin(t * theta) / sin_t * sgn
        ox, oy, oz, ow = wa * a[0] + wb * b[0], wa * a[1] + wb * b[1], wa * a[2] + wb * b[2], wa * a[3] + wb * b[3]
        k = 1.0 / math.sqrt(ox * ox + oy * oy + oz * oz + ow * ow)
        return ox * k, oy * k, oz * k, ow * k
    sgn = xp.where(d < 0.0, -1.0, 1.0)
    d = d * sgn
    theta = xp.acos(xp.clip(d, -1.0, 1.0))
    sin_t = xp.sin(theta)
    near = sin_t < 1e-6
    safe = xp.where(near, 1.0, sin_t)
    wa = xp.where(near, 1.0 - t, xp.sin((1.0 - t) * theta) / safe)
    wb = xp.where(near, t, xp.sin(t * theta) / safe) * sgn
    ox, oy, oz, ow = wa * a[0] + wb * b[0], wa * a[1] + wb * b[1], wa * a[2] + wb * b[2], wa * a[3] + wb * b[3]
    k = 1.0 / xp.sqrt(ox * ox + oy * oy + oz * oz + ow * ow)
    return ox * k, oy * k, oz * k, ow * k


def c_rot_zxy(xp, a, b, c):
    """R_z(a) R_x(b) R_y(c) as a 3x3 component tuple: `c_axes_rotations` of those axes, multiplied out."""
    ca, sa, cb, sb, cc, sc = xp.cos(a), xp.sin(a), xp.cos(b), xp.sin(b), xp.cos(c), xp.sin(c)
    sasb, casb = sa * sb, ca * sb
    return (ca * cc - sasb * sc, -sa * cb, ca * sc + sasb * cc,
            sa * cc + casb * sc, ca * cb, sa * sc - casb * cc,
            -cb * sc, sb, cb * cc)


def c_rot_yxz(xp, a, b, c):
    """R_y(a) R_x(b) R_z(c) as a 3x3 component tuple: `c_axes_rotations` of those axes, multiplied out."""
    ca, sa, cb, sb, cc, sc = xp.cos(a), xp.sin(a), xp.cos(b), xp.sin(b), xp.cos(c), xp.sin(c)
    sasb, casb = sa * sb, ca * sb
    return (ca * cc + sasb * sc, sasb * cc - ca * sc, sa * cb,
            cb * sc, cb * cc, -sb,
            casb * sc - sa * cc, sa * sc + casb * cc, ca * cb)


def c_axes_rotations(xp, axes, angles):
    """Product R(a_1, θ_1) R(a_2, θ_2) … as a 3x3 component tuple, for signed coordinate axes a_i.

    `axes`: per rotation (k, σ) with a = σ e_k; right-multiplying by the rotation about e_k mixes
    only the columns i, j that follow k cyclically: col_i' = c col_i + s col_j,
    col_j' = −s col_i + c col_j, with c = cos θ, s = σ sin θ.
    """
    cols = None
    cos, sin = xp.cos, xp.sin
    for (k, sigma), q in zip(axes, angles):
        c, s = cos(q), sin(q)
        if sigma < 0:
            s = -s
        if cols is None:        # the first rotation's columns as they are (no products with the identity)
            if k == 0:
                cols = [(1.0, 0.0, 0.0), (0.0, c, s), (0.0, -s, c)]
            elif k == 1:
                cols = [(c, 0.0, -s), (0.0, 1.0, 0.0), (s, 0.0, c)]
            else:
                cols = [(c, s, 0.0), (-s, c, 0.0), (0.0, 0.0, 1.0)]
            continue
        i, j = (k + 1) % 3, (k + 2) % 3
        (a0, a1, a2), (b0, b1, b2) = cols[i], cols[j]
        cols[i] = (c * a0 + s * b0, c * a1 + s * b1, c * a2 + s * b2)
        cols[j] = (c * b0 - s * a0, c * b1 - s * a1, c * b2 - s * a2)
    x, y, z = cols
    return (x[0], y[0], z[0], x[1], y[1], z[1], x[2], y[2], z[2])
