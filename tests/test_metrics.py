"""Tests for toolpuppet.core.metrics: jerk and joint steps, elbow flips, limits and hand errors,
trunk posture, the summary and its table."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from toolpuppet.core import metrics as M
from toolpuppet.core.rotations import axis_rotation, matrix_to_quat, quat_from_axis_angle, quat_mul

NAMES = ["pelvis", "spine1", "spine2", "spine3", "neck", "head"]     # the trunk, as the skeleton names it
IDX = {n: i for i, n in enumerate(NAMES)}


# ------------------------------------------------------------------ jerk and pops

@settings(max_examples=50, deadline=None)
@given(st.floats(-2, 2), st.floats(-2, 2), st.floats(-2, 2), st.floats(-2, 2),
       st.sampled_from([1 / 30, 1 / 60, 0.01]))
def test_jerk_zero_for_quadratic_exact_for_cubic(c0, c1, c2, c3, dt):
    t = np.arange(12) * dt
    quad = c0 + c1 * t + c2 * t**2
    pos = np.zeros((12, 2, 3))
    pos[:, 1, 0] = quad
    assert np.allclose(M.joint_jerk(pos, dt), 0.0, atol=1e-6)
    cubic = quad + c3 * t**3
    pos[:, 1, 0] = cubic
    pos[:, 0, 2] = 0.5 * cubic
    j = M.joint_jerk(pos, dt)
    assert np.all(j[:3] == 0.0)
    assert np.allclose(j[3:], 6 * abs(c3), rtol=1e-6, atol=1e-5)
    ang = np.stack([quad, cubic], axis=-1)  # (N, K) angles
    assert np.allclose(M.joint_jerk(ang, dt)[3:], 6 * abs(c3), rtol=1e-6, atol=1e-5)


def test_max_joint_step_world_and_local():
    n, jn = 4, 3
    q = np.tile([0.0, 0.0, 0.0, 1.0], (n, jn, 1))
    z = np.array([0.0, 0.0, 1.0])
    q[2:, 0] = quat_from_axis_angle(z, 0.3)  # root turns at frame 2
    q[2:, 1] = quat_from_axis_angle(z, 0.3)  # child follows: no local change
    q[2:, 2] = quat_from_axis_angle(z, -0.3)  # leaf counter-turns: world 0.3, local 0.6
    q[3, 2] = quat_from_axis_angle(z, -0.5)  # leaf pops at frame 3 (world and local 0.2)
    assert np.allclose(M.max_joint_step(q), [0, 0, 0.3, 0.2])
    parents = [-1, 0, 1]
    ql = M.local_rotations(q, parents)
    assert np.allclose(ql[3, 1], [0, 0, 0, 1], atol=1e-12)
    assert np.allclose(M.max_joint_step(q, parents), [0, 0, 0.6, 0.2])
    # sign flip q → −q is not a step
    q2 = q.copy()
    q2[1] *= -1
    assert np.allclose(M.max_joint_step(q2), M.max_joint_step(q))


# ------------------------------------------------------------------ elbow flips

def arm(swivel: np.ndarray, bend: float = 0.6):
    """Shoulder at the origin, wrist on −z, elbow swivelled by `swivel` (rad) about the axis."""
    n = len(swivel)
    s = np.zeros((n, 3))
    w = np.tile([0.0, 0.0, -0.5], (n, 1))
    off = bend * 0.3 * np.stack([np.cos(swivel), np.sin(swivel), np.zeros(n)], -1)
    e = np.array([0.0, 0.0, -0.25]) + off
    return s, e, w


def test_elbow_flip_detected_for_swivel_jump():
    sw = np.array([0.0, 0.05, 0.1, 0.1 + np.pi * 0.9, 0.1 + np.pi * 0.9])
    flips = M.elbow_flips(*arm(sw), threshold_deg=45.0)
    assert list(flips) == [False, False, False, True, False]
    step = M.elbow_swivel_step(*arm(sw))
    # the axis shoulder→wrist is −z, so a turn counter-clockwise about +z is a negative swivel
    assert np.isnan(step[0])
    assert np.allclose(step[1:], -np.diff(sw))


def test_smooth_sweep_is_not_a_flip():
    sw = np.linspace(0.0, 2 * np.pi, 100)  # full revolution in 3.6° steps
    assert not M.elbow_flips(*arm(sw), threshold_deg=10.0).any()


def test_straight_arm_is_not_a_flip():
    sw = np.array([0.0, np.pi, 0.0, np.pi])
    s, e, w = arm(sw, bend=1e-3)  # nearly straight: swivel direction is noise
    assert not M.elbow_flips(s, e, w).any()
    assert np.all(np.isnan(M.elbow_swivel_step(s, e, w)))


def test_rigid_arm_rotation_is_not_a_swivel():
    rng = np.random.default_rng(3)
    s, e, w = arm(np.full(20, 0.4))
    angles = np.linspace(0, 1.5, 20)
    r = axis_rotation(np.array([1.0, 0.0, 0.0]), angles)  # swing the whole arm forward
    e2 = np.einsum("nij,nj->ni", r, e)
    w2 = np.einsum("nij,nj->ni", r, w)
    step = M.elbow_swivel_step(s + 0 * rng.normal(size=s.shape), e2, w2)
    assert np.allclose(step[1:], 0.0, atol=1e-9)
    # batches over two arms: (N, 2, 3)
    s2 = np.stack([s, s], 1)
    assert M.elbow_flips(s2, np.stack([e2, e2], 1), np.stack([w2, w2], 1)).shape == (20, 2)


# ------------------------------------------------------------------ limits and hand errors

def test_joint_limit_violations():
    lo = np.array([-1.0, 0.0, np.nan])
    hi = np.array([1.0, 2.0, np.nan])
    q = np.array([[0.0, 1.0, 50.0], [1.2, -0.3, -9.0], [1.0 + 1e-12, 2.0, 0.0], [-1.5, 2.5, 0.0]])
    count, excess = M.joint_limit_violations(q, lo, hi)
    assert list(count) == [0, 2, 0, 2]
    assert np.allclose(excess, [0.0, 0.3, 1e-12, 0.5])


def test_hand_errors_exact():
    p = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    t = np.array([[0.3, 0.4, 0.0], [1.0, 1.0, 1.0]])
    axis = np.array([0.0, 0.6, 0.8])
    qa = quat_from_axis_angle(axis, np.array([0.1, 1.0]))
    qb = quat_from_axis_angle(axis, np.array([0.4, 1.0]))
    pe, ae = M.hand_errors(p, qa, t, -qb)  # −q is the same orientation
    assert np.allclose(pe, [0.5, 0.0])
    assert np.allclose(ae, [0.3, 0.0], atol=1e-7)


# ------------------------------------------------------------------ trunk

def rot(axis, deg):
    return quat_from_axis_angle(np.asarray(axis, float), np.deg2rad(deg))


def trunk_rotations(q_pelvis, q_chest):
    q = np.tile([0.0, 0.0, 0.0, 1.0], (len(NAMES), 1))
    q[IDX["pelvis"]] = q_pelvis
    q[IDX["spine3"]] = q_chest
    return q


def test_trunk_angles_known_rotations():
    I = np.array([0.0, 0.0, 0.0, 1.0])
    cases = [
        (rot([0, 1, 0], 30), [30, 0, 0]),  # forward bend (chest tips toward +X)
        (rot([0, 1, 0], -20), [-20, 0, 0]),  # extension
        (rot([1, 0, 0], -15), [0, 15, 0]),  # side bend to the left (+Y)
        (rot([0, 0, 1], 40), [0, 0, 40]),  # twist to the left
    ]
    for qc, expect in cases:
        a = M.trunk_angles(trunk_rotations(I, qc), NAMES)
        assert np.allclose(a["chest_pelvis"], expect, atol=1e-9)
        assert np.allclose(a["chest_world"], expect, atol=1e-9)
        assert np.allclose(a["pelvis_world"], 0.0, atol=1e-9)
    # up axis of a forward-bent chest really points forward
    from toolpuppet.core.rotations import quat_rotate
    assert quat_rotate(rot([0, 1, 0], 30), np.array([0, 0, 1.0]))[0] > 0
    # pelvis turned 90° left and tilted, chest bent 25° on top: the relative angles see only the bend
    qp = quat_mul(rot([0, 0, 1], 90), rot([0, 1, 0], 10))
    qc = quat_mul(qp, rot([0, 1, 0], 25))
    a = M.trunk_angles(trunk_rotations(qp, qc)[None], NAMES)
    assert np.allclose(a["chest_pelvis"], [[25, 0, 0]], atol=1e-9)
    assert np.allclose(a["pelvis_world"], [[10, 0, 90]], atol=1e-9)
    assert np.allclose(a["chest_world"], [[35, 0, 90]], atol=1e-9)


# order → (the rotation made of the flexion (y), lateral (x) and axial (z) turns, each angle's
# range in degrees: the middle turn of the order stays within ±85°, away from gimbal lock)
EULER_ORDERS = {"flexion_first": (lambda ry, rx, rz: ry @ rx @ rz, (170, 85, 170)),
                "heading_first": (lambda ry, rx, rz: rz @ ry @ rx, (85, 170, 170))}


@pytest.mark.parametrize("order", EULER_ORDERS)
@settings(max_examples=100, deadline=None)
@given(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))
def test_trunk_euler_round_trip(order, u, v, w):
    compose, (f_max, l_max, a_max) = EULER_ORDERS[order]
    flex, lat, axial = u * f_max, v * l_max, w * a_max
    ry = axis_rotation(np.array([0, 1.0, 0]), np.deg2rad(flex))
    rx = axis_rotation(np.array([1.0, 0, 0]), np.deg2rad(-lat))
    rz = axis_rotation(np.array([0, 0, 1.0]), np.deg2rad(axial))
    got = M.trunk_euler_deg(matrix_to_quat(compose(ry, rx, rz)), order)
    assert np.allclose(got, [flex, lat, axial], atol=1e-6)


def test_trunk_rest_offset():
    rest = np.tile([0.0, 0.0, 0.0, 1.0], (len(NAMES), 1))
    rest[IDX["spine3"]] = rot([1, 0, 0], 90)  # a rig whose chest bone is not world-aligned at rest
    q = rest.copy()
    q[IDX["spine3"]] = quat_mul(rot([0, 1, 0], 20), rest[IDX["spine3"]])
    a = M.trunk_angles(q, NAMES, rest=rest)
    assert np.allclose(a["chest_pelvis"], [20, 0, 0], atol=1e-9)


def test_trunk_out_of_range():
    a = np.array([[0, 0, 0], [80, 35, -45], [100, 0, 0], [-30, -40, 50]], float)
    assert np.allclose(M.trunk_out_of_range_deg(a), [0, 0, 20, 5])
    assert set(M.TRUNK_RANGE_DEG) == set(M.TRUNK_COMPONENTS)


# ------------------------------------------------------------------ summary and table

def test_summarise_and_format_table():
    n = 100
    rng = np.random.default_rng(0)
    metrics = {
        "hand_pos_err": np.linspace(0, 0.01, n),
        "hand_ang_err": np.full((n, 2), np.deg2rad(2.0)),
        "limit_count": np.r_[np.zeros(n - 2), 1, 2],
        "limit_excess": np.r_[np.zeros(n - 1), np.deg2rad(3.0)],
        "com_margin": np.r_[np.full(n - 10, 0.05), np.full(5, -0.02), np.full(5, np.nan)],
        "foot_skate": np.r_[0.0, np.full(n - 1, 0.002)],
        "jerk": rng.uniform(0, 1, n),
        "elbow_flips": np.r_[np.zeros(n - 3, bool), True, True, False],
        "max_joint_step": np.full(n, np.deg2rad(4.0)),
        "trunk_out_of_range_deg": np.r_[np.zeros(n - 1), 7.5],
        "invalid": np.r_[np.zeros(n - 1, bool), True],
    }
    metrics["hand_pos_err"][10] = np.nan  # an invalid frame
    s = M.summarise(metrics)
    assert list(s) == list(M.SUMMARY_FIELDS)
    assert np.isclose(s["hand_pos_err_max_mm"], 10.0)
    assert np.isclose(s["hand_ang_err_p95_deg"], 2.0)
    assert s["limit_violations"] == 3
    assert np.isclose(s["limit_excess_max_deg"], 3.0)
    assert np.isclose(s["com_margin_min_mm"], -20.0)
    assert np.isclose(s["com_inside_frac"], 0.9)
    assert np.isclose(s["foot_skate_max_mm"], 2.0)
    assert s["elbow_flips"] == 2
    assert np.isclose(s["max_joint_step_deg"], 4.0)
    assert s["trunk_out_of_range_max_deg"] == 7.5
    assert s["invalid_frames"] == 2
    assert s["frames"] == n
    assert 0.9 < s["jerk_p95"] < 1.0

    empty = M.summarise({})
    assert list(empty) == list(M.SUMMARY_FIELDS) and np.isnan(empty["hand_pos_err_max_mm"])

    s2 = dict(s, hand_pos_err_max_mm=123.456)
    table = M.format_table({"blend+IK": s, "IK-only": s2})
    lines = table.splitlines()
    assert "blend+IK" in lines[0] and "IK-only" in lines[0]
    assert lines[0].index("blend+IK") < lines[0].index("IK-only")
    assert len(lines) == 2 + len(M.SUMMARY_FIELDS)
    row = next(line for line in lines if line.startswith("hand position error, max"))
    assert "mm" in row and row.rstrip().endswith("123.46") and "10.00" in row
    # right-aligned columns: every data line has the same length as the header
    assert len({len(line) for line in lines[2:] if not line.endswith("-")} | {len(lines[0])}) == 1
    assert "-" in M.format_table({"a": {"hand_pos_err_max_mm": float("nan")}}).splitlines()[-1]
