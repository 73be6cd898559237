"""The animated result: every joint's world pose for a batch of N frames, with what produced it
(the tool pose, blend and posture parameters, the hands' targets, arm angles and errors).

Rotations stay matrices; quaternions of the result are computed only when read.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .rotations import matrix_to_quat
from .skeleton import Skeleton


def rotation_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (rad) of the rotation between matrices a and b (…, 3, 3): acos((tr(aᵀb) − 1)/2)."""
    tr = np.sum(a * b, axis=(-2, -1))
    return np.arccos(np.clip(0.5 * (tr - 1.0), -1.0, 1.0))


@dataclass
class BodyPose:
    """A batch of N animated frames: every joint's world pose plus what produced it."""

    skeleton: Skeleton
    positions: np.ndarray                 # (N, J, 3) world
    world_matrices: np.ndarray            # (N, J, 3, 3) world
    local_matrices: np.ndarray            # (N, J, 3, 3) in the parent's frame
    tool_pos: np.ndarray                  # (N, 3)
    tool_quat: np.ndarray                 # (N, 4)
    contact: np.ndarray                   # (N, 3) the tool's contact point
    valid: np.ndarray                     # (N,) the tool sample was valid (else held)
    blend: dict[str, np.ndarray] = field(default_factory=dict)
    posture: dict[str, np.ndarray] = field(default_factory=dict)
    hand_targets: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # (N,3), (N,3,3)
    arm_q: dict[str, np.ndarray] = field(default_factory=dict)            # (N, 7) per side
    hand_pos_err: dict[str, np.ndarray] = field(default_factory=dict)     # (N,) m
    hand_rot_err: dict[str, np.ndarray] = field(default_factory=dict)     # (N,) rad
    reachable: dict[str, np.ndarray] = field(default_factory=dict)        # (N,) bool
    ik_weight: dict[str, np.ndarray] = field(default_factory=dict)        # (N,)

    @cached_property
    def rotations(self) -> np.ndarray:
        """World rotations (N, J, 4), x y z w."""
        return matrix_to_quat(self.world_matrices)

    @cached_property
    def local_rotations(self) -> np.ndarray:
        """Local rotations (N, J, 4), x y z w."""
        return matrix_to_quat(self.local_matrices)

    def position(self, joint: str) -> np.ndarray:
        return self.positions[:, self.skeleton.index(joint)]

    def rotation(self, joint: str) -> np.ndarray:
        """World quaternion (N, 4) of a joint."""
        return matrix_to_quat(self.world_matrices[:, self.skeleton.index(joint)])

    def __len__(self) -> int:
        return self.positions.shape[0]


class FrameLayout:
    """One animated frame packed as one record: Python floats (and the hands' reach and the
    sample's validity as bools) in, a `BodyPose` of N = 1 out whose every array is a field of that
    record (a view, no copy; one field lookup each, where slicing and reshaping a flat buffer took
    two or three numpy calls).

    The figures, in order: world rotations (9 J), positions (3 J), local rotations (9 J), per hand
    its target position (3) and rotation (9), arm angles (7), position and rotation errors and IK
    weight; the tool's position (3), quaternion (4) and contact point (3), then `scalars` values
    (the blend parameters, then the posture's); then per hand whether it reached, and whether the
    sample was valid. struct packs Python floats ~4x faster than np.array converts them.
    """

    def __init__(self, joints: int, hands: int, scalars: int) -> None:
        per_hand = (("pos", (3,)), ("rot", (3, 3)), ("q", (7,)), ("pos_err", ()), ("rot_err", ()), ("w", ()))
        fields = [("rot", "f8", (joints, 3, 3)), ("pos", "f8", (joints, 3)), ("loc", "f8", (joints, 3, 3))]
        fields += [(f"{k}{h}", "f8", shape) for h in range(hands) for k, shape in per_hand]
        fields += [("tool_pos", "f8", (3,)), ("tool_quat", "f8", (4,)), ("contact", "f8", (3,))]
        fields += [(f"s{i}", "f8", ()) for i in range(scalars)]
        fields += [(f"ok{h}", "?", ()) for h in range(hands)] + [("valid", "?", ())]
        self.dtype = np.dtype(fields)
        self.floats = 21 * joints + 22 * hands + 10 + scalars
        self.struct = struct.Struct(f"{self.floats}d{hands + 1}?")      # native: no padding before the bools
        self._hands = tuple(tuple(f"{k}{h}" for k, _ in per_hand) + (f"ok{h}",) for h in range(hands))
        self._scalars = tuple(f"s{i}" for i in range(scalars))

    def pose(self, skeleton: Skeleton, values: list, sides, blend_names, posture_names) -> BodyPose:
        """The BodyPose of the packed `values` (floats, then the bools), `sides` the hands' names
        in order, the scalars named by `blend_names` then `posture_names`."""
        r = np.frombuffer(bytearray(self.struct.pack(*values)), self.dtype)
        hand_targets, arm_q, reachable, pos_err, rot_err, ik_w = {}, {}, {}, {}, {}, {}
        for side, (p, m, q, pe, re, w, ok) in zip(sides, self._hands):
            hand_targets[side] = (r[p], r[m])
            arm_q[side], pos_err[side], rot_err[side], ik_w[side], reachable[side] = r[q], r[pe], r[re], r[w], r[ok]
        nb = len(blend_names)
        sc = self._scalars
        return BodyPose(skeleton, r["pos"], r["rot"], r["loc"], r["tool_pos"], r["tool_quat"], r["contact"], r["valid"],
                        {n: r[f] for n, f in zip(blend_names, sc)}, {n: r[f] for n, f in zip(posture_names, sc[nb:])},
                        hand_targets, arm_q, pos_err, rot_err, reachable, ik_w)
