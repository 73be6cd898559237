"""BVH export re-read by an independent parser (bvhio, which does its own FK): hierarchy, frame
count and time, joint positions within 1 mm of the core's in Y-up, upright, right-sized, facing +Z."""

import numpy as np
import pytest

from toolpuppet.app.export_bvh import BVH_AXES, bvh_text, euler_zxy_deg, write_bvh
from toolpuppet.app.profiles import load_profile
from toolpuppet.core import Animator, motion
from toolpuppet.core.rotations import axis_rotation

bvhio = pytest.importorskip("bvhio")


@pytest.fixture(scope="module")
def drill_pose():
    p = load_profile("drill")
    t = np.arange(150) / 50.0
    pos, q = motion(p.motions[0])(t)
    return Animator(p).animate(pos, q, t)


def _read(path):
    root = bvhio.readAsHierarchy(str(path))
    return root, {j.Name: j for j, _, _ in root.layout()}


def test_euler_zxy_round_trip():
    rng = np.random.default_rng(3)
    a, b, c = rng.uniform(-np.pi, np.pi, 200), rng.uniform(-1.5, 1.5, 200), rng.uniform(-np.pi, np.pi, 200)
    m = axis_rotation(np.array([0, 0, 1.0]), a) @ axis_rotation(np.array([1.0, 0, 0]), b) @ axis_rotation(np.array([0, 1.0, 0]), c)
    np.testing.assert_allclose(euler_zxy_deg(m), np.degrees(np.stack([a, b, c], -1)), atol=1e-9)


@pytest.mark.parametrize("units,scale", [("m", 1.0), ("cm", 100.0)])
def test_independent_parser_reproduces_the_joint_positions(tmp_path, drill_pose, units, scale):
    pose = drill_pose
    path = tmp_path / f"a_{units}.bvh"
    write_bvh(path, pose, 50.0, units=units)
    text = path.read_text()
    assert "Frames: 150\n" in text and "Frame Time: 0.02000000\n" in text
    assert "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation" in text
    root, joints = _read(path)
    assert root.Name == "pelvis" and set(joints) == set(pose.skeleton.names)
    assert root.getKeyframeRange() == (0, 149)
    skel = pose.skeleton
    for j, name in enumerate(skel.names):
        par = skel.parents[j]
        if par >= 0:
            assert joints[name].Parent.Name == skel.names[par]
    worst = 0.0
    for f in range(0, 150, 7):
        root.loadPose(f)
        for name, jt in joints.items():
            ref = BVH_AXES @ pose.positions[f, skel.index(name)] * scale
            worst = max(worst, float(np.abs(np.array(jt.PositionWorld) - ref).max()))
    assert worst <= 1e-3 * scale                                   # 1 mm


def test_upright_right_sized_facing_forward(tmp_path, drill_pose):
    path = tmp_path / "a.bvh"
    write_bvh(path, drill_pose, 50.0)
    root, joints = _read(path)
    root.loadPose(0)
    y = {n: np.array(j.PositionWorld) for n, j in joints.items()}
    assert y["head"][1] > y["neck"][1] > y["pelvis"][1] > y["l_knee"][1] > y["l_ankle"][1] > 0.0   # Y up
    assert 1.4 < y["head"][1] < 1.8                                 # metres: a person's size
    assert y["l_toe"][2] > y["l_ankle"][2] + 0.05                   # toes ahead: facing +Z
    assert y["l_hip"][0] > y["r_hip"][0]                            # +X is the avatar's left
    # rest pose (all channels zero) is a T-pose: arms along ±X at shoulder height
    text = bvh_text(drill_pose.skeleton, drill_pose.positions[:1], np.broadcast_to(np.eye(3), (1, 24, 3, 3)), 50.0)
    (tmp_path / "rest.bvh").write_text(text)
    r2, j2 = _read(tmp_path / "rest.bvh")
    r2.loadRestPose()
    sh, wr = np.array(j2["l_shoulder"].PositionWorld), np.array(j2["l_wrist"].PositionWorld)
    assert wr[0] - sh[0] > 0.5 and abs(wr[1] - sh[1]) < 1e-6


def test_bvh_text_is_deterministic(drill_pose):
    a = bvh_text(drill_pose.skeleton, drill_pose.positions, drill_pose.local_matrices, 50.0)
    b = bvh_text(drill_pose.skeleton, drill_pose.positions.copy(), drill_pose.local_matrices.copy(), 50.0)
    assert a == b and "-0.000000" not in a


def test_format_fixed_is_byte_identical_to_percent_formatting():
    from toolpuppet.app.export_bvh import format_fixed

    rng = np.random.default_rng(11)
    halves = rng.integers(-4_000_000, 4_000_000, (500, 6)) * 5e-7          # exact and near decimal ties
    v = np.concatenate([rng.normal(0.0, 200.0, (2000, 6)), halves, halves + 1e-13,
                        rng.uniform(-5e-6, 5e-6, (200, 6)),
                        [[-0.0, 0.0, 1e9, -1e9, 123456.7890125, -0.0000005]]])
    fmt = " ".join(["%.6f"] * 6) + "\n"
    assert format_fixed(v, 6, block=333) == "".join(fmt % tuple(r) for r in v.tolist())
    assert format_fixed(v[:, :1], 3) == "".join("%.3f\n" % x for x in v[:, 0].tolist())
    odd = np.array([[1.0, np.nan], [np.inf, -2.5e20]])                   # the plain path
    assert format_fixed(odd) == "".join("%.6f %.6f\n" % tuple(r) for r in odd.tolist())
    assert format_fixed(np.zeros((0, 4))) == ""


def test_motion_channels_match_the_matrix_route(drill_pose):
    """The joint-by-joint (7, 9) entry maps give the angles of tpose_local + convert_rotations."""
    from toolpuppet.app.export_bvh import _joint_order, motion_channels
    from toolpuppet.app.retarget import convert_rotations, tpose_local

    skel, pose = drill_pose.skeleton, drill_pose
    ref = euler_zxy_deg(convert_rotations(tpose_local(skel, pose.local_matrices), BVH_AXES))
    ref = np.degrees(np.unwrap(np.radians(ref), axis=0))[:, _joint_order(skel.parents)].reshape(len(pose), -1)
    got = motion_channels(skel, pose.positions, pose.local_matrices, 100.0)
    np.testing.assert_allclose(got[:, 3:], ref, atol=1e-9)
    np.testing.assert_allclose(got[:, :3], pose.positions[:, 0] @ BVH_AXES.T * 100.0, atol=1e-12)


def test_humanoid_motion_bvh_keeps_the_models_names_and_lands_on_the_joints(tmp_path, drill_pose):
    """A HumanoidMotion (what a loaded avatar exports) as BVH: its names, its rest, its FK."""
    from toolpuppet.app.retarget import pose_motion

    pose = drill_pose
    motion = pose_motion(pose)
    path = tmp_path / "h.bvh"
    write_bvh(path, motion, 50.0)
    root, joints = _read(path)
    assert root.Name == "pelvis" and set(joints) == set(motion.names)
    worst = 0.0
    for f in range(0, 150, 11):
        root.loadPose(f)
        for name, jt in joints.items():
            worst = max(worst, float(np.abs(np.array(jt.PositionWorld) - BVH_AXES @ pose.position(name)[f]).max()))
    assert worst <= 1e-3
