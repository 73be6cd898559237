"""Solving on an avatar's own skeleton: every test avatar holds every tool's built-in motion with
its OWN hand bones on the grips (through its node tree), inside the joint limits, feet planted,
centre of mass inside; the workspace re-placed for other bodies; --avatar on quality, live,
replay and the profile's `avatar` key."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from toolpuppet.app.avatars.avatar_quality import avatar_frame_metrics
from toolpuppet.app.avatars.make_test import KINDS, write_test_avatars
from toolpuppet.app.cli import main
from toolpuppet.app.profiles import CALIBRATION_DIR, load_profile, profile_names
from toolpuppet.core.animator import Animator
from toolpuppet.core.bind_pose import fit_skeleton, shortest_arc_from_down
from toolpuppet.core.errors import ConfigError
from toolpuppet.core.motions import motion
from toolpuppet.core.rotations import quat_rotate
from toolpuppet.core.skeleton import build_skeleton
from toolpuppet.core.workspace import Workspace, profile_on_skeleton

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def avatar_files(tmp_path_factory):
    return write_test_avatars(tmp_path_factory.mktemp("avatars"))


def _animate(profile, fps=60.0):
    mo = motion(profile.motions[0])
    t = np.arange(int(round(mo.period * fps))) / fps
    pos, quat = mo(t)
    return Animator(profile).animate(pos, quat, t)


@pytest.mark.parametrize("tool", profile_names())
@pytest.mark.parametrize("kind", KINDS)
def test_avatar_hands_on_the_grips(avatar_files, kind, tool):
    """The must-show: ≤ 1 mm / 1° measured on the avatar's hand bones through its own tree, no
    joint limit exceeded, no foot skate, the centre of mass inside the support all the time."""
    profile = load_profile(tool, avatar=avatar_files[kind])
    assert profile.skeleton is profile.extras["avatar"].skeleton
    pose = _animate(profile)
    fm = avatar_frame_metrics(profile.extras["avatar"], pose, 1 / 60)
    assert fm["hand_pos_err"].max() <= 1e-3
    assert np.degrees(fm["hand_ang_err"].max()) <= 1.0
    assert fm["limit_count"].max() == 0
    assert np.nanmax(fm["foot_skate"]) <= 1e-4
    assert (fm["com_margin"] > 0).all()


def test_avatar_bones_differ_from_ours_where_the_avatar_differs(avatar_files):
    """The avatar's hand error is its own: a rig whose bind pose disagrees with the fitted skeleton
    (its hand moved 5 cm after fitting) shows the offset in the table, ours would not."""
    profile = load_profile("hammer", avatar=avatar_files["vrm1"])
    avatar = profile.extras["avatar"]
    pose = _animate(profile)
    node = avatar.joint_nodes["r_wrist"]
    avatar.rig.bind_t[node] += np.array([0.0, 0.05, 0.0]) / avatar.rig.world_s[avatar.rig.parents[node]]
    try:
        fm = avatar_frame_metrics(avatar, pose, 1 / 60)
    finally:
        avatar.rig.bind_t[node] -= np.array([0.0, 0.05, 0.0]) / avatar.rig.world_s[avatar.rig.parents[node]]
    assert fm["hand_pos_err"].min() > 0.04 and pose.hand_pos_err["right"].max() < 1e-3


def test_own_body_is_unchanged():
    """Placed on its own skeleton a profile solves exactly as before (S = I)."""
    p = load_profile("bat")
    q = profile_on_skeleton(p, p.skeleton)
    np.testing.assert_allclose(q.workspace.scale, 1.0)
    a, b = _animate(p), _animate(q)
    np.testing.assert_allclose(a.positions, b.positions, atol=1e-12)


@pytest.mark.parametrize("stature", [1.2, 1.9])
def test_a_child_and_a_tall_adult_hold_the_same_drill(stature):
    p = load_profile("drill")
    q = profile_on_skeleton(p, build_skeleton(stature))
    for side in p.grips:                      # the same tool: grips unchanged in the tool frame
        np.testing.assert_array_equal(q.grips[side].position, p.grips[side].position)
    np.testing.assert_allclose(q.ankles[:, 1], p.ankles[:, 1] * stature / 1.75, rtol=1e-9)   # by leg length
    pose = _animate(q)
    assert max(e.max() for e in pose.hand_pos_err.values()) <= 1e-3


def test_workspace_places_the_leading_grip():
    rng = np.random.default_rng(0)
    ws = Workspace(np.array([0.8, 0.8, 0.7]), np.array([0.1, -0.02, 0.03]))
    p = rng.normal(size=(20, 3))
    q = rng.normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    p2 = ws.tool_positions(p, q)
    rg = quat_rotate(q, np.broadcast_to(ws.pivot, p.shape))
    np.testing.assert_allclose(p2 + rg, ws.scale * (p + rg), atol=1e-12)
    for k in range(5):                           # the live path's float twin gives the same
        np.testing.assert_allclose(ws.tool_position_floats(p[k].tolist(), (3 * q[k]).tolist()), p2[k], atol=1e-12)
    assert np.isnan(ws.tool_position_floats([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0])).all()


def test_live_frame_matches_the_batch_on_an_avatar(avatar_files):
    profile = load_profile("drill", avatar=avatar_files["vrm1"])
    pos, quat = motion(profile.motions[0])(np.array([0.5]))
    one = Animator(profile).animate(pos[0], quat[0], 0.5)
    batch = Animator(profile).animate(pos, quat, np.array([0.5]))
    np.testing.assert_allclose(one.tool_pos, batch.tool_pos, atol=1e-12)
    np.testing.assert_allclose(one.positions, batch.positions, atol=1e-6)


def test_shortest_arc_from_down():
    rng = np.random.default_rng(1)
    for d in list(rng.normal(size=(50, 3))) + [np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -2.0])]:
        r = shortest_arc_from_down(d)
        np.testing.assert_allclose(r @ [0.0, 0.0, -1.0], d / np.linalg.norm(d), atol=1e-12)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
        axis = np.cross([0.0, 0.0, -1.0], d)
        if np.linalg.norm(axis) > 1e-9:                 # the turn is about −z × d: that axis stays put
            np.testing.assert_allclose(r @ axis, axis, atol=1e-12)


def test_fit_names_the_missing_joint():
    bind = {"pelvis": np.zeros(3)}
    with pytest.raises(ValueError, match="missing joint spine1"):
        fit_skeleton(bind, 1.7)


def test_quality_command_on_an_avatar(avatar_files, capsys):
    assert main(["quality", "--tool", "rag", "--avatar", str(avatar_files["vrm0"]), "--seconds", "2"]) == 0
    out = capsys.readouterr().out
    assert "on test_vrm0.vrm (its own hand bones)" in out and "hand position error, max" in out


def test_quality_command_refuses_a_bad_avatar(tmp_path, capsys):
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"glTF\x02\x00\x00\x00\xff\xff\x00\x00")
    assert main(["quality", "--tool", "rag", "--avatar", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and str(bad) in err and "truncated" in err


def test_profile_avatar_key(tmp_path, avatar_files):
    text = (CALIBRATION_DIR / "drill.toml").read_text()
    shutil.copy(CALIBRATION_DIR / "base_poses.toml", tmp_path)
    shutil.copy(avatar_files["mixamo"], tmp_path / "me.glb")
    (tmp_path / "drill.toml").write_text('avatar = "me.glb"\n' + text)
    p = load_profile(tmp_path / "drill.toml")
    assert p.extras["avatar"].format == "gltf" and p.skeleton.stature == pytest.approx(1.848, abs=0.01)
    (tmp_path / "gone.toml").write_text('avatar = "nobody.vrm"\n' + text)
    with pytest.raises(ConfigError) as e:
        load_profile(tmp_path / "gone.toml")
    msg = str(e.value)
    assert "gone.toml: avatar:" in msg and "nobody.vrm: file not found" in msg


def test_live_loop_on_an_avatar(avatar_files):
    from toolpuppet.app.live_loop import LiveLoop

    loop = LiveLoop("sim://hammer_strikes?noise=0&rot_noise=0&jitter=0", "hammer", ghost=False,
                    avatar=str(avatar_files["vrm1"]))
    avatar = loop.profile.extras["avatar"]
    with loop:
        loop.wait_first_sample(2.0)
        time.sleep(0.1)
        frames = [loop.step() for _ in range(5)]
    pose = frames[-1].pose
    assert pose.skeleton is avatar.skeleton
    (rot, pos), = [avatar.hand_poses(pose)[s] for s in pose.hand_targets]
    assert np.linalg.norm(pos - pose.hand_targets["right"][0], axis=-1).max() < 1e-3


def test_replay_on_an_avatar(avatar_files):
    from toolpuppet.app.replay import replay_session

    rep = replay_session(REPO / "replay_logs" / "serial_hammer", avatar=str(avatar_files["vrm0"]), progress=False)
    avatar = rep.profile.extras["avatar"]
    assert rep.pose.skeleton is avatar.skeleton
    pos_err = avatar_frame_metrics(avatar, rep.pose, 0.01)["hand_pos_err"]
    assert np.percentile(pos_err[rep.pose.valid], 95) < 1e-3


def test_posture_lengths_scale_with_the_legs():
    """A map driving the pelvis in metres (the posture vocabulary) moves a short-legged body less."""
    from toolpuppet.core.posture_map import FunctionMap
    from toolpuppet.core.workspace import ScaledPosture

    inner = FunctionMap(["Z"], {"pelvis_drop": "0.1 * Z", "forward_bend": "Z"})
    m = ScaledPosture(inner, 0.5)
    assert m({"Z": np.array([2.0])})["pelvis_drop"][0] == pytest.approx(0.1)
    assert m({"Z": np.array([2.0])})["forward_bend"][0] == pytest.approx(2.0)
    assert m.call_floats({"Z": 2.0})["pelvis_drop"] == pytest.approx(0.1)
