"""A motion-capture actor in our frame: joint roles by name, axes, scale by leg length, placement,
and the tool trajectory that puts a profile's grips on the real hands.

Pipeline (`place_actor`, then `fit_tool_trajectory`):

1. Roles by name (`find_roles`): ours (a toolpuppet export), CMU, Mixamo (any ``prefix:``) and
   Unity-humanoid names, or an explicit map role → joint name.
2. Axes: the rest pose's up is the signed file axis nearest neck − ankles' midpoint, its left the
   one nearest l_hip − r_hip; forward = left × up. A maps file vectors to ours (rows forward, left,
   up).
3. Scale by leg length (the CMU head and trunk are short, so stature would mislead): s = our
   skeleton's thigh + shank over the actor's (rest offsets, mean of both legs). The file's unit is
   named from the actor's leg (the first of m, cm, mm, in, CMU's 1/0.45 in that makes it a human
   0.55–1.25 m); no unit fits → a BvhError naming the hip joint (absurd scale).
4. Placement: heading so that the actor faces +X (the hip line's normal over the first frames, the
   stance he takes toward the work), the ankles' midpoint of those frames on the profile's feet
   midpoint, the floor at z = 0 where the lower ankle's 5th-percentile height is our skeleton's
   ankle height. An actor who walks (both feet's paths span `WALKING_FOOT_TRAVEL`; a pivoting or
   shuffling foot, as the golfer's back foot, moves less) is taken relative to his stance: every
   point less the stance's travel, the ankles' midpoint averaged over `STANCE_WINDOW` (about a
   step) less its first-frames value, as the avatar stands where he stands while he uses the tool.
   The rest pose's trunk angles (`neutral`: a CMU actor's hip centres sit 4.5 cm in
   front of his spine, so his upright rest reads 8–15° of backward bend) are what the posture
   measurement takes as upright.
5. Real hands: the grip point sits our hand length beyond the wrist toward the hand's descendants
   (fingers; the forearm's line if the file has none); the hand frame is the file hand's world
   rotation carried from its rest pose, where our frame's −z points along the hand (the minimal
   rotation from hanging down), so x is the thumb side as in our rest pose. The head's facing
   direction is its frame's x axis carried the same way (the rest pose faces +X).
6. Tool: weighted Kabsch over every gripping hand's grip point and its three axis tips (`AXIS_TIP`
   m out): min Σ w‖R a + p − b‖², the tool-frame points a of the profile's grips against the real
   ones b. One hand: its pose exactly; two hands: least squares. A sliding grip's points move
   along the handle with its slide, solved per frame with the pose (`fit_tool_trajectory`).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from .bvh import BvhClip, BvhError, bvh_fk
from .posture_measure import line_heading, measure_posture, neutral_of
from .profile import ToolProfile
from .rotations import axis_rotation, matrix_to_quat, quat_to_matrix

# Roles a placed actor has: the posture measurement's plus the arms and the feet's ends.
ACTOR_ROLES = ("pelvis", "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle", "l_toe", "r_toe", "neck",
               "head", "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist")
_OPTIONAL = frozenset({"pelvis", "l_toe", "r_toe", "head"})

# role → accepted joint names (compared lower-case, without a namespace prefix, '_', '-', ' ').
_CONVENTIONS = {
    "pelvis": ("Hips", "Pelvis", "Hip"),
    "hip": ("{S}UpLeg", "{S}UpperLeg", "{S}Thigh"),
    "knee": ("{S}Leg", "{S}LowerLeg", "{S}Shin", "{S}Calf"),
    "ankle": ("{S}Foot", "{S}Ankle"),
    "toe": ("{S}ToeBase", "{S}Toes", "{S}Toe"),
    "neck": ("Neck",),
    "head": ("Head",),
    "shoulder": ("{S}Arm", "{S}UpperArm"),
    "elbow": ("{S}ForeArm", "{S}LowerArm"),
    "wrist": ("{S}Hand", "{S}Wrist"),
}
_SIDE_WORDS = {"l_": ("Left", "L"), "r_": ("Right", "R")}

UNITS = (("m", 1.0), ("cm", 0.01), ("mm", 0.001), ("in", 0.0254), ("CMU unit (1/0.45 in)", 0.0254 / 0.45))
HUMAN_LEG_M = (0.55, 1.25)
AXIS_TIP = 0.1
STANCE_FRAMES = 0.1        # the share of the first frames that set the heading and origin
WALKING_FOOT_TRAVEL = 0.15  # m each foot's horizontal path spans in a take where the actor walks
STANCE_WINDOW = 0.5         # s a walking actor's stance is averaged over
SLIDE_ITERATIONS = 12       # rotation, then position and slides, in turn


def _norm(name: str) -> str:
    return re.sub(r"[\s_\-.]", "", name.split(":")[-1]).lower()


def find_roles(names, explicit: Mapping[str, str] | None = None, *, file: str = "<bvh>") -> dict[str, int]:
    """Role → joint index. `explicit` (role → joint name) wins; the rest is found by convention.
    Missing required roles or an explicit name that is not a joint: one BvhError naming them."""
    names = list(names)
    by_norm = {_norm(n): i for i, n in enumerate(names)}
    out: dict[str, int] = {}
    for role, joint in (explicit or {}).items():
        if role not in ACTOR_ROLES:
            raise BvhError(f"the joint map names an unknown role {role!r} (roles: {', '.join(ACTOR_ROLES)})", file=file)
        if joint not in names:
            raise BvhError(f"the joint map gives {role} = {joint!r}, which is not a joint of the file", file=file,
                           joint=joint)
        out[role] = names.index(joint)
    for role in ACTOR_ROLES:
        if role in out:
            continue
        if _norm(role) in by_norm:            # our own names (a toolpuppet BVH export)
            out[role] = by_norm[_norm(role)]
            continue
        side, base = (role[:2], role[2:]) if role[:2] in _SIDE_WORDS else ("", role)
        words = _SIDE_WORDS.get(side, ("",))
        cands = [_norm(c.replace("{S}", w)) for c in _CONVENTIONS[base] for w in words]
        hit = next((by_norm[c] for c in cands if c in by_norm), None)
        if hit is not None:
            out[role] = hit
        elif role not in _OPTIONAL:
            want = ", ".join(c.replace("{S}", words[0]) for c in _CONVENTIONS[base][:3])
            raise BvhError(f"no joint for the {role.replace('_', ' ')} (looked for {want}, …); name it in a "
                           f"joint map (--joints FILE.toml, [joints] {role} = \"NAME\")", file=file)
    return out


def _snap(v: np.ndarray, what: str, file: str) -> np.ndarray:
    n = np.linalg.norm(v)
    if not n > 0:
        raise BvhError(f"the rest pose gives no {what} direction (coincident joints)", file=file)
    k = int(np.argmax(np.abs(v)))
    if abs(v[k]) < 0.7 * n:
        raise BvhError(f"the rest pose's {what} direction {np.round(v / n, 2).tolist()} is not along a file axis",
                       file=file)
    e = np.zeros(3)
    e[k] = np.sign(v[k])
    return e


AXIS_NAMES = ("X", "Y", "Z")


@dataclass(frozen=True)
class PlacedActor:
    """An actor in our frame (metres, Z up, facing +X, feet midpoint on the profile's)."""

    joints: dict[str, np.ndarray]          # role → (N, 3)
    hands: dict[str, np.ndarray]           # side → (N, 3) the real grip points
    hand_rot: dict[str, np.ndarray]        # side → (N, 3, 3) the real hand frames (ours)
    t: np.ndarray                          # (N,) s
    scale: float                           # metres per file unit
    unit: str                              # the file's unit, as detected
    up_axis: str                           # e.g. "+Y"
    heading: float                         # rad, the actor's heading in the file (turned to +X)
    leg_length: float                      # the actor's, in file units
    neutral: dict[str, float]              # his upright rest pose's trunk measures (posture_measure)
    head_forward: np.ndarray | None        # (N, 3) the head's facing direction (None: no head joint)
    mirrored: bool = False                 # left and right swapped (`mirror_actor`)
    travel: np.ndarray | None = None       # (N, 3) a walking actor's stance travel, taken out (None: he stands)

    def posture(self, target: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """The posture vocabulary per frame (core.posture_measure), his rest pose upright; with a
        `target` (N, 3), e.g. the tool's contact point, and a head joint, `head_follow` too."""
        follow = target is not None and self.head_forward is not None
        return measure_posture(self.joints, neutral=self.neutral, head_forward=self.head_forward if follow else None,
                               head=self.joints.get("head"), target=target)


def leg_length(clip: BvhClip, roles: Mapping[str, int]) -> float:
    """Thigh + shank of the rest offsets, mean of both legs (file units)."""
    legs = [np.linalg.norm(clip.offsets[roles[s + "knee"]]) + np.linalg.norm(clip.offsets[roles[s + "ankle"]])
            for s in ("l_", "r_")]
    return float(np.mean(legs))


def detect_unit(leg_units: float, clip: BvhClip, roles: Mapping[str, int]) -> tuple[str, float]:
    """The first unit in which the leg is human (0.55–1.25 m); BvhError naming the hip if none."""
    for name, metres in UNITS:
        if HUMAN_LEG_M[0] <= leg_units * metres <= HUMAN_LEG_M[1]:
            return name, metres
    raise BvhError(f"absurd scale: thigh + shank is {leg_units:.4g} file units, a human leg in none of "
                   f"{', '.join(u for u, _ in UNITS)}", file=clip.file, joint=clip.names[roles["l_hip"]])


def _down_to(u: np.ndarray) -> np.ndarray:
    """The minimal rotation (3, 3) taking −ẑ to the unit vector u (Rodrigues)."""
    a = np.array([0.0, 0.0, -1.0])
    v, c = np.cross(a, u), float(a @ u)
    if c < -1.0 + 1e-9:
        return np.diag([1.0, -1.0, -1.0])       # half a turn about x
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1.0 + c)


def place_actor(clip: BvhClip, profile: ToolProfile, explicit: Mapping[str, str] | None = None) -> PlacedActor:
    """The clip's actor in our frame, scaled to the profile's skeleton by leg length (module doc)."""
    roles = find_roles(clip.names, explicit, file=clip.file)
    legs = leg_length(clip, roles)
    unit, _ = detect_unit(legs, clip, roles)
    skel = profile.skeleton
    ours = skel.length("l_knee") + skel.length("l_ankle")
    scale = ours / legs

    rest_p, _, rest_ends = bvh_fk(clip, rest=True)
    rest_p = rest_p[0]
    up = _snap(rest_p[roles["neck"]] - 0.5 * (rest_p[roles["l_ankle"]] + rest_p[roles["r_ankle"]]), "up", clip.file)
    left_raw = rest_p[roles["l_hip"]] - rest_p[roles["r_hip"]]
    left = _snap(left_raw - (left_raw @ up) * up, "left", clip.file)
    a = np.stack([np.cross(left, up), left, up])          # file → ours (rows forward, left, up)

    wp, wr, ends = bvh_fk(clip)
    n = clip.n_frames
    pts = np.einsum("ij,nkj->nki", a, wp) * scale
    end_pts = np.einsum("ij,nkj->nki", a, ends) * scale
    k0 = max(1, min(n, int(round(STANCE_FRAMES * n))))
    h = line_heading(pts[:k0, roles["l_hip"]], pts[:k0, roles["r_hip"]])
    heading = float(np.arctan2(np.sin(h).mean(), np.cos(h).mean()))
    turn = axis_rotation(np.array([0.0, 0.0, 1.0]), -heading)
    pts = pts @ turn.T
    end_pts = end_pts @ turn.T
    # The floor from the ankles (toe tips and their End Sites are coarse: the golf clip's dip 8 cm
    # below the floor): the lower ankle's 5th-percentile height is our skeleton's ankle height.
    lower_ankle = np.minimum(pts[:, roles["l_ankle"], 2], pts[:, roles["r_ankle"], 2])
    floor = float(np.percentile(lower_ankle, 5)) - skel.ankle_height
    mid = 0.5 * (pts[:k0, roles["l_ankle"], :2] + pts[:k0, roles["r_ankle"], :2]).mean(axis=0)
    target_mid = profile.ankles[:, :2].mean(axis=0)
    placed = np.array([*(mid - target_mid), floor])
    pts, end_pts = pts - placed, end_pts - placed
    travel = stance_travel(pts[:, roles["l_ankle"]], pts[:, roles["r_ankle"]], k0, clip.frame_time)
    if travel is not None:
        pts, end_pts = pts - travel[:, None], end_pts - travel[:, None]
    joints = {r: pts[:, i] for r, i in roles.items()}

    m = turn @ a                                           # file vectors → our placed frame
    hand_len = skel.length("l_hand")
    hands, hand_rot = {}, {}
    for side, p in (("left", "l_"), ("right", "r_")):
        w = roles[p + "wrist"]
        kids = _descendant_points(clip, w, pts, end_pts)
        if kids is not None:
            along = kids - joints[p + "wrist"]
            rest_kids = _descendant_points(clip, w, rest_p[None], rest_ends)
            rest_along = a @ (rest_kids[0] - rest_p[w])
        else:
            along = joints[p + "wrist"] - joints[p + "elbow"]
            rest_along = a @ (rest_p[w] - rest_p[roles[p + "elbow"]])
        along = along / np.linalg.norm(along, axis=-1, keepdims=True)
        hands[side] = joints[p + "wrist"] + hand_len * along
        rest_frame = _down_to(rest_along / np.linalg.norm(rest_along))
        hand_rot[side] = m @ wr[:, w] @ m.T @ turn @ rest_frame   # rest_frame is in the unturned frame
    up_name = ("+" if up.max() > 0 else "-") + AXIS_NAMES[int(np.argmax(np.abs(up)))]
    t = np.arange(n) * clip.frame_time
    neutral = neutral_of({r: a @ rest_p[i] for r, i in roles.items()})
    # the head faces +X in the rest pose (so in our rest frame): its frame's x axis, carried along
    head_forward = (m @ wr[:, roles["head"]] @ m.T @ turn)[:, :, 0] if "head" in roles else None
    return PlacedActor(joints, hands, hand_rot, t, scale, unit, up_name, heading, legs, neutral, head_forward,
                       travel=travel)


def stance_travel(l_ankle: np.ndarray, r_ankle: np.ndarray, k0: int, frame_time: float) -> np.ndarray | None:
    """(N, 3) how far a walking actor's stance has moved (horizontal, z = 0): the ankles' midpoint
    averaged over `STANCE_WINDOW` less its mean over the first `k0` frames; None where he does not
    walk (either foot's horizontal path spans less than `WALKING_FOOT_TRAVEL`)."""
    span = [np.ptp(a[:, :2], axis=0).max() for a in (l_ankle, r_ankle)]
    if min(span) < WALKING_FOOT_TRAVEL:
        return None
    mid = 0.5 * (l_ankle + r_ankle)
    w = max(1, int(round(STANCE_WINDOW / frame_time)) // 2)
    padded = np.pad(mid[:, :2], ((w, w), (0, 0)), mode="edge")
    kernel = np.full(2 * w + 1, 1.0 / (2 * w + 1))
    avg = np.stack([np.convolve(padded[:, k], kernel, mode="valid") for k in range(2)], axis=-1)
    out = np.zeros_like(mid)
    out[:, :2] = avg - mid[:k0, :2].mean(axis=0)
    return out


_MIRROR = np.diag([1.0, -1.0, 1.0])
_MIRROR_SIGNS = {"chest_yaw": -1.0, "twist": -1.0, "side_bend": -1.0, "forward_bend": 1.0}


def mirror_actor(actor: PlacedActor, profile: ToolProfile) -> PlacedActor:
    """The actor mirrored left ↔ right about the vertical plane through the profile's feet midpoint
    along +X: a left-handed actor made right-handed for a right-handed profile. Positions
    p' = M (p − c) + c with M = diag(1, −1, 1); frames R' = M R M (both hands' rest frames are the
    identity, so a mirrored left hand is a right hand's frame); the l_/r_ roles and hands swap."""
    c = np.array([0.0, profile.ankles[:, 1].mean(), 0.0])
    flip = lambda p: (p - c) @ _MIRROR + c  # noqa: E731
    other = {"l_": "r_", "r_": "l_"}
    joints = {(other[r[:2]] + r[2:] if r[:2] in other else r): flip(p) for r, p in actor.joints.items()}
    sides = {"left": "right", "right": "left"}
    return replace(actor, joints=joints, hands={sides[s]: flip(p) for s, p in actor.hands.items()},
                   hand_rot={sides[s]: _MIRROR @ r @ _MIRROR for s, r in actor.hand_rot.items()},
                   neutral={k: _MIRROR_SIGNS.get(k, 1.0) * v for k, v in actor.neutral.items()},
                   head_forward=None if actor.head_forward is None else actor.head_forward @ _MIRROR,
                   travel=None if actor.travel is None else actor.travel @ _MIRROR,
                   mirrored=not actor.mirrored)


def _descendant_points(clip: BvhClip, joint: int, pts: np.ndarray, end_pts: np.ndarray) -> np.ndarray | None:
    """(N, 3) mean of a hand joint's finger descendants (joints and End Sites; thumbs left out, their
    captured angles flip), or None where there are none away from the joint."""
    desc, stack = [], [joint]
    while stack:
        j = stack.pop()
        kids = [k for k, p in enumerate(clip.parents) if p == j and "thumb" not in clip.names[k].lower()]
        desc += kids
        stack += kids
    sel = [pts[:, k] for k in desc]
    sel += [end_pts[:, e] for e, (p, _) in enumerate(clip.end_sites) if p == joint or p in desc]
    if not sel:
        return None
    c = np.mean(sel, axis=0)
    if np.linalg.norm(c[0] - pts[0, joint]) < 1e-6:
        return None
    return c


class ToolFit(NamedTuple):
    """The tool trajectory fitted to the real hands: positions (N, 3), quaternions (N, 4), each
    hand's distance from its grip (N, H) m and each hand's slide along the handle (N, H) m (0 for a
    rigid grip), hands in the profile's order."""

    pos: np.ndarray
    quat: np.ndarray
    residual: np.ndarray
    slide: np.ndarray


def _kabsch(a: np.ndarray, b: np.ndarray, wt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R (N, 3, 3), p (N, 3) minimising Σ_k w_k ‖R a_k + p − b_k‖² per frame (a, b (N, P, 3), Σ w = 1)."""
    ac = np.einsum("p,npi->ni", wt, a)
    bc = np.einsum("p,npi->ni", wt, b)
    cov = np.einsum("p,npi,npj->nij", wt, a - ac[:, None], b - bc[:, None])
    u, _, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    fix = np.broadcast_to(np.eye(3), cov.shape).copy()
    fix[:, 2, 2] = d
    r = np.swapaxes(vt, -1, -2) @ fix @ np.swapaxes(u, -1, -2)
    return r, bc - (r @ ac[..., None])[..., 0]


def _place_and_slide(r, a0, b, wt, hand_of, ranges):
    """Given the rotations R, the position p (N, 3) and slides s (N, H) minimising
    Σ_k w_k ‖R a0_k + s_h(k) u + p − b_k‖², u = R x̂, the slides then clamped to their `ranges`
    (None: rigid). With c_k = b_k − R a0_k, C_h = Σ_{k∈h} w_k c_k, W_h = Σ_{k∈h} w_k (Σ w = 1) and
    p = p⊥ + α u: p⊥ = C⊥, s_h = u·C_h / W_h − α and α (1 − Σ_h W_h) = u·C − Σ_h u·C_h, the sums over
    sliding hands. Where every hand slides the tool could shift along its axis under them
    (1 − Σ_h W_h = 0): α = u·C, the hands' weighted mean slide 0 (nearest their grips)."""
    c = b - np.einsum("nij,npj->npi", r, a0)
    u = r[:, :, 0]
    cw = np.einsum("p,npi->ni", wt, c)
    along = np.einsum("ni,ni->n", u, cw)
    sliding = [h for h, rg in enumerate(ranges) if rg is not None]
    wh = {h: float(wt[hand_of == h].sum()) for h in sliding}
    uch = {h: np.einsum("ni,ni->n", u, np.einsum("p,npi->ni", wt[hand_of == h], c[:, hand_of == h])) for h in sliding}
    k = 1.0 - sum(wh.values())
    alpha = along if k < 1e-9 else (along - sum(uch.values())) / k
    s = np.zeros((len(r), len(ranges)))
    for h in sliding:
        s[:, h] = np.clip(uch[h] / wh[h] - alpha, *ranges[h])
    alpha = along - sum(wh[h] * s[:, h] for h in sliding)     # p's part along u for the clamped slides
    return cw + (alpha - along)[:, None] * u, s


def fit_tool_trajectory(profile: ToolProfile, hands: Mapping[str, np.ndarray], hand_rot: Mapping[str, np.ndarray],
                        *, rot_weight: float = 0.1, iterations: int = SLIDE_ITERATIONS) -> ToolFit:
    """The tool trajectory that puts the profile's grips on the real hands (weighted Kabsch, module
    doc). Sliding grips (core.grip) slide too: the tool's rotation (Kabsch at the current slides)
    and its position with the slides (closed form, `_place_and_slide`) are solved in turn,
    `iterations` times, each step lowering Σ w‖R a + p − b‖²."""
    a_pts, b_pts, w, hand_of = [], [], [], []
    for h, side in enumerate(profile.hands):
        g = profile.grips[side]
        rg = quat_to_matrix(g.rotation)
        a_pts.append(np.broadcast_to(g.position, hands[side].shape))
        b_pts.append(hands[side])
        w.append(1.0)
        for k in range(3):
            a_pts.append(np.broadcast_to(g.position + AXIS_TIP * rg[:, k], hands[side].shape))
            b_pts.append(hands[side] + AXIS_TIP * hand_rot[side][:, :, k])
            w.append(rot_weight)
        hand_of += [h] * 4
    a0 = np.stack(a_pts, axis=1)                # (N, P, 3)
    b = np.stack(b_pts, axis=1)
    wt = np.array(w) / np.sum(w)
    hand_of = np.array(hand_of)
    ranges = [profile.grips[s].slide for s in profile.hands]
    x = np.array([1.0, 0.0, 0.0])
    slide = np.zeros((len(b), len(ranges)))
    r, p = _kabsch(a0, b, wt)
    for _ in range(iterations if any(rg is not None for rg in ranges) else 0):
        p, slide = _place_and_slide(r, a0, b, wt, hand_of, ranges)
        r, p = _kabsch(a0 + slide[:, hand_of, None] * x, b, wt)
    resid = np.stack([np.linalg.norm(p + (r @ (profile.grips[s].position + slide[:, h, None] * x)[..., None])[..., 0]
                                     - hands[s], axis=-1) for h, s in enumerate(profile.hands)], axis=1)
    return ToolFit(p, matrix_to_quat(r), resid, slide)
