"""The humanoid: named joints, bone offsets (scaled from stature, or given), human joint ranges, batched FK.

Rest pose: standing upright, arms hanging straight down, every joint frame aligned with the world
(X forward, Y left, Z up), so a local rotation of identity everywhere is the rest pose. Segment
proportions are Drillis & Contini's fractions of stature H as tabulated by Winter, *Biomechanics
and Motor Control of Human Movement* (4th ed., fig. 4.1): shoulder height 0.818 H, hip 0.530 H,
knee 0.285 H, ankle 0.039 H, upper arm 0.186 H, forearm 0.146 H, shoulder width 0.259 H,
foot length 0.152 H, foot width 0.055 H. `skeleton_from_offsets` builds the same joint tree from
measured offsets instead (an avatar's bind pose, core/bind_pose.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .rotations import matrix_to_quat, quat_to_rotvec

DEFAULT_STATURE = 1.75

# (name, parent, offset from parent in the rest pose as a fraction of stature)
_LAYOUT: tuple[tuple[str, str | None, tuple[float, float, float]], ...] = (
    ("pelvis", None, (0.0, 0.0, 0.550)),
    ("spine1", "pelvis", (0.0, 0.0, 0.030)),
    ("spine2", "spine1", (0.0, 0.0, 0.080)),
    ("spine3", "spine2", (0.0, 0.0, 0.080)),
    ("neck", "spine3", (0.0, 0.0, 0.090)),
    ("head", "neck", (0.0, 0.0, 0.050)),
    ("l_clavicle", "spine3", (0.0, 0.020, 0.070)),
    ("l_shoulder", "l_clavicle", (0.0, 0.110, 0.008)),
    ("l_elbow", "l_shoulder", (0.0, 0.0, -0.186)),
    ("l_wrist", "l_elbow", (0.0, 0.0, -0.146)),
    ("l_hand", "l_wrist", (0.0, 0.0, -0.050)),
    ("r_clavicle", "spine3", (0.0, -0.020, 0.070)),
    ("r_shoulder", "r_clavicle", (0.0, -0.110, 0.008)),
    ("r_elbow", "r_shoulder", (0.0, 0.0, -0.186)),
    ("r_wrist", "r_elbow", (0.0, 0.0, -0.146)),
    ("r_hand", "r_wrist", (0.0, 0.0, -0.050)),
    ("l_hip", "pelvis", (0.0, 0.050, -0.020)),
    ("l_knee", "l_hip", (0.0, 0.0, -0.245)),
    ("l_ankle", "l_knee", (0.0, 0.0, -0.246)),
    ("l_toe", "l_ankle", (0.085, 0.0, -0.027)),
    ("r_hip", "pelvis", (0.0, -0.050, -0.020)),
    ("r_knee", "r_hip", (0.0, 0.0, -0.245)),
    ("r_ankle", "r_knee", (0.0, 0.0, -0.246)),
    ("r_toe", "r_ankle", (0.085, 0.0, -0.027)),
)

# Human ranges of the trunk and leg joints, as rotation-vector components in the joint's parent
# frame (deg): x = side bend (+ right), y = forward bend (+ forward), z = twist (+ left). A hip
# flexes with negative y (the knee comes forward), a knee with positive y.
# Per-segment shares of the lumbar+thoracic totals (flexion ~80°, extension ~30°, lateral ~35°,
# axial ~45°; AAOS, *Joint Motion: Method of Measuring and Recording*, 1965).
JOINT_RANGES_DEG: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "spine1": ((-15, 15), (-12, 35), (-10, 10)),
    "spine2": ((-12, 12), (-10, 25), (-15, 15)),
    "spine3": ((-10, 10), (-8, 20), (-20, 20)),
    "neck": ((-35, 35), (-50, 60), (-70, 70)),
    "head": ((-10, 10), (-15, 15), (-10, 10)),
    "l_hip": ((-30, 45), (-120, 30), (-45, 45)),
    "r_hip": ((-45, 30), (-120, 30), (-45, 45)),
    "l_knee": ((-5, 5), (0, 150), (-10, 10)),
    "r_knee": ((-5, 5), (0, 150), (-10, 10)),
    "l_ankle": ((-30, 30), (-50, 30), (-30, 30)),
    "r_ankle": ((-30, 30), (-50, 30), (-30, 30)),
}

UPPER_BODY = ("spine1", "spine2", "spine3", "neck", "head", "l_clavicle", "r_clavicle")
LOWER_BODY = ("pelvis", "spine1", "l_hip", "l_knee", "l_ankle", "l_toe", "r_hip", "r_knee", "r_ankle", "r_toe")


@dataclass(frozen=True)
class Skeleton:
    """Joint names, parent indices, rest offsets (m), the feet's size and FK evaluation order by
    tree depth. `foot_length`/`foot_width` size the support polygon; `toe_height` is the toe
    joint's height above the sole when the foot is flat."""

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    stature: float
    jumps: tuple[np.ndarray, ...] = field(repr=False)
    levels: tuple[tuple[np.ndarray, np.ndarray], ...] = field(repr=False)
    foot_length: float = 0.0
    foot_width: float = 0.0
    toe_height: float = 0.0

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"unknown joint {name!r}; joints are {', '.join(self.names)}") from None

    def indices(self, names) -> np.ndarray:
        return np.array([self.index(n) for n in names], dtype=int)

    @property
    def n_joints(self) -> int:
        return len(self.names)

    def length(self, child: str) -> float:
        """Length of the bone ending at `child`."""
        return float(np.linalg.norm(self.offsets[self.index(child)]))

    @property
    def leg_length(self) -> float:
        """Thigh plus shank (m): what the stance and the pelvis's travel scale with."""
        return self.length("l_knee") + self.length("l_ankle")

    @property
    def ankle_height(self) -> float:
        """Height of the ankle joint above the sole when the foot is flat."""
        return self.toe_height - float(self.offsets[self.index("l_toe"), 2])


def build_skeleton(stature: float = DEFAULT_STATURE) -> Skeleton:
    """The humanoid scaled to `stature` metres."""
    if not (0.5 <= stature <= 2.5):
        raise ValueError(f"stature {stature} m is outside 0.5–2.5 m")
    offsets = np.array([o for _, _, o in _LAYOUT], dtype=float) * stature
    return skeleton_from_offsets(offsets, stature, foot_length=0.152 * stature, foot_width=0.055 * stature,
                                 toe_height=0.012 * stature)


JOINT_NAMES: tuple[str, ...] = tuple(n for n, _, _ in _LAYOUT)
JOINT_PARENTS: dict[str, str | None] = {n: p for n, p, _ in _LAYOUT}
LIMB_JOINTS = ("l_elbow", "l_wrist", "l_hand", "r_elbow", "r_wrist", "r_hand", "l_knee", "l_ankle", "r_knee", "r_ankle")
"""Joints whose offset must lie along the parent's −Z: the arm chain and the leg solver hang there."""


def skeleton_from_offsets(offsets: np.ndarray, stature: float, *, foot_length: float, foot_width: float,
                          toe_height: float) -> Skeleton:
    """The joint tree of `JOINT_NAMES` with the given rest offsets (J, 3) in the parents' frames (m).

    `offsets[0]` is the pelvis's rest position in the world. The limb joints (`LIMB_JOINTS`) must
    be offset along the parent's −Z (arms and legs hang straight down in the rest pose)."""
    names = JOINT_NAMES
    offsets = np.array(offsets, dtype=float)
    if offsets.shape != (len(names), 3) or not np.all(np.isfinite(offsets)):
        raise ValueError(f"offsets must be {len(names)}×3 finite numbers, not shape {offsets.shape}")
    for name in LIMB_JOINTS:
        o = offsets[names.index(name)]
        if not (o[2] < 0 and np.hypot(o[0], o[1]) <= 1e-9 * max(1.0, -o[2])):
            raise ValueError(f"joint {name}: offset {o.tolist()} must point down the parent's −Z")
    parents = np.array([-1 if p is None else names.index(p) for _, p, _ in _LAYOUT], dtype=int)
    # Ancestor tables for pointer-jumping FK: round k composes with the 2^k-th ancestor; index J
    # stands for the world (the root's parent), which is its own ancestor.
    j = len(names)
    anc = np.append(np.where(parents < 0, j, parents), j)
    jumps = []
    while (anc[:j] != j).any():
        jumps.append(anc[:j].copy())
        anc = anc[anc]
    depth = np.zeros(j, dtype=int)
    for k, p in enumerate(parents):
        depth[k] = 0 if p < 0 else depth[p] + 1
    levels = tuple((np.flatnonzero(depth == d), parents[depth == d]) for d in range(1, int(depth.max()) + 1))
    return Skeleton(names, parents, offsets, float(stature), tuple(jumps), levels,
                    float(foot_length), float(foot_width), float(toe_height))


def forward_kinematics(skel: Skeleton, root_pos: np.ndarray, local_rot: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """World joint positions (N, J, 3) and rotations (N, J, 3, 3).

    `root_pos` (N, 3) is the pelvis position, `local_rot` (N, J, 3, 3) each joint's rotation in its
    parent's frame (the pelvis's in the world): T_j = T_parent · [L_j | offset_j]. Evaluated by
    pointer jumping over the tree (each round composes every joint's transform with that of its
    current ancestor, then doubles the ancestor step), so a tree of depth D costs ⌈log₂(D + 1)⌉
    batched 4×4 products however many joints it has, instead of one round per level. That wins
    when numpy's per-call overhead dominates (a few frames); for long batches, where arithmetic
    dominates, the tree is walked one level at a time (each joint composed once).
    """
    n, j = local_rot.shape[:2]
    if n == 1:                           # one frame: copy a prepared transform table
        t = _fk_template(skel).copy()
    else:
        t = np.zeros((n, j + 1, 4, 4))
        t[:, :j, :3, 3] = skel.offsets
        t[:, :, 3, 3] = 1.0
        t[:, j, :3, :3] = np.eye(3)      # index j: the world, an identity ancestor
    t[:, :j, :3, :3] = local_rot
    t[:, 0, :3, 3] = root_pos
    if n <= 32:
        for anc in skel.jumps:
            t[:, :j] = t[:, anc] @ t[:, :j]
    else:
        for idx, par in skel.levels:
            t[:, idx] = t[:, par] @ t[:, idx]
    return t[:, :j, :3, 3], t[:, :j, :3, :3]


_FK_TEMPLATES: dict[int, tuple[Skeleton, np.ndarray]] = {}


def _fk_template(skel: Skeleton) -> np.ndarray:
    """(1, J + 1, 4, 4) transforms of the rest offsets, with the identity world at index J."""
    hit = _FK_TEMPLATES.get(id(skel))
    if hit is None or hit[0] is not skel:
        j = skel.n_joints
        t = np.zeros((1, j + 1, 4, 4))
        t[:, :j, :3, 3] = skel.offsets
        t[:, :, 3, 3] = 1.0
        t[:, j, :3, :3] = np.eye(3)
        hit = _FK_TEMPLATES[id(skel)] = (skel, t)
    return hit[1]


def rest_local_rotations(skel: Skeleton, n: int = 1) -> np.ndarray:
    """Identity local rotations (N, J, 3, 3): the rest pose."""
    return np.broadcast_to(np.eye(3), (n, skel.n_joints, 3, 3)).copy()


def joint_range_violation_deg(skel: Skeleton, local_rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame: how many trunk/leg joints leave their human range, and the largest excess (deg).

    Each joint's local rotation is read as a rotation vector (x side bend, y forward bend, z twist)
    and compared with `JOINT_RANGES_DEG`.
    """
    names = [n for n in JOINT_RANGES_DEG]
    idx = skel.indices(names)
    rv = np.degrees(quat_to_rotvec(matrix_to_quat(local_rot[:, idx])))
    ranges = np.array([JOINT_RANGES_DEG[n] for n in names], dtype=float)
    lo, hi = ranges[..., 0], ranges[..., 1]
    excess = np.maximum(lo - rv, 0.0) + np.maximum(rv - hi, 0.0)
    per_joint = excess.max(axis=-1)
    return (per_joint > 1e-6).sum(axis=-1), per_joint.max(axis=-1)
