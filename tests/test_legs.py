"""Planted feet: the leg IK puts each ankle on its ground point with the sole flat; the loaded legs
hold the pelvis up; a knee's axial share of a leg's turn."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from toolpuppet.core.legs import LegShares, LegSolver, c_leg_frames
from toolpuppet.core.rotations import FloatOps, axis_rotation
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


def _flexion(hip, knee, ankle):
    a, b = np.subtract(knee, hip), np.subtract(ankle, knee)
    return np.arccos(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b))


def test_the_loaded_leg_sets_the_pelvis_height():
    """With the knees asked for, the pelvis's height is each leg's height at its knee weighted by
    its load: all on the left leg, the left knee flexes exactly as asked and the right one reaches
    from there; by halves, neither does (the mean height)."""
    solver = LegSolver(SKEL)
    eye = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    ankles = [tuple(float(c) for c in a) for a in ANKLES]
    pelvis = tuple(float(c) for c in SKEL.offsets[0])
    knees = (0.5, 0.3)
    flex = {}
    for name, load in (("left", (1.0, 0.0)), ("halves", (0.5, 0.5))):
        _, legs = solver.plant_components(FloatOps, pelvis, eye, ankles, [eye, eye], knees,
                                          LegShares((0.0, 0.0), load, (0.0, 0.0)))
        flex[name] = [_flexion(*places) for _, _, places in legs]
    assert abs(flex["left"][0] - knees[0]) < 1e-9
    assert knees[1] < flex["halves"][1] and flex["halves"][0] < knees[0]
    _, legs = solver.plant_components(FloatOps, pelvis, eye, ankles, [eye, eye], knees)
    assert [_flexion(*p) for _, _, p in legs] == pytest.approx(flex["halves"], abs=1e-12)   # halves by default


def test_the_knee_twist_takes_its_share_of_the_ankles_turn():
    """A foot turned 40 deg about the shank from the knee's plane: with a twist share of 1/4 the
    shank turns 10 deg about its own axis (the knee's axial rotation), the ankle keeps 30 deg; the
    knee, the ankle and the bones' directions do not move."""
    hip, ankle, fwd = (0.1, 0.1, 0.9), (0.15, 0.12, 0.08), (1.0, 0.0, 0.0)
    a, b = SKEL.length("l_knee"), SKEL.length("l_ankle")
    knee0, thigh0, shank0, _ = c_leg_frames(FloatOps, hip, ankle, a, b, fwd)
    s0 = np.reshape(shank0, (3, 3))
    axis, n = -s0[:, 2], s0[:, 1]                             # the shank's direction, the knee's plane normal
    foot_y = axis_rotation(axis, np.radians(40.0)) @ n
    knee1, thigh1, shank1, _ = c_leg_frames(FloatOps, hip, ankle, a, b, fwd, tuple(foot_y), 0.25)
    s1 = np.reshape(shank1, (3, 3))
    assert knee1 == pytest.approx(knee0, abs=1e-12) and thigh1 == pytest.approx(thigh0, abs=1e-12)
    np.testing.assert_allclose(s1[:, 2], s0[:, 2], atol=1e-12)
    turn = s0.T @ s1                                           # the knee's axial rotation, about s = -z
    assert np.degrees(np.arctan2(-turn[1, 0], turn[0, 0])) == pytest.approx(10.0, abs=1e-9)
    assert np.degrees(np.arccos(np.clip(s1[:, 1] @ foot_y, -1, 1))) == pytest.approx(30.0, abs=1e-9)


@pytest.mark.parametrize("ankle", [(0.15, 0.12, 0.08), (0.12, 0.11, 0.85), (0.4, 0.1, -0.2)],
                         ids=["bent", "clamped short", "clamped long"])
@pytest.mark.parametrize("twist", [None, 0.0, 0.3, 1.0])
def test_the_knees_local_rotation_is_the_thighs_transpose_times_the_shank(ankle, twist):
    """The knee's local rotation, built as a turn about the axis both bones share (and the
    twist's turn about the shank), equals thighᵀ shank, also where d is clamped (s not unit)."""
    hip, fwd = (0.1, 0.1, 0.9), (0.9, 0.2, 0.1)
    a, b = SKEL.length("l_knee"), SKEL.length("l_ankle")
    foot_y = None if twist is None else tuple(axis_rotation(np.array([0.2, 0.1, 1.0]), 0.7) @ [0.0, 1.0, 0.0])
    _, thigh, shank, knee = c_leg_frames(FloatOps, hip, ankle, a, b, fwd, foot_y, 0.0 if twist is None else twist)
    np.testing.assert_allclose(np.reshape(knee, (3, 3)), np.reshape(thigh, (3, 3)).T @ np.reshape(shank, (3, 3)),
                               rtol=0, atol=1e-14)
