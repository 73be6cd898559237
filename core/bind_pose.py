"""Our skeleton fitted to an avatar's bind pose: its segment lengths, widths, feet and the rest
orientation of every joint, so the blend, the planted legs and the arm IK run on its proportions.

In: the bind-pose world position of each of our joints that the avatar has a bone for (our
world frame: Z up, X forward, Y left, origin on the floor between the feet), with `l_hand`/`r_hand`
the grip point in the palm. Our rest pose hangs the arms and legs straight down with every joint
frame world-aligned; the avatar's bind pose may hold them anywhere (a T-pose, an A-pose). So each
joint j gets a rest rotation R_j, its frame's world rotation when our skeleton stands in the
avatar's bind pose:

* a limb joint (shoulder, elbow, wrist, hand; hip, knee) turns −Z onto its bone's bind direction
  d = p_child − p_j by the shortest arc, R −z = d/|d| (so the bone keeps its twist: a T-pose
  palm that faces down maps onto our hanging palm that faces the body);
* every other joint (pelvis, spine, neck, head, clavicles, ankles, toes) keeps R_j = I.

The rest offsets are then o_j = R_parentᵀ (p_j − p_parent): the limbs' come out along −Z with the
avatar's lengths, the trunk's are the avatar's bind offsets. At local rotations L_j = R_parentᵀ R_j
our FK puts every joint on its bind position, and for any pose W the avatar's bone world rotation
W_j R_jᵀ B_j (B_j its bind world rotation) puts every mapped bone on our joint (core/node_rig.py).

Optional joints the avatar lacks are placed where the avatar's tree stays exact: a missing chest
or upper chest sits on its parent (the bone below it then turns with the missing joint's
rotation, `driver`), a missing neck on the head and a missing clavicle on the upper arm (they have
one child, which carries them), a missing toe ahead of the ankle on the floor, a missing palm
point past the wrist along the forearm.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from .skeleton import JOINT_NAMES, JOINT_PARENTS, LIMB_JOINTS, Skeleton, skeleton_from_offsets

REQUIRED_JOINTS = ("pelvis", "spine1", "head", "l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow",
                   "r_wrist", "l_hip", "l_knee", "l_ankle", "r_hip", "r_knee", "r_ankle")
_ON_PARENT = ("spine2", "spine3")                       # a missing one sits on its parent
_ON_CHILD = {"neck": "head", "l_clavicle": "l_shoulder", "r_clavicle": "r_shoulder"}
# The joint whose bone direction a limb joint's rest rotation follows (the wrist: the palm point).
_BONE_END = {"l_shoulder": "l_elbow", "l_elbow": "l_wrist", "l_wrist": "l_hand", "l_hand": "l_hand",
             "r_shoulder": "r_elbow", "r_elbow": "r_wrist", "r_wrist": "r_hand", "r_hand": "r_hand",
             "l_hip": "l_knee", "l_knee": "l_ankle", "r_hip": "r_knee", "r_knee": "r_ankle"}
_PARENT = JOINT_PARENTS
# Our default proportions (skeleton.py): the toe joint 0.085 H ahead of the ankle in a 0.152 H
# foot, the palm point 0.050 H past the wrist on a 0.146 H forearm, a foot 0.055 / 0.152 as wide as long.
TOE_AHEAD, PALM_PER_FOREARM, FOOT_WIDTH_PER_LENGTH = 0.085 / 0.152, 0.050 / 0.146, 0.055 / 0.152


@dataclass(frozen=True)
class BindFit:
    """`skeleton` on the avatar's proportions; `rest_rot` (J, 3, 3) the R_j above; `bind_pos`
    (J, 3) every joint's bind position (missing ones placed); `present` the joints the avatar has
    bones for; `driver[j]` the joint whose world rotation joint j's bone takes (itself, or the
    missing joint sitting on it)."""

    skeleton: Skeleton
    rest_rot: np.ndarray
    bind_pos: np.ndarray
    present: frozenset
    driver: dict


def shortest_arc_from_down(d: np.ndarray) -> np.ndarray:
    """R (3, 3) with R (0, 0, −1) = d/|d|, the rotation about (−z × d) by the angle between them."""
    d = np.asarray(d, dtype=float) / np.linalg.norm(d)
    down = np.array([0.0, 0.0, -1.0])
    c = float(down @ d)
    axis = np.cross(down, d)
    s = float(np.linalg.norm(axis))
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])   # pointing up: a half turn about X
    k = axis / s
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * kx + (1.0 - c) * (kx @ kx)


def _place_missing(pos: dict, stature: float, foot_length: float | None) -> None:
    for j in _ON_PARENT:
        if j not in pos:
            pos[j] = pos[_PARENT[j]].copy()
    for j, child in _ON_CHILD.items():
        if j not in pos:
            pos[j] = pos[child].copy()
    for s in ("l_", "r_"):
        if s + "hand" not in pos:
            fore = pos[s + "wrist"] - pos[s + "elbow"]
            pos[s + "hand"] = pos[s + "wrist"] + PALM_PER_FOREARM * fore
        if s + "toe" not in pos:
            length = foot_length if foot_length is not None else 0.152 * stature
            ankle = pos[s + "ankle"]
            pos[s + "toe"] = np.array([ankle[0] + TOE_AHEAD * length, ankle[1], 0.012 * stature])


def fit_skeleton(bind: Mapping[str, np.ndarray], stature: float, *, foot_length: float | None = None,
                 foot_width: float | None = None) -> BindFit:
    """Fit our skeleton to bind-pose joint positions (see the module docstring).

    `stature` (m) is the avatar's height (its mesh's top above the floor). The feet's length
    defaults to the ankle→toe distance scaled by our foot's proportions, their width to our
    width/length ratio; the toe's height above the sole is the toe joint's bind height.
    Raises ValueError naming the joint when a required one is missing or a limb has no length."""
    missing = [j for j in REQUIRED_JOINTS if j not in bind]
    if missing:
        raise ValueError(f"missing joint {missing[0]} (needed: {', '.join(REQUIRED_JOINTS)})")
    unknown = sorted(set(bind) - set(JOINT_NAMES))
    if unknown:
        raise ValueError(f"unknown joint {unknown[0]}; joints are {', '.join(JOINT_NAMES)}")
    present = frozenset(bind)
    pos = {j: np.asarray(p, dtype=float).copy() for j, p in bind.items()}
    if foot_length is None and "l_toe" in pos:
        foot_length = float(np.hypot(*(pos["l_toe"] - pos["l_ankle"])[:2])) / TOE_AHEAD
    _place_missing(pos, stature, foot_length)
    if foot_length is None or foot_length <= 0.0:
        foot_length = 0.152 * stature
    if foot_width is None:
        foot_width = FOOT_WIDTH_PER_LENGTH * foot_length
    p = np.array([pos[j] for j in JOINT_NAMES])

    rest = np.broadcast_to(np.eye(3), (len(JOINT_NAMES), 3, 3)).copy()
    for j, end in _BONE_END.items():
        start = j if end != j else _PARENT[j]              # the palm point follows the wrist's bone
        d = pos[end] - pos[start]
        if np.linalg.norm(d) < 1e-6:
            raise ValueError(f"joint {start}: the bone to {end} has no length in the bind pose")
        rest[JOINT_NAMES.index(j)] = shortest_arc_from_down(d)

    offsets = np.empty_like(p)
    for k, j in enumerate(JOINT_NAMES):
        par = _PARENT[j]
        if par is None:
            offsets[k] = p[k]
            continue
        i = JOINT_NAMES.index(par)
        offsets[k] = rest[i].T @ (p[k] - p[i])
        if j in LIMB_JOINTS:                               # along −Z by construction; drop the rounding
            offsets[k] = (0.0, 0.0, -float(np.linalg.norm(offsets[k])))
    toe_height = max(float(pos["l_toe"][2] + pos["r_toe"][2]) / 2.0, 1e-3)
    skel = skeleton_from_offsets(offsets, stature, foot_length=foot_length, foot_width=foot_width,
                                 toe_height=toe_height)

    driver = {}
    for j in JOINT_NAMES:
        d = j
        while True:                                        # down the chain of missing joints sitting on d
            below = [c for c in _ON_PARENT if _PARENT[c] == d and c not in present]
            if not below:
                break
            d = below[0]
        driver[j] = d
    return BindFit(skel, rest, p, present, driver)
