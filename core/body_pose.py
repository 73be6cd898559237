"""The animated result: every joint's world pose for a batch of N frames, with what produced it
(the tool pose, blend and posture parameters, the hands' targets, arm angles and errors).

Rotations stay matrices; quaternions of the result are computed only when read.
"""

from __future__ import annotations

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
