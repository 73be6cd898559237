"""The back foot's pivot (core.pivot): past the pelvis turn planted feet allow, the back foot rises
onto its toes and turns about its toe tip. Its tip never moves (zero skate, measured at the tip),
no joint leaves its range, the centre of mass stays over the support that follows the tip, entering
and leaving are smooth, live and batch make the same feet, and a turn within `free` keeps the feet
planted exactly."""

import dataclasses

import numpy as np
import pytest

from toolpuppet.app.mocap import import_mocap
from toolpuppet.app.profiles import CALIBRATION_DIR, load_profile, read_toml
from toolpuppet.core import balance as B
from toolpuppet.core.animator import Animator
from toolpuppet.core.errors import ConfigError
from toolpuppet.core.naturalness import avatar_posture
from toolpuppet.core.pivot import FootPivot
from toolpuppet.core.profile import profile_from_dict
from toolpuppet.core.quality import frame_metrics
from toolpuppet.core.rotations import ArrayOps, FloatOps

GOLF = CALIBRATION_DIR / "mocap" / "cmu_64_01_golf_swing.bvh"


@pytest.fixture(scope="module")
def golf():
    """The golf clip's tool trajectory animated for the bat (its finish turns the pelvis 85°)."""
    take = import_mocap(GOLF, "bat")
    return take, frame_metrics(take.avatar, float(np.median(np.diff(take.t))))


def _yawed(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return (c, -s, 0.0 * c, s, c, 0.0 * c, 0.0 * c, 0.0 * c, 1.0 + 0.0 * c)


def test_the_golf_finish_pivots_the_back_foot_on_its_toe_tip(golf):
    take, m = golf
    pose, skel = take.avatar, take.profile.skeleton
    rot = pose.world_matrices
    heel_o, tip_o = (np.array(o) for o in B.sole_offsets(skel.foot_length, skel.ankle_height))
    tip = pose.position("r_ankle") + rot[:, skel.index("r_ankle")] @ tip_o
    heel = pose.position("r_ankle") + rot[:, skel.index("r_ankle")] @ heel_o
    assert np.abs(tip - tip[0]).max() < 1e-9                           # the tip stays down, where it was
    assert heel[:, 2].max() > 0.15                                     # the heel up on the finish
    assert pose.position("r_ankle")[:, 2].max() > 0.19                 # as the golfer's (0.21 m)
    lead = pose.position("l_ankle")
    assert np.abs(lead - lead[0]).max() < 1e-12                        # the lead foot planted
    assert m["foot_skate"].max() <= 1e-6                               # at the contact points that stay down
    assert m["limit_count"].max() == 0                                 # hip, knee, ankle shared the turn
    assert np.all(m["com_margin"] > 0.0)                               # the weight over the support


def test_live_and_batch_make_the_same_pivot(golf):
    """The trunk and legs, frame by frame as live and in one batch (the arms' unreachable frames
    are solved apart live and in a batch, as without the pivot)."""
    take, _ = golf
    anim = Animator(take.profile)
    live = np.concatenate([anim.animate(take.tool_pos[i], take.tool_quat[i], take.t[i]).positions
                           for i in range(len(take.t))])
    body = [i for i, n in enumerate(take.profile.skeleton.names) if not n.endswith(("elbow", "wrist", "hand"))]
    assert np.abs(live[:, body] - take.avatar.positions[:, body]).max() < 1e-9


def test_within_free_the_feet_stay_planted_exactly():
    prof = load_profile("bat")
    piv = FootPivot(prof.pivot, prof.foot_yaw.tolist(), (0.2, 0.0, -0.07))
    anim = Animator(prof)
    yaw = np.linspace(-prof.pivot.free, prof.pivot.free, 41)
    for xp, r in ((ArrayOps, _yawed(yaw)), (FloatOps, tuple(float(v) for v in _yawed(0.9 * prof.pivot.free)))):
        ankles, feet, shares = piv.feet(xp, r, anim._ankles, anim._foot_rot, 0.5)
        if shares is not None:
            assert np.all(np.asarray(shares.follow) == 0.5) and np.all(np.asarray(shares.load) == 0.5)
            assert np.all(np.asarray(shares.knee_twist) == 0.0)
        for k in range(2):
            assert np.all(np.asarray(ankles[k]) == np.asarray(anim._ankles[k]))
            assert np.all(np.asarray(feet[k]) == np.asarray(anim._foot_rot[k]))


def test_entering_and_leaving_the_pivot_are_smooth():
    """A pelvis sweep through `free` and back: the foot's pose and its rate are continuous (second
    differences stay as small as a smooth sweep's), for either turning direction's back foot."""
    prof = load_profile("bat")
    piv = FootPivot(prof.pivot, prof.foot_yaw.tolist(), (0.2, 0.0, -0.07))
    anim = Animator(prof)
    u = np.linspace(0.0, 1.0, 2001)
    for sign, k in ((1.0, 1), (-1.0, 0)):
        yaw = sign * 1.4 * np.sin(np.pi * u)
        ankles, feet, _ = piv.feet(ArrayOps, _yawed(yaw), anim._ankles, anim._foot_rot, 0.5)
        x = np.stack([*ankles[k], *feet[k]], axis=-1)
        dd = np.abs(np.diff(x, 2, axis=0)).max()
        assert dd < 1e-4                                    # no kink: a jump in rate would be ~1e-3
        assert np.ptp(x[:, 2]) > 0.1                        # and it did pivot (the ankle rose)


def test_the_weight_goes_onto_the_lead_leg_as_the_back_heel_lifts():
    """The back leg's share of holding the pelvis up falls from a half to `back_load` as its heel
    rises (either turning direction), the lead leg taking the rest."""
    prof = load_profile("bat")
    piv = FootPivot(prof.pivot, prof.foot_yaw.tolist(), (0.2, 0.0, -0.07))
    anim = Animator(prof)
    yaw = np.linspace(prof.pivot.free, 1.6, 200)
    for sign, back in ((1.0, 1), (-1.0, 0)):
        _, _, shares = piv.feet(ArrayOps, _yawed(sign * yaw), anim._ankles, anim._foot_rot, 0.5)
        load = np.asarray(shares.load)
        _, up = piv.turn(ArrayOps, yaw - prof.pivot.free)
        assert np.allclose(load.sum(axis=0), 1.0)
        assert np.allclose(load[back], 0.5 + (prof.pivot.back_load - 0.5) * up)
        assert load[back, 0] == 0.5 and load[back, -1] < 0.05         # all on the lead leg at full lift


def test_in_the_finish_the_lead_leg_holds_the_pelvis_and_turns_at_the_knee_too(golf):
    """With the back heel up the lead leg holds the pelvis: its knee bends at least as the posture
    asks (more where the unloaded back leg, reaching its toe, lowers the hip), the back knee is
    the straighter one (the golfer's finish: back 2-8 deg, lead 28-30). The pelvis turns 95 deg on
    the lead leg, its knee taking part of the turn about its axis, every joint within range."""
    take, m = golf
    pose, skel = take.avatar, take.profile.skeleton
    measured = avatar_posture(pose)
    up = pose.position("r_ankle")[:, 2] > 0.205                # the back heel all the way up (0.207 m)
    assert up.sum() >= 15
    assert np.all(measured["knee_l"][up] > pose.posture["knee_l"][up] - np.radians(0.5))
    assert measured["knee_r"][up].mean() < measured["knee_l"][up].mean() - np.radians(5.0)
    assert np.degrees(measured["pelvis_yaw"].max()) > 94.0
    knee = pose.local_matrices[:, skel.index("l_knee")]
    axial = np.degrees(np.arctan2(knee[:, 1, 0], knee[:, 0, 0]))
    assert np.abs(axial[up]).max() > 5.0                         # the lead knee turned about its axis
    assert m["limit_count"].max() == 0


def test_the_pivot_keys_are_checked():
    data = read_toml(CALIBRATION_DIR / "bat.toml")
    poses = read_toml(CALIBRATION_DIR / "base_poses.toml")["poses"]
    data["pivot"] = {"heel_lift_deg": 90}
    with pytest.raises(ConfigError, match="pivot.heel_lift_deg"):
        profile_from_dict(data, base_poses=poses, base_dir=CALIBRATION_DIR)
    data["pivot"] = {"back_load": 0.8}
    with pytest.raises(ConfigError, match="pivot.back_load"):
        profile_from_dict(data, base_poses=poses, base_dir=CALIBRATION_DIR)
    data["pivot"] = {"free": 40}
    with pytest.raises(ConfigError, match="pivot"):
        profile_from_dict(data, base_poses=poses, base_dir=CALIBRATION_DIR)
    data.pop("pivot")
    assert profile_from_dict(data, base_poses=poses, base_dir=CALIBRATION_DIR).pivot is None


def test_without_the_pivot_the_finish_stays_on_planted_feet(golf):
    """The same clip with the pivot off: the feet never leave their plants (the pivot is opt-in)."""
    take, _ = golf
    prof = dataclasses.replace(take.profile, pivot=None)
    pose = Animator(prof).animate(take.tool_pos, take.tool_quat, take.t)
    for side in ("l_", "r_"):
        a = pose.position(side + "ankle")
        assert np.abs(a - a[0]).max() < 1e-12


def test_a_foot_tilted_about_its_tip_stands_on_the_tip():
    """core.balance: with the feet's frames given, a heel lifted about the toe tip is off the
    ground (its sliding is not skate), the tip is the contact point measured, and the support
    keeps the tip's corners only."""
    prof = load_profile("bat")
    skel = prof.skeleton
    anim = Animator(prof)
    t = np.arange(30) / 30.0
    pose = anim.animate(np.tile(anim.rest_tool[0], (30, 1)), np.tile(anim.rest_tool[1], (30, 1)), t)
    pos, rot = pose.positions.copy(), pose.world_matrices.copy()
    piv = FootPivot(prof.pivot, prof.foot_yaw.tolist(), B.sole_offsets(skel.foot_length, skel.ankle_height)[1])
    ia, it = skel.index("r_ankle"), skel.index("r_toe")
    for i in range(30):
        a, r = piv.foot(FloatOps, 1, anim._ankles[1], 0.02 * i, min(1.0, 0.05 * i))
        rot[i, ia] = np.reshape(r, (3, 3))
        pos[i, ia] = a
        pos[i, it] = np.array(a) + rot[i, ia] @ skel.offsets[it]
    feet = dict(ankle_height=skel.ankle_height, toe_height=skel.toe_height, foot_length=skel.foot_length)
    heel_on, toe_on = B.contact_flags(pos, skel.names, "r_", rotations=rot, **feet)
    assert toe_on.all() and heel_on[0] and not heel_on[2:].any()
    assert B.foot_skate(pos, skel.names, rotations=rot, **feet).max() < 1e-9
    assert B.foot_skate(pos, skel.names, **feet).max() > 1e-3       # the joints would count the heel's swing
    verts, counts = B.support_polygon(pos, skel.names, foot_width=skel.foot_width, rotations=rot, **feet)
    heel_c, toe_c = B.foot_contact_points(pos, skel.names, "r_", foot_length=skel.foot_length,
                                          foot_width=skel.foot_width, ankle_height=skel.ankle_height, rotations=rot)
    hull = verts[-1, :counts[-1]]
    near = lambda p: np.linalg.norm(hull - p, axis=-1).min() < 1e-9  # noqa: E731
    assert not any(near(p) for p in heel_c[-1])                      # the lifted heel gives no support
    assert any(near(p) for p in toe_c[-1])                           # the tip does, where it is
    assert np.allclose(toe_c[-1].mean(axis=0), toe_c[0].mean(axis=0))   # turning about the tip
