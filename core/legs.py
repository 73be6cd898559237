"""Planted feet: analytic two-bone leg IK that keeps each ankle on its ground point while the
lower body blends (METHOD.md: "the feet stay planted").

For hip H, ankle target A, thigh a and shank b: the knee flexion follows from the law of cosines
on d = |A − H| (clamped just inside [|a − b|, a + b]); the knee lies in the plane of H→A and the
pelvis's forward axis, bending forward. The ankle's world rotation is set to the foot's planted
orientation, so the sole stays flat and the toe does not slide.
"""

from __future__ import annotations

import numpy as np

from .skeleton import Skeleton


def _frame(down: np.ndarray, forward_hint: np.ndarray) -> np.ndarray:
    """Rotation (…, 3, 3) whose −z column is `down` and whose x column is closest to `forward_hint`."""
    z = -down / np.linalg.norm(down, axis=-1, keepdims=True)
    x = forward_hint - np.sum(forward_hint * z, axis=-1, keepdims=True) * z
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def two_bone_knee(hip: np.ndarray, ankle: np.ndarray, thigh: float, shank: float,
                  forward: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Knee position and flexion angle (rad) for a leg from `hip` to `ankle` (…, 3).

    The knee bends toward `forward` (…, 3). cos(knee interior) from |HA|² = a² + b² − 2ab cos γ;
    the thigh leaves H at angle α from HA with cos α = (a² + d² − b²) / (2 a d).
    """
    ha = ankle - hip
    d = np.linalg.norm(ha, axis=-1, keepdims=True)
    d = np.clip(d, abs(thigh - shank) + 1e-6, thigh + shank - 1e-6)
    u = ha / np.linalg.norm(ha, axis=-1, keepdims=True)
    f = forward - np.sum(forward * u, axis=-1, keepdims=True) * u
    f = f / np.linalg.norm(f, axis=-1, keepdims=True)
    cos_a = np.clip((thigh**2 + d**2 - shank**2) / (2 * thigh * d), -1.0, 1.0)
    sin_a = np.sqrt(1.0 - cos_a**2)
    knee = hip + thigh * (cos_a * u + sin_a * f)
    cos_g = np.clip((thigh**2 + shank**2 - d**2) / (2 * thigh * shank), -1.0, 1.0)
    return knee, np.pi - np.arccos(cos_g[..., 0])


def plant_feet(skel: Skeleton, pelvis_pos: np.ndarray, local_rot: np.ndarray,
               ankle_targets: np.ndarray, foot_rot: np.ndarray) -> None:
    """Rewrite hip, knee and ankle local rotations in place so each ankle reaches its target.

    `pelvis_pos` (N, 3) and `local_rot[:, 0]` place the pelvis; `ankle_targets` (N, 2, 3) and
    `foot_rot` (N, 2, 3, 3) are the planted ankles and feet, left then right.
    """
    pelvis_r = local_rot[:, 0]
    forward = pelvis_r[..., :, 0]
    for s, side in enumerate(("l_", "r_")):
        ih, ik, ia = skel.indices([side + "hip", side + "knee", side + "ankle"])
        hip = pelvis_pos + pelvis_r @ skel.offsets[ih]
        target = ankle_targets[:, s]
        knee, _ = two_bone_knee(hip, target, skel.length(side + "knee"), skel.length(side + "ankle"), forward)
        r_thigh = _frame(knee - hip, forward)
        r_shank = _frame(target - knee, forward)
        local_rot[:, ih] = np.swapaxes(pelvis_r, -1, -2) @ r_thigh
        local_rot[:, ik] = np.swapaxes(r_thigh, -1, -2) @ r_shank
        local_rot[:, ia] = np.swapaxes(r_shank, -1, -2) @ foot_rot[:, s]
