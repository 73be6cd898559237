"""Rotation math: property tests over random rotations (hypothesis)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from toolpuppet.core.rotations import (
    ArrayOps, FloatOps, c_axes_rotations, c_rot_yxz, c_rot_zxy, axis_rotation, look_rotation, matrix_to_quat, quat_angle, quat_conj, quat_from_axis_angle,
    quat_from_rotvec, quat_mul, quat_normalize, quat_rotate, quat_slerp, quat_to_matrix,
    quat_to_rotvec, rotation_log,
)

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
quats = arrays(float, 4, elements=finite).filter(lambda q: np.linalg.norm(q) > 0.1).map(quat_normalize)
vecs = arrays(float, 3, elements=st.floats(-5, 5, allow_nan=False))


@given(quats, quats, vecs)
def test_product_composes_rotations(a, b, v):
    np.testing.assert_allclose(quat_rotate(quat_mul(a, b), v), quat_rotate(a, quat_rotate(b, v)), atol=1e-9)
    np.testing.assert_allclose(quat_to_matrix(quat_mul(a, b)), quat_to_matrix(a) @ quat_to_matrix(b), atol=1e-9)


@given(quats, vecs)
def test_matrix_matches_rotate_and_is_orthonormal(q, v):
    m = quat_to_matrix(q)
    np.testing.assert_allclose(m @ v, quat_rotate(q, v), atol=1e-9)
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(m) > 0.999


@given(quats)
def test_matrix_quat_round_trip(q):
    back = matrix_to_quat(quat_to_matrix(q))
    assert quat_angle(back, q) < 1e-6
    assert back[3] >= 0.0


@given(quats)
def test_rotvec_round_trip_and_conjugate(q):
    rv = quat_to_rotvec(q)
    assert np.linalg.norm(rv) <= np.pi + 1e-9
    assert quat_angle(quat_from_rotvec(rv), q) < 1e-6
    assert quat_angle(quat_mul(q, quat_conj(q)), np.array([0, 0, 0, 1.0])) < 1e-6
    # At π the axis sign is arbitrary: compare the rotations, not the vectors.
    assert quat_angle(quat_from_rotvec(rotation_log(quat_to_matrix(q))), q) < 1e-6


@given(quats, quats, st.floats(0.0, 1.0))
def test_slerp_moves_at_constant_rate_on_the_short_arc(a, b, t):
    total = quat_angle(a, b)
    mid = quat_slerp(a, b, t)
    np.testing.assert_allclose(np.linalg.norm(mid), 1.0, atol=1e-9)
    assert abs(quat_angle(a, mid) - t * total) < 1e-5
    assert abs(quat_angle(mid, b) - (1 - t) * total) < 1e-5


def test_slerp_end_points_and_batch_broadcast():
    rng = np.random.default_rng(0)
    a = quat_normalize(rng.normal(size=(5, 4)))
    b = quat_normalize(rng.normal(size=(5, 4)))
    assert np.all(quat_angle(quat_slerp(a, b, np.zeros(5)), a) < 1e-6)
    assert np.all(quat_angle(quat_slerp(a, b, np.ones(5)), b) < 1e-6)


@settings(max_examples=50)
@given(vecs.filter(lambda v: np.linalg.norm(v) > 1e-3), st.floats(-3.0, 3.0))
def test_axis_rotation_agrees_with_quaternion(axis, angle):
    axis = axis / np.linalg.norm(axis)
    np.testing.assert_allclose(axis_rotation(axis, angle), quat_to_matrix(quat_from_axis_angle(axis, angle)), atol=1e-9)


def test_look_rotation_axes():
    m = look_rotation(np.array([1.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(m[:, 0], np.array([1, 1, 0]) / np.sqrt(2), atol=1e-12)
    np.testing.assert_allclose(m[:, 2], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)


def test_rotvec_near_pi_is_stable():
    q = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.pi - 1e-9)
    rv = quat_to_rotvec(q)
    assert np.all(np.isfinite(rv))
    np.testing.assert_allclose(abs(rv[2]), np.pi, atol=1e-6)


def test_component_slerp_floats_equal_arrays():
    """c_quat_slerp's float path (one frame) gives its array path's figures: near-identical and
    opposite-sign inputs (shorter arc, the linear fallback) included."""
    from toolpuppet.core.rotations import ArrayOps, FloatOps, c_quat_slerp
    rng = np.random.default_rng(4)
    for i in range(300):
        a = rng.normal(size=4)
        a /= np.linalg.norm(a)
        b = a + rng.normal(size=4) * (1.0, 1e-9, 0.0)[i % 3]
        b = (-1.0 if i % 2 else 1.0) * b / np.linalg.norm(b)
        t = float(rng.uniform(-0.2, 1.2))
        got = c_quat_slerp(FloatOps, tuple(a.tolist()), tuple(b.tolist()), t)
        ref = c_quat_slerp(ArrayOps, tuple(a[:, None]), tuple(b[:, None]), np.array([t]))
        np.testing.assert_allclose(got, np.ravel(ref), atol=1e-15)
        assert all(type(v) is float for v in got)


@given(st.floats(-4.0, 4.0), st.floats(-4.0, 4.0), st.floats(-4.0, 4.0))
def test_multiplied_out_euler_products_match_the_axis_products(a, b, c):
    """c_rot_zxy / c_rot_yxz (the posture offsets' pelvis and spine turns) are R_z R_x R_y and
    R_y R_x R_z, the products of the three axis rotations, on floats and on arrays alike."""
    for fn, axes in ((c_rot_zxy, ((2, 1.0), (0, 1.0), (1, 1.0))), (c_rot_yxz, ((1, 1.0), (0, 1.0), (2, 1.0)))):
        want = np.array(c_axes_rotations(FloatOps, axes, (a, b, c)))
        np.testing.assert_allclose(fn(FloatOps, a, b, c), want, atol=1e-12)
        got = np.stack(fn(ArrayOps, np.array([a, -a]), np.array([b, b]), np.array([c, c])), axis=-1)
        np.testing.assert_allclose(got[0], want, atol=1e-12)
        ref = np.array([quat_to_matrix(quat_from_axis_angle(np.eye(3)[k], v)) for (k, _), v in zip(axes, (a, b, c))])
        np.testing.assert_allclose(got[0].reshape(3, 3), ref[0] @ ref[1] @ ref[2], atol=1e-9)
