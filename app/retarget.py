"""Frames at the edges: our Z-up world → the Y-up frames of BVH, glTF and Unity (VMC), and the
T-pose rest that BVH importers and VRM-normalised humanoids expect.

Our world (ARCHITECTURE.md): right-handed, Z up, X forward (person → work), Y left, metres.

* glTF 2.0 and our BVH: right-handed, +Y up, the character faces +Z, +X is the character's left
  (glTF 2.0 §3.4; Blender's BVH importer defaults `axis_forward='-Z', axis_up='Y'` put a file's +Z
  toward Blender's front view). A cyclic permutation, so proper: ``p_g = G p`` with
  ``G = [[0,1,0],[0,0,1],[1,0,0]]`` (x_g = y, y_g = z, z_g = x), rotations ``R_g = G R Gᵀ``.
* Unity (VMC): left-handed, +Y up, +Z forward, +X right: ``p_u = U p`` with
  ``U = [[0,-1,0],[0,0,1],[1,0,0]]`` (det −1, the handedness flip), rotations ``R_u = U R Uᵀ``
  (still proper, because U·Uᵀ = I and det(U)² = 1).

T-pose. The core's rest pose has every joint frame world-aligned with the arms hanging down. A
BVH rest pose is implied by its OFFSETs alone, and MotionBuilder characterises (like VRM's
normalised bones) from a T-stance whose joint frames are world-aligned. So each joint j gets a
constant rest correction C_j (the arm joints: a quarter turn about X that lifts the arm from −Z to
±Y; everything else identity): world rotation W′_j = W_j C_jᵀ, child offset o′_c = C_p o_c, local
rotation L′_j = C_p L_j C_jᵀ. Then W′_p o′_c = W_p o_c, so every joint lands exactly where the core
put it, and all-zero channels are the T-pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolpuppet.core.rotations import axis_rotation
from toolpuppet.core.skeleton import Skeleton

GLTF_FROM_WORLD = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
UNITY_FROM_WORLD = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])

# Core joint → Unity HumanBodyBones name (what VMC's /VMC/Ext/Bone/Pos carries). `l_hand`/`r_hand`
# is the grip point in the palm, which has no humanoid bone: Unity's LeftHand is the wrist joint.
HUMANOID_BONES: dict[str, str] = {
    "pelvis": "Hips", "spine1": "Spine", "spine2": "Chest", "spine3": "UpperChest",
    "neck": "Neck", "head": "Head",
    "l_clavicle": "LeftShoulder", "l_shoulder": "LeftUpperArm", "l_elbow": "LeftLowerArm", "l_wrist": "LeftHand",
    "r_clavicle": "RightShoulder", "r_shoulder": "RightUpperArm", "r_elbow": "RightLowerArm", "r_wrist": "RightHand",
    "l_hip": "LeftUpperLeg", "l_knee": "LeftLowerLeg", "l_ankle": "LeftFoot", "l_toe": "LeftToes",
    "r_hip": "RightUpperLeg", "r_knee": "RightLowerLeg", "r_ankle": "RightFoot", "r_toe": "RightToes",
}

# Offsets of the end sites past each leaf joint, as fractions of stature (our frame, rest pose).
END_SITES: dict[str, tuple[float, float, float]] = {
    "head": (0.0, 0.0, 0.10), "l_hand": (0.0, 0.0, -0.045), "r_hand": (0.0, 0.0, -0.045),
    "l_toe": (0.03, 0.0, 0.0), "r_toe": (0.03, 0.0, 0.0),
}


def convert_rotations(m: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """R′ = A R Aᵀ for rotation matrices (…, 3, 3) and an axis map A (3, 3)."""
    return axes @ m @ axes.T


def tpose_corrections(skel: Skeleton) -> np.ndarray:
    """C_j (J, 3, 3): identity, except the arm joints, turned a quarter about X (left +90°, right −90°)."""
    c = np.broadcast_to(np.eye(3), (skel.n_joints, 3, 3)).copy()
    x = np.array([1.0, 0.0, 0.0])
    for name in ("shoulder", "elbow", "wrist", "hand"):
        c[skel.index("l_" + name)] = axis_rotation(x, np.pi / 2)
        c[skel.index("r_" + name)] = axis_rotation(x, -np.pi / 2)
    return c


def tpose_offsets(skel: Skeleton) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Rest offsets o′_c = C_parent o_c (J, 3) and the end-site offsets of the leaves, our frame."""
    c = tpose_corrections(skel)
    off = skel.offsets.copy()
    for j, p in enumerate(skel.parents):
        if p >= 0:
            off[j] = c[p] @ off[j]
    ends = {n: c[skel.index(n)] @ (np.array(v) * skel.stature) for n, v in END_SITES.items() if n in skel.names}
    return off, ends


def vrm_bone_name(unity_name: str) -> str:
    """VRM's humanoid bone name for a Unity HumanBodyBones name: "LeftUpperArm" → "leftUpperArm"."""
    return unity_name[:1].lower() + unity_name[1:]


def tpose_rest_positions(skel: Skeleton) -> np.ndarray:
    """World positions (J, 3) of the joints in the T-pose rest, our frame."""
    off, _ = tpose_offsets(skel)
    p = np.zeros((skel.n_joints, 3))
    for j, par in enumerate(skel.parents):
        p[j] = off[j] + (p[par] if par >= 0 else 0.0)
    return p


# VRM 1.0's frame (glTF's: +Y up, facing +Z, +X the character's left) → Unity's (VMC): x flips.
UNITY_FROM_VRM = np.diag([-1.0, 1.0, 1.0])


@dataclass(frozen=True, eq=False)
class HumanoidMotion:
    """A humanoid's motion as VRM's normalised humanoid, in VRM 1.0's frame (+Y up, facing +Z, +X
    the character's left, metres): its rest is the model's bind pose with world-aligned bone frames
    (a T-pose for ours and for VRM 1.0), and a bone's rotation is its world rotation's change from
    that rest, seen in its parent bone's frame — what .vrma, VMC and a BVH against that rest carry.

    bones: VRM bone names, the hips first, parents before children; names: the model's own names of
    those bones (BVH writes them); parents (B,) index into bones, −1 for the hips; offsets (B, 3):
    rest offset from the parent bone (the hips': their rest world position); rotations (N, B, 3, 3);
    hips (N, 3): the hips' world positions."""

    bones: tuple[str, ...]
    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    rotations: np.ndarray
    hips: np.ndarray

    def __post_init__(self) -> None:
        if not self.bones or self.bones[0] != "hips" or self.parents[0] >= 0:
            raise ValueError("a humanoid motion starts at the hips, its root")
        if any(p >= b for b, p in enumerate(self.parents[1:], 1)):
            raise ValueError("a humanoid motion lists every bone after its parent")

    def __len__(self) -> int:
        return len(self.hips)


def pose_motion(pose) -> HumanoidMotion:
    """A BodyPose on our skeleton as a HumanoidMotion: the joints of HUMANOID_BONES (hips first,
    every mapped joint's parent mapped too) against the T-pose rest (tpose_offsets, tpose_local),
    turned into VRM 1.0's frame (GLTF_FROM_WORLD)."""
    skel = pose.skeleton
    idx = [skel.index(j) for j in HUMANOID_BONES if j in skel.names]
    off, _ = tpose_offsets(skel)
    local = convert_rotations(tpose_local(skel, pose.local_matrices)[:, idx], GLTF_FROM_WORLD)
    root = int(np.flatnonzero(skel.parents < 0)[0])
    parents = np.array([idx.index(p) if p in idx else -1 for p in skel.parents[idx]])
    return HumanoidMotion(tuple(vrm_bone_name(HUMANOID_BONES[skel.names[j]]) for j in idx),
                          tuple(skel.names[j] for j in idx), parents, off[idx] @ GLTF_FROM_WORLD.T, local,
                          pose.positions[:, root] @ GLTF_FROM_WORLD.T)


def tpose_local(skel: Skeleton, local: np.ndarray) -> np.ndarray:
    """Local rotations against the T-pose rest: L′_j = C_p L_j C_jᵀ, (N, J, 3, 3)."""
    c = tpose_corrections(skel)
    cp = c[np.where(skel.parents < 0, 0, skel.parents)]
    cp[skel.parents < 0] = np.eye(3)
    return cp @ local @ np.swapaxes(c, -1, -2)
