"""core.pnp: homography, IPPE planar pose, LM refinement with depth, Jacobians, pose averaging."""

import numpy as np
import pytest

from toolpuppet.core import pnp
from toolpuppet.core.rotations import quat_normalize, quat_to_matrix

S = 0.12
MODEL = np.array([[-S / 2, S / 2], [S / 2, S / 2], [S / 2, -S / 2], [-S / 2, -S / 2]])
OBJ = np.hstack([MODEL, np.zeros((4, 1))])
K = np.array([[441.0, 0, 319.5], [0, 441.0, 199.5], [0, 0, 1]])


def random_facing_pose(rng):
    """A tag pose in front of the camera whose face (tag +z) points back at it."""
    while True:
        R = quat_to_matrix(quat_normalize(rng.normal(size=4)))
        if R[2, 2] < -0.35:
            t = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), rng.uniform(0.6, 2.5)])
            return R, t


def to_px(R, t, obj=OBJ):
    n = pnp.project_normalised(R, t, obj)
    return n * [K[0, 0], K[1, 1]] + K[:2, 2]


def test_homography_exact_and_normalised():
    rng = np.random.default_rng(1)
    H = np.array([[1.2, 0.1, 30], [-0.05, 0.9, -12], [1e-3, -2e-3, 1.0]])
    src = rng.uniform(-50, 50, (6, 2))
    dst = pnp.apply_homography(H, src)
    H2 = pnp.homography_dlt(src, dst)
    np.testing.assert_allclose(H2, H, rtol=1e-7, atol=1e-9)
    with pytest.raises(ValueError):
        pnp.homography_dlt(src[:3], dst[:3])


def test_ippe_recovers_exact_pose_and_returns_both_branches():
    rng = np.random.default_rng(2)
    for _ in range(100):
        R, t = random_facing_pose(rng)
        cands = pnp.planar_pose_candidates(MODEL, pnp.project_normalised(R, t, OBJ))
        R1, t1, rms = cands[0]
        assert rms < 1e-9
        assert np.degrees(pnp.rotation_angle(R, R1)) < 1e-4
        assert np.linalg.norm(t - t1) < 1e-9
        np.testing.assert_allclose(R1.T @ R1, np.eye(3), atol=1e-9)
        assert np.linalg.det(R1) == pytest.approx(1.0)
        assert all(c[1][2] > 0 for c in cands)


def test_refinement_reduces_error_under_noise():
    rng = np.random.default_rng(3)
    err1 = []
    for _ in range(60):
        R, t = random_facing_pose(rng)
        px = to_px(R, t) + rng.normal(0, 0.3, (4, 2))
        n = (px - K[:2, 2]) / [K[0, 0], K[1, 1]]
        R0, t0, _ = pnp.planar_pose_candidates(MODEL, n)[0]
        ref = pnp.refine_planar_pose(R0, t0, MODEL, px, K, sigma_px=0.3)
        # refinement can only lower the reprojection error it minimises
        r0, _ = pnp.corner_residuals(R0, t0, OBJ, px, K)
        assert ref.rms_px <= np.sqrt(np.mean(r0 ** 2)) + 1e-9
        # and it finds a fit at least as good as the true pose (it is the least-squares optimum)
        rt, _ = pnp.corner_residuals(R, t, OBJ, px, K)
        assert ref.rms_px <= np.sqrt(np.mean(rt ** 2)) + 1e-6
        err1.append(np.linalg.norm(ref.t - t) / t[2])
    assert np.median(err1) < 0.01


def test_depth_samples_fix_range_and_reject_occluder():
    rng = np.random.default_rng(4)
    R, t = random_facing_pose(rng)
    t = t / t[2] * 1.5
    px = to_px(R, t) + rng.normal(0, 0.3, (4, 2))
    n = (px - K[:2, 2]) / [K[0, 0], K[1, 1]]
    R0, t0, _ = pnp.planar_pose_candidates(MODEL, n)[0]
    g = np.array([[a, b, 0.0] for a in (-0.03, 0, 0.03) for b in (-0.03, 0, 0.03)])
    X = g @ R.T + t
    rays = X / X[:, 2:3]
    z = X[:, 2] + rng.normal(0, 0.001, 9)
    z[0] -= 0.3                                   # an occluder in front of one sample
    ref = pnp.refine_planar_pose(R0, t0, MODEL, px, K, sigma_px=0.3, rays=rays, z=z, sigma_z=0.001)
    assert ref.depth_used == 8
    assert np.linalg.norm(ref.t - t) < 0.002
    corners = pnp.refine_planar_pose(R0, t0, MODEL, px, K, sigma_px=0.3)
    assert abs(ref.t[2] - t[2]) < abs(corners.t[2] - t[2]) + 1e-4


def fd_jacobian(fun, R, t, eps=1e-7):
    r0 = fun(R, t)
    J = np.zeros((len(r0), 6))
    for i in range(6):
        d = np.zeros(6)
        d[i] = eps
        J[:, i] = (fun(pnp.so3_exp(d[:3]) @ R, t + d[3:]) - fun(pnp.so3_exp(-d[:3]) @ R, t - d[3:])) / (2 * eps)
    return J


def test_jacobians_match_finite_differences():
    rng = np.random.default_rng(5)
    for _ in range(10):
        R, t = random_facing_pose(rng)
        px = to_px(R, t) + rng.normal(0, 2, (4, 2))
        _, J = pnp.corner_residuals(R, t, OBJ, px, K)
        Jn = fd_jacobian(lambda R_, t_: pnp.corner_residuals(R_, t_, OBJ, px, K)[0], R, t)
        np.testing.assert_allclose(J, Jn, rtol=1e-5, atol=1e-4)
        rays = np.hstack([rng.normal(0, 0.1, (7, 2)), np.ones((7, 1))])
        z = rng.uniform(1, 2, 7)
        _, Jd = pnp.depth_residuals(R, t, rays, z)
        Jdn = fd_jacobian(lambda R_, t_: pnp.depth_residuals(R_, t_, rays, z)[0], R, t)
        np.testing.assert_allclose(Jd, Jdn, rtol=1e-5, atol=1e-7)


def test_average_poses():
    rng = np.random.default_rng(6)
    R = quat_to_matrix(quat_normalize(rng.normal(size=4)))
    t = np.array([0.3, -0.2, 1.4])
    Rs = np.array([pnp.so3_exp(rng.normal(0, 0.005, 3)) @ R for _ in range(200)])
    ts = t + rng.normal(0, 0.002, (200, 3))
    Rm, tm, ang, dev = pnp.average_poses(Rs, ts)
    assert np.degrees(pnp.rotation_angle(Rm, R)) < 0.1
    assert np.linalg.norm(tm - t) < 5e-4
    assert ang.shape == (200,) and np.degrees(ang.max()) < 3
    assert dev.shape == (200,)
