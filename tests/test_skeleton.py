"""Skeleton layout, stature scaling, forward kinematics against a per-joint reference."""

import numpy as np
import pytest

from toolpuppet.core.rotations import quat_normalize, quat_to_matrix
from toolpuppet.core.skeleton import (
    JOINT_RANGES_DEG, build_skeleton, forward_kinematics, joint_range_violation_deg, rest_local_rotations,
)

REQUIRED = ["pelvis", "spine1", "spine2", "spine3", "neck", "head"] + [
    s + j for s in ("l_", "r_") for j in ("clavicle", "shoulder", "elbow", "wrist", "hip", "knee", "ankle", "toe")]


def test_named_joints_and_proportions():
    skel = build_skeleton()
    for name in REQUIRED:
        skel.index(name)
    pos, _ = forward_kinematics(skel, skel.offsets[0][None], rest_local_rotations(skel))
    h = skel.stature
    assert pos[0, skel.index("r_shoulder"), 2] == pytest.approx(0.818 * h, abs=0.01)
    assert pos[0, skel.index("l_ankle"), 2] == pytest.approx(0.039 * h, abs=0.005)
    assert skel.length("r_elbow") == pytest.approx(0.186 * h)
    np.testing.assert_allclose(pos[0, skel.index("l_shoulder"), 1], -pos[0, skel.index("r_shoulder"), 1])


def test_stature_scales_every_bone():
    a, b = build_skeleton(1.6), build_skeleton(2.0)
    np.testing.assert_allclose(b.offsets, a.offsets * 2.0 / 1.6)
    with pytest.raises(ValueError, match="stature"):
        build_skeleton(3.5)
    with pytest.raises(KeyError, match="joints are"):
        a.index("tail")


def _reference_fk(skel, root, local):
    """One joint at a time, in list order (parents come first)."""
    n, j = local.shape[:2]
    pos, rot = np.zeros((n, j, 3)), np.zeros((n, j, 3, 3))
    for k in range(j):
        p = skel.parents[k]
        if p < 0:
            pos[:, k], rot[:, k] = root, local[:, k]
        else:
            rot[:, k] = rot[:, p] @ local[:, k]
            pos[:, k] = pos[:, p] + np.einsum("nij,j->ni", rot[:, p], skel.offsets[k])
    return pos, rot


@pytest.mark.parametrize("n", [1, 7, 40])   # pointer jumping for few frames, levels for many
def test_batched_fk_matches_reference_on_random_poses(n):
    skel = build_skeleton(1.8)
    rng = np.random.default_rng(3)
    local = quat_to_matrix(quat_normalize(rng.normal(size=(n, skel.n_joints, 4))))
    root = rng.normal(size=(n, 3))
    pos, rot = forward_kinematics(skel, root, local)
    ref_pos, ref_rot = _reference_fk(skel, root, local)
    np.testing.assert_allclose(pos, ref_pos, atol=1e-12)
    np.testing.assert_allclose(rot, ref_rot, atol=1e-12)


def test_joint_ranges_flag_out_of_range_joints():
    skel = build_skeleton()
    local = rest_local_rotations(skel, 2)
    from toolpuppet.core.rotations import axis_rotation
    lo, hi = JOINT_RANGES_DEG["spine2"][1]
    local[1, skel.index("spine2")] = axis_rotation(np.array([0, 1.0, 0]), np.radians(hi + 10))
    count, excess = joint_range_violation_deg(skel, local)
    assert list(count) == [0, 1]
    assert excess[1] == pytest.approx(10.0, abs=1e-6)
