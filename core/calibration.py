"""Calibration math: grip point by pivoting, grip orientation, IMU mounting.

Pure numpy (no I/O, clocks or threads); the procedures that collect the samples and write the
profile are `toolpuppet.app.calibrate`. Conventions: metres, radians (degrees say so in their
names), quaternions x, y, z, w; a tool pose (t, R) maps tool-frame points to the world,
x_world = R x_tool + t.

Pivot calibration (as in surgical navigation). The grip point p (tool frame) stays at one world
point P while the tool is rocked about it, so for every sample i, R_i p + t_i = P, i.e.

    [R_i  −I] [p; P] = −t_i        stacked over N samples:  A x = b,  A (3N × 6).

The least-squares solution is unique only if the rotations span two independent axes: with no
rotation A has rank 3, with rotation about one axis a, (p + λa, P + λa) fits as well (rank 5).
So the singular values of A/√N are checked before the solution is trusted; the smallest one grows
with the rocking (≈ the rotation spread in radians about the less-rocked of two axes).

IMU mounting. The driver's pivot model is R_tool = Rz(h) · R_imu · R_mountᵀ (`drivers.pivot`),
R_mount the IMU's frame in the tool frame, h the heading of the IMU's reference frame. Gravity
removes the unknown heading: in a static pose the world's up ẑ seen in the tool frame is
R_toolᵀ ẑ = R_mount · (R_imuᵀ ẑ). Two or more known poses with different tilts give vector
pairs (u_imu,k → u_tool,k) and R_mount = argmin Σ w_k ‖u_tool,k − R u_imu,k‖² (Wahba's problem,
solved by SVD: B = Σ w u_tool u_imuᵀ = U S Vᵀ, R = U diag(1, 1, det U det V) Vᵀ). The heading is
then the mean yaw of R_tool,k R_mount R_imu,kᵀ, which is a pure rotation about ẑ when all agrees.

Grip orientation. A grip is the hand's frame in the tool frame (`core.grip`). Hand frame (rest
pose, arm hanging): +x the thumb's direction, −z along the fingers (+z toward the forearm), and the
palm faces +y for the right hand, −y for the left. From a guided pose, where the hand's world
rotation R_hand is known, the grip is R_grip = R_toolᵀ R_hand; named grips give it directly.

The posture-map fits are in core/calibration_fits.py.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .errors import ToolpuppetError
from .motions import Motion
from .rotations import (matrix_to_quat, quat_conj, quat_from_rotvec, quat_mul, quat_normalize,
                        quat_rotate, quat_slerp, quat_to_matrix, quat_to_rotvec)

_Z = np.array([0.0, 0.0, 1.0])


class CalibrationError(ToolpuppetError):
    """The data cannot give a trustworthy calibration; `reason` says why and what to do."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


# ----------------------------------------------------------------------------------------------
# rotation helpers


def quat_mean(quats: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Average rotation (Markley et al. 2007): the principal eigenvector of Σ w q qᵀ (sign-free)."""
    q = np.asarray(quats, dtype=float).reshape(-1, 4)
    w = np.ones(len(q)) if weights is None else np.asarray(weights, dtype=float)
    m = np.einsum("n,ni,nj->ij", w, q, q)
    _, vecs = np.linalg.eigh(m)
    return quat_normalize(vecs[:, -1])


def rotation_spread_deg(quats: np.ndarray) -> np.ndarray:
    """Principal standard deviations (deg, descending) of the rotations about their mean.

    The rotation vectors of q̄⁻¹ ⊗ q_i have covariance C; the result is √eig(C). A tool rocked in
    two directions has two large values; one rocked about a single axis has one.
    """
    q = np.asarray(quats, dtype=float).reshape(-1, 4)
    rv = quat_to_rotvec(quat_mul(quat_conj(quat_mean(q)), q))
    c = np.atleast_2d(np.cov(rv.T)) if len(q) > 1 else np.zeros((3, 3))
    return np.degrees(np.sqrt(np.clip(np.linalg.eigvalsh(c)[::-1], 0.0, None)))


def rpy_deg_from_matrix(m: np.ndarray) -> np.ndarray:
    """URDF fixed-axis roll, pitch, yaw (deg) of R = Rz(yaw) Ry(pitch) Rx(roll); inverse of
    `core.profile.rpy_quat`. At pitch ±90° (gimbal lock) roll is set to 0."""
    m = np.asarray(m, dtype=float)
    cp = np.hypot(m[..., 0, 0], m[..., 1, 0])
    pitch = np.arctan2(-m[..., 2, 0], cp)
    lock = cp < 1e-9
    roll = np.where(lock, 0.0, np.arctan2(m[..., 2, 1], m[..., 2, 2]))
    yaw = np.where(lock, np.arctan2(-m[..., 0, 1], m[..., 1, 1]), np.arctan2(m[..., 1, 0], m[..., 0, 0]))
    return np.degrees(np.stack([roll, pitch, yaw], axis=-1))


def rpy_deg_from_quat(q: np.ndarray) -> np.ndarray:
    return rpy_deg_from_matrix(quat_to_matrix(quat_normalize(q)))


def wahba(v_from: np.ndarray, v_to: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """The rotation R (3, 3) minimising Σ w_k ‖v_to,k − R v_from,k‖² (Kabsch/Wahba by SVD)."""
    a = np.asarray(v_from, dtype=float).reshape(-1, 3)
    b = np.asarray(v_to, dtype=float).reshape(-1, 3)
    w = np.ones(len(a)) if weights is None else np.asarray(weights, dtype=float)
    B = np.einsum("k,ki,kj->ij", w, b, a)
    u, _, vt = np.linalg.svd(B)
    d = np.sign(np.linalg.det(u) * np.linalg.det(vt)) or 1.0
    return u @ np.diag([1.0, 1.0, d]) @ vt


def _angle_between_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))


# ----------------------------------------------------------------------------------------------
# pivot calibration

PIVOT_MIN_SINGULAR = 0.12
"""Smallest accepted singular value of A/√N: about the spread (rad) of a ±12° rock in two axes."""


@dataclass(frozen=True)
class PivotResult:
    """The grip point p_tool (3,) in the tool frame and the world point p_pivot (3,) it stayed at.

    rms, max_error: of ‖R_i p + t_i − P‖ over the samples used (m); stderr: the standard error of
    p_tool (m, largest axis) from the residual and (AᵀA)⁻¹; singular_values of A/√N; spread_deg the
    principal rotation spreads; used/total samples (outliers beyond 3× the median are dropped once).
    """

    p_tool: np.ndarray
    p_pivot: np.ndarray
    rms: float
    max_error: float
    stderr: float
    singular_values: np.ndarray
    spread_deg: np.ndarray
    used: int
    total: int

    def good_enough(self, max_rms: float = 0.004, max_stderr: float = 0.001) -> bool:
        return self.rms <= max_rms and self.stderr <= max_stderr


def _pivot_system(positions: np.ndarray, rots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = len(positions)
    A = np.concatenate([rots, np.broadcast_to(-np.eye(3), (n, 3, 3))], axis=2).reshape(3 * n, 6)
    return A, -positions.reshape(3 * n)


def pivot_calibration(positions: np.ndarray, quats: np.ndarray, *,
                      min_singular: float = PIVOT_MIN_SINGULAR, min_samples: int = 30) -> PivotResult:
    """Solve [R_i −I][p; P] = −t_i by least squares; refuse degenerate (un-rocked) data.

    positions (N, 3), quats (N, 4): tool poses while the grip is held at one point and the tool is
    rocked about it. Raises CalibrationError when there are too few samples, when the singular
    values of the stacked system show the rotation does not pin the point down (not rocked, or
    rocked about one axis only), or when the solution leaves a residual that says the grip moved.
    """
    t = np.asarray(positions, dtype=float).reshape(-1, 3)
    q = np.asarray(quats, dtype=float).reshape(-1, 4)
    if len(t) != len(q):
        raise ValueError(f"{len(t)} positions but {len(q)} orientations")
    ok = np.all(np.isfinite(t), axis=1) & np.all(np.isfinite(q), axis=1)
    t, q = t[ok], quat_normalize(q[ok])
    total = len(t)
    if total < min_samples:
        raise CalibrationError(f"only {total} valid samples; need at least {min_samples} — "
                               "keep the source running while you rock the tool")
    rots = quat_to_matrix(q)
    spread = rotation_spread_deg(q)
    A, b = _pivot_system(t, rots)
    sv = np.linalg.svd(A, compute_uv=False) / np.sqrt(total)
    if sv[-1] < min_singular:
        if spread[1] < 1.0:
            how = ("the tool was hardly rotated" if spread[0] < 1.0 else
                   f"the tool turned about one axis only ({spread[0]:.1f}°, {spread[1]:.1f}° about the other)")
        else:
            how = f"the tool was rocked only {spread[0]:.1f}° × {spread[1]:.1f}° (spread, two main axes)"
        raise CalibrationError(
            f"degenerate pivot data: {how}, so the grip point is not determined (smallest singular "
            f"value of the pivot system {sv[-1]:.3f} < {min_singular:.3f}, condition "
            f"{sv[0] / max(sv[-1], 1e-15):.3g}); keep the grip still and rock the tool about it in "
            "two directions, at least ±15° each")
    x = np.linalg.lstsq(A, b, rcond=None)[0]
    used = np.ones(total, dtype=bool)
    err = np.linalg.norm(np.einsum("nij,j->ni", rots, x[:3]) + t - x[3:], axis=1)
    cut = max(3.0 * float(np.median(err)), 1e-4)
    if np.any(err > cut) and np.count_nonzero(err <= cut) >= max(min_samples, total // 2):
        used = err <= cut
        A2, b2 = _pivot_system(t[used], rots[used])
        x = np.linalg.lstsq(A2, b2, rcond=None)[0]
        err = np.linalg.norm(np.einsum("nij,j->ni", rots[used], x[:3]) + t[used] - x[3:], axis=1)
        A = A2
    m = int(np.count_nonzero(used))
    rms = float(np.sqrt(np.mean(err ** 2)))
    dof = max(3 * m - 6, 1)
    sigma2 = float(np.sum(err ** 2)) / dof
    cov = sigma2 * np.linalg.inv(A.T @ A)
    stderr = float(np.sqrt(np.max(np.diag(cov)[:3])))
    return PivotResult(x[:3], x[3:], rms, float(err.max()), stderr, sv, spread, m, total)


# ----------------------------------------------------------------------------------------------
# grip orientation

GRIP_NAMES = ("overhand", "underhand", "pistol", "two-handed")

# Hand axes in the tool frame (+x along the handle toward the working end, +z the tool's up):
# (thumb = hand +x, forearm = hand +z) for each side.
_X, _Y, _Zt = np.eye(3)
_NAMED_AXES = {
    # palm down on the handle, forearm across it from the hand's own side, thumb toward the butt
    "overhand": {"right": (-_X, -_Y), "left": (-_X, _Y)},
    # palm up under the handle, forearm across it from the hand's own side, thumb toward the end
    "underhand": {"right": (_X, -_Y), "left": (_X, _Y)},
    # pistol grip: forearm behind (−x), thumb up (+z), palm round the grip
    "pistol": {"right": (_Zt, -_X), "left": (_Zt, -_X)},
    # bat/broom: power grips, thumbs toward the working end, forearms along −z, palms facing out
    # to each side (right palm −y, left palm +y)
    "two-handed": {"right": (_X, -_Zt), "left": (_X, -_Zt)},
}


def _hand_rotation(thumb: np.ndarray, forearm: np.ndarray) -> np.ndarray:
    """Rotation whose x column is `thumb` and z column `forearm` (y = z × x)."""
    x, z = np.asarray(thumb, float), np.asarray(forearm, float)
    return np.stack([x, np.cross(z, x), z], axis=-1)


def named_grip_quat(name: str, side: str) -> np.ndarray:
    """The grip rotation (tool frame, x y z w) of a named grip for `side` ('left' | 'right')."""
    if name not in _NAMED_AXES:
        raise ValueError(f"unknown grip {name!r}; named grips are {', '.join(GRIP_NAMES)}")
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', not {side!r}")
    return matrix_to_quat(_hand_rotation(*_NAMED_AXES[name][side]))


GUIDED_HAND_MATRIX = _hand_rotation(_Zt, -_X)
"""The guided pose's hand rotation in the world, either hand: forearm level and pointing forward
(the hand's +z toward the elbow = world −X), thumb up (+Z), as in a handshake."""


def grip_from_guided_pose(tool_quats: np.ndarray, hand_world: np.ndarray = GUIDED_HAND_MATRIX
                          ) -> tuple[np.ndarray, float]:
    """Grip rotation R_grip = R_toolᵀ R_hand from tool orientations held in the guided pose.

    Returns the grip quaternion and the spread (deg, largest principal) of the held orientations.
    """
    q = quat_normalize(np.asarray(tool_quats, dtype=float).reshape(-1, 4))
    qt = quat_mean(q)
    qg = quat_normalize(quat_mul(quat_conj(qt), matrix_to_quat(np.asarray(hand_world, float))))
    return qg, float(rotation_spread_deg(q)[0]) if len(q) > 1 else 0.0


# ----------------------------------------------------------------------------------------------
# IMU mounting

STATIC_POSES: dict[str, tuple[np.ndarray, str]] = {
    "flat": (np.array([0.0, 0.0, 0.0, 1.0]),
             "lay the tool flat, pointing forward (away from you), its top up"),
    "upright": (matrix_to_quat(np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])),
                "stand the tool upright, working end up, its top toward you"),
    "side": (matrix_to_quat(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])),
             "lay the tool on its right side (its left side up), pointing forward"),
}
"""Known static tool orientations (tool frame → world) with the instruction for each."""


@dataclass(frozen=True)
class MountResult:
    """mount_quat: the IMU's frame in the tool frame; heading_deg: the IMU reference frame's yaw in
    the world; residual_deg: RMS angle between measured and known gravity directions;
    heading_spread_deg: the poses' disagreement on the heading; separation_deg: the largest angle
    between two poses' gravity directions."""

    mount_quat: np.ndarray
    heading_deg: float
    residual_deg: float
    heading_spread_deg: float
    separation_deg: float
    per_pose_deg: np.ndarray

    @property
    def mount_rpy_deg(self) -> np.ndarray:
        return rpy_deg_from_quat(self.mount_quat)

    def good_enough(self, max_residual_deg: float = 1.0) -> bool:
        return self.residual_deg <= max_residual_deg


def imu_mount_from_static_poses(imu_quats: Sequence[np.ndarray], tool_quats: np.ndarray, *,
                                min_separation_deg: float = 30.0) -> MountResult:
    """R_mount from K ≥ 2 static poses: imu_quats[k] the IMU's orientations (N_k, 4) (or one (4,))
    while the tool was held at the known orientation tool_quats[k] (tool → world).

    Raises CalibrationError when fewer than two poses are given or when the poses do not tilt the
    tool differently enough (gravity directions within `min_separation_deg`), which leaves the
    rotation about gravity undetermined.
    """
    if len(imu_quats) < 2 or len(imu_quats) != len(tool_quats):
        raise CalibrationError(f"need two or three static poses (IMU readings and known tool "
                               f"orientations), got {len(imu_quats)} and {len(tool_quats)}")
    qi = np.array([quat_mean(np.asarray(a, float)) for a in imu_quats])
    qt = quat_normalize(np.asarray(tool_quats, dtype=float).reshape(-1, 4))
    u_imu = quat_rotate(quat_conj(qi), _Z)
    u_tool = quat_rotate(quat_conj(qt), _Z)
    sep = _angle_between_deg(u_tool[:, None], u_tool[None, :])
    separation = float(sep.max())
    if separation < min_separation_deg:
        raise CalibrationError(
            f"the static poses tilt the tool alike (gravity directions at most {separation:.1f}° "
            f"apart, need {min_separation_deg:.0f}°), so the rotation about gravity is not "
            "determined; hold it in differently tilted poses, e.g. flat and then upright")
    imu_sep = float(_angle_between_deg(u_imu[:, None], u_imu[None, :]).max())
    if abs(imu_sep - separation) > 10.0:
        raise CalibrationError(
            f"the IMU turned {imu_sep:.0f}° between the poses but the known poses differ by "
            f"{separation:.0f}°: a pose was held differently from what was asked")
    r = wahba(u_imu, u_tool)
    per_pose = _angle_between_deg(u_imu @ r.T, u_tool)
    qm = matrix_to_quat(r)
    # Heading: the yaw of R_tool R_mount R_imuᵀ, ideally a pure rotation about ẑ.
    h = quat_to_matrix(quat_mul(quat_mul(qt, qm), quat_conj(qi)))
    yaw = np.arctan2(h[:, 1, 0], h[:, 0, 0])
    mean = np.arctan2(np.mean(np.sin(yaw)), np.mean(np.cos(yaw)))
    dev = np.degrees(np.angle(np.exp(1j * (yaw - mean))))
    return MountResult(qm, float(np.degrees(mean)), float(np.sqrt(np.mean(per_pose ** 2))),
                       float(np.max(np.abs(dev))), separation, per_pose)


def still_window(quats: np.ndarray, positions: np.ndarray | None = None) -> tuple[float, float]:
    """(largest rotation spread, deg; largest position std, m) of a window of samples."""
    rot = float(rotation_spread_deg(quats)[0]) if len(quats) > 1 else 0.0
    pos = 0.0 if positions is None or len(positions) < 2 else float(np.max(np.std(positions, axis=0)))
    return rot, pos


# ----------------------------------------------------------------------------------------------
# emulated calibration motions (what a person does during the procedures; for sim:// and tests)


def pivot_rocking_motion(p_tool: Sequence[float], p_pivot: Sequence[float], *, base_quat=None,
                         amplitude_deg: float = 25.0, rock_s: float = 8.0, move_s: float = 0.6,
                         hold_s: float = 4.0, hold_quat=None, name: str = "pivot_rock",
                         tool: str = "generic") -> Motion:
    """Grip point `p_tool` held at world `p_pivot` while the tool is rocked about it in two
    directions (a Lissajous tilt of ±amplitude about the tool's y and z axes, plus some roll) for
    `rock_s`; then it turns to `hold_quat` (default the base orientation) over `move_s` and is held
    still for `hold_s` (the guided pose). Loops."""
    p = np.asarray(p_tool, dtype=float)
    P = np.asarray(p_pivot, dtype=float)
    q0 = np.array([0, 0, 0, 1.0]) if base_quat is None else quat_normalize(base_quat)
    qh = q0 if hold_quat is None else quat_normalize(hold_quat)
    a = np.radians(amplitude_deg)
    period = rock_s + move_s + hold_s

    def pose(t):
        u = np.mod(t, period)
        w = 2 * np.pi / rock_s
        rv = np.stack([0.3 * a * np.sin(3 * w * u), a * np.sin(w * u), a * np.sin(2 * w * u)], -1)
        rock = quat_mul(q0, quat_from_rotvec(np.where((u < rock_s)[:, None], rv, 0.0)))
        s = np.clip((u - rock_s) / move_s, 0.0, 1.0)
        s = s * s * (3 - 2 * s)
        q = np.where((u < rock_s)[:, None], rock, quat_slerp(q0, qh, s))
        q = quat_normalize(q)
        return P - quat_rotate(q, np.broadcast_to(p, q.shape[:-1] + (3,))), q

    return Motion(name, tool, period, pose, "pivot calibration: grip held, tool rocked, then held in the guided pose")


def static_poses_motion(tool_quats: Sequence[np.ndarray], *, position=(0.5, 0.0, 0.9), hold_s: float = 1.5,
                        move_s: float = 0.4, lead_s: float = 0.0, name: str = "static_poses",
                        tool: str = "generic") -> Motion:
    """The tool held still at each orientation in turn for `hold_s`, turning between them over
    `move_s` (first pose after `lead_s`); then it stays at the last pose."""
    qs = quat_normalize(np.asarray(tool_quats, dtype=float).reshape(-1, 4))
    pos = np.asarray(position, dtype=float)
    step = hold_s + move_s
    period = lead_s + step * len(qs) + 3600.0

    def pose(t):
        u = np.clip(np.asarray(t, float) - lead_s, 0.0, None)
        k = np.minimum((u // step).astype(int), len(qs) - 1)
        local = u - k * step
        s = np.clip((local - hold_s) / move_s, 0.0, 1.0)
        s = s * s * (3 - 2 * s)
        nxt = np.minimum(k + 1, len(qs) - 1)
        q = quat_slerp(qs[k], qs[nxt], s)
        return np.broadcast_to(pos, q.shape[:-1] + (3,)).copy(), q

    return Motion(name, tool, period, pose, "IMU mounting: the tool held still in known orientations")
