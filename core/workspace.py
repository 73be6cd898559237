"""Another body's workspace: a tool profile re-placed for an avatar's skeleton, holding the same tool.

A profile is authored for its own body B (stance, base poses, work target, posture maps in metres,
built-in tool motions). For a body B′ of other proportions the work moves with the body while the
tool keeps its size (a child and an adult hold the same drill):

* k_v = shoulder height(B′) / shoulder height(B) scales heights; k_h = arm reach(B′) / arm
  reach(B) (upper arm + forearm + hand) scales horizontal distances: S = diag(k_h, k_h, k_v);
* the tracked tool is moved so that its leading grip g (tool frame: the right hand's, or the only
  hand's) lands where S puts it: p′ = S (p + R g) − R g (the tool's origin p, its rotation R), so
  that hand reaches as far, relative to the arm, as the profile's body's did whatever the tool's
  own size, and the other hand follows the tool. (About the grips' midpoint instead, a 1.2 m
  child's leading hand moves out by half the tool's hand spacing and the drill's right wrist meets
  its deviation limit, over 1 mm off. About the leading grip, bodies of our proportions from 1.1
  to 1.9 m keep every shipped tool's hands on the grips within 0.25 mm; at 2.0 m the drill is
  1.8 mm off at 13 of 720 frames.)
* the work target T′ = S T, and the blend parameters measure in S's units (core/blend_params.py),
  so the posture maps keep their meaning;
* the stance (feet apart, stagger), the base poses' pelvis travel and the posture map's pelvis
  offsets in metres (`pelvis_shift_x`, `pelvis_shift_y`, `pelvis_drop`, core/posture_offsets.py)
  scale by the leg-length ratio k_l = leg(B′) / leg(B), and the ankles stand at B′'s ankle height.

The blend, the planted legs and the arm IK then solve on B′'s own bones. For B′ = B, S = I.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .posture_map import PostureMap
from .profile import ToolProfile
from .rotations import quat_rotate
from .skeleton import Skeleton


@dataclass(frozen=True, eq=False)
class Workspace:
    """S (3,) the axis scales, g (3,) the tool-frame point that S places (the leading grip)."""

    scale: np.ndarray
    pivot: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "_scale", tuple(float(v) for v in self.scale))
        object.__setattr__(self, "_pivot", tuple(float(v) for v in self.pivot))

    def tool_positions(self, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """p′ = S (p + R g) − R g for tool positions (…, 3) and quaternions (…, 4) x y z w."""
        pos = np.asarray(pos, dtype=float)
        q = np.asarray(quat, dtype=float)
        with np.errstate(invalid="ignore", divide="ignore"):
            q = q / np.linalg.norm(q, axis=-1, keepdims=True)
        rg = quat_rotate(q, np.broadcast_to(self.pivot, pos.shape))
        return self.scale * (pos + rg) - rg

    def tool_position_floats(self, p: list, q: list) -> list:
        """`tool_positions` for one frame on Python floats (the live path: no numpy call overhead)."""
        x, y, z, w = q
        n = math.sqrt(x * x + y * y + z * z + w * w)
        if not n > 1e-12 or not math.isfinite(n):
            return [math.nan, math.nan, math.nan]          # an unusable quaternion: the sample is invalid
        x, y, z, w = x / n, y / n, z / n, w / n
        gx, gy, gz = self._pivot
        # R g = g + 2w (u × g) + 2 u × (u × g), u = (x, y, z)
        tx, ty, tz = 2 * (y * gz - z * gy), 2 * (z * gx - x * gz), 2 * (x * gy - y * gx)
        rx = gx + w * tx + (y * tz - z * ty)
        ry = gy + w * ty + (z * tx - x * tz)
        rz = gz + w * tz + (x * ty - y * tx)
        sx, sy, sz = self._scale
        return [sx * (p[0] + rx) - rx, sy * (p[1] + ry) - ry, sz * (p[2] + rz) - rz]


METRE_OUTPUTS = ("pelvis_shift_x", "pelvis_shift_y", "pelvis_drop")
"""Posture outputs that are lengths (the rest are angles, ratios or blend parameters)."""


class ScaledPosture(PostureMap):
    """A posture map whose length outputs (`METRE_OUTPUTS`) are scaled by k for another body."""

    def __init__(self, inner: PostureMap, k: float) -> None:
        self.inner, self.k = inner, float(k)
        self.inputs, self.outputs = inner.inputs, inner.outputs
        self._scaled = tuple(n for n in inner.outputs if n in METRE_OUTPUTS)

    def _evaluate(self, x):
        out = self.inner._evaluate(x)
        for n in self._scaled:
            out[n] = out[n] * self.k
        return out

    def _evaluate_floats(self, x):
        out = self.inner._evaluate_floats(x)
        for n in self._scaled:
            out[n] = out[n] * self.k
        return out


def shoulder_height(skel: Skeleton) -> float:
    """Rest height of the left shoulder joint above the floor (m)."""
    z, j = 0.0, skel.index("l_shoulder")
    while j >= 0:
        z += float(skel.offsets[j, 2])
        j = int(skel.parents[j])
    return z


def arm_reach(skel: Skeleton) -> float:
    """Upper arm + forearm + hand (shoulder to grip point) of the left arm (m)."""
    return skel.length("l_elbow") + skel.length("l_wrist") + skel.length("l_hand")


def profile_on_skeleton(profile: ToolProfile, skel: Skeleton) -> ToolProfile:
    """`profile` (for its own body) re-placed for body `skel` (see the module docstring)."""
    if profile.workspace is not None:
        raise ValueError(f"profile {profile.name!r} is already placed for another body")
    own = profile.skeleton
    kv = shoulder_height(skel) / shoulder_height(own)
    kh = arm_reach(skel) / arm_reach(own)
    s = np.array([kh, kh, kv])
    pivot = profile.grips["right" if "right" in profile.grips else "left"].position
    kl = skel.leg_length / own.leg_length
    ankles = profile.ankles.copy()
    ankles[:, :2] *= kl
    ankles[:, 2] = skel.ankle_height
    poses = {name: replace(c, root_offset=c.root_offset * kl) for name, c in profile.poses.items()}
    blend = tuple(replace(b, scale=tuple(np.asarray(b.scale) * s)) for b in profile.blend)
    posture = profile.posture
    if any(n in METRE_OUTPUTS for n in posture.outputs):
        posture = ScaledPosture(posture, kl)
    return replace(profile, skeleton=skel, ankles=ankles, poses=poses, blend=blend, posture=posture,
                   work_target=np.asarray(profile.work_target, dtype=float) * s,
                   workspace=Workspace(s, pivot))
