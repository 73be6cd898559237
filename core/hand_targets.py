"""The profile's hands: the arms as IK chains and the grip offsets that turn a tool pose into each
hand's target (on components, floats or (N,) arrays)."""

from __future__ import annotations

import numpy as np

from .arm import ArmChain, arm_chain
from .grip import SLIDE_OUTPUTS, clamp_slide
from .profile import ToolProfile
from .rotations import c_matmul, c_matvec, c_quat_to_matrix
from .skeleton import Skeleton

SIDE_PREFIX = {"left": "l_", "right": "r_"}


def arm_chains(skel: Skeleton) -> dict[str, ArmChain]:
    """The skeleton's two arms as IK chains (lengths from its bones)."""
    return {
        side: arm_chain(side, skel.length(p + "elbow"), skel.length(p + "wrist"), skel.length(p + "hand"))
        for side, p in SIDE_PREFIX.items()
    }


def _comps(a: np.ndarray, one: bool) -> tuple:
    """Components of a batch (N, …): floats of its one frame, or the trailing entries' (N,) arrays."""
    if one:
        return tuple(a.reshape(-1).tolist())
    return tuple(a.reshape(a.shape[0], -1).T)


class HandTargets:
    """Grip offsets of a profile: tool pose → every hand's target, on components.

    p_h = p_t + R_t p_g, R_h = R_t R_g, wrist = p_h + hand · R_h ẑ (the wrist centre sits `hand`
    along the hand frame's +z from the grip point), contact = p_t + R_t c. A sliding grip's hand
    then moves by its slide along the tool's x axis (`slid`).
    """

    def __init__(self, profile: ToolProfile) -> None:
        skel = profile.skeleton
        self.sides = profile.hands
        self._grips = tuple(
            (tuple(profile.grips[s].position.tolist()),
             tuple(c_quat_to_matrix(*profile.grips[s].rotation.tolist())),
             skel.length(SIDE_PREFIX[s] + "hand"))
            for s in self.sides)
        self.contact = profile.tool.contact
        self._contact = tuple(self.contact.tolist())
        # (hand index, posture output, range) of each sliding grip the posture map drives
        self.slides = tuple((h, SLIDE_OUTPUTS[s], *profile.grips[s].slide) for h, s in enumerate(self.sides)
                            if profile.grips[s].slide is not None and SLIDE_OUTPUTS[s] in profile.posture.outputs)

    def components(self, p, r):
        """Per hand (position (3), rotation (9), wrist (3)) and the contact point (3) for the tool
        at p (3) with rotation r (9) (floats or arrays (N,))."""
        out = []
        for gp, gr, hl in self._grips:
            ox, oy, oz = c_matvec(r, gp)
            hx, hy, hz = p[0] + ox, p[1] + oy, p[2] + oz
            rot = c_matmul(r, gr)
            out.append(((hx, hy, hz), rot, (hx + hl * rot[2], hy + hl * rot[5], hz + hl * rot[8])))
        cx, cy, cz = c_matvec(r, self._contact)
        return out, (p[0] + cx, p[1] + cy, p[2] + cz)

    def slid(self, hands, r, posture: dict) -> list:
        """`components`' hands moved along the handle: p_h + s R_t x̂ (the wrist with it) for each
        sliding grip's slide s, its posture output clamped to the grip's range (written back into
        `posture`, as the hand shows it)."""
        hands = list(hands)
        for h, name, lo, hi in self.slides:
            s = posture[name] = clamp_slide(posture[name], lo, hi)
            (hx, hy, hz), rot, (wx, wy, wz) = hands[h]
            dx, dy, dz = s * r[0], s * r[3], s * r[6]
            hands[h] = ((hx + dx, hy + dy, hz + dz), rot, (wx + dx, wy + dy, wz + dz))
        return hands

    def __call__(self, tool_pos: np.ndarray, tool_rot: np.ndarray):
        """Arrays: hands (N, H, 3), rotations (N, H, 3, 3), wrists (N, H, 3), contact (N, 3)."""
        n = tool_pos.shape[0]
        hands, contact = self.components(_comps(tool_pos, False), _comps(tool_rot, False))
        pack = lambda k, shape: np.stack([np.stack(h[k], axis=-1) for h in hands], axis=1).reshape((n, len(hands)) + shape)  # noqa: E731
        return pack(0, (3,)), pack(1, (3, 3)), pack(2, (3,)), np.stack(contact, axis=-1)
