"""BVH import: the parser against an independent one, clear refusals, joint names by convention, and
the whole import recovering our own avatar (joints, hands and the tool trajectory) from its export."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from toolpuppet.app.cli import main
from toolpuppet.app.export_bvh import bvh_text
from toolpuppet.app.mocap import describe, import_mocap, read_bvh, read_joint_map, write_take
from toolpuppet.app.profiles import CALIBRATION_DIR, load_profile
from toolpuppet.core.animator import Animator
from toolpuppet.core.bvh import BvhError, bvh_fk, parse_bvh
from toolpuppet.core.errors import ConfigError
from toolpuppet.core.mocap import find_roles, fit_tool_trajectory, mirror_actor, place_actor
from toolpuppet.core.motions import motion
from toolpuppet.core.rotations import quat_to_matrix
from toolpuppet.drivers.csv_source import read_trajectory

MOCAP = CALIBRATION_DIR / "mocap"
GOLF = MOCAP / "cmu_64_01_golf_swing.bvh"


def test_parser_agrees_with_bvhio_on_a_real_clip():
    bvhio = pytest.importorskip("bvhio")
    clip = read_bvh(GOLF)
    assert (clip.n_frames, len(clip.names), clip.motion.shape[1]) == (77, 31, 96)
    assert clip.frame_time == pytest.approx(1 / 30, rel=1e-4)
    wp, _, _ = bvh_fk(clip)
    root = bvhio.readAsHierarchy(str(GOLF))
    for k in (0, 38, 76):
        root.loadPose(k)
        for joint, *_ in root.layout():
            np.testing.assert_allclose(np.array(list(joint.PositionWorld)), wp[k, clip.index(joint.Name)], atol=1e-4)


def test_every_shipped_clip_imports_with_the_cmu_unit_and_y_up():
    for path in sorted(MOCAP.glob("*.bvh")):
        actor = place_actor(read_bvh(path), load_profile("bat"))
        assert actor.unit.startswith("CMU") and actor.up_axis == "+Y", path.name
        # the floor: the lower ankle stands at our ankle height on most frames
        low = np.minimum(actor.joints["l_ankle"][:, 2], actor.joints["r_ankle"][:, 2])
        assert abs(np.median(low) - load_profile("bat").skeleton.ankle_height) < 0.03, path.name


def _text(path=GOLF):
    return Path(path).read_text()


def test_refusals_name_the_file_line_and_joint(tmp_path):
    text = _text()
    head = text.split("MOTION")[0]
    lines = text.rstrip("\n").split("\n")
    short = "\n".join(lines[:-1] + [" ".join(lines[-1].split()[:-3])]) + "\n"
    cases = {
        "zero frames": (head + "MOTION\nFrames: 0\nFrame Time: 0.0333\n", "no frames"),
        "frame count off": (text.replace("Frames: 77", "Frames: 78"), "Frames: 78 but 77 frame lines"),
        "short frame": (short, "frame 76 has 93 values"),
        "bad number": (text.replace("OFFSET 2.53374 -6.96141", "OFFSET 2.53374 -6.9x141"), "joint LeftLeg: OFFSET y"),
        "bad channel": (text.replace("CHANNELS 3 Zrotation Yrotation Xrotation", "CHANNELS 3 Zrotation Yrot Xrotation", 1),
                        "joint LHipJoint: unknown channel 'Yrot'"),
        "truncated": (head[:len(head) // 2], "file ends"),
    }
    for what, (bad, needle) in cases.items():
        with pytest.raises(BvhError) as e:
            parse_bvh(bad, "take.bvh")
        msg = str(e.value)
        assert msg.startswith("take.bvh: ") and needle in msg and "\n" not in msg, (what, msg)
    with pytest.raises(BvhError, match=r"take.bvh: line 16: joint LeftLeg"):
        parse_bvh(text.replace("OFFSET 2.53374 -6.96141", "OFFSET 2.53374 -6.9x141"), "take.bvh")


def test_missing_joints_unknown_names_and_absurd_scale_are_refused_with_the_joint(tmp_path):
    prof = load_profile("bat")
    no_knee = parse_bvh(_text().replace("JOINT LeftLeg", "JOINT LeftShin2"), "a.bvh")
    with pytest.raises(BvhError, match=r"a.bvh: no joint for the l knee \(looked for LeftLeg"):
        place_actor(no_knee, prof)
    with pytest.raises(BvhError, match=r"a.bvh: joint Knee_L: the joint map gives l_knee = 'Knee_L'"):
        find_roles(no_knee.names, {"l_knee": "Knee_L"}, file="a.bvh")
    with pytest.raises(BvhError, match="unknown role 'elbow'"):
        find_roles(no_knee.names, {"elbow": "LeftForeArm"}, file="a.bvh")
    # an explicit map fixes the unknown name
    actor = place_actor(no_knee, prof, {"l_knee": "LeftShin2"})
    assert actor.joints["l_knee"].shape == (77, 3)

    tiny = _text()
    for line in {ln for ln in tiny.splitlines() if ln.strip().startswith("OFFSET")}:
        vals = [float(v) * 1e-4 for v in line.split()[1:]]
        tiny = tiny.replace(line, line.split("OFFSET")[0] + "OFFSET " + " ".join(f"{v:.9f}" for v in vals))
    with pytest.raises(BvhError, match=r"a.bvh: joint LeftUpLeg: absurd scale: thigh \+ shank is 0.001523"):
        place_actor(parse_bvh(tiny, "a.bvh"), prof)


def test_bad_file_writes_nothing_and_the_cli_says_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.bvh"
    bad.write_text(_text().replace("Frames: 77", "Frames: 0"))
    out = tmp_path / "out"
    assert main(["mocap", "import", str(bad), "--tool", "bat", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and str(bad) in err
    assert not out.exists()
    bad.write_bytes(b"\xff\xfe\x00HIERARCHY")
    with pytest.raises(BvhError, match="byte 0: not UTF-8"):
        read_bvh(bad)
    with pytest.raises(BvhError, match="file not found"):
        read_bvh(tmp_path / "none.bvh")


def test_names_by_convention_mixamo_unity_and_a_toml_map(tmp_path):
    cmu = read_bvh(GOLF)
    mixamo = ["mixamorig:" + n for n in cmu.names]
    assert find_roles(mixamo) == find_roles(cmu.names)
    unity = ["Hips", "LeftUpperLeg", "LeftLowerLeg", "LeftFoot", "LeftToes", "RightUpperLeg", "RightLowerLeg",
             "RightFoot", "RightToes", "Spine", "Chest", "Neck", "Head", "LeftShoulder", "LeftUpperArm",
             "LeftLowerArm", "LeftHand", "RightShoulder", "RightUpperArm", "RightLowerArm", "RightHand"]
    roles = find_roles(unity)
    assert unity[roles["l_shoulder"]] == "LeftUpperArm" and unity[roles["r_knee"]] == "RightLowerLeg"
    assert unity[roles["l_wrist"]] == "LeftHand" and unity[roles["neck"]] == "Neck"
    m = tmp_path / "map.toml"
    m.write_text('[joints]\nl_knee = "LeftShin2"\n')
    assert read_joint_map(m) == {"l_knee": "LeftShin2"}
    m.write_text('[joints]\nl_knee = 3\n')
    with pytest.raises(ConfigError, match="map.toml: joints.l_knee: must be a joint name"):
        read_joint_map(m)


@pytest.mark.parametrize("tool", ["hammer", "bat"])
def test_importing_our_own_export_recovers_joints_hands_and_the_tool(tool):
    prof = load_profile(tool)
    t = np.arange(0, 2, 1 / 30)
    pos, quat = motion(prof.motions[0])(t)
    pose = Animator(prof).animate(pos, quat, t)
    # exported in centimetres, Y up, facing +Z: the importer must detect all three
    actor = place_actor(parse_bvh(bvh_text(prof.skeleton, pose.positions, pose.local_matrices, 30.0, units="cm")),
                        prof)
    assert actor.unit == "cm" and actor.up_axis == "+Y" and actor.scale == pytest.approx(0.01)
    c, s = np.cos(-actor.heading), np.sin(-actor.heading)
    turn = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    mid = np.r_[prof.ankles[:, :2].mean(axis=0), 0.0]
    names = prof.skeleton.names
    for role, p in actor.joints.items():
        np.testing.assert_allclose(p, (pose.positions[:, names.index(role)] - mid) @ turn.T + mid, atol=1e-6)
    for side in prof.hands:
        hand = names.index(side[0] + "_hand")
        np.testing.assert_allclose(actor.hands[side], (pose.positions[:, hand] - mid) @ turn.T + mid, atol=1e-6)
        np.testing.assert_allclose(actor.hand_rot[side], turn @ pose.world_matrices[:, hand], atol=1e-6)
    np.testing.assert_allclose(actor.head_forward, (turn @ pose.world_matrices[:, names.index("head")])[:, :, 0],
                               atol=1e-6)
    p, q, resid, _ = fit_tool_trajectory(prof, actor.hands, actor.hand_rot)
    np.testing.assert_allclose(p, (pos - mid) @ turn.T + mid, atol=1e-6)
    np.testing.assert_allclose(quat_to_matrix(q), turn @ quat_to_matrix(quat), atol=1e-6)
    assert resid.max() < 1e-6


def test_the_real_hands_do_not_depend_on_where_the_actor_stands_in_the_file():
    """Placement moves every point of the actor alike, End Sites (the fingertips the grip point is
    aimed along) included: the same clip 3 m further along the file's x gives the same hands (they
    were up to 17 cm off, aimed from the wrist toward the file's origin)."""
    clip = read_bvh(MOCAP / "cmu_143_28_sweeping_push_broom.bvh")
    root_x = clip.channels[0].index("Xposition")
    moved = dataclasses.replace(clip, motion=clip.motion + np.eye(clip.motion.shape[1])[root_x] * 3.0 / 0.0254 * 0.45)
    prof = load_profile("broom")
    a, b = place_actor(clip, prof), place_actor(moved, prof)
    for side in ("left", "right"):
        np.testing.assert_allclose(b.hands[side], a.hands[side], atol=1e-9)
        reach = np.linalg.norm(a.hands[side] - a.joints[side[0] + "_wrist"], axis=-1)
        np.testing.assert_allclose(reach, prof.skeleton.length(side[0] + "_hand"))


def test_a_walking_actor_is_taken_relative_to_his_stance():
    """The push-broom actor walks 0.44 m: he is taken where the avatar stands (his stance's travel
    out, his posture unchanged); an actor whose feet stay, or only pivot (the golfer's back foot
    rolls 19 cm), is placed as he stands."""
    path = MOCAP / "cmu_143_28_sweeping_push_broom.bvh"
    prof = load_profile("broom")
    actor = place_actor(read_bvh(path), prof)
    assert np.linalg.norm(actor.travel[-1, :2]) > 0.4 and np.all(actor.travel[:, 2] == 0)
    feet = 0.5 * (actor.joints["l_ankle"] + actor.joints["r_ankle"])[:, :2]
    assert np.abs(feet - prof.ankles[:, :2].mean(axis=0)).max() < 0.12
    world = {r: p + actor.travel for r, p in actor.joints.items()}
    for k, v in actor.posture().items():
        np.testing.assert_allclose(v, dataclasses.replace(actor, joints=world).posture()[k], atol=1e-9)
    assert "walks: his stance travels 0.44 m" in "\n".join(describe(import_mocap(path, prof)))
    for other in ("cmu_64_01_golf_swing.bvh", "cmu_80_05_digging.bvh", "cmu_143_27_washing_window.bvh"):
        assert place_actor(read_bvh(MOCAP / other), prof).travel is None


def test_two_hands_further_apart_than_the_grips_are_met_by_least_squares():
    prof = load_profile("bat")
    rng = np.random.default_rng(2)
    n = 20
    hands = {"left": rng.normal(0, 0.2, (n, 3)) + [0.5, 0, 1.0]}
    hands["right"] = hands["left"] + [0.0, 0.0, 0.2]                     # 20 cm apart, grips 8 cm
    rot = {s: np.broadcast_to(np.eye(3), (n, 3, 3)) for s in hands}
    p, q, resid, _ = fit_tool_trajectory(prof, hands, rot, rot_weight=1e-6)
    # the grips' line lies along the hands' line, centred: each grip misses by half the difference
    np.testing.assert_allclose(resid, 0.06, atol=1e-3)


def test_import_and_write_a_take(tmp_path):
    take = import_mocap(GOLF, "bat")
    summary = "\n".join(describe(take))
    assert "unit CMU unit" in summary and "up +Y" in summary
    assert "real hands 132–267 mm apart (median 170); the profile's grips 80 mm" in summary
    assert set(take.blend) == {"L", "F"} and take.tool_pos.shape == (77, 3)
    # the golfer's pelvis and shoulders turn through the swing: the shoulders further (the twist)
    assert np.degrees(np.ptp(take.posture["pelvis_yaw"])) > 100
    assert np.degrees(np.ptp(take.posture["chest_yaw"])) > np.degrees(np.ptp(take.posture["pelvis_yaw"]))
    npz, csv = write_take(take, tmp_path / "out")
    with np.load(npz, allow_pickle=False) as z:
        np.testing.assert_allclose(z["tool_pos"], take.tool_pos)
        np.testing.assert_allclose(z["posture_twist"], take.posture["twist"])
    traj = read_trajectory(str(csv))
    np.testing.assert_allclose(traj.pos, take.tool_pos, atol=1e-5)
    np.testing.assert_allclose(traj.t, take.t, atol=1e-6)
    assert traj.valid.all()


def test_a_mirrored_actor_is_the_mirror_image_with_sides_swapped():
    prof = load_profile("bat")
    actor = place_actor(read_bvh(GOLF), prof)
    m = mirror_actor(actor, prof)
    cy = prof.ankles[:, 1].mean()
    np.testing.assert_allclose(m.joints["r_wrist"], actor.joints["l_wrist"] * [1, -1, 1] + [0, 2 * cy, 0])
    np.testing.assert_allclose(m.hands["right"][:, 1], 2 * cy - actor.hands["left"][:, 1])
    assert all(np.linalg.det(r).min() > 0.999 for r in m.hand_rot.values())
    a, b = actor.posture(), m.posture()
    for k in ("pelvis_yaw", "chest_yaw", "twist", "side_bend", "pelvis_shift_y"):
        np.testing.assert_allclose(b[k], -a[k], atol=1e-9, err_msg=k)
    for k in ("forward_bend", "pelvis_shift_x", "pelvis_drop"):
        np.testing.assert_allclose(b[k], a[k], atol=1e-9, err_msg=k)
    np.testing.assert_allclose(b["knee_l"], a["knee_r"], atol=1e-9)
    assert m.mirrored and not mirror_actor(m, prof).mirrored
    # the rag wiped by the right hand of a mirrored left-handed wiper: the grip sits on that hand
    rag = load_profile("rag")
    washer = mirror_actor(place_actor(read_bvh(MOCAP / "cmu_143_27_washing_window.bvh"), rag), rag)
    resid = fit_tool_trajectory(rag, washer.hands, washer.hand_rot).residual
    assert resid.max() < 1e-9


def test_a_take_is_written_whole_or_not_at_all(tmp_path, monkeypatch):
    import toolpuppet.app.mocap as mocap_app
    take = import_mocap(MOCAP / "cmu_62_08_hammering_nail.bvh", "hammer")

    def full(path, text):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(mocap_app, "atomic_write_text", full)
    with pytest.raises(OSError):
        write_take(take, tmp_path)
    assert list(tmp_path.iterdir()) == []
