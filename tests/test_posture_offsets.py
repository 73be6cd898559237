"""The posture vocabulary driven by a profile (core.posture_offsets): what the map asks for is what
core.posture_measure reads back on the avatar, on the live and the batch path alike."""

import numpy as np
import pytest

from toolpuppet.app.profiles import CALIBRATION_DIR, read_toml
from toolpuppet.core.animator import Animator
from toolpuppet.core.errors import ConfigError
from toolpuppet.core.motions import motion
from toolpuppet.core.posture_measure import ANGLES, measure_posture, roles_of
from toolpuppet.core.profile import profile_from_dict

POSES = read_toml(CALIBRATION_DIR / "base_poses.toml")["poses"]


def vocabulary_profile(function: dict, **extra):
    """The patent's bat profile with neutral base poses and a function map giving `function` (name
    → an expression over L) besides its blend parameters."""
    data = read_toml(CALIBRATION_DIR / "bat_patent.toml")
    data["posture"]["function"] = {"twist": "0*L", "offset": "0*L", **function}
    data["upper"] = {"param": "twist", "range": [-1, 1], "poses": ["stand", "stand"]}
    data["lower"] = {"param": "offset", "range": [-1, 1], "poses": ["stand", "stand"]}
    data.update(extra)
    return profile_from_dict(data, base_poses=POSES, base_dir=CALIBRATION_DIR)


def measured(pose):
    return measure_posture(roles_of(pose.skeleton.names, pose.positions))


@pytest.mark.parametrize("seed", range(6))
def test_what_the_map_asks_is_what_the_avatar_shows(seed):
    rng = np.random.default_rng(seed)
    ask = {"pelvis_yaw": rng.uniform(-0.5, 0.5), "forward_bend": rng.uniform(-0.15, 0.5),
           "side_bend": rng.uniform(-0.25, 0.25), "pelvis_shift_x": rng.uniform(-0.08, 0.08),
           "pelvis_shift_y": rng.uniform(-0.08, 0.08), "pelvis_drop": rng.uniform(0.0, 0.08)}
    ask["chest_yaw"] = ask["pelvis_yaw"] + rng.uniform(-0.6, 0.6)
    prof = vocabulary_profile({k: f"{v!r} + 0*L" for k, v in ask.items()})
    t = np.arange(3) / 60
    pos, quat = motion("bat_swing")(t)
    got = measured(Animator(prof).animate(pos, quat, t))
    for k, v in ask.items():
        tol = np.radians(1.5 if k == "chest_yaw" else 0.5) if k in ANGLES else 1e-3
        np.testing.assert_allclose(got[k], v, atol=tol, err_msg=k)


def test_knees_set_the_pelvis_height_with_the_feet_planted():
    prof = vocabulary_profile({"knee_l": "0.6 + 0*L", "knee_r": "0.4 + 0*L", "pelvis_shift_x": "0.03 + 0*L"})
    t = np.arange(3) / 60
    pos, quat = motion("bat_swing")(t)
    pose = Animator(prof).animate(pos, quat, t)
    got = measured(pose)
    np.testing.assert_allclose(0.5 * (got["knee_l"] + got["knee_r"]), 0.5, atol=np.radians(1.0))
    for k, side in enumerate("lr"):
        np.testing.assert_allclose(pose.position(side + "_ankle"), np.broadcast_to(prof.ankles[k], (3, 3)), atol=1e-9)
    # straight knees: the pelvis as high as the stance lets it (the legs at 0.995 of their length)
    straight = measured(Animator(vocabulary_profile({"knee_l": "0 + 0*L"})).animate(pos, quat, t))
    high = measured(Animator(vocabulary_profile({"pelvis_drop": "0 + 0*L"})).animate(pos, quat, t))
    np.testing.assert_allclose(straight["pelvis_drop"], high["pelvis_drop"], atol=1e-9)
    assert np.all(straight["knee_l"] < np.radians(12.0))


def test_head_follows_the_contact_point_by_its_share():
    prof = vocabulary_profile({"chest_yaw": "-0.5 + 0*L", "head_follow": "0.5 + 0*L"})
    t = np.arange(3) / 60
    pos, quat = motion("bat_swing")(t)
    pose = Animator(prof).animate(pos, quat, t)
    head = pose.skeleton.index("head")
    got = measure_posture(roles_of(pose.skeleton.names, pose.positions), head_forward=pose.world_matrices[:, head, :, 0],
                          head=pose.positions[:, pose.skeleton.index("neck")], target=pose.contact)
    np.testing.assert_allclose(got["head_follow"], 0.5, atol=1e-6)
    still = Animator(vocabulary_profile({"chest_yaw": "-0.5 + 0*L"})).animate(pos, quat, t)
    np.testing.assert_allclose(still.world_matrices[:, head], still.world_matrices[:, pose.skeleton.index("spine3")],
                               atol=1e-12)


def test_live_frames_equal_the_batch_with_the_vocabulary():
    prof = vocabulary_profile({"pelvis_yaw": "0.3*L", "chest_yaw": "0.8*L - 0.2", "forward_bend": "0.2 + 0.1*L",
                               "side_bend": "0.1*L", "pelvis_shift_x": "0.05*L", "knee_l": "0.3 + 0.2*L",
                               "knee_r": "0.4", "head_follow": "0.7 + 0*L"})
    t = np.arange(20) / 60
    pos, quat = motion("bat_swing")(t)
    batch = Animator(prof).animate(pos, quat, t)
    live = Animator(prof)
    skel = prof.skeleton
    trunk = skel.indices(["pelvis", "spine1", "spine2", "spine3", "neck", "head", "l_clavicle", "r_clavicle"])
    legs = skel.indices([s + j for s in "lr" for j in ("_hip", "_knee", "_ankle", "_toe")])
    for i in range(len(t)):
        one = live.animate(pos[i], quat[i], t[i])
        np.testing.assert_allclose(one.local_matrices[0, trunk], batch.local_matrices[i, trunk], atol=1e-9)
        np.testing.assert_allclose(one.positions[0, legs], batch.positions[i, legs], atol=1e-9)


def test_a_vocabulary_name_that_is_a_halfs_blend_parameter_only_blends():
    """The patent's rag map gives side_bend, its [upper] blend parameter: it blends the base poses
    and is no offset besides (the patent's profiles animate as before the vocabulary)."""
    from toolpuppet.app.profiles import load_profile
    assert not Animator(load_profile("rag_patent")).offsets
    prof = vocabulary_profile({"side_bend": "0.2 + 0*L"})
    assert Animator(prof).offsets.names == {"side_bend"}


def test_shares_are_read_and_bad_ones_named():
    weights = {"forward_bend": {"pelvis": 0.0}}
    prof = vocabulary_profile({"forward_bend": "0.3 + 0*L"}, posture_weights=weights)
    t = np.zeros(1)
    pos, quat = motion("bat_swing")(t)
    pose = Animator(prof).animate(pos, quat, t)
    np.testing.assert_allclose(pose.local_matrices[0, 0], np.eye(3), atol=1e-12)     # no hip flexion asked
    np.testing.assert_allclose(measured(pose)["forward_bend"], 0.3, atol=np.radians(1.0))
    for bad, key in (({"forward_bend": {"knee": 0.5}}, "posture_weights.forward_bend.knee"),
                     ({"twist": {"spine1": 2.0}}, "posture_weights.twist.spine1"),
                     ({"lean": {}}, "posture_weights.lean")):
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            vocabulary_profile({"forward_bend": "0*L"}, posture_weights=bad)
