"""The frame's instanced primitives, built on the CPU from the pose: the avatar's limbs, hands and
torso, the markers (T and the contact point), the skeleton, the IK-only ghost and the
contact-shadow blobs, by (kind, role): the slots of the renderer's one instance buffer.

Rows per kind: a capsule is (a, r_a, b, r_b, rgb), an ellipsoid (centre, three semi-axes, rgb),
a blob a colourless capsule. In id mode (the tests' classification render) every primitive is
coloured by what it is (ID_BODY, ID_HAND; the renderer draws the tool ID_TOOL) and the markers,
ghost and shadows are left out.
"""

from __future__ import annotations

import numpy as np

from toolpuppet.core.rotations import quat_to_matrix

from .avatar import AvatarBuilder
from .geometry import srgb
from .scene import SceneFrame
from .tools import SHADOW_CAPSULES

BIG_ELLIPSOID_M = 0.06                       # semi-axis above which an ellipsoid gets the fine sphere
GHOST_SRGB = np.array([0x8f, 0xc4, 0xff]) / 255.0     # the ghost is shaded in display space
TARGET_COLOR, CONTACT_COLOR, BONE_COLOR = srgb("#d62f2f"), srgb("#ffd21a"), srgb("#ff7b00")
# Drawn this much thicker: where the ghost coincides with the avatar it lies just in front of it
# instead of cutting through it in the saw-tooth of two faceted surfaces.
GHOST_INFLATE = 1.04
ID_BODY, ID_HAND, ID_TOOL = (1, 0, 0), (0, 1, 0), (0, 0, 1)


def colored(caps: np.ndarray, color) -> np.ndarray:
    """Capsules `caps` (their first 8 columns) with colour `color`."""
    out = np.empty((len(caps), 11))
    out[:, :8] = caps[:, :8]
    out[:, 8:11] = color
    return out


class FrameInstances:
    """The instance builder of one profile: its avatar (the ghost's too) and its tool's shadow capsules."""

    def __init__(self, profile) -> None:
        self.avatar = AvatarBuilder(profile)
        self.ghost_avatar = self.avatar
        self.work_target = getattr(profile, "work_target", None)
        self._tool_shadow = np.array([[*a, r, *b, r] for a, b, r in SHADOW_CAPSULES[profile.tool.kind]], dtype=float)

    def markers(self, frame: SceneFrame, pose, i) -> np.ndarray:
        """The target T (three crossed bars and a dot, when shown) and the contact point of pose frame i."""
        caps = []
        t = frame.work_target if frame.work_target is not None else self.work_target
        if frame.show_target and t is not None:
            t = np.asarray(t, float)
            for ax in np.eye(3):
                caps.append([*(t - 0.05 * ax), 0.0045, *(t + 0.05 * ax), 0.0045, *TARGET_COLOR])
            caps.append([*t, 0.012, *t, 0.012, *TARGET_COLOR])
        c = pose.contact[i]
        caps.append([*c, 0.011, *c, 0.011, *CONTACT_COLOR])
        return np.array(caps)

    def tool_shadow_caps(self, pose, i) -> np.ndarray:
        """The tool's shadow capsules placed at pose frame i (world space, no colour)."""
        rot = quat_to_matrix(pose.tool_quat[i])
        tc = self._tool_shadow
        a = pose.tool_pos[i] + tc[:, 0:3] @ rot.T
        b = pose.tool_pos[i] + tc[:, 4:7] @ rot.T
        return np.hstack([a, tc[:, 3:4], b, tc[:, 7:8], np.zeros((len(tc), 3))])

    def build(self, frame: SceneFrame, id_mode: bool = False):
        """Every instanced primitive of the frame by (kind, role), the tool's shadow capsules, the
        contact-shadow blobs (None in id mode)."""
        pose, i = frame.pose, frame.index
        prims = self.avatar.build(pose, i)
        caps, ells = prims.capsules, prims.ellipsoids
        if id_mode:
            caps = caps.copy()
            ells = ells.copy()
            caps[:, 8:11] = np.where(prims.capsule_kind[:, None] >= 1, ID_HAND, ID_BODY)
            ells[:, 12:15] = np.where(prims.ellipsoid_kind[:, None] == 1, ID_HAND, ID_BODY)
        hand = prims.capsule_kind >= 1
        big = np.linalg.norm(ells[:, 3:12].reshape(-1, 3, 3), axis=-1).max(axis=-1) > BIG_ELLIPSOID_M
        tool_sh = self.tool_shadow_caps(pose, i)
        inst = {("caps", "body"): caps[~hand], ("caps", "hand"): caps[hand],
                ("ells", "body"): ells[big], ("ells", "small"): ells[~big]}
        if id_mode:
            return inst, tool_sh, None
        inst["caps", "marks"] = self.markers(frame, pose, i)
        if frame.show_skeleton:
            inst["caps", "bones"] = colored(self.avatar.bones(pose, i), BONE_COLOR)
        if frame.ghost is not None and frame.show_ghost:
            ghost = self.ghost_avatar.build(frame.ghost, frame.ghost_index)
            gc = colored(ghost.capsules[ghost.capsule_kind < 2], GHOST_SRGB)     # mittens: no fingers
            ge = ghost.ellipsoids.copy()
            ge[:, 12:15] = GHOST_SRGB
            gc[:, [3, 7]] *= GHOST_INFLATE
            ge[:, 3:12] *= GHOST_INFLATE
            if frame.ghost_offset is not None:
                off = np.asarray(frame.ghost_offset, float)
                gc[:, 0:3] += off
                gc[:, 4:7] += off
                ge[:, 0:3] += off
            inst["caps", "ghost"], inst["ells", "ghost"] = gc, ge
        blobs = np.vstack([prims.shadow_capsules(), tool_sh[:, :8]])
        inst["blobs", "all"] = blobs
        return inst, tool_sh, blobs
