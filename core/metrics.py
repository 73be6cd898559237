"""Motion-quality metrics: is the avatar holding the tool, balanced, planted, smooth and human?

Every per-frame function takes arrays with a leading frame axis N and returns per-frame values, so
one call scores a whole session; `summarise` turns them into the figures reported side by side
(blend+IK against the IK-only baseline) and `format_table` prints them.

Joint arrays are indexed by a list of joint names (`names`), as the skeleton gives them:
`pelvis`, `spine1`, `spine2`, `spine3`, `neck`, `head`, and per side `l_`/`r_`: `clavicle`,
`shoulder`, `elbow`, `wrist`, `hand`, `hip`, `knee`, `ankle`, `toe`. World frame Z up, X forward,
Y left, floor at z = 0. Quaternions scalar-last (x, y, z, w). Pure numpy.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from .rotations import quat_angle, quat_conj, quat_mul, quat_normalize, quat_rotate, quat_to_matrix

SIDES = ("l_", "r_")

# --------------------------------------------------------------------------------------------
# Centre of mass
# --------------------------------------------------------------------------------------------

# Segment inertial parameters, adult male, from
#   P. de Leva, "Adjustments to Zatsiorsky-Seluyanov's segment inertia parameters",
#   J. Biomechanics 29(9):1223-1230, 1996, Table 4 (male column).
# Each row: (segment, mass fraction of body mass, proximal point, distal point,
#            COM position as a fraction of the proximal→distal length, measured from proximal).
# de Leva's endpoints and the skeleton points standing in for them:
#   VERT (vertex, top of head)   → `head_top` argument, or estimated from neck→head (see below)
#   CERV (cervicale, C7)         → `neck`
#   XYPH (xiphoid process)       → `spine3` (chest)
#   OMPH (omphalion, navel)      → `spine1` (lumbar)
#   MIDH (mid-point of hip joint centres) → midpoint of `l_hip`, `r_hip`
#   SJC/EJC/WJC, HJC/KJC, LMAL (lateral malleolus) → shoulder/elbow/wrist, hip/knee/ankle
# The hand (WJC→MET3, COM at 79.00 %) is represented by `hand`, the palm centre, which lies where
# the hand's COM does, so its fraction along wrist→hand is 1. The foot (HEEL→TTIP, COM at 44.15 %)
# has no heel joint here; ankle→toe at 0.35 puts the COM ~ 44 % of foot length from the heel for
# a heel ~ 5 cm behind the ankle. Mass fractions sum to exactly 1 (de Leva's table does).
SEGMENT_TABLE: tuple[tuple[str, float, str, str, float], ...] = (
    ("head_neck", 0.0694, "vertex", "neck", 0.5002),
    ("upper_trunk", 0.1596, "neck", "spine3", 0.5066),
    ("middle_trunk", 0.1633, "spine3", "spine1", 0.4502),
    ("lower_trunk", 0.1117, "spine1", "midhip", 0.6115),
) + tuple(
    row
    for s in SIDES
    for row in (
        (f"{s}upper_arm", 0.0271, f"{s}shoulder", f"{s}elbow", 0.5772),
        (f"{s}forearm", 0.0162, f"{s}elbow", f"{s}wrist", 0.4574),
        (f"{s}hand", 0.0061, f"{s}wrist", f"{s}hand", 1.0),
        (f"{s}thigh", 0.1416, f"{s}hip", f"{s}knee", 0.4095),
        (f"{s}shank", 0.0433, f"{s}knee", f"{s}ankle", 0.4459),
        (f"{s}foot", 0.0137, f"{s}ankle", f"{s}toe", 0.35),
    )
)

# Without `head_top`, the vertex is estimated as head + HEAD_TOP_FACTOR · (head − neck): with the
# `head` joint at the skull base (~ 0.10 m above C7) and the vertex ~ 0.24 m above C7 (de Leva's
# male head length 24.29 cm), the vertex is 1.4 neck→head lengths beyond the head joint.
HEAD_TOP_FACTOR = 1.4


def mass_fractions() -> dict[str, float]:
    """Segment name → fraction of body mass (de Leva 1996); the values sum to 1."""
    return {row[0]: row[1] for row in SEGMENT_TABLE}


def _index(names: Sequence[str]) -> dict[str, int]:
    return {n: i for i, n in enumerate(names)}


def _joint(positions: np.ndarray, idx: Mapping[str, int], name: str) -> np.ndarray:
    try:
        return positions[..., idx[name], :]
    except KeyError as exc:
        raise KeyError(f"joint {name!r} not in names") from exc


def segment_com(
    positions: np.ndarray, names: Sequence[str], *, head_top: np.ndarray | None = None
) -> np.ndarray:
    """Whole-body centre of mass (N, 3) from joint positions (N, J, 3).

    c = Σ_s m_s (p_s + f_s (d_s − p_s)),  Σ_s m_s = 1, with (m_s, p_s, d_s, f_s) from SEGMENT_TABLE.
    `head_top` (N, 3) or (3,) is the vertex; when None it is extrapolated along neck→head.
    """
    pos = np.asarray(positions, dtype=float)
    idx = _index(names)
    pts: dict[str, np.ndarray] = {}

    def point(name: str) -> np.ndarray:
        if name not in pts:
            if name == "midhip":
                pts[name] = 0.5 * (_joint(pos, idx, "l_hip") + _joint(pos, idx, "r_hip"))
            elif name == "vertex":
                if head_top is not None:
                    pts[name] = np.broadcast_to(np.asarray(head_top, float), pos.shape[:-2] + (3,))
                else:
                    h, n = _joint(pos, idx, "head"), _joint(pos, idx, "neck")
                    pts[name] = h + HEAD_TOP_FACTOR * (h - n)
            else:
                pts[name] = _joint(pos, idx, name)
        return pts[name]

    com = np.zeros(pos.shape[:-2] + (3,))
    for _, m, prox, dist, f in SEGMENT_TABLE:
        p, d = point(prox), point(dist)
        com = com + m * (p + f * (d - p))
    return com


# --------------------------------------------------------------------------------------------
# Support polygon and balance
# --------------------------------------------------------------------------------------------

MAX_SUPPORT_VERTICES = 8  # two feet × (two heel corners + two toe corners)


def _convex_hull_ccw(points: np.ndarray) -> np.ndarray:
    """Andrew's monotone chain: hull vertices (K, 2), counter-clockwise, collinear points dropped."""
    pts = np.unique(np.round(points, 12), axis=0)
    if len(pts) <= 2:
        return pts
    order = np.lexsort((pts[:, 1], pts[:, 0]))
    pts = pts[order]

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[np.ndarray] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 1e-15:
            lower.pop()
        lower.append(p)
    upper: list[np.ndarray] = []
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 1e-15:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def foot_contact_points(
    positions: np.ndarray,
    names: Sequence[str],
    side: str,
    *,
    foot_length: float,
    foot_width: float,
    heel_back: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Ground corners of one foot: heel corners (N, 2, 2) and toe corners (N, 2, 2), in x, y.

    The foot's direction d is the horizontal ankle→toe direction (X forward if degenerate), its
    lateral l = ẑ × d. Heel centre h = ankle_xy − heel_back·d (default heel_back = 0.2·foot_length,
    the heel ~ 5 cm behind the malleolus of a 26 cm foot); toe centre t = h + foot_length·d; each
    edge spans ± foot_width/2 along l.
    """
    pos = np.asarray(positions, dtype=float)
    idx = _index(names)
    ankle = _joint(pos, idx, f"{side}ankle")[..., :2]
    toe = _joint(pos, idx, f"{side}toe")[..., :2]
    d = toe - ankle
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    d = np.where(n > 1e-9, d / np.where(n > 1e-9, n, 1.0), np.array([1.0, 0.0]))
    lat = np.stack([-d[..., 1], d[..., 0]], axis=-1)
    hb = 0.2 * foot_length if heel_back is None else heel_back
    heel = ankle - hb * d
    tip = heel + foot_length * d
    half = 0.5 * foot_width * lat
    heel_c = np.stack([heel + half, heel - half], axis=-2)
    toe_c = np.stack([tip + half, tip - half], axis=-2)
    return heel_c, toe_c


def contact_flags(
    positions: np.ndarray,
    names: Sequence[str],
    side: str,
    contact_height: float = 0.03,
    *,
    ankle_height: float = 0.0,
    toe_height: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Heel and toe on the ground (N,) bool: (ankle_z − ankle_height) and (toe_z − toe_height)
    below `contact_height`. `ankle_height`/`toe_height` are the joints' heights above the sole in
    the rest pose (pass the skeleton's; the default 0 treats the joints as sole points)."""
    pos = np.asarray(positions, dtype=float)
    idx = _index(names)
    heel = _joint(pos, idx, f"{side}ankle")[..., 2] - ankle_height < contact_height
    toe = _joint(pos, idx, f"{side}toe")[..., 2] - toe_height < contact_height
    return heel, toe


def support_polygon(
    positions: np.ndarray,
    names: Sequence[str],
    *,
    foot_length: float,
    foot_width: float,
    contact_height: float = 0.03,
    ankle_height: float = 0.0,
    toe_height: float = 0.0,
    heel_back: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Support polygon per frame: (vertices (N, 8, 2) padded with NaN, counts (N,) int).

    The convex hull, counter-clockwise, of the contact corners (see `foot_contact_points`) of each
    heel and toe that is on the ground (`contact_flags`). Count 0: no support (in flight); 1–2:
    degenerate (a point or an edge).
    """
    pos = np.asarray(positions, dtype=float)
    single = pos.ndim == 2
    if single:
        pos = pos[None]
    n_frames = pos.shape[0]
    corners, flags = [], []
    for s in SIDES:
        heel_c, toe_c = foot_contact_points(
            pos, names, s, foot_length=foot_length, foot_width=foot_width, heel_back=heel_back
        )
        heel_on, toe_on = contact_flags(
            pos, names, s, contact_height, ankle_height=ankle_height, toe_height=toe_height
        )
        corners += [heel_c, toe_c]
        flags += [np.repeat(heel_on[:, None], 2, 1), np.repeat(toe_on[:, None], 2, 1)]
    corners_all = np.concatenate(corners, axis=1)  # (N, 8, 2)
    on_all = np.concatenate(flags, axis=1)  # (N, 8)
    verts = np.full((n_frames, MAX_SUPPORT_VERTICES, 2), np.nan)
    counts = np.zeros(n_frames, dtype=int)
    for i in range(n_frames):
        pts = corners_all[i][on_all[i]]
        if len(pts) == 0:
            continue
        hull = _convex_hull_ccw(pts)
        verts[i, : len(hull)] = hull
        counts[i] = len(hull)
    if single:
        return verts[0], counts[0]
    return verts, counts


def com_margin(com_xy: np.ndarray, polygon: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Signed distance (m) from the COM's ground projection to the support polygon's boundary.

    Positive inside, negative outside, 0 on the boundary; NaN without support (count 0). A
    degenerate polygon (1–2 vertices) has no inside, so the margin is −distance. `com_xy` may be
    (N, 2) or (N, 3) (z is ignored); `polygon` is `support_polygon`'s (vertices, counts).
    """
    verts, counts = polygon
    verts = np.asarray(verts, dtype=float)
    counts = np.asarray(counts)
    p = np.asarray(com_xy, dtype=float)[..., :2]
    m = verts.shape[-2]
    k = np.arange(m)
    c = np.maximum(counts, 1)[..., None]
    valid = k < counts[..., None]  # (N, M)
    a = np.where(valid[..., None], verts, 0.0)
    nxt = np.where(valid, (k + 1) % c, 0)
    b = np.take_along_axis(a, nxt[..., None].repeat(2, -1), axis=-2)
    e = b - a
    w = p[..., None, :] - a
    ee = np.sum(e * e, axis=-1)
    t = np.clip(np.sum(w * e, axis=-1) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
    dist = np.linalg.norm(w - t[..., None] * e, axis=-1)
    dist = np.where(valid, dist, np.inf).min(axis=-1)
    cross = e[..., 0] * w[..., 1] - e[..., 1] * w[..., 0]
    inside = np.all(np.where(valid, cross >= 0.0, True), axis=-1) & (counts >= 3)
    margin = np.where(inside, dist, -dist)
    return np.where(counts > 0, margin, np.nan)


# --------------------------------------------------------------------------------------------
# Foot skate
# --------------------------------------------------------------------------------------------


def foot_skate(
    positions: np.ndarray,
    names: Sequence[str],
    contact_height: float = 0.03,
    *,
    ankle_height: float = 0.0,
    toe_height: float = 0.0,
) -> np.ndarray:
    """Foot skate (N,) in metres per frame: the largest horizontal displacement, between frames
    t−1 and t, of a planted contact point (each foot's ankle and toe), where a point is planted when
    it is on the ground (`contact_flags`) in both frames. Frame 0 is 0.

    Divide by dt for a sliding speed (m/s).
    """
    pos = np.asarray(positions, dtype=float)
    idx = _index(names)
    out = np.zeros(pos.shape[0])
    if pos.shape[0] < 2:
        return out
    for s in SIDES:
        heel_on, toe_on = contact_flags(
            pos, names, s, contact_height, ankle_height=ankle_height, toe_height=toe_height
        )
        for joint, on in ((f"{s}ankle", heel_on), (f"{s}toe", toe_on)):
            xy = _joint(pos, idx, joint)[..., :2]
            step = np.linalg.norm(xy[1:] - xy[:-1], axis=-1)
            planted = on[1:] & on[:-1]
            out[1:] = np.maximum(out[1:], np.where(planted, step, 0.0))
    return out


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
    idx = _index(names)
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
