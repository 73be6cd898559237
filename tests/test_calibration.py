"""core.calibration (pivot calibration, IMU mounting, grip orientation) and core.calibration_fits
(posture fits)."""

import numpy as np
import pytest

from toolpuppet.core.calibration import (GRIP_NAMES, GUIDED_HAND_MATRIX, STATIC_POSES, CalibrationError,
                                         grip_from_guided_pose, imu_mount_from_static_poses, named_grip_quat,
                                         pivot_calibration, pivot_rocking_motion, quat_mean, rotation_spread_deg,
                                         rpy_deg_from_matrix, rpy_deg_from_quat, static_poses_motion, wahba)
from toolpuppet.core.calibration_fits import fit_function, fit_posture, fit_table
from toolpuppet.core.posture_map import FunctionMap, TableMap
from toolpuppet.core.profile import rpy_quat
from toolpuppet.core.rotations import (matrix_to_quat, quat_angle, quat_conj, quat_from_axis_angle,
                                       quat_from_rotvec, quat_mul, quat_normalize, quat_rotate,
                                       quat_to_matrix)

Z = np.array([0.0, 0.0, 1.0])


def random_quats(rng, n):
    return quat_normalize(rng.normal(size=(n, 4)))


# --- pivot -----------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", range(5))
def test_pivot_recovers_grip_point_with_1mm_noise(seed):
    rng = np.random.default_rng(seed)
    p_tool = rng.uniform(-0.2, 0.2, 3)
    p_pivot = np.array([0.5, -0.2, 1.0]) + rng.uniform(-0.1, 0.1, 3)
    motion = pivot_rocking_motion(p_tool, p_pivot, base_quat=random_quats(rng, 1)[0], amplitude_deg=20)
    t = np.arange(0, 6, 0.01)              # 6 s at 100 Hz, rocking only
    pos, quat = motion(t)
    pos = pos + rng.normal(0, 0.001, pos.shape)
    quat = quat_mul(quat, quat_from_rotvec(rng.normal(0, np.radians(0.2), (len(t), 3))))
    r = pivot_calibration(pos, quat)
    assert np.linalg.norm(r.p_tool - p_tool) <= 0.002
    assert np.linalg.norm(r.p_pivot - p_pivot) <= 0.002
    assert 0.0012 < r.rms < 0.0025          # √3 × 1 mm, what the noise leaves
    assert r.good_enough() and r.stderr < 0.001


def test_pivot_system_is_exact_without_noise():
    rng = np.random.default_rng(1)
    q = random_quats(rng, 50)
    p, P = np.array([0.1, 0.02, -0.03]), np.array([0.3, 0.4, 1.2])
    r = pivot_calibration(P - quat_rotate(q, p), q)
    assert np.allclose(r.p_tool, p, atol=1e-9) and np.allclose(r.p_pivot, P, atol=1e-9) and r.rms < 1e-9


def test_pivot_refuses_a_tool_that_was_not_rocked():
    rng = np.random.default_rng(2)
    n = 600
    q = quat_mul(np.tile(rpy_quat([10, 20, 30]), (n, 1)), quat_from_rotvec(rng.normal(0, np.radians(0.3), (n, 3))))
    pos = np.array([0.5, 0, 1]) - quat_rotate(q, np.array([0.05, 0, 0])) + rng.normal(0, 0.001, (n, 3))
    with pytest.raises(CalibrationError, match=r"degenerate pivot data: the tool was hardly rotated.*rock the tool"):
        pivot_calibration(pos, q)


def test_pivot_refuses_rotation_about_one_axis_and_a_small_rock():
    t = np.linspace(0, 6, 600)
    q = quat_from_axis_angle(np.array([0, 1.0, 0]), np.radians(30) * np.sin(t))
    pos = np.array([0.5, 0, 1]) - quat_rotate(q, np.array([0.05, 0.01, 0]))
    with pytest.raises(CalibrationError, match="about one axis only"):
        pivot_calibration(pos, q)
    small = pivot_rocking_motion([0.05, 0, 0], [0.5, 0, 1], amplitude_deg=5)
    pos, q = small(np.arange(0, 6, 0.01))
    with pytest.raises(CalibrationError, match=r"rocked only .*smallest singular value"):
        pivot_calibration(pos, q)
    with pytest.raises(CalibrationError, match="only 10 valid samples"):
        pivot_calibration(pos[:10], q[:10])


def test_pivot_drops_outliers_once():
    rng = np.random.default_rng(3)
    p, P = np.array([0.07, -0.02, 0.0]), np.array([0.6, -0.2, 1.0])
    pos, q = pivot_rocking_motion(p, P)(np.arange(0, 6, 0.01))
    pos = pos + rng.normal(0, 0.001, pos.shape)
    pos[::50] += 0.05                      # 2% glitches of 5 cm
    r = pivot_calibration(pos, q)
    assert r.used < r.total and np.linalg.norm(r.p_tool - p) < 0.001


# --- rotations, grips --------------------------------------------------------------------------

def test_rpy_round_trip_including_gimbal_lock():
    rng = np.random.default_rng(4)
    for rpy in [*rng.uniform([-180, -89, -180], [180, 89, 180], (20, 3)), [10, 90, 20], [-30, -90, 5]]:
        q = rpy_quat(np.asarray(rpy))
        assert np.allclose(quat_to_matrix(rpy_quat(rpy_deg_from_quat(q))), quat_to_matrix(q), atol=1e-9)
    assert np.allclose(rpy_deg_from_matrix(np.eye(3)), 0)


def test_wahba_and_quat_mean():
    rng = np.random.default_rng(5)
    R = quat_to_matrix(random_quats(rng, 1)[0])
    v = rng.normal(size=(4, 3))
    assert np.allclose(wahba(v, v @ R.T), R)
    q = random_quats(rng, 1)[0]
    qs = quat_mul(q, quat_from_rotvec(rng.normal(0, 0.01, (200, 3))))
    qs[::2] *= -1                          # the sign of a quaternion does not matter
    assert np.degrees(quat_angle(quat_mean(qs), q)) < 0.2
    assert rotation_spread_deg(qs)[0] < 1.0


def test_named_grips_are_rotations_with_the_documented_axes():
    for name in GRIP_NAMES:
        for side in ("left", "right"):
            m = quat_to_matrix(named_grip_quat(name, side))
            assert np.allclose(m.T @ m, np.eye(3)) and np.isclose(np.linalg.det(m), 1.0)
    pistol = quat_to_matrix(named_grip_quat("pistol", "right"))
    assert np.allclose(pistol[:, 0], [0, 0, 1]) and np.allclose(pistol[:, 2], [-1, 0, 0])  # thumb up, forearm behind
    over = quat_to_matrix(named_grip_quat("overhand", "right"))
    assert np.allclose(over[:, 1], [0, 0, -1])            # right palm (+y) faces down
    under = quat_to_matrix(named_grip_quat("underhand", "left"))
    assert np.allclose(-under[:, 1], [0, 0, 1])           # left palm (−y) faces up
    with pytest.raises(ValueError, match="named grips are"):
        named_grip_quat("claw", "right")


def test_grip_from_guided_pose():
    rng = np.random.default_rng(6)
    grip = random_quats(rng, 1)[0]
    hand = matrix_to_quat(GUIDED_HAND_MATRIX)
    tool = quat_mul(hand, quat_conj(grip))            # R_hand = R_tool R_grip
    held = quat_mul(tool, quat_from_rotvec(rng.normal(0, np.radians(0.3), (100, 3))))
    q, spread = grip_from_guided_pose(held)
    assert np.degrees(quat_angle(q, grip)) < 0.2 and spread < 1.0
    assert np.allclose(GUIDED_HAND_MATRIX[:, 0], Z)    # thumb up


# --- IMU mounting ------------------------------------------------------------------------------

def imu_readings(rng, mount, heading_deg, poses, noise_deg, n=100):
    qh = quat_from_axis_angle(Z, np.radians(heading_deg))
    out = []
    for qt in poses:
        qi = quat_mul(quat_conj(qh), quat_mul(qt, mount))      # the driver's model, inverted
        out.append(quat_mul(qi, quat_from_rotvec(rng.normal(0, np.radians(noise_deg), (n, 3)))))
    return out


@pytest.mark.parametrize("names", [("flat", "upright"), ("flat", "upright", "side"), ("upright", "side")])
def test_imu_mount_recovers_known_rotation_from_noisy_static_poses(names):
    rng = np.random.default_rng(len(names))
    poses = np.array([STATIC_POSES[n][0] for n in names])
    worst = 0.0
    for _ in range(10):
        mount, heading = random_quats(rng, 1)[0], rng.uniform(-180, 180)
        r = imu_mount_from_static_poses(imu_readings(rng, mount, heading, poses, noise_deg=0.5), poses)
        worst = max(worst, np.degrees(quat_angle(r.mount_quat, mount)))
        assert abs((r.heading_deg - heading + 180) % 360 - 180) < 0.5
        assert r.good_enough() and r.separation_deg == pytest.approx(90, abs=1e-6)
    assert worst <= 0.5


def test_imu_mount_refuses_poses_that_tilt_alike():
    rng = np.random.default_rng(7)
    yawed = quat_from_axis_angle(Z, np.radians(90))
    poses = np.array([STATIC_POSES["flat"][0], yawed])
    with pytest.raises(CalibrationError, match="tilt the tool alike"):
        imu_mount_from_static_poses(imu_readings(rng, random_quats(rng, 1)[0], 0, poses, 0.1), poses)
    with pytest.raises(CalibrationError, match="two or three static poses"):
        imu_mount_from_static_poses(imu_readings(rng, random_quats(rng, 1)[0], 0, poses[:1], 0.1), poses[:1])


def test_imu_mount_refuses_a_pose_held_wrong():
    rng = np.random.default_rng(8)
    mount = random_quats(rng, 1)[0]
    asked = np.array([STATIC_POSES["flat"][0], STATIC_POSES["upright"][0]])
    held = np.array([STATIC_POSES["flat"][0], STATIC_POSES["flat"][0]])     # never stood it up
    with pytest.raises(CalibrationError, match="held differently"):
        imu_mount_from_static_poses(imu_readings(rng, mount, 0, held, 0.1), asked)


def test_static_poses_motion_holds_each_pose():
    poses = [STATIC_POSES[n][0] for n in ("flat", "upright", "side")]
    m = static_poses_motion(poses, hold_s=1.0, move_s=0.5)
    _, q = m(np.array([0.5, 2.0, 3.5, 100.0]))
    for got, want in zip(q, poses + [poses[-1]]):
        assert np.degrees(quat_angle(got, want)) < 1e-6


# --- posture fits ------------------------------------------------------------------------------

Z5 = np.array([0.55, 0.75, 0.95, 1.15, 1.35])


def test_table_fit_reproduces_five_pairs_and_interpolates_between():
    bend = np.array([0.80, 0.50, 0.25, 0.05, -0.15])
    squat = np.array([0.85, 0.45, 0.12, 0.0, 0.0])
    Y = np.stack([bend, squat], 1)
    fit = fit_posture("table", ["Z"], ["bend", "squat"], Z5, Y)
    assert fit.worst < 1e-6 and isinstance(fit.map, TableMap)
    mid = (Z5[:-1] + Z5[1:]) / 2
    got = fit.map({"Z": mid})
    assert np.allclose(got["bend"], (bend[:-1] + bend[1:]) / 2, atol=1e-6)   # linear between nodes
    assert np.all(np.isfinite(list(fit.loo_rms.values())))
    # Kept nodes that no example hits: least squares + smoothest fill, still through the examples.
    pm, axes, values = fit_table(["Z"], ["bend"], Z5, bend[:, None], nodes=[[0.5, 0.75, 1.0, 1.25, 1.5]])
    assert np.allclose(pm({"Z": Z5})["bend"], bend, atol=0.03)


def test_table_fit_2d_grid():
    x, z = np.meshgrid([0.0, 0.5, 1.0], [0.0, 1.0], indexing="ij")
    X = np.stack([x.ravel(), z.ravel()], 1)
    y = 2 * X[:, 0] - X[:, 1]
    fit = fit_posture("table", ["X", "Z"], ["squat"], X, y[:, None])
    assert fit.worst < 1e-6
    assert np.isclose(fit.map({"X": 0.25, "Z": 0.5})["squat"], 0.0, atol=1e-6)


def test_function_fit_linear_constants_exactly():
    # The rag: side_bend = k X, squat = m Z − n X; five examples from k=1.5, m=-1.1, n=0.3.
    rng = np.random.default_rng(9)
    X = rng.uniform(-0.4, 0.4, (5, 2))
    Y = np.stack([1.5 * X[:, 0], -1.1 * X[:, 1] - 0.3 * X[:, 0]], 1)
    expr = {"side_bend": "k*X", "squat": "m*Z - n*X"}
    consts, linear, notes = fit_function(["X", "Z"], ["side_bend", "squat"], expr, {"k": 1.2, "m": -1.6, "n": 0.4}, X, Y)
    assert linear and not notes
    assert consts == pytest.approx({"k": 1.5, "m": -1.1, "n": 0.3}, abs=1e-9)
    fit = fit_posture("function", ["X", "Z"], ["side_bend", "squat"], X, Y, expressions=expr,
                      constants={"k": 1.2, "m": -1.6, "n": 0.4})
    assert fit.worst < 1e-9 and isinstance(fit.map, FunctionMap)


def test_function_fit_nonlinear_constant_and_fixed_expression():
    # The bat: offset = (1/10)(L/L0) is not linear in L0 (Gauss–Newton); twist = 2 atan(L) has none.
    L = np.linspace(0.3, 1.3, 5)
    Y = np.stack([2 * np.arctan(L), 0.1 * L / 0.7], 1)
    consts, linear, notes = fit_function(["L"], ["twist", "offset"], {"twist": "2*atan(L)", "offset": "(1/10)*(L/L0)"},
                                         {"L0": 0.9}, L, Y)
    assert not linear and consts["L0"] == pytest.approx(0.7, rel=1e-6)
    assert any("twist" in n and "no constant" in n for n in notes)


def test_learned_fit_reproduces_and_interpolates_sensibly():
    bend = np.array([0.80, 0.50, 0.25, 0.05, -0.15])
    fit = fit_posture("learned", ["Z"], ["bend"], Z5, bend[:, None])
    assert fit.worst < 1e-9
    zs = np.linspace(Z5[0], Z5[-1], 200)
    got = fit.map({"Z": zs})["bend"]
    assert np.all(np.diff(got) < 1e-3)                    # monotone examples, monotone map
    assert got.max() <= bend.max() + 0.02 and got.min() >= bend.min() - 0.02
    assert fit.loo_rms["bend"] < 0.05                     # each example predicted from the others
