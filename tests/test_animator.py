"""The method's quality bars, on every built-in motion of every shipped profile.

Each profile's motion is animated for 10 s at 60 Hz by blend+IK and by the IK-only baseline; the
assertions are the issue's: hands on the grip, joints in range, no pops or flips, planted feet,
COM over the support polygon, and blend+IK more natural than IK-only.
"""

import numpy as np
import pytest

from toolpuppet.app.profiles import SHIPPED_TOOLS, load_profile, profile_names
from toolpuppet.core.animator import Animator
from toolpuppet.core.metrics import summarise
from toolpuppet.core.motions import MOTIONS, motion
from toolpuppet.core.quality import frame_metrics, run_motion

FPS = 60.0
SECONDS = 10.0
# Largest rotation any joint may turn between two frames at 60 Hz: 15° is 900°/s, above what the
# hammer's downstroke needs and far below an elbow flip (≥ 45°).
MAX_STEP_DEG = 15.0


@pytest.fixture(scope="module", params=profile_names())
def session(request):
    profile = load_profile(request.param)
    t, ours, base = run_motion(profile, seconds=SECONDS, fps=FPS)
    return profile, t, ours, base, frame_metrics(ours, 1 / FPS), frame_metrics(base, 1 / FPS)


def test_every_profile_has_a_builtin_motion():
    for name in profile_names():
        prof = load_profile(name)
        assert prof.motions and all(m in MOTIONS for m in prof.motions)


def test_axe_chop_follows_the_chopper_and_strikes_faster_than_it_lifts():
    """The chop passes through its keyframes (the real chopper's axe), smoothly: no velocity jump."""
    from toolpuppet.core.motions import AXE_KEYS
    mo = motion("axe_chop")
    pos, quat = mo(np.array([0.0, 1.1]))                       # on the block, at the top
    for got, key in zip(np.c_[pos, quat], AXE_KEYS[[0, -1]]):
        assert np.allclose(got[:3], key[:3], atol=1e-9)
        assert abs(got[3:] @ key[3:]) / np.linalg.norm(key[3:]) > 1 - 1e-9
    t = np.arange(int(mo.period * 600)) / 600
    p, _ = mo(t)
    v = np.diff(p, axis=0) * 600
    speed = np.linalg.norm(v, axis=1)
    assert np.abs(np.diff(v, axis=0)).max() * 600 < 60             # m/s²: C¹, no kink at a keyframe
    assert speed[t[1:] > 1.2].max() > 1.5 * speed[t[1:] < 1.0].max()


def test_hands_stay_on_the_grip(session):
    _, _, ours, _, m, _ = session
    assert np.nanmax(m["hand_pos_err"]) <= 1e-3
    assert np.degrees(np.nanmax(m["hand_ang_err"])) <= 1.0
    assert all(r.all() for r in ours.reachable.values())


def test_no_nan_and_joints_inside_human_ranges(session):
    _, _, ours, _, m, _ = session
    assert np.all(np.isfinite(ours.positions)) and np.all(np.isfinite(ours.world_matrices))
    assert m["limit_count"].sum() == 0
    assert m["trunk_out_of_range_deg"].max() == 0.0


def test_no_pop_and_no_elbow_flip(session):
    _, _, _, _, m, _ = session
    assert np.degrees(m["max_joint_step"].max()) <= MAX_STEP_DEG
    assert not m["elbow_flips"].any()


def test_feet_planted_and_balanced(session):
    _, _, _, _, m, _ = session
    assert m["foot_skate"].max() <= 1e-3
    assert np.all(m["com_margin"] > 0.0)


def test_blend_beats_ik_only_on_trunk_naturalness(session):
    _, _, _, _, m, b = session
    ours, base = summarise(m), summarise(b)
    assert ours["com_margin_min_mm"] > base["com_margin_min_mm"]
    assert ours["trunk_out_of_range_max_deg"] < base["trunk_out_of_range_max_deg"]
    assert ours["foot_skate_max_mm"] < base["foot_skate_max_mm"]


def test_live_frame_by_frame_matches_the_bars():
    """One frame per call, as the live loop runs it: warm starts, no flips, hands on the grip."""
    profile = load_profile("bat")
    anim = Animator(profile)
    t = np.arange(int(3 * FPS)) / FPS
    pos, quat = motion(profile.motions[0])(t)
    frames = [anim.animate(pos[i:i + 1], quat[i:i + 1], t[i:i + 1]) for i in range(len(t))]
    err = max(max(f.hand_pos_err[s][0] for s in profile.hands) for f in frames)
    assert err <= 1e-3
    q = np.array([np.concatenate([f.arm_q[s][0] for s in profile.hands]) for f in frames])
    assert np.degrees(np.abs(np.diff(q, axis=0)).max()) <= MAX_STEP_DEG


def test_unreachable_tool_gives_a_finite_flagged_arm():
    profile = load_profile("hammer")
    pos, quat = motion(profile.motions[0])(np.array([0.0]))
    far = pos + np.array([[2.0, -1.0, 0.5]])
    pose = Animator(profile).animate(far, quat, np.array([0.0]))
    assert np.all(np.isfinite(pose.positions))
    assert not pose.reachable["right"][0]
    # it reaches toward the target: the hand ends closer to it than the shoulder is
    hand, shoulder = pose.position("r_hand")[0], pose.position("r_shoulder")[0]
    assert np.linalg.norm(hand - far[0]) < np.linalg.norm(shoulder - far[0])


def test_invalid_samples_hold_the_last_pose():
    profile = load_profile("drill")
    t = np.arange(30) / FPS
    pos, quat = motion(profile.motions[0])(t)
    valid = np.ones(30, bool)
    valid[10:20] = False
    bad = pos.copy()
    bad[10:20] = np.nan
    pose = Animator(profile).animate(bad, quat, t, valid=valid)
    assert np.all(np.isfinite(pose.positions))
    np.testing.assert_allclose(pose.tool_pos[10:20], np.repeat(pos[9:10], 10, axis=0))


@pytest.mark.parametrize("live", [False, True])
def test_unusable_samples_marked_valid_are_held_and_never_poison_the_state(live):
    """A sample marked valid but with a NaN or infinite component, or a zero quaternion, is held
    like a lost one (flagged invalid), never NaN; the next good sample animates normally, as
    does a first frame with nothing to hold yet (the profile's rest tool pose); quaternions
    that are not unit are normalised."""
    profile = load_profile("drill")
    t = np.arange(40) / FPS
    pos, quat = motion(profile.motions[0])(t)
    bad_pos, bad_quat = pos.copy(), quat.copy()
    bad_pos[0] = np.nan
    bad_pos[10, 1] = np.inf
    bad_quat[11] = 0.0
    bad_quat[12, 3] = np.nan
    bad_quat[20:] *= 3.0                                   # not unit: normalised, still valid
    anim = Animator(profile)
    if live:
        frames = [anim.animate(bad_pos[i], bad_quat[i], t[i]) for i in range(len(t))]
        cat = lambda f: np.concatenate([getattr(p, f) for p in frames])  # noqa: E731
        positions, valid, tool_pos, err = cat("positions"), cat("valid"), cat("tool_pos"), \
            np.concatenate([p.hand_pos_err["right"] for p in frames])
    else:
        pose = anim.animate(bad_pos, bad_quat, t)
        positions, valid, tool_pos, err = pose.positions, pose.valid, pose.tool_pos, pose.hand_pos_err["right"]
    assert np.all(np.isfinite(positions))
    np.testing.assert_array_equal(np.flatnonzero(~valid), [0, 10, 11, 12])
    np.testing.assert_allclose(tool_pos[0], anim.rest_tool[0])
    np.testing.assert_allclose(tool_pos[10:13], np.repeat(pos[9:10], 3, axis=0))
    assert err.max() < 1e-3


def test_time_running_back_is_no_time_step():
    """A clock that jumps back (a device restarting its timestamps) is a zero time step: the
    smoothing and the IK weights never run backwards and blow up."""
    profile = load_profile("bat")
    t = np.arange(60) / FPS
    pos, quat = motion(profile.motions[0])(t)
    t_jump = t.copy()
    t_jump[30:] -= 5.0
    for live in (False, True):
        anim = Animator(profile)
        frames = ([anim.animate(pos[i], quat[i], t_jump[i]) for i in range(len(t))] if live
                  else [anim.animate(pos, quat, t_jump)])
        post = np.concatenate([np.concatenate([f.posture[k] for f in frames]) for k in profile.posture.outputs])
        assert np.all(np.isfinite(post)) and np.abs(post).max() < 10.0
        assert max(np.concatenate([f.hand_pos_err[s] for f in frames]).max() for s in profile.hands) < 1e-3


def test_released_hand_eases_out_and_back_in():
    profile = load_profile("bat")
    t = np.arange(120) / FPS
    pos, quat = motion(profile.motions[0])(t)
    grip = np.ones(120, bool)
    grip[30:80] = False
    pose = Animator(profile).animate(pos, quat, t, gripping={"left": grip})
    w = pose.ik_weight["left"]
    assert w[29] == pytest.approx(1.0) and w[79] < 0.05
    assert np.all(np.abs(np.diff(w)) < 0.2)      # eases, no snap
    assert w[-1] > 0.95
    assert pose.hand_pos_err["right"].max() <= 1e-3


@pytest.mark.parametrize("tool", ["drill", "hammer"])
def test_long_batch_walk_keeps_the_bars(tool):
    """30 s in one batch (cold runs, single warm solves and seeded windows all taken), then the
    same frames in two batches: no flips, no pops, hands on the grip."""
    profile = load_profile(tool)
    t = np.arange(int(30 * FPS)) / FPS
    pos, quat = motion(profile.motions[0])(t)
    anim = Animator(profile)
    whole = anim.animate(pos, quat, t)
    anim.reset()
    h = len(t) // 2 + 7
    parts = [anim.animate(pos[:h], quat[:h], t[:h]), anim.animate(pos[h:], quat[h:], t[h:])]
    for s in profile.hands:
        for q, err in ((whole.arm_q[s], whole.hand_pos_err[s]),
                       (np.concatenate([p.arm_q[s] for p in parts]), np.concatenate([p.hand_pos_err[s] for p in parts]))):
            assert err.max() <= 1e-4
            assert np.degrees(np.abs(np.diff(q, axis=0)).max()) <= MAX_STEP_DEG
    m = frame_metrics(whole, 1 / FPS)
    assert not m["elbow_flips"].any()
    assert np.degrees(m["max_joint_step"].max()) <= MAX_STEP_DEG


def test_batch_fk_on_components_equals_forward_kinematics():
    from toolpuppet.core.skeleton import forward_kinematics
    for tool in ("drill", "hammer"):
        profile = load_profile(tool)
        t = np.arange(90) / FPS
        pos, quat = motion(profile.motions[0])(t)
        pose = Animator(profile).animate(pos, quat, t)
        p_ref, r_ref = forward_kinematics(profile.skeleton, pose.positions[:, 0], pose.local_matrices)
        np.testing.assert_allclose(pose.positions, p_ref, atol=1e-12, rtol=0)
        np.testing.assert_allclose(pose.world_matrices, r_ref, atol=1e-12, rtol=0)


def test_one_frame_path_equals_the_batch_path_and_fk():
    """animate() of one frame (Python floats) gives what a batch gives for the same first (cold)
    frame, with every field in the batch's shape and dtype; a warm frame's pose is the FK of its
    own local rotations with the hands on target."""
    from toolpuppet.core import arm_continuity
    from toolpuppet.core.skeleton import forward_kinematics
    for tool in ("drill", "rag"):
        profile = load_profile(tool)
        t = np.arange(3) / FPS
        pos, quat = motion(profile.motions[0])(t)
        offline = Animator(profile)     # the batch's swivel smoothing has no live counterpart
        offline.continuity = arm_continuity.Continuity(**{**offline.continuity.__dict__, "swivel_smoothing": 0.0})
        batch = offline.animate(pos, quat, t)
        live = Animator(profile)
        one = live.animate(pos[0], quat[0], t[0])
        assert one.positions.shape == (1,) + batch.positions.shape[1:]
        np.testing.assert_allclose(one.positions[0], batch.positions[0], atol=1e-12)
        np.testing.assert_allclose(one.world_matrices[0], batch.world_matrices[0], atol=1e-12)
        np.testing.assert_allclose(one.local_matrices[0], batch.local_matrices[0], atol=1e-12)
        for name in ("tool_pos", "tool_quat", "contact", "valid"):
            a, b = getattr(one, name), getattr(batch, name)
            assert a.shape == (1,) + b.shape[1:] and a.dtype == b.dtype
            np.testing.assert_allclose(a, b[:1], atol=1e-12)
        for name in ("blend", "posture", "arm_q", "hand_pos_err", "hand_rot_err", "reachable", "ik_weight"):
            a, b = getattr(one, name), getattr(batch, name)
            assert a.keys() == b.keys()
            for k in a:
                assert a[k].shape == (1,) + b[k].shape[1:] and a[k].dtype == b[k].dtype
                np.testing.assert_allclose(a[k], b[k][:1], atol=1e-9)
        for s in profile.hands:
            np.testing.assert_allclose(one.hand_targets[s][0], batch.hand_targets[s][0][:1], atol=1e-12)
            np.testing.assert_allclose(one.hand_targets[s][1], batch.hand_targets[s][1][:1], atol=1e-12)
        nxt = live.animate(pos[1:2], quat[1:2], t[1:2])
        p_ref, r_ref = forward_kinematics(profile.skeleton, nxt.positions[:, 0], nxt.local_matrices)
        np.testing.assert_allclose(nxt.positions, p_ref, atol=1e-12)
        np.testing.assert_allclose(nxt.world_matrices, r_ref, atol=1e-12)
        assert max(nxt.hand_pos_err[s][0] for s in profile.hands) < 1e-3


def _low_thumb_up_wipe(t):
    """A wipe low and wide on the wall, the rag turned with the reach (rag_wipe before issue #13
    moved it up to where people wipe), for a hand held thumb up with the fingers into the wall."""
    from toolpuppet.core.motions import _pitch_yaw_rotation
    from toolpuppet.core.rotations import matrix_to_quat
    w = 2 * np.pi
    y = -0.22 + 0.26 * np.sin(w * t / 8.0) + 0.07 * np.cos(w * 0.7 * t)
    z = 1.12 + 0.24 * np.sin(w * t / 12.0) + 0.06 * np.sin(w * 0.7 * t)
    roll = np.radians(4.0) * np.sin(w * 0.7 * t) + 0.9 * (y + 0.22)
    rot = _pitch_yaw_rotation(np.zeros_like(t), np.zeros_like(t), roll)
    return np.stack([np.full_like(t, 0.52), y, z], axis=-1), matrix_to_quat(rot)


def test_forced_elbow_flip_in_a_long_batch_is_spliced_away():
    """A low wide wipe past its 24 s period, the hand thumb up: at 60.1 s the feasible swivel
    interval the forward walk's elbow is in closes (the wrist's deviation limit) and the walk
    alone flips the elbow; the backward continuation of the answer after the flip moves the elbow
    over earlier instead."""
    from dataclasses import replace
    from toolpuppet.core import arm_continuity
    from toolpuppet.core.grip import Grip
    from toolpuppet.core.profile import rpy_quat
    patent = load_profile("rag_patent")
    grip = Grip(np.array([-0.025, 0.0, 0.0]), rpy_quat(np.array([-25.6, -85.7, 32.3])))
    profile = replace(patent, grips={"right": grip})
    t = np.arange(int(62 * FPS)) / FPS
    pos, quat = _low_thumb_up_wipe(t)
    whole = Animator(profile).animate(pos, quat, t)
    m = frame_metrics(whole, 1 / FPS)
    assert not m["elbow_flips"].any()
    assert np.degrees(np.abs(np.diff(whole.arm_q["right"], axis=0)).max()) <= MAX_STEP_DEG
    assert whole.hand_pos_err["right"].max() <= 1e-4
    # the same run without the splice (nor the ease that would spread its flip over the frames
    # about it, the hand off the target) flips: the test exercises the case it claims to
    anim = Animator(profile)
    anim.continuity = arm_continuity.Continuity(**{**anim.continuity.__dict__, "look_back": 0, "jump": np.inf})
    flipped = anim.animate(pos, quat, t)
    assert np.degrees(np.abs(np.diff(flipped.arm_q["right"], axis=0)).max()) > 45.0


@pytest.mark.parametrize("tool", SHIPPED_TOOLS)
def test_batch_joint_jerk_at_or_below_the_ik_only_baseline(tool):
    """#13 item 7, offline: with the swivel sequence smoothed over time (arm_continuity's
    _smooth_swivel) the batch's joint jerk p95 is at or below the IK-only baseline's on every
    tool's built-in motion, the hands stay on the grips, no limit is exceeded, no elbow flips."""
    profile = load_profile(tool)
    _, ours, base = run_motion(profile)
    mo, mb = frame_metrics(ours, 1 / FPS), frame_metrics(base, 1 / FPS)
    assert np.percentile(mo["jerk"], 95) <= np.percentile(mb["jerk"], 95)
    assert mo["hand_pos_err"].max() <= 1e-3 and np.degrees(mo["hand_ang_err"].max()) <= 1.0
    assert mo["limit_count"].sum() == 0 and not mo["elbow_flips"].any()


@pytest.mark.parametrize("tool", SHIPPED_TOOLS)
def test_live_joint_jerk_at_or_below_the_ik_only_baseline(tool):
    """#13 item 7, live: one frame per call, the elbow following its solved swivel through the
    swivel spring (Animator._smooth_swivel_one), joint jerk p95 at or below the IK-only baseline's
    on every tool's built-in motion, hands on the grips, no limit exceeded, no elbow flip."""
    from toolpuppet.core.animator import BodyPose
    from toolpuppet.core.baseline import IKOnlyAnimator
    profile = load_profile(tool)
    mo = motion(profile.motions[0])
    t = np.arange(int(round(mo.period * FPS))) / FPS
    pos, quat = mo(t)
    anim = Animator(profile)
    frames = [anim.animate(pos[i], quat[i], t[i]) for i in range(len(t))]
    cat = lambda f: {k: np.concatenate([getattr(x, f)[k] for x in frames]) for k in getattr(frames[0], f)}  # noqa: E731
    live = BodyPose(profile.skeleton, np.concatenate([f.positions for f in frames]),
                    np.concatenate([f.world_matrices for f in frames]), np.concatenate([f.local_matrices for f in frames]),
                    pos, quat, np.concatenate([f.contact for f in frames]), np.ones(len(t), bool),
                    arm_q=cat("arm_q"), hand_pos_err=cat("hand_pos_err"), hand_rot_err=cat("hand_rot_err"),
                    reachable=cat("reachable"))
    ml = frame_metrics(live, 1 / FPS)
    mb = frame_metrics(IKOnlyAnimator(profile).animate(pos, quat, t), 1 / FPS)
    assert np.percentile(ml["jerk"], 95) <= np.percentile(mb["jerk"], 95)
    assert ml["hand_pos_err"].max() <= 1e-3 and np.degrees(ml["hand_ang_err"].max()) <= 1.0
    assert ml["limit_count"].sum() == 0 and not ml["elbow_flips"].any()
