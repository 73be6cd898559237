"""Scoring animated sessions: per-frame quality metrics of a `BodyPose` and the side-by-side
comparison of blend+IK against the IK-only baseline (`toolpuppet quality`)."""

from __future__ import annotations

import numpy as np

from . import balance as b
from . import metrics as m
from .animator import SIDE_PREFIX, Animator, BodyPose, arm_chains
from .baseline import IKOnlyAnimator
from .motions import motion
from .profile import ToolProfile
from .skeleton import joint_range_violation_deg


def frame_metrics(pose: BodyPose, dt: float) -> dict[str, np.ndarray]:
    """Per-frame metrics (the keys of `metrics.SUMMARY_INPUTS`, plus a few for tests)."""
    skel = pose.skeleton
    names = skel.names
    pos, rot = pose.positions, pose.rotations
    hands = list(pose.hand_pos_err)
    # the feet placed by their frames: a pivoting foot's heel lifts about its toe tip
    feet = dict(ankle_height=skel.ankle_height, toe_height=skel.toe_height, foot_length=skel.foot_length,
                rotations=pose.world_matrices)
    com = b.segment_com(pos, names)
    poly = b.support_polygon(pos, names, foot_width=skel.foot_width, **feet)
    arm_count, arm_excess = np.zeros(len(pose)), np.zeros(len(pose))
    flips = []
    chains = arm_chains(skel)
    for side, q in pose.arm_q.items():
        chain = chains[side]
        c, e = m.joint_limit_violations(q, chain.lower, chain.upper, tol=1e-6)
        arm_count, arm_excess = arm_count + c, np.maximum(arm_excess, e)
        p = SIDE_PREFIX[side]
        flips.append(m.elbow_flips(pose.position(p + "shoulder"), pose.position(p + "elbow"), pose.position(p + "wrist")))
    trunk_count, trunk_excess_deg = joint_range_violation_deg(skel, pose.local_matrices)
    angles = m.trunk_angles(rot, names)
    out = {
        "hand_pos_err": np.stack([pose.hand_pos_err[h] for h in hands], -1),
        "hand_ang_err": np.stack([pose.hand_rot_err[h] for h in hands], -1),
        "limit_count": arm_count + trunk_count,
        "limit_excess": np.maximum(arm_excess, np.radians(trunk_excess_deg)),
        "com_margin": b.com_margin(com, poly),
        "foot_skate": b.foot_skate(pos, names, **feet),
        "jerk": m.joint_jerk(pos, dt),
        "elbow_flips": np.stack(flips, -1) if flips else np.zeros((len(pose), 1), bool),
        "max_joint_step": m.max_joint_step(rot, skel.parents),
        "trunk_out_of_range_deg": np.maximum(m.trunk_out_of_range_deg(angles["chest_pelvis"]),
                                             m.trunk_out_of_range_deg(angles["chest_world"])),
        "invalid": ~pose.valid,
        "com": com,
        "reachable": np.stack([pose.reachable[h] for h in hands], -1),
    }
    return out


def run_motion(profile: ToolProfile, motion_name: str | None = None, seconds: float | None = None,
               fps: float = 60.0):
    """Animate a built-in motion with both animators; returns (t, blend+IK pose, IK-only pose)."""
    mo = motion(motion_name or profile.motions[0])
    duration = mo.period if seconds is None else seconds
    t = np.arange(int(round(duration * fps))) / fps
    pos, quat = mo(t)
    ours = Animator(profile).animate(pos, quat, t)
    base = IKOnlyAnimator(profile).animate(pos, quat, t)
    return t, ours, base


def compare(profile: ToolProfile, motion_name: str | None = None, seconds: float | None = None,
            fps: float = 60.0) -> dict[str, dict[str, float]]:
    """Summaries side by side: {"blend+IK": {...}, "IK-only": {...}}."""
    _, ours, base = run_motion(profile, motion_name, seconds, fps)
    return {
        "blend+IK": m.summarise(frame_metrics(ours, 1.0 / fps)),
        "IK-only": m.summarise(frame_metrics(base, 1.0 / fps)),
    }
