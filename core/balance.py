"""Balance metrics: is the avatar balanced and are its feet planted?

The whole-body centre of mass (de Leva's segment table), each foot's ground contact and the
support polygon they span, the COM's signed margin inside it, and foot skate (a planted foot that
slides). Each function takes arrays with a leading frame axis N and returns per-frame values;
core/metrics.py turns them, with the other per-frame metrics, into the reported figures.

Joint arrays are indexed by a list of joint names (`names`), as the skeleton gives them:
`pelvis`, `spine1`, `spine2`, `spine3`, `neck`, `head`, and per side `l_`/`r_`: `clavicle`,
`shoulder`, `elbow`, `wrist`, `hand`, `hip`, `knee`, `ankle`, `toe`. World frame Z up, X forward,
Y left, floor at z = 0. Pure numpy.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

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

# m a foot's end may stand above its other end and still touch the ground: a flat foot's ends are
# level; a foot tilted about its toe tip (a pivoting back foot, its heel lifting) or its heel by more
# than 1 mm (0.2° over its length) stands on the lower end alone
TILT_GAP = 1e-3
HEEL_BACK = 0.2               # the heel's back edge behind the ankle, as a share of the foot's length
MAX_SUPPORT_VERTICES = 8  # two feet × (two heel corners + two toe corners)


def sole_offsets(foot_length: float, ankle_height: float, heel_back: float | None = None):
    """The heel's and the toe tip's sole points in the foot's (ankle joint's) frame, x forward, z up:
    (−b, 0, −h) and (L − b, 0, −h), b = heel_back (default HEEL_BACK·L), h the ankle's height."""
    hb = HEEL_BACK * foot_length if heel_back is None else heel_back
    return (-hb, 0.0, -ankle_height), (foot_length - hb, 0.0, -ankle_height)


def _soles(pos, idx, side, *, foot_length, ankle_height, toe_height, heel_back, rotations):
    """Heel and toe tip sole points (N, 3) of one foot and its horizontal direction d (N, 2).

    With `rotations` (N, J, 3, 3, world) the points are placed by the foot's frame (tilted or
    rolled feet included); without, the foot is taken as flat: d the horizontal ankle→toe
    direction (X forward if degenerate), the heel `heel_back` behind the ankle and the tip
    `foot_length` ahead of the heel, at the ankle's and toe's heights less theirs at rest."""
    ankle = _joint(pos, idx, f"{side}ankle")
    hb = HEEL_BACK * foot_length if heel_back is None else heel_back
    if rotations is not None:
        r = np.asarray(rotations, dtype=float)[..., idx[f"{side}ankle"], :, :]
        heel_o, tip_o = (np.array(o) for o in sole_offsets(foot_length, ankle_height, heel_back))
        heel, tip = ankle + r @ heel_o, ankle + r @ tip_o
        d = tip[..., :2] - heel[..., :2]
    else:
        toe = _joint(pos, idx, f"{side}toe")
        d = toe[..., :2] - ankle[..., :2]
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    d = np.where(n > 1e-9, d / np.where(n > 1e-9, n, 1.0), np.array([1.0, 0.0]))
    if rotations is None:
        heel = np.concatenate([ankle[..., :2] - hb * d, ankle[..., 2:] - ankle_height], axis=-1)
        tip = np.concatenate([heel[..., :2] + foot_length * d, toe[..., 2:] - toe_height], axis=-1)
    return heel, tip, d


def foot_contact_points(
    positions: np.ndarray,
    names: Sequence[str],
    side: str,
    *,
    foot_length: float,
    foot_width: float,
    heel_back: float | None = None,
    ankle_height: float = 0.0,
    rotations: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Ground corners of one foot: heel corners (N, 2, 2) and toe corners (N, 2, 2), in x, y: each
    sole point's (`_soles`: by the foot's frame with `rotations`, else the foot taken as flat) ±
    foot_width/2 along the lateral l = ẑ × d of the foot's horizontal direction d.
    """
    pos = np.asarray(positions, dtype=float)
    heel, tip, d = _soles(pos, _index(names), side, foot_length=foot_length, ankle_height=ankle_height,
                          toe_height=0.0, heel_back=heel_back, rotations=rotations)
    half = 0.5 * foot_width * np.stack([-d[..., 1], d[..., 0]], axis=-1)
    heel_c = np.stack([heel[..., :2] + half, heel[..., :2] - half], axis=-2)
    toe_c = np.stack([tip[..., :2] + half, tip[..., :2] - half], axis=-2)
    return heel_c, toe_c


def contact_flags(
    positions: np.ndarray,
    names: Sequence[str],
    side: str,
    contact_height: float = 0.03,
    *,
    ankle_height: float = 0.0,
    toe_height: float = 0.0,
    foot_length: float | None = None,
    rotations: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Heel and toe on the ground (N,) bool: each end's height below `contact_height` and not more
    than `TILT_GAP` above the foot's other end (a foot tilted about its toe tip stands on the tip
    alone). The heights are (ankle_z − ankle_height) and (toe_z − toe_height), `ankle_height` /
    `toe_height` the joints' heights above the sole in the rest pose (pass the skeleton's; the
    default 0 treats the joints as sole points); with `rotations` (and `foot_length`) they are the
    heel's and toe tip's sole points' placed by the foot's frame."""
    pos = np.asarray(positions, dtype=float)
    idx = _index(names)
    if rotations is None:
        heel = _joint(pos, idx, f"{side}ankle")[..., 2] - ankle_height
        toe = _joint(pos, idx, f"{side}toe")[..., 2] - toe_height
    else:
        h, t, _ = _soles(pos, idx, side, foot_length=foot_length, ankle_height=ankle_height, toe_height=toe_height,
                         heel_back=None, rotations=rotations)
        heel, toe = h[..., 2], t[..., 2]
    return ((heel < contact_height) & (heel <= toe + TILT_GAP)), ((toe < contact_height) & (toe <= heel + TILT_GAP))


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
    rotations: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Support polygon per frame: (vertices (N, 8, 2) padded with NaN, counts (N,) int).

    The convex hull, counter-clockwise, of the contact corners (see `foot_contact_points`) of each
    heel and toe that is on the ground (`contact_flags`); with the joints' world `rotations`
    (N, J, 3, 3) the feet are placed by their frames (a pivoting foot's toe tip). Count 0: no
    support (in flight); 1–2: degenerate (a point or an edge).
    """
    pos = np.asarray(positions, dtype=float)
    single = pos.ndim == 2
    if single:
        pos = pos[None]
        rotations = None if rotations is None else np.asarray(rotations)[None]
    n_frames = pos.shape[0]
    corners, flags = [], []
    for s in SIDES:
        heel_c, toe_c = foot_contact_points(
            pos, names, s, foot_length=foot_length, foot_width=foot_width, heel_back=heel_back,
            ankle_height=ankle_height, rotations=rotations,
        )
        heel_on, toe_on = contact_flags(
            pos, names, s, contact_height, ankle_height=ankle_height, toe_height=toe_height,
            foot_length=foot_length, rotations=rotations,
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
    foot_length: float | None = None,
    rotations: np.ndarray | None = None,
) -> np.ndarray:
    """Foot skate (N,) in metres per frame: the largest horizontal displacement, between frames
    t−1 and t, of a planted contact point, where a point is planted when it is on the ground
    (`contact_flags`) in both frames. Frame 0 is 0. The contact points are each foot's heel and
    toe tip sole points placed by the foot's frame where the joints' world `rotations` (N, J, 3, 3)
    and `foot_length` are given (a pivoting foot turns about its toe tip: the tip is measured, the
    lifting heel is not), else the ankle and toe joints (the same for a foot that only translates).

    Divide by dt for a sliding speed (m/s).
    """
    pos = np.asarray(positions, dtype=float)
    idx = _index(names)
    out = np.zeros(pos.shape[0])
    if pos.shape[0] < 2:
        return out
    for s in SIDES:
        heel_on, toe_on = contact_flags(pos, names, s, contact_height, ankle_height=ankle_height,
                                        toe_height=toe_height, foot_length=foot_length, rotations=rotations)
        if rotations is None:
            points = (_joint(pos, idx, f"{s}ankle"), _joint(pos, idx, f"{s}toe"))
        else:
            points = _soles(pos, idx, s, foot_length=foot_length, ankle_height=ankle_height, toe_height=toe_height,
                            heel_back=None, rotations=rotations)[:2]
        for p, on in zip(points, (heel_on, toe_on)):
            xy = p[..., :2]
            step = np.linalg.norm(xy[1:] - xy[:-1], axis=-1)
            planted = on[1:] & on[:-1]
            out[1:] = np.maximum(out[1:], np.where(planted, step, 0.0))
    return out
