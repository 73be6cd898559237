"""The quality table on an avatar (`toolpuppet quality --tool NAME --avatar FILE`): the same
metrics as ours, but the hands are the avatar's own — its hand bones after our pose is retargeted
onto its node tree (`Avatar.node_locals`) and run through its own forward kinematics — so the
table shows where its hands really are on the grips, not where our joints are."""

from __future__ import annotations

import numpy as np

from toolpuppet.core import metrics as m
from toolpuppet.core.quality import frame_metrics, run_motion
from toolpuppet.core.rotations import matrix_to_quat, quat_angle

from .avatar import Avatar


def avatar_hand_errors(avatar: Avatar, pose) -> tuple[np.ndarray, np.ndarray]:
    """Per frame and hand: position (m) and angle (rad) error of the avatar's hand bones (their grip
    points, through its own tree) against the hand targets; shapes (N, hands)."""
    poses = avatar.hand_poses(pose)
    pos_err, ang_err = [], []
    for side, (target_p, target_r) in pose.hand_targets.items():
        rot, p = poses[side]
        pos_err.append(np.linalg.norm(p - target_p, axis=-1))
        ang_err.append(quat_angle(matrix_to_quat(rot), matrix_to_quat(target_r)))
    return np.stack(pos_err, -1), np.stack(ang_err, -1)


def avatar_frame_metrics(avatar: Avatar, pose, dt: float) -> dict[str, np.ndarray]:
    """`core.quality.frame_metrics` with the hand errors measured on the avatar's own hand bones."""
    out = frame_metrics(pose, dt)
    out["hand_pos_err"], out["hand_ang_err"] = avatar_hand_errors(avatar, pose)
    return out


def compare_on_avatar(profile, motion_name: str | None = None, seconds: float | None = None,
                      fps: float = 60.0) -> dict[str, dict[str, float]]:
    """Blend+IK and IK-only side by side for a profile placed on an avatar (`profile.extras["avatar"]`)."""
    avatar = profile.extras["avatar"]
    _, ours, base = run_motion(profile, motion_name, seconds, fps)
    return {"blend+IK": m.summarise(avatar_frame_metrics(avatar, ours, 1.0 / fps)),
            "IK-only": m.summarise(avatar_frame_metrics(avatar, base, 1.0 / fps))}
