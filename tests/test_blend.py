"""Base-pose clips, the half-body blend and posture smoothing."""

import numpy as np
import pytest

from toolpuppet.core.blend import (
    ClipBlend, TrunkBlend, blend_ratio, clip_from_config, critically_damped, join_halves, spring_step,
    upper_body_weights,
)
from toolpuppet.core.errors import ConfigError
from toolpuppet.core.rotations import FloatOps, quat_angle, quat_from_rotvec
from toolpuppet.core.skeleton import build_skeleton

SKEL = build_skeleton()


def test_ratio_is_clamped_linear():
    np.testing.assert_allclose(blend_ratio(np.array([-1.0, 0.0, 0.5, 1.0, 3.0]), 0.0, 1.0), [0, 0, 0.5, 1, 1])
    np.testing.assert_allclose(blend_ratio(np.array([0.25]), -0.5, 1.0), [0.5])


def test_static_blend_is_per_joint_slerp_with_root_lerp():
    a = clip_from_config(SKEL, "a", {"rotvec_deg": {"spine2": [0, 40, 0]}, "root_offset": [0, 0, -0.2]})
    b = clip_from_config(SKEL, "b", {"rotvec_deg": {"spine2": [0, -20, 0], "neck": [0, 0, 30]}})
    root, q = ClipBlend(a, b)(np.array([0.0, 0.5, 1.0]), np.zeros(3))
    j = SKEL.index("spine2")
    expect = quat_from_rotvec(np.radians([[0, 40, 0], [0, 10, 0], [0, -20, 0]]))
    assert np.all(quat_angle(q[:, j], expect) < 1e-9)
    np.testing.assert_allclose(root[:, 2], [-0.2, -0.1, 0.0])
    assert quat_angle(q[2, SKEL.index("neck")], quat_from_rotvec(np.radians([0, 0, 30]))) < 1e-9


def test_looping_clip_samples_and_wraps():
    c = clip_from_config(SKEL, "c", {"fps": 2.0, "frames": [
        {"rotvec_deg": {"spine1": [0, 0, 0]}}, {"rotvec_deg": {"spine1": [0, 20, 0]}}]})
    _, q = c.sample(np.array([0.0, 0.25, 0.5, 1.0]))
    ang = np.degrees(quat_angle(q[:, SKEL.index("spine1")], np.array([0, 0, 0, 1.0])))
    np.testing.assert_allclose(ang, [0, 10, 20, 0], atol=1e-9)
    # a clip blended with a static pose goes through the generic path
    s = clip_from_config(SKEL, "s", {"rotvec_deg": {}})
    _, qb = ClipBlend(c, s)(np.array([0.0, 1.0]), np.array([0.5, 0.5]))
    assert np.degrees(quat_angle(qb[0, SKEL.index("spine1")], np.array([0, 0, 0, 1.0]))) == pytest.approx(20)


@pytest.mark.parametrize("cfg, key", [
    ({"rotvec_deg": {"tail": [0, 0, 0]}}, "poses.p.rotvec_deg.tail"),
    ({"rotvec_deg": {"neck": [0, 0]}}, "poses.p.rotvec_deg.neck"),
    ({"root_offset": [0, 1]}, "poses.p.root_offset"),
    ({"colour": "red"}, "poses.p.colour"),
    ({"frames": []}, "poses.p.frames"),
    ({"frames": [{}], "fps": -1}, "poses.p.fps"),
])
def test_bad_pose_config_names_the_key(cfg, key):
    with pytest.raises(ConfigError) as e:
        clip_from_config(SKEL, "p", cfg)
    assert e.value.key == key


def test_halves_join_with_a_shared_lumbar_spine():
    w = upper_body_weights(SKEL, {"spine1": 0.5})
    assert w[SKEL.index("spine1")] == 0.5
    assert w[SKEL.index("spine3")] == 1.0 and w[SKEL.index("r_elbow")] == 1.0
    assert w[SKEL.index("pelvis")] == 0.0 and w[SKEL.index("l_knee")] == 0.0
    lower = np.tile(np.array([0, 0, 0, 1.0]), (1, SKEL.n_joints, 1))
    upper = np.tile(quat_from_rotvec(np.radians([0, 30, 0])), (1, SKEL.n_joints, 1))
    q = join_halves(lower, upper, w)
    ang = np.degrees(quat_angle(q[0], lower[0]))
    assert ang[SKEL.index("spine1")] == pytest.approx(15.0)
    assert ang[SKEL.index("spine2")] == pytest.approx(30.0)
    assert ang[SKEL.index("l_hip")] == pytest.approx(0.0)


def test_posture_smoothing_never_snaps_and_settles():
    n, dt = 240, 1 / 60
    target = np.where(np.arange(n) < 30, 0.0, 1.0)[:, None]
    out, x, v = critically_damped(target, np.full(n, dt), 0.1)
    steps = np.abs(np.diff(out[:, 0]))
    assert steps.max() < 0.2            # a unit jump spreads over many frames
    assert np.all(out[:, 0] <= 1.0 + 1e-9)  # critically damped: no overshoot
    assert out[-1, 0] == pytest.approx(1.0, abs=1e-3)
    # the state carries across calls exactly
    a, xa, va = critically_damped(target[:100], np.full(100, dt), 0.1)
    b, _, _ = critically_damped(target[100:], np.full(n - 100, dt), 0.1, xa, va)
    np.testing.assert_allclose(np.concatenate([a, b]), out, atol=1e-12)


def test_trunk_blend_fast_path_equals_blend_then_join():
    pose = lambda rv: clip_from_config(SKEL, "p", {"rotvec_deg": rv})  # noqa: E731
    upper = ClipBlend(pose({"spine1": [0, 30, 0], "spine3": [5, 0, 20]}), pose({"spine1": [0, -10, 5], "neck": [0, 0, -30]}))
    lower = ClipBlend(clip_from_config(SKEL, "s", {"rotvec_deg": {"pelvis": [0, 20, 0]}, "root_offset": [0, 0, -0.3]}),
                      pose({"spine1": [0, 0, 15], "l_hip": [0, -20, 0]}))
    w = upper_body_weights(SKEL, {"spine1": 0.4})
    trunk = TrunkBlend(upper, lower, w)
    assert trunk.static
    ru, rl = np.array([0.0, 0.3, 1.0]), np.array([0.7, 0.2, 0.0])
    root, q = trunk(ru, rl, np.zeros(3))
    _, qu = upper(ru, np.zeros(3))
    root_l, ql = lower(rl, np.zeros(3))
    ref = join_halves(ql, qu, w)
    assert np.all(quat_angle(q, ref) < 1e-6)   # arccos near 1 resolves ~1e-8 rad
    np.testing.assert_allclose(root, root_l)


@pytest.mark.parametrize("upper_loops", [False, True])
def test_trunk_blend_component_path_with_a_looping_clip_equals_blend_then_join(upper_loops):
    """Looping clips on components (floats for one frame, arrays for a batch) = the array path."""
    rng = np.random.default_rng(7)
    rv = lambda names: {n: rng.uniform(-40, 40, 3).tolist() for n in names}  # noqa: E731
    loop = lambda names, fps: clip_from_config(SKEL, "loop", {"fps": fps, "frames": [  # noqa: E731
        {"rotvec_deg": rv(names), "root_offset": rng.uniform(-0.05, 0.05, 3).tolist()} for _ in range(5)]})
    static = lambda names: clip_from_config(SKEL, "p", {"rotvec_deg": rv(names),  # noqa: E731
                                                        "root_offset": rng.uniform(-0.2, 0.2, 3).tolist()})
    lower = ClipBlend(loop(["pelvis", "spine1", "spine2", "l_hip"], 1.5), static(["pelvis", "spine1", "r_knee"]))
    up_names = ["spine1", "spine3", "neck"]
    upper = ClipBlend(static(up_names), loop(up_names + ["spine2"], 2.0) if upper_loops else static(up_names))
    w = upper_body_weights(SKEL, {"spine1": 0.35})
    trunk = TrunkBlend(upper, lower, w)
    assert not trunk.static
    n = 500
    ru, rl, t = rng.uniform(0, 1, n), rng.uniform(0, 1, n), rng.uniform(-3.0, 30.0, n)
    ru[:3], rl[:3], t[:3] = (0.0, 1.0, 0.5), (1.0, 0.0, 0.5), (0.0, 4 / 1.5, 10 / 3)  # ends, on a frame
    root_ref, q_ref = trunk.blend_then_join(ru, rl, t)
    root, q = trunk(ru, rl, t)
    np.testing.assert_allclose(root, root_ref, atol=1e-9, rtol=0)
    np.testing.assert_allclose(q, q_ref, atol=1e-9, rtol=0)
    for i in range(40):
        root1, q1 = trunk.components(FloatOps, float(ru[i]), float(rl[i]), float(t[i]))
        np.testing.assert_allclose(root1, root_ref[i], atol=1e-9, rtol=0)
        ident = np.array([0.0, 0.0, 0.0, 1.0])
        for k in range(SKEL.n_joints):
            np.testing.assert_allclose(q1.get(k, ident), q_ref[i, k], atol=1e-9, rtol=0)


def test_a_looping_clip_that_moves_only_the_pelvis_on_its_half_takes_the_static_path():
    """A breathing lower half (its loop turns only upper-body joints, which its half does not
    use, and moves the pelvis): the static path, the pelvis sampled at t, the same figures as
    `blend_then_join` on arrays and floats; a loop that turns one of its half's joints does not."""
    rng = np.random.default_rng(5)
    lower_names, upper_names = ["pelvis", "spine1", "l_hip"], ["spine1", "spine3", "neck"]
    fixed = {n: rng.uniform(-30, 30, 3).tolist() for n in lower_names}
    breathe = clip_from_config(SKEL, "breathe", {"fps": 1.5, "frames": [
        {"rotvec_deg": {**fixed, "spine3": rng.uniform(-5, 5, 3).tolist()},
         "root_offset": rng.uniform(-0.05, 0.05, 3).tolist()} for _ in range(4)]})
    pose = lambda names: clip_from_config(SKEL, "p", {"rotvec_deg": {n: rng.uniform(-40, 40, 3).tolist() for n in names},  # noqa: E731
                                                      "root_offset": rng.uniform(-0.2, 0.2, 3).tolist()})
    upper = ClipBlend(pose(upper_names), pose(upper_names))
    w = upper_body_weights(SKEL, {"spine1": 0.35})
    trunk = TrunkBlend(upper, ClipBlend(breathe, pose(lower_names)), w)
    assert trunk.static
    n = 300
    ru, rl, t = rng.uniform(0, 1, n), rng.uniform(0, 1, n), rng.uniform(-3.0, 30.0, n)
    root_ref, q_ref = trunk.blend_then_join(ru, rl, t)
    root, q = trunk(ru, rl, t)
    np.testing.assert_allclose(root, root_ref, atol=1e-12, rtol=0)
    np.testing.assert_allclose(q, q_ref, atol=1e-9, rtol=0)
    ident = np.array([0.0, 0.0, 0.0, 1.0])
    for i in range(20):
        root1, q1 = trunk.components(FloatOps, float(ru[i]), float(rl[i]), float(t[i]))
        np.testing.assert_allclose(root1, root_ref[i], atol=1e-12, rtol=0)
        for k in range(SKEL.n_joints):
            np.testing.assert_allclose(q1.get(k, ident), q_ref[i, k], atol=1e-9, rtol=0)
    hip_turns = clip_from_config(SKEL, "b", {"fps": 1.5, "frames": [
        {"rotvec_deg": {**fixed, "l_hip": [a, 0.0, 0.0]}} for a in (0.0, 3.0)]})
    assert not TrunkBlend(upper, ClipBlend(hip_turns, pose(lower_names)), w).static


def test_posture_smoothing_long_batch_scan_equals_the_step_loop():
    """A long batch (prefix scan of the steps' affine maps) = `spring_step` frame by frame."""
    rng = np.random.default_rng(3)
    n, halflife = 1000, 0.2
    targets = np.cumsum(rng.normal(0.0, 0.1, (n, 3)), axis=0)
    dt = rng.uniform(0.0, 0.05, n)
    x0, v0 = rng.normal(size=3), rng.normal(size=3)
    out, x, v = critically_damped(targets, dt, halflife, x0, v0)
    xs, vs, y = x0.tolist(), v0.tolist(), 2.0 * np.log(2.0) / halflife
    ref = []
    for g, h in zip(targets.tolist(), dt.tolist()):
        spring_step(xs, vs, g, h, y)
        ref.append(list(xs))
    np.testing.assert_allclose(out, ref, atol=1e-12, rtol=0)
    np.testing.assert_allclose(x, xs, atol=1e-12, rtol=0)
    np.testing.assert_allclose(v, vs, atol=1e-11, rtol=0)


@pytest.mark.parametrize("upper_loops", [False, True])
def test_trunk_local_matrices_are_the_quaternions_as_matrices(upper_loops):
    """local_matrices (Rodrigues form for one-half static joints, quaternions for the shared
    lumbar joint and for clips) = the quaternions of `components` as matrices, on floats and arrays."""
    from toolpuppet.core.rotations import ArrayOps, quat_to_matrix
    rng = np.random.default_rng(11)
    rv = lambda names: {n: rng.uniform(-60, 60, 3).tolist() for n in names}  # noqa: E731
    static = lambda names: clip_from_config(SKEL, "p", {"rotvec_deg": rv(names),  # noqa: E731
                                                        "root_offset": rng.uniform(-0.2, 0.2, 3).tolist()})
    loop = clip_from_config(SKEL, "loop", {"fps": 2.0, "frames": [
        {"rotvec_deg": rv(["spine1", "neck"]), "root_offset": [0.0, 0.0, 0.0]} for _ in range(4)]})
    lower = ClipBlend(static(["pelvis", "spine1", "l_hip"]), static(["pelvis", "spine1", "r_knee"]))
    up = ["spine1", "spine2", "spine3", "neck", "head"]
    upper = ClipBlend(static(up), loop if upper_loops else static(up))
    trunk = TrunkBlend(upper, lower, upper_body_weights(SKEL, {"spine1": 0.4}))
    assert trunk.static is not upper_loops and trunk.shared.size == 1
    n = 50
    ru, rl, t = rng.uniform(-0.2, 1.2, n), rng.uniform(0, 1, n), rng.uniform(0.0, 5.0, n)
    root_q, quats = trunk.components(ArrayOps, ru, rl, t)
    root_m, mats = trunk.local_matrices(ArrayOps, ru, rl, t)
    assert sorted(mats) == sorted(quats)
    np.testing.assert_allclose(np.stack(root_m, -1), np.stack(root_q, -1), atol=1e-12)
    for k, q in quats.items():
        ref = quat_to_matrix(np.stack(q, -1)).reshape(n, 9)
        np.testing.assert_allclose(np.stack(np.broadcast_arrays(*mats[k]), -1), ref, atol=1e-12)
    for i in range(5):
        _, m1 = trunk.local_matrices(FloatOps, float(ru[i]), float(rl[i]), float(t[i]))
        for k in quats:
            np.testing.assert_allclose(m1[k], np.stack(np.broadcast_arrays(*mats[k]), -1)[i], atol=1e-12)
