"""The posture vocabulary read back from skeletons built with known angles, and from our own avatar."""

import numpy as np
import pytest

from toolpuppet.app.profiles import load_profile
from toolpuppet.core.animator import Animator
from toolpuppet.core.motions import motion
from toolpuppet.core.posture_measure import MEASURES, ROLES, measure_posture, roles_of
from toolpuppet.core.rotations import axis_rotation
from toolpuppet.core.skeleton import build_skeleton, forward_kinematics, rest_local_rotations

Z = np.array([0.0, 0.0, 1.0])


def _rz(a):
    return axis_rotation(Z, np.asarray(a, float))


def synthetic(n, rng):
    """A batch of stick figures built from random known vocabulary values (straight legs)."""
    truth = {
        "pelvis_yaw": rng.uniform(-2.5, 2.5, n), "chest_yaw": rng.uniform(-2.5, 2.5, n),
        "forward_bend": rng.uniform(-0.4, 1.2, n), "side_bend": rng.uniform(-0.5, 0.5, n),
        "pelvis_shift_x": rng.uniform(-0.15, 0.15, n), "pelvis_shift_y": rng.uniform(-0.15, 0.15, n),
    }
    forward = rng.uniform(-np.pi, np.pi, n)
    up = np.zeros((n, 3)) + Z
    feet_mid = np.c_[rng.normal(0, 1, (n, 2)), np.zeros(n)]
    stance = _rz(forward)
    ankles = {s: feet_mid + stance @ np.array([0.0, w, 0.0]) for s, w in (("l_", 0.12), ("r_", -0.12))}
    shift = np.stack([truth["pelvis_shift_x"], truth["pelvis_shift_y"], np.zeros(n)], -1)
    height = rng.uniform(0.7, 0.9, n)
    hip_mid = feet_mid + (stance @ shift[..., None])[..., 0] + height[:, None] * up
    pel = _rz(forward + truth["pelvis_yaw"])
    hips = {s: hip_mid + pel @ np.array([0.0, w, 0.0]) for s, w in (("l_", 0.09), ("r_", -0.09))}
    fb, sb = truth["forward_bend"], truth["side_bend"]
    trunk_local = np.stack([np.cos(sb) * np.sin(fb), np.sin(sb), np.cos(sb) * np.cos(fb)], -1) * 0.5
    neck = hip_mid + (pel @ trunk_local[..., None])[..., 0]
    chest = _rz(forward + truth["chest_yaw"])
    j = {"neck": neck}
    for s, w in (("l_", 0.18), ("r_", -0.18)):
        # the shoulders sit off the horizontal (a shrug): heading reads the horizontal line only
        j[s + "shoulder"] = neck + (chest @ np.array([0.0, w, 0.0])) + 0.03 * w * up
        j[s + "hip"], j[s + "ankle"] = hips[s], ankles[s]
        j[s + "knee"] = 0.5 * (hips[s] + ankles[s])          # straight leg
    legs = {s: np.linalg.norm(hips[s] - ankles[s], axis=-1) for s in ("l_", "r_")}
    truth["pelvis_drop"] = 0.5 * (legs["l_"] + legs["r_"]) - height
    wrap = lambda a: (a + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    truth["twist"] = wrap(truth["chest_yaw"] - truth["pelvis_yaw"])
    return j, forward, truth


def test_synthetic_figures_read_back_their_known_angles():
    rng = np.random.default_rng(3)
    joints, forward, truth = synthetic(200, rng)
    # frames are unrelated here: measure them one by one (no unwrapping across frames)
    got = [measure_posture({r: joints[r][i] for r in ROLES}, forward=forward[i]) for i in range(200)]
    for name, want in truth.items():
        have = np.array([g[name] for g in got])
        np.testing.assert_allclose(have, want, atol=1e-9, err_msg=name)
    assert np.allclose([g["knee_l"] for g in got], 0.0, atol=1e-6)


def test_knee_flexion_is_the_angle_between_thigh_and_shank():
    rng = np.random.default_rng(5)
    k = rng.uniform(0.0, 2.0, 50)
    a = rng.uniform(-0.5, 1.0, 50)
    hip = np.zeros((50, 3))
    knee = hip + 0.42 * np.stack([np.sin(a), np.zeros(50), -np.cos(a)], -1)
    ankle = knee + 0.41 * np.stack([np.sin(a - k), np.zeros(50), -np.cos(a - k)], -1)
    j = {r: np.zeros((50, 3)) + [0, 0, 0.9] for r in ROLES}
    j.update(l_hip=hip + [0, 0.1, 0], l_knee=knee + [0, 0.1, 0], l_ankle=ankle + [0, 0.1, 0],
             r_hip=hip, r_knee=knee, r_ankle=ankle, neck=hip + [0, 0, 0.5],
             l_shoulder=hip + [0, 0.2, 0.5], r_shoulder=hip + [0, -0.2, 0.5])
    m = measure_posture(j)
    np.testing.assert_allclose(m["knee_l"], k, atol=1e-9)
    np.testing.assert_allclose(m["knee_r"], k, atol=1e-9)


def test_a_turn_past_half_a_turn_stays_continuous_over_frames():
    rng = np.random.default_rng(8)
    joints, _, _ = synthetic(1, rng)
    yaw = np.linspace(0.0, 4.0, 60)                       # past +180° (3.14)
    rot = _rz(yaw)
    seq = {r: (rot @ joints[r][0][:, None])[..., 0] for r in ROLES}
    m = measure_posture(seq)
    base = measure_posture({r: joints[r][0] for r in ROLES})
    np.testing.assert_allclose(np.diff(m["pelvis_yaw"]), np.diff(yaw), atol=1e-9)
    np.testing.assert_allclose(m["pelvis_yaw"] - m["pelvis_yaw"][0], yaw, atol=1e-9)
    np.testing.assert_allclose(m["twist"], base["twist"], atol=1e-9)


def test_missing_role_is_named():
    j = {r: np.zeros(3) for r in ROLES if r != "l_knee"}
    with pytest.raises(KeyError, match="l_knee"):
        measure_posture(j)


def _fk_measure(skel, local, root=None):
    n = local.shape[0]
    root = np.broadcast_to(skel.offsets[0], (n, 3)) if root is None else root
    pos, _ = forward_kinematics(skel, root, local)
    return measure_posture(roles_of(skel.names, pos))


def test_our_skeleton_at_rest_measures_zero_and_single_joint_turns_measure_their_angle():
    skel = build_skeleton(1.75)
    th = np.radians(np.linspace(-60, 60, 13))
    rest = _fk_measure(skel, rest_local_rotations(skel, 1))
    for name in MEASURES:
        assert abs(rest[name][0]) < 1e-9, name

    loc = rest_local_rotations(skel, 13)
    loc[:, skel.index("spine1")] = _rz(th)                    # the spine turns, the pelvis stays
    m = _fk_measure(skel, loc)
    np.testing.assert_allclose(m["chest_yaw"], th, atol=1e-9)
    np.testing.assert_allclose(m["twist"], th, atol=1e-9)
    np.testing.assert_allclose(m["pelvis_yaw"], 0.0, atol=1e-9)

    loc = rest_local_rotations(skel, 13)
    loc[:, 0] = axis_rotation(np.array([0.0, 1.0, 0.0]), th)  # the pelvis pitches: a forward bend
    np.testing.assert_allclose(_fk_measure(skel, loc)["forward_bend"], th, atol=1e-9)
    loc[:, 0] = axis_rotation(np.array([1.0, 0.0, 0.0]), -th)  # rolls toward +Y: a bend to the left
    m = _fk_measure(skel, loc)
    np.testing.assert_allclose(m["side_bend"], th, atol=1e-9)
    np.testing.assert_allclose(m["forward_bend"], 0.0, atol=1e-9)

    loc = rest_local_rotations(skel, 13)
    for knee in ("l_knee", "r_knee"):
        loc[:, skel.index(knee)] = axis_rotation(np.array([0.0, 1.0, 0.0]), np.abs(th))
    m = _fk_measure(skel, loc)
    np.testing.assert_allclose(m["knee_l"], np.abs(th), atol=1e-9)
    np.testing.assert_allclose(m["knee_r"], np.abs(th), atol=1e-9)


@pytest.fixture(scope="module")
def avatar_pose():
    profile = load_profile("bat")
    t = np.arange(0.0, 2.0, 1 / 30)
    pos, quat = motion(profile.motions[0])(t)
    return Animator(profile).animate(pos, quat, t)


def test_animator_pose_whose_trunk_turns_by_a_known_yaw_measures_that_yaw(avatar_pose):
    pose = avatar_pose
    skel = pose.skeleton
    n = len(pose)
    before = measure_posture(roles_of(skel.names, pose.positions))
    th = np.radians(np.linspace(-40, 40, n))
    # turn everything above the lumbar joint about the world vertical through it
    loc = pose.local_matrices.copy()
    s1, parent = skel.index("spine1"), skel.parents[skel.index("spine1")]
    w_parent = pose.world_matrices[:, parent]
    loc[:, s1] = np.swapaxes(w_parent, -1, -2) @ _rz(th) @ w_parent @ loc[:, s1]
    pos, _ = forward_kinematics(skel, pose.positions[:, 0], loc)
    after = measure_posture(roles_of(skel.names, pos))
    np.testing.assert_allclose(after["chest_yaw"] - before["chest_yaw"], th, atol=1e-9)
    np.testing.assert_allclose(after["twist"] - before["twist"], th, atol=1e-9)
    np.testing.assert_allclose(after["pelvis_yaw"], before["pelvis_yaw"], atol=1e-12)
    np.testing.assert_allclose(after["knee_l"], before["knee_l"], atol=1e-12)


def test_animator_pose_turned_as_a_whole_changes_only_its_headings(avatar_pose):
    pose = avatar_pose
    skel = pose.skeleton
    before = measure_posture(roles_of(skel.names, pose.positions))
    th = 0.7
    turned = (_rz(th) @ pose.positions[..., None])[..., 0] + [0.3, -0.2, 0.0]
    after = measure_posture(roles_of(skel.names, turned))
    np.testing.assert_allclose(after["pelvis_yaw"] - before["pelvis_yaw"], th, atol=1e-9)
    np.testing.assert_allclose(after["chest_yaw"] - before["chest_yaw"], th, atol=1e-9)
    seen_from_stance = measure_posture(roles_of(skel.names, turned), forward=th)
    for name in MEASURES:
        np.testing.assert_allclose(seen_from_stance[name], before[name], atol=1e-9, err_msg=name)


def test_head_follow_is_the_share_of_the_target_bearing_the_head_turned():
    j = {r: np.zeros((3, 3)) for r in ROLES}
    j["l_shoulder"][:] = [0, 0.2, 1.4]
    j["r_shoulder"][:] = [0, -0.2, 1.4]
    head = np.zeros((3, 3)) + [0, 0, 1.6]
    target = head + [[1, 1, 0], [1, 1, 0], [1, 0.05, 0]]          # 45°, 45°, ~3°
    look = np.array([[1, 0, 0], [np.cos(0.3), np.sin(0.3), 0], [1, 0, 0]])
    for side, y in (("l_", 0.1), ("r_", -0.1)):
        j[side + "hip"][:], j[side + "knee"][:], j[side + "ankle"][:] = [0, y, 0.9], [0, y, 0.5], [0, y, 0.1]
    m = measure_posture(j, head_forward=look, head=head, target=target)
    np.testing.assert_allclose(m["head_follow"][:2], [0.0, 0.3 / (np.pi / 4)], atol=1e-9)
    assert np.isnan(m["head_follow"][2])


def test_a_skeletons_rest_pose_is_its_upright_neutral():
    from toolpuppet.core.posture_measure import NEUTRAL, neutral_of
    rng = np.random.default_rng(11)
    joints, _, _ = synthetic(1, rng)
    rest = {r: joints[r][0] for r in ROLES}
    neutral = neutral_of(rest)
    assert set(neutral) == set(NEUTRAL)
    m = measure_posture(rest, neutral=neutral)
    for k in NEUTRAL:
        assert abs(m[k]) < 1e-12, k
    assert m["pelvis_drop"] == measure_posture(rest)["pelvis_drop"]      # lengths are not neutralised
