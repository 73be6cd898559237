"""Planted feet: analytic two-bone leg IK that keeps each ankle on its ground point while the
lower body blends (METHOD.md: "the feet stay planted").

For hip H, ankle target A, thigh a and shank b: the knee flexion follows from the law of cosines
on d = |A − H|; the knee lies in the plane of H→A and the pelvis's forward axis, bending forward.
A blended pose whose legs would have to be longer than `max_extension` of their length (a wide
stance, a pelvis shifted sideways) first lowers the pelvis by δ = v − sqrt(L² − h²) for the worse
leg (h, v: horizontal and vertical hip→ankle distances, L: the allowed length). The ankle's world
rotation is set to the foot's planted orientation, so the sole stays flat and the toe does not slide.
Both legs are solved at once (a leading (N, 2) batch).
"""

from __future__ import annotations

import numpy as np

from .rotations import cross
from .skeleton import Skeleton

_UP = np.array([0.0, 0.0, 1.0])


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a · b over the last axis, keeping it (…, 1): a matmul, cheaper than a reduction."""
    return (a[..., None, :] @ b[..., :, None])[..., 0]


def leg_frames(hip: np.ndarray, ankle: np.ndarray, thigh: float, shank: float,
               forward: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Knee position (…, 3) and thigh and shank world rotations (…, 3, 3) for a leg from `hip`
    to `ankle`, bending toward `forward`.

    With u the unit hip→ankle direction and f the unit part of `forward` normal to it, the thigh
    leaves H along t = cos α u + sin α f, cos α = (a² + d² − b²) / (2 a d) (d clamped just inside
    [|a − b|, a + b]). Both bones lie in the plane with normal n = f × u, so their frames are
    [t × n, n, −t] and [s × n, n, −s] (bones hang along −z; x points forward in the leg's plane).
    """
    ha = ankle - hip
    d = np.sqrt(_dot(ha, ha))
    u = ha / d
    d = np.clip(d, abs(thigh - shank) + 1e-6, thigh + shank - 1e-6)
    f = forward - _dot(forward, u) * u
    f = f / np.sqrt(_dot(f, f))
    cos_a = np.clip((thigh**2 + d * d - shank**2) / (2 * thigh * d), -1.0, 1.0)
    t = cos_a * u + np.sqrt(1.0 - cos_a * cos_a) * f
    knee = hip + thigh * t
    s = (ankle - knee) / shank
    n = cross(f, u)
    r_thigh = np.stack([cross(t, n), n, -t], axis=-1)
    r_shank = np.stack([cross(s, n), n, -s], axis=-1)
    return knee, r_thigh, r_shank


class LegSolver:
    """Plants both feet of a skeleton (indices and bone lengths looked up once)."""

    def __init__(self, skel: Skeleton, max_extension: float = 0.995) -> None:
        self.hip, self.knee, self.ankle = (skel.indices(["l_" + j, "r_" + j]) for j in ("hip", "knee", "ankle"))
        self.hip_offsets = skel.offsets[self.hip][..., None]          # (2, 3, 1)
        self.thigh = skel.length("l_knee")
        self.shank = skel.length("l_ankle")
        self.reach = max_extension * (self.thigh + self.shank)

    def plant(self, pelvis_pos: np.ndarray, local_rot: np.ndarray, ankles: np.ndarray,
              foot_rot: np.ndarray) -> np.ndarray:
        """Rewrite hip, knee and ankle local rotations in place; return the (lowered) pelvis.

        `pelvis_pos` (N, 3) and `local_rot[:, 0]` place the pelvis; `ankles` (N, 2, 3) and
        `foot_rot` (N, 2, 3, 3) are the planted ankles and feet, left then right.
        """
        pelvis_r = local_rot[:, :1]                                   # (N, 1, 3, 3)
        hips = pelvis_pos[:, None] + (pelvis_r @ self.hip_offsets)[..., 0]
        d = hips - ankles
        h2 = np.minimum(_dot(d[..., :2], d[..., :2])[..., 0], self.reach**2)
        drop = np.maximum(np.max(d[..., 2] - np.sqrt(self.reach**2 - h2), axis=-1), 0.0)
        if drop.any():
            pelvis_pos = pelvis_pos - drop[:, None] * _UP
            hips = hips - drop[:, None, None] * _UP
        _, r_thigh, r_shank = leg_frames(hips, ankles, self.thigh, self.shank, pelvis_r[..., :, 0])
        local_rot[:, self.hip] = np.swapaxes(pelvis_r, -1, -2) @ r_thigh
        local_rot[:, self.knee] = np.swapaxes(r_thigh, -1, -2) @ r_shank
        local_rot[:, self.ankle] = np.swapaxes(r_shank, -1, -2) @ foot_rot
        return pelvis_pos
