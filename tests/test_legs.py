"""Planted feet: the leg IK puts each ankle on its ground point with the sole flat."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from toolpuppet.core.legs import LegSolver
from toolpuppet.core.rotations import axis_rotation
from toolpuppet.core.skeleton import build_skeleton, forward_kinematics, rest_local_rotations

SKEL = build_skeleton()
ANKLES = np.array([[0.05, 0.15, SKEL.ankle_height], [-0.05, -0.15, SKEL.ankle_height]])


@settings(max_examples=60, deadline=None)
@given(st.floats(-0.12, 0.12), st.floats(-0.08, 0.08), st.floats(-0.40, 0.05), st.floats(-25, 35), st.floats(-15, 15))
def test_ankles_reach_their_targets_for_any_pelvis(dx, dy, dz, pitch, yaw):
    local = rest_local_rotations(SKEL)
    local[0, 0] = axis_rotation(np.array([0, 0, 1.0]), np.radians(yaw)) @ axis_rotation(np.array([0, 1.0, 0]), np.radians(pitch))
    pelvis = SKEL.offsets[0] + np.array([dx, dy, dz])
    root = LegSolver(SKEL).plant(pelvis[None], local, ANKLES[None], np.broadcast_to(np.eye(3), (1, 2, 3, 3)))
    pos, rot = forward_kinematics(SKEL, root, local)
    np.testing.assert_allclose(pos[0, SKEL.indices(["l_ankle", "r_ankle"])], ANKLES, atol=1e-9)
    np.testing.assert_allclose(rot[0, SKEL.index("l_ankle")], np.eye(3), atol=1e-9)   # sole flat
    # knees bend forward, never backward
    for side in ("l_", "r_"):
        knee, hip, ankle = (pos[0, SKEL.index(side + j)] for j in ("knee", "hip", "ankle"))
        fwd = local[0, 0][:, 0]
        assert np.dot(knee - (hip + ankle) / 2, fwd) >= -1e-9
    assert root[0, 2] <= pelvis[2] + 1e-12


def test_a_too_high_pelvis_is_lowered_just_enough():
    local = rest_local_rotations(SKEL)
    wide = np.array([[0.0, 0.25, SKEL.ankle_height], [0.0, -0.25, SKEL.ankle_height]])
    pelvis = SKEL.offsets[0][None].copy()
    root = LegSolver(SKEL, max_extension=0.995).plant(pelvis, local, wide[None], np.broadcast_to(np.eye(3), (1, 2, 3, 3)))
    pos, _ = forward_kinematics(SKEL, root, local)
    leg = SKEL.length("l_knee") + SKEL.length("l_ankle")
    d = np.linalg.norm(pos[0, SKEL.index("l_hip")] - wide[0])
    assert root[0, 2] < pelvis[0, 2]
    np.testing.assert_allclose(d, 0.995 * leg, rtol=1e-9)
