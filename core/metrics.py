"""Motion-quality metrics: is the avatar holding the tool, smooth, within its joints and human?

Every per-frame function takes arrays with a leading frame axis N and returns per-frame values, so
one call scores a whole session; `summarise` turns them, with the balance metrics of
core/balance.py (centre of mass, support polygon, foot skate), into the figures reported side by
side (blend+IK against the IK-only baseline) and `format_table` prints them.

Joint arrays are indexed by a list of joint names (`names`), as the skeleton gives them (see
core/balance.py). World frame Z up, X forward, Y left, floor at z = 0. Quaternions scalar-last
(x, y, z, w). Pure numpy.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from .rotations import quat_angle, quat_conj, quat_mul, quat_normalize, quat_rotate, quat_to_matrix

# --------------------------------------------------------------------------------------------
# Smoothness and pops
# --------------------------------------------------------------------------------------------


def joint_jerk(values: np.ndarray, dt: float) -> np.ndarray:
    """Jerk magnitude per frame (N,): the backward third difference
    j_t = (x_t − 3x_{t−1} + 3x_{t−2} − x_{t−3}) / dt³, its norm over the last axis for positions
    (N, J, 3), its absolute value for angles (N, K); the max over joints/channels. Frames 0–2 are 0.

    Exact for cubic motion (x = a t³ → j = 6a); 0 for constant, linear and quadratic motion.
    Angles are taken as given (unwrap them first if they wrap).
    """
    x = np.asarray(values, dtype=float)
    out = np.zeros(x.shape[0])
    if x.shape[0] < 4:
        return out
    j = (x[3:] - 3.0 * x[2:-1] + 3.0 * x[1:-2] - x[:-3]) / dt**3
    mag = np.linalg.norm(j, axis=-1) if x.ndim >= 3 else np.abs(j)
    out[3:] = mag.reshape(mag.shape[0], -1).max(axis=-1) if mag.ndim > 1 else mag
    return out


def local_rotations(rotations: np.ndarray, parents: Sequence[int]) -> np.ndarray:
    """Local rotations q_local[j] = conj(q_world[parent j]) ⊗ q_world[j]; a root (parent < 0)
    keeps its world rotation."""
    q = np.asarray(rotations, dtype=float)
    par = np.asarray(parents)
    qp = np.where((par >= 0)[:, None], q[..., np.maximum(par, 0), :], np.array([0, 0, 0, 1.0]))
    return quat_mul(quat_conj(qp), q)


def max_joint_step(rotations: np.ndarray, parents: Sequence[int] | None = None) -> np.ndarray:
    """Pop detector (N,) rad: the largest angle any joint's rotation turns between frames t−1 and t,
    over world rotations (N, J, 4) and, with `parents`, over local ones too. Frame 0 is 0."""
    q = quat_normalize(rotations)
    out = np.zeros(q.shape[0])
    if q.shape[0] < 2:
        return out
    step = quat_angle(q[1:], q[:-1]).max(axis=-1)
    if parents is not None:
        ql = local_rotations(q, parents)
        step = np.maximum(step, quat_angle(ql[1:], ql[:-1]).max(axis=-1))
    out[1:] = step
    return out


def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0), n[..., 0]


def elbow_swivel_step(
    shoulder: np.ndarray, elbow: np.ndarray, wrist: np.ndarray, *, straight_ratio: float = 0.05
) -> np.ndarray:
    """Signed change (rad) of the elbow's swivel about the shoulder→wrist axis, frame t−1 → t.

    The swivel direction is the elbow's offset from the axis, e⊥ = (e − s) − ((e − s)·n) n,
    n = (w − s)/|w − s|. The previous frame's e⊥ is carried onto the current axis by the minimal
    rotation taking n_{t−1} to n_t (so moving the whole arm is not a swivel), then the step is
    atan2((a × b)·n_t, a·b). NaN where the swivel is undefined: the arm is straight
    (|e⊥| < straight_ratio·|e − s|) in either frame, or the axis reverses. Frame 0 is NaN.
    """
    s = np.asarray(shoulder, dtype=float)
    e = np.asarray(elbow, dtype=float)
    w = np.asarray(wrist, dtype=float)
    n, _ = _unit(w - s)
    u = e - s
    perp = u - np.sum(u * n, axis=-1, keepdims=True) * n
    perp_u, perp_len = _unit(perp)
    defined = perp_len >= straight_ratio * np.linalg.norm(u, axis=-1)
    out = np.full(s.shape[:-1], np.nan)
    if s.shape[0] < 2:
        return out
    n0, n1 = n[:-1], n[1:]
    cos = np.sum(n0 * n1, axis=-1)
    q = np.concatenate([np.cross(n0, n1), (1.0 + cos)[..., None]], axis=-1)
    q = quat_normalize(q)
    a = quat_rotate(q, perp_u[:-1])
    b = perp_u[1:]
    ang = np.arctan2(np.sum(np.cross(a, b) * n1, axis=-1), np.sum(a * b, axis=-1))
    ok = defined[:-1] & defined[1:] & (cos > -1.0 + 1e-6)
    out[1:] = np.where(ok, ang, np.nan)
    return out


def elbow_flips(
    shoulder: np.ndarray,
    elbow: np.ndarray,
    wrist: np.ndarray,
    threshold_deg: float = 45.0,
    *,
    straight_ratio: float = 0.05,
) -> np.ndarray:
    """Elbow flip per frame (N,) bool: |swivel step| (`elbow_swivel_step`) above `threshold_deg`.
    A straight arm (swivel undefined) never counts as a flip."""
    step = elbow_swivel_step(shoulder, elbow, wrist, straight_ratio=straight_ratio)
    return np.nan_to_num(np.abs(step), nan=0.0) > np.deg2rad(threshold_deg)


# --------------------------------------------------------------------------------------------
# Joint limits and hand errors
# --------------------------------------------------------------------------------------------


def joint_limit_violations(
    angles: np.ndarray, lower: np.ndarray, upper: np.ndarray, tol: float = 1e-9
) -> tuple[np.ndarray, np.ndarray]:
    """Per frame: number of joint angles (N, K) outside [lower − tol, upper + tol] (N,) int, and the
    largest excess max(lower − q, q − upper, 0) in rad (N,). NaN bounds mean unlimited."""
    q = np.asarray(angles, dtype=float)
    lo = np.nan_to_num(np.asarray(lower, dtype=float), nan=-np.inf)
    hi = np.nan_to_num(np.asarray(upper, dtype=float), nan=np.inf)
    excess = np.maximum(np.maximum(lo - q, q - hi), 0.0)
    count = np.sum(excess > tol, axis=-1)
    return count, excess.max(axis=-1)


def hand_errors(
    hand_pos: np.ndarray, hand_quat: np.ndarray, target_pos: np.ndarray, target_quat: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Position error |p − p*| (m) and orientation error ∠(q, q*) ∈ [0, π] (rad), per frame
    (any leading shape, e.g. (N,) or (N, hands)). q and −q are the same orientation."""
    pe = np.linalg.norm(np.asarray(hand_pos, float) - np.asarray(target_pos, float), axis=-1)
    ae = quat_angle(quat_normalize(hand_quat), quat_normalize(target_quat))
    return pe, ae


# --------------------------------------------------------------------------------------------
# Trunk posture
# --------------------------------------------------------------------------------------------

# Human active ranges of the thoracolumbar spine (degrees), from the American Academy of
# Orthopaedic Surgeons, "Joint Motion: Method of Measuring and Recording" (AAOS, 1965; reprinted
# 1988): flexion 80°, extension 25°, lateral bending 35° each side, rotation 45° each side.
# Signs as in `trunk_angles`: flexion + forward, lateral + to the left, axial + to the left.
TRUNK_RANGE_DEG: dict[str, tuple[float, float]] = {
    "flexion": (-25.0, 80.0),
    "lateral": (-35.0, 35.0),
    "axial": (-45.0, 45.0),
}
TRUNK_COMPONENTS = ("flexion", "lateral", "axial")


def trunk_euler_deg(q: np.ndarray, order: str = "flexion_first") -> np.ndarray:
    """(…, 3) degrees [flexion, lateral, axial] of rotations q (…, 4) in a frame X forward, Y left,
    Z up. Forward bend tips the up axis toward +X, lateral bend toward +Y (left), axial twist turns
    counter-clockwise seen from above (to the left).

    - order "flexion_first" (for the spine's own bend, the ISB flexion → lateral → axial order):
      R = R_y(flexion) · R_x(−lateral) · R_z(axial);
      flexion = atan2(R02, R22), lateral = atan2(R12, √(R10² + R11²)), axial = atan2(R10, R11).
    - order "heading_first" (a segment against the world vertical: heading, then tilt measured in
      the segment's own facing direction): R = R_z(axial) · R_y(flexion) · R_x(−lateral);
      axial = atan2(R10, R00), flexion = atan2(−R20, √(R21² + R22²)), lateral = −atan2(R21, R22).
    Both agree for a rotation about a single axis.
    """
    r = quat_to_matrix(quat_normalize(q))
    if order == "flexion_first":
        flex = np.arctan2(r[..., 0, 2], r[..., 2, 2])
        lat = np.arctan2(r[..., 1, 2], np.hypot(r[..., 1, 0], r[..., 1, 1]))
        axial = np.arctan2(r[..., 1, 0], r[..., 1, 1])
    elif order == "heading_first":
        axial = np.arctan2(r[..., 1, 0], r[..., 0, 0])
        flex = np.arctan2(-r[..., 2, 0], np.hypot(r[..., 2, 1], r[..., 2, 2]))
        lat = -np.arctan2(r[..., 2, 1], r[..., 2, 2])
    else:
        raise ValueError(f"unknown order {order!r}")
    return np.rad2deg(np.stack([flex, lat, axial], axis=-1))


def trunk_angles(
    rotations: np.ndarray,
    names: Sequence[str],
    *,
    pelvis: str = "pelvis",
    chest: str = "spine3",
    rest: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Trunk posture per frame, each (N, 3) degrees [flexion, lateral, axial] (`trunk_euler_deg`):

    - `chest_pelvis`: chest relative to pelvis, conj(q_pelvis) ⊗ q_chest — the spine's own bend
      (order "flexion_first");
    - `pelvis_world`, `chest_world`: each relative to the world (order "heading_first": axial is
      the heading, flexion and lateral the tilt from vertical in the segment's facing direction).

    Joint world rotations are taken to be identity in the rest pose with axes X forward, Y left,
    Z up; otherwise pass `rest` (J, 4), the rest-pose world rotations, and the angles are measured
    from them (q ⊗ conj(q_rest), the change since rest expressed in the world).
    """
    q = quat_normalize(rotations)
    idx = {n: i for i, n in enumerate(names)}
    if rest is not None:
        q = quat_mul(q, quat_conj(quat_normalize(rest)))
    qp = q[..., idx[pelvis], :]
    qc = q[..., idx[chest], :]
    return {
        "chest_pelvis": trunk_euler_deg(quat_mul(quat_conj(qp), qc)),
        "pelvis_world": trunk_euler_deg(qp, "heading_first"),
        "chest_world": trunk_euler_deg(qc, "heading_first"),
    }


def trunk_out_of_range_deg(
    angles_deg: np.ndarray, ranges: Mapping[str, tuple[float, float]] = TRUNK_RANGE_DEG
) -> np.ndarray:
    """How far outside the human ranges each frame is (N,) degrees: the largest excess over the
    [flexion, lateral, axial] components of `angles_deg` (N, 3); 0 inside."""
    a = np.asarray(angles_deg, dtype=float)
    lo = np.array([ranges[k][0] for k in TRUNK_COMPONENTS])
    hi = np.array([ranges[k][1] for k in TRUNK_COMPONENTS])
    return np.maximum(np.maximum(lo - a, a - hi), 0.0).max(axis=-1)


# --------------------------------------------------------------------------------------------
# Summary and table
# --------------------------------------------------------------------------------------------

# Summary key → (label, unit, format). `summarise` emits every key, NaN where its input is absent.
SUMMARY_FIELDS: dict[str, tuple[str, str, str]] = {
    "hand_pos_err_max_mm": ("hand position error, max", "mm", "{:.2f}"),
    "hand_pos_err_p95_mm": ("hand position error, p95", "mm", "{:.2f}"),
    "hand_ang_err_max_deg": ("hand orientation error, max", "deg", "{:.2f}"),
    "hand_ang_err_p95_deg": ("hand orientation error, p95", "deg", "{:.2f}"),
    "limit_violations": ("joint-limit violations", "count", "{:.0f}"),
    "limit_excess_max_deg": ("joint-limit excess, max", "deg", "{:.2f}"),
    "com_margin_min_mm": ("COM margin, min", "mm", "{:.1f}"),
    "com_margin_mean_mm": ("COM margin, mean", "mm", "{:.1f}"),
    "com_inside_frac": ("COM inside support", "fraction", "{:.3f}"),
    "foot_skate_max_mm": ("foot skate, max", "mm/frame", "{:.2f}"),
    "jerk_p95": ("joint jerk, p95", "m/s^3", "{:.3g}"),  # of the joints' world positions, the worst joint
    "elbow_flips": ("elbow flips", "count", "{:.0f}"),
    "max_joint_step_deg": ("max joint step", "deg", "{:.2f}"),
    "trunk_out_of_range_max_deg": ("trunk out of range, max", "deg", "{:.2f}"),
    "invalid_frames": ("invalid frames", "count", "{:.0f}"),
    "frames": ("frames", "count", "{:.0f}"),
}

# Per-frame inputs `summarise` reads (all optional), with their units:
#   hand_pos_err (m), hand_ang_err (rad)  — (N,) or (N, hands)
#   limit_count (N,) int, limit_excess (N,) rad
#   com_margin (N,) m (NaN = no support)
#   foot_skate (N,) m/frame, jerk (N,), elbow_flips (N,) or (N, arms) bool,
#   max_joint_step (N,) rad, trunk_out_of_range_deg (N,), invalid (N,) bool
SUMMARY_INPUTS = (
    "hand_pos_err", "hand_ang_err", "limit_count", "limit_excess", "com_margin", "foot_skate",
    "jerk", "elbow_flips", "max_joint_step", "trunk_out_of_range_deg", "invalid",
)


def _stat(x: np.ndarray | None, fn, scale: float = 1.0) -> float:
    if x is None:
        return float("nan")
    x = np.asarray(x, dtype=float).ravel()
    x = x[np.isfinite(x)]
    return float(fn(x)) * scale if x.size else float("nan")


def summarise(metrics: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Session figures (keys of SUMMARY_FIELDS, units in the key) from per-frame metrics (keys of
    SUMMARY_INPUTS). Statistics skip non-finite values; `invalid_frames` counts frames flagged in
    `invalid` or with a non-finite value in any input other than `com_margin` (NaN there only means
    no support); `com_inside_frac` counts frames without support as outside."""
    g = metrics.get
    p95 = lambda x: np.percentile(x, 95.0)  # noqa: E731
    to_deg = 180.0 / np.pi
    out: dict[str, float] = {
        "hand_pos_err_max_mm": _stat(g("hand_pos_err"), np.max, 1e3),
        "hand_pos_err_p95_mm": _stat(g("hand_pos_err"), p95, 1e3),
        "hand_ang_err_max_deg": _stat(g("hand_ang_err"), np.max, to_deg),
        "hand_ang_err_p95_deg": _stat(g("hand_ang_err"), p95, to_deg),
        "limit_violations": _stat(g("limit_count"), np.sum),
        "limit_excess_max_deg": _stat(g("limit_excess"), np.max, to_deg),
        "com_margin_min_mm": _stat(g("com_margin"), np.min, 1e3),
        "com_margin_mean_mm": _stat(g("com_margin"), np.mean, 1e3),
        "foot_skate_max_mm": _stat(g("foot_skate"), np.max, 1e3),
        "jerk_p95": _stat(g("jerk"), p95),
        "elbow_flips": _stat(g("elbow_flips"), np.sum),
        "max_joint_step_deg": _stat(g("max_joint_step"), np.max, to_deg),
        "trunk_out_of_range_max_deg": _stat(g("trunk_out_of_range_deg"), np.max),
    }
    margin = g("com_margin")
    if margin is None:
        out["com_inside_frac"] = float("nan")
    else:
        m = np.asarray(margin, dtype=float)
        out["com_inside_frac"] = float(np.mean(np.nan_to_num(m, nan=-1.0) > 0.0)) if m.size else float("nan")

    present = [np.asarray(metrics[k]) for k in SUMMARY_INPUTS if k in metrics]
    n = max((a.shape[0] for a in present if a.ndim >= 1), default=0)
    bad = np.zeros(n, dtype=bool)
    for k in SUMMARY_INPUTS:
        if k not in metrics or k == "com_margin":
            continue
        a = np.asarray(metrics[k])
        if k == "invalid":
            bad |= a.astype(bool).reshape(n, -1).any(axis=-1)
        elif np.issubdtype(a.dtype, np.floating):
            bad |= ~np.isfinite(a).reshape(n, -1).all(axis=-1)
    out["invalid_frames"] = float(bad.sum())
    out["frames"] = float(n)
    return {k: out[k] for k in SUMMARY_FIELDS}


def format_table(rows: Mapping[str, Mapping[str, float]]) -> str:
    """Side-by-side table: one column per run (e.g. "blend+IK", "IK-only"), one line per metric
    (label, unit, values), right-aligned. Metrics are the union of the runs' keys, in
    SUMMARY_FIELDS order first; a missing or NaN value prints as "-"."""
    columns = list(rows)
    keys = [k for k in SUMMARY_FIELDS if any(k in rows[c] for c in columns)]
    keys += sorted({k for c in columns for k in rows[c]} - set(keys))

    def cell(key: str, col: str) -> str:
        v = rows[col].get(key)
        if v is None or not np.isfinite(v):
            return "-"
        return SUMMARY_FIELDS.get(key, (key, "", "{:.4g}"))[2].format(v)

    labels = [SUMMARY_FIELDS.get(k, (k, "", ""))[0] for k in keys]
    units = [SUMMARY_FIELDS.get(k, (k, "", ""))[1] for k in keys]
    body = [[cell(k, c) for c in columns] for k in keys]
    w_label = max([len("metric")] + [len(s) for s in labels])
    w_unit = max([len("unit")] + [len(s) for s in units])
    w_cols = [max([len(c)] + [len(r[i]) for r in body]) for i, c in enumerate(columns)]
    head = f"{'metric':<{w_label}}  {'unit':<{w_unit}}  " + "  ".join(
        f"{c:>{w}}" for c, w in zip(columns, w_cols)
    )
    lines = [head.rstrip(), "-" * len(head.rstrip())]
    for label, unit, r in zip(labels, units, body):
        line = f"{label:<{w_label}}  {unit:<{w_unit}}  " + "  ".join(
            f"{v:>{w}}" for v, w in zip(r, w_cols)
        )
        lines.append(line.rstrip())
    return "\n".join(lines)
