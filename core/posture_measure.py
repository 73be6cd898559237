"""The posture vocabulary measured from joint world positions: the same numbers for any skeleton.

A real actor (a BVH import) and our avatar (an `Animator` pose) are compared through these figures,
so they are read from landmarks every humanoid has, by role, never from joint rotations, whose rest
frames differ between skeletons. Roles (world positions, (…, 3), any leading batch shape, Z up):
`l_hip`, `r_hip` (hip joint centres), `l_knee`, `r_knee`, `l_ankle`, `r_ankle`, `l_shoulder`,
`r_shoulder` (the shoulder joints, where the upper arm starts) and `neck` (the trunk's top, the
neck base). The stance frame is Z up with its forward heading `forward` (rad about Z, 0 = +X).

- `pelvis_yaw`: heading of the hip line's forward normal, ẑ × (l_hip − r_hip) rotated a quarter
  turn: f = (d_y, −d_x) for the left-pointing hip line d; yaw = atan2(f_y, f_x) − forward.
- `chest_yaw`: the same of the shoulder line; `twist` = chest_yaw − pelvis_yaw.
- `forward_bend`, `side_bend`: the trunk t = neck − hip midpoint, in the pelvis's heading frame
  (forward a, left b, up c): forward_bend = atan2(a, c), side_bend = atan2(b, √(a² + c²)) (+ toward
  the left). A pure bend about one axis reads as its angle.
- `pelvis_shift_x`, `pelvis_shift_y`: the hip midpoint over the ankles' midpoint, horizontal, in
  the stance frame (forward, left).
- `pelvis_drop`: the legs' length (thigh + shank, mean of both) less the hip midpoint's height
  above the lower ankle: 0 standing straight on straight legs, + lower.
- `knee_l`, `knee_r`: knee flexion, π − the angle between knee→hip and knee→ankle (0 = straight).
- `head_follow` (only when a head forward direction and a target are given): the share of the
  target's bearing (seen from the head, relative to the chest's heading) that the head's heading
  has turned toward, clipped to 0..1; NaN where the target lies within `FOLLOW_MIN_BEARING` of the
  chest's heading (no turn to measure).

Yaws are unwrapped along the first axis (the frames) so a turn past ±180° stays continuous.
`neutral` (name → value, e.g. `NEUTRAL` measures of a skeleton's upright rest pose) is subtracted:
skeletons place their landmarks differently (a CMU actor's hip centres sit in front of his spine),
so each one's upright rest reads as zero.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

ROLES = ("l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle", "l_shoulder", "r_shoulder", "neck")
MEASURES = ("pelvis_yaw", "chest_yaw", "twist", "forward_bend", "side_bend", "pelvis_shift_x", "pelvis_shift_y",
            "pelvis_drop", "knee_l", "knee_r")
ANGLES = frozenset(MEASURES) - {"pelvis_shift_x", "pelvis_shift_y", "pelvis_drop"}
NEUTRAL = ("chest_yaw", "twist", "forward_bend", "side_bend")   # the measures a rest pose sets to zero
FOLLOW_MIN_BEARING = np.radians(10.0)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [−π, π)."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def line_heading(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Heading (rad about Z) of the forward normal of the horizontal line right → left."""
    d = left - right
    return np.arctan2(-d[..., 0], d[..., 1])


def _unwrap_frames(a: np.ndarray) -> np.ndarray:
    """Wrap to (−π, π], then unwrap along the frames (axis 0) so the series stays continuous."""
    a = wrap_angle(a)
    return np.unwrap(a, axis=0) if a.ndim >= 1 and a.shape[0] > 1 else a


def _knee_flexion(hip: np.ndarray, knee: np.ndarray, ankle: np.ndarray) -> np.ndarray:
    u, v = hip - knee, ankle - knee
    cos = np.sum(u * v, axis=-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
    return np.pi - np.arccos(np.clip(cos, -1.0, 1.0))


def measure_posture(joints: Mapping[str, np.ndarray], *, forward: float | np.ndarray = 0.0,
                    head_forward: np.ndarray | None = None, target: np.ndarray | None = None,
                    head: np.ndarray | None = None, neutral: Mapping[str, float] | None = None
                    ) -> dict[str, np.ndarray]:
    """The vocabulary (`MEASURES`, radians and metres, each of the batch shape) of joint world
    positions by role (`ROLES`), less `neutral`. `head_forward` (…, 3), `head` (…, 3, the head's
    position) and `target` (…, 3) together add `head_follow`."""
    missing = [r for r in ROLES if r not in joints]
    if missing:
        raise KeyError(f"posture measurement needs the joint roles {', '.join(missing)}")
    j = {r: np.asarray(joints[r], dtype=float) for r in ROLES}
    forward = np.asarray(forward, dtype=float)
    hip_mid = 0.5 * (j["l_hip"] + j["r_hip"])
    pelvis_h = line_heading(j["l_hip"], j["r_hip"])
    chest_h = line_heading(j["l_shoulder"], j["r_shoulder"])
    pelvis_yaw = _unwrap_frames(pelvis_h - forward)
    chest_yaw = _unwrap_frames(chest_h - forward)
    # twist from the wrapped difference, so the two unwraps cannot leave it a full turn off
    twist = _unwrap_frames(chest_h - pelvis_h)

    t = j["neck"] - hip_mid
    cp, sp = np.cos(pelvis_h), np.sin(pelvis_h)
    a = cp * t[..., 0] + sp * t[..., 1]
    b = -sp * t[..., 0] + cp * t[..., 1]
    c = t[..., 2]
    forward_bend = np.arctan2(a, c)
    side_bend = np.arctan2(b, np.hypot(a, c))

    feet_mid = 0.5 * (j["l_ankle"] + j["r_ankle"])
    s = hip_mid - feet_mid
    cf, sf = np.cos(forward), np.sin(forward)
    shift_x = cf * s[..., 0] + sf * s[..., 1]
    shift_y = -sf * s[..., 0] + cf * s[..., 1]

    leg = 0.5 * sum(np.linalg.norm(j[p + "hip"] - j[p + "knee"], axis=-1)
                    + np.linalg.norm(j[p + "knee"] - j[p + "ankle"], axis=-1) for p in ("l_", "r_"))
    height = hip_mid[..., 2] - np.minimum(j["l_ankle"][..., 2], j["r_ankle"][..., 2])
    out = {
        "pelvis_yaw": pelvis_yaw, "chest_yaw": chest_yaw, "twist": twist,
        "forward_bend": forward_bend, "side_bend": side_bend,
        "pelvis_shift_x": shift_x, "pelvis_shift_y": shift_y, "pelvis_drop": leg - height,
        "knee_l": _knee_flexion(j["l_hip"], j["l_knee"], j["l_ankle"]),
        "knee_r": _knee_flexion(j["r_hip"], j["r_knee"], j["r_ankle"]),
    }
    for name, v in (neutral or {}).items():
        out[name] = out[name] - v
    if head_forward is not None and target is not None and head is not None:
        out["head_follow"] = head_follow(np.asarray(head_forward, float), np.asarray(head, float),
                                         np.asarray(target, float), chest_h)
    return out


def head_follow(head_forward: np.ndarray, head: np.ndarray, target: np.ndarray, chest_heading: np.ndarray
                ) -> np.ndarray:
    """0..1: the head's heading turned from the chest's toward the target's bearing, as a share of
    that bearing (NaN where the bearing is under `FOLLOW_MIN_BEARING`)."""
    to = target - head
    bearing = wrap_angle(np.arctan2(to[..., 1], to[..., 0]) - chest_heading)
    turned = wrap_angle(np.arctan2(head_forward[..., 1], head_forward[..., 0]) - chest_heading)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.clip(turned / bearing, 0.0, 1.0)
    return np.where(np.abs(bearing) >= FOLLOW_MIN_BEARING, share, np.nan)


def neutral_of(rest_joints: Mapping[str, np.ndarray]) -> dict[str, float]:
    """The `NEUTRAL` measures of one upright rest pose (roles → (3,))."""
    m = measure_posture(rest_joints)
    return {k: float(m[k]) for k in NEUTRAL}


def roles_of(names, positions: np.ndarray) -> dict[str, np.ndarray]:
    """The roles of joint positions (N, J, 3) of a skeleton whose joint names are the roles (ours)."""
    names = list(names)
    return {r: positions[..., names.index(r), :] for r in ROLES}
