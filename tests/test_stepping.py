"""Stepping (core.stepping): a foot steps where the posture asks for more pelvis travel than the
planted feet allow: lifted, carried on a short arc, replanted; zero skate while planted, the centre
of mass over the support polygon throughout, the same steps live and in a batch."""

import numpy as np
import pytest

from toolpuppet.app.profiles import CALIBRATION_DIR, read_toml
from toolpuppet.core.animator import Animator, BodyPose
from toolpuppet.core.errors import ConfigError
from toolpuppet.core.profile import profile_from_dict
from toolpuppet.core.quality import frame_metrics

POSES = read_toml(CALIBRATION_DIR / "base_poses.toml")["poses"]
FPS = 60.0


def travelling_profile(shift: str, stepping: dict | None = None):
    """The patent's bat with the pelvis carried by the tool's sideways (Y) or forward (X) position."""
    data = read_toml(CALIBRATION_DIR / "bat_patent.toml")
    data["blend"] = {"Y": {"point": "tool", "axis": [0, 1, 0]}, "X": {"point": "tool", "axis": [1, 0, 0], "origin": [0.45, 0, 0]}}
    data["posture"] = {"kind": "function", "inputs": ["X", "Y"], "function": {shift: "X + Y"}}
    for half in ("upper", "lower"):
        data.pop(half)
    data["stepping"] = stepping if stepping is not None else {}
    return profile_from_dict(data, base_poses=POSES, base_dir=CALIBRATION_DIR)


def carried(axis: int, travel: float, seconds: float = 4.0):
    """The bat held level in front, carried `travel` m along world `axis` over the first half."""
    t = np.arange(int(seconds * FPS)) / FPS
    u = np.clip(t / (0.5 * seconds), 0.0, 1.0)
    pos = np.zeros((len(t), 3)) + [0.45, 0.0, 1.0]
    pos[:, axis] += travel * u * u * (3 - 2 * u)
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1))
    return t, pos, quat


def live_pose(profile, t, pos, quat):
    anim = Animator(profile)
    frames = [anim.animate(pos[i], quat[i], t[i]) for i in range(len(t))]
    return np.concatenate([f.positions for f in frames]), anim


@pytest.mark.parametrize("shift, axis, travel", [("pelvis_shift_y", 1, 0.35),    # the batter's stride
                                                 ("pelvis_shift_x", 0, 0.30)])   # a reach beyond the stance
def test_a_foot_steps_where_the_hips_travel_beyond_the_stance(shift, axis, travel):
    prof = travelling_profile(shift)
    t, pos, quat = carried(axis, travel)
    anim = Animator(prof)
    pose = anim.animate(pos, quat, t)
    m = frame_metrics(pose, 1 / FPS)
    assert anim._feet.steps >= 1
    names = prof.skeleton.names
    ankles = pose.positions[:, [names.index("l_ankle"), names.index("r_ankle")]]
    moved = np.linalg.norm(ankles[-1, :, :2] - prof.ankles[:, :2], axis=-1)
    assert moved.max() > 0.1                                     # a foot went with the hips
    assert ankles[:, :, 2].max() > prof.ankles[0, 2] + 0.03      # lifted, not slid
    assert m["foot_skate"].max() <= 1e-6                         # a planted foot never moves
    assert np.all(m["com_margin"] > 0.0)                         # the weight over the support
    hips = 0.5 * (pose.position("l_hip") + pose.position("r_hip"))
    np.testing.assert_allclose(hips[-1, axis], travel, atol=1e-6)   # the hips got where they were asked
    live, _ = live_pose(prof, t, pos, quat)
    np.testing.assert_allclose(live[:, 16:], pose.positions[:, 16:], atol=1e-9)   # the same steps live


def test_no_step_within_the_stance_and_none_without_the_table():
    t, pos, quat = carried(1, 0.05)
    anim = Animator(travelling_profile("pelvis_shift_y"))
    anim.animate(pos, quat, t)
    assert anim._feet.steps == 0
    t, pos, quat = carried(1, 0.35)
    data = read_toml(CALIBRATION_DIR / "bat_patent.toml")
    assert "stepping" not in data and Animator(profile_from_dict(data, base_poses=POSES, base_dir=CALIBRATION_DIR)).stepper is None


def test_a_bad_stepping_value_names_its_key():
    with pytest.raises(ConfigError, match=r"stepping\.duration"):
        travelling_profile("pelvis_shift_y", {"duration": 0.0})
    with pytest.raises(ConfigError, match=r"stepping\.stride"):
        travelling_profile("pelvis_shift_y", {"stride": 0.3})
