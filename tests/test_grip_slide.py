"""Sliding grips: a hand that moves along the handle (the axe's top hand), as a posture output the
profile's map drives, in the live frame and the batch, in the import's tool fit and in the fit of
the map; a malformed slide is refused naming the file and key."""

import re
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from toolpuppet.app.cli import main
from toolpuppet.app.mocap import describe, import_mocap, write_take
from toolpuppet.app.profiles import CALIBRATION_DIR, load_profile
from toolpuppet.core.animator import Animator
from toolpuppet.core.errors import ConfigError
from toolpuppet.core.grip import hand_pose, tool_point
from toolpuppet.core.mocap import fit_tool_trajectory
from toolpuppet.core.motions import motion
from toolpuppet.core.rotations import quat_from_rotvec, quat_to_matrix

CHOP = CALIBRATION_DIR / "mocap" / "cmu_79_01_chopping_wood.bvh"
X = np.array([1.0, 0.0, 0.0])


def _axe(tmp_path: Path, old: str = "", new: str = "") -> Path:
    """A copy of the shipped axe (its learned model beside it), `old` replaced by `new`."""
    text = (CALIBRATION_DIR / "axe.toml").read_text()
    assert old in text, old
    shutil.copy(CALIBRATION_DIR / "axe_posture.npz", tmp_path)
    path = tmp_path / "axe.toml"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize("new, key, reason", [
    ("slide = [0.40]", "grip.right.slide", "2 finite numbers"),
    ("slide = [0.40, -0.10]", "grip.right.slide", "min < max"),
    ("slide = [0.05, 0.40]", "grip.right.slide", "must contain 0"),
    ("slide = [-0.10, 4.0]", "grip.right.slide", "implausible"),
    ('slide = "along"', "grip.right.slide", "2 finite numbers"),
    ("", "posture.outputs", "declares no slide"),
])
def test_a_malformed_slide_names_file_key_and_reason(tmp_path, new, key, reason):
    path = _axe(tmp_path, "slide = [-0.10, 0.40]", new)
    with pytest.raises(ConfigError) as e:
        load_profile(path)
    assert e.value.file == str(path) and e.value.key == key and reason in e.value.reason, e.value


def test_the_slide_moves_the_hand_target_along_the_handle_in_both_paths():
    """The axe's top hand: its target is the tool point at position + s x̂ for the posture's slide s
    (clamped to the grip's range), the hand reaches it, and the live frame gives what the batch does."""
    axe = load_profile("axe")
    t = np.arange(144) / 60
    pos, quat = motion("axe_chop")(t)
    batch = Animator(axe).animate(pos, quat, t)
    s = batch.posture["grip_slide_r"]
    assert np.ptp(s) > 0.08                      # the hand runs along the handle through the chop
    want = tool_point(pos, quat, axe.grips["right"].position + s[:, None] * X)
    np.testing.assert_allclose(batch.hand_targets["right"][0], want, atol=1e-12)
    np.testing.assert_allclose(batch.hand_targets["left"][0], tool_point(pos, quat, axe.grips["left"].position),
                               atol=1e-12)
    assert max(e.max() for e in batch.hand_pos_err.values()) <= 1e-3
    live = Animator(axe)
    for i in range(len(t)):
        one = live.animate(pos[i], quat[i], t[i])
        assert one.posture["grip_slide_r"][0] == pytest.approx(s[i], abs=1e-9)
        np.testing.assert_allclose(one.hand_targets["right"][0][0], want[i], atol=1e-9)
        assert one.hand_pos_err["right"][0] <= 1e-3


def test_the_slide_is_clamped_to_the_grips_range(tmp_path):
    prof = load_profile(_axe(tmp_path, 'grip_slide_r = "slide_r + slide_r_z * Z"', 'grip_slide_r = "5 + 0 * Z"'))
    t = np.arange(20) / 60
    pos, quat = motion("axe_chop")(t)
    for pose in (Animator(prof).animate(pos, quat, t), Animator(prof).animate(pos[0], quat[0], t[0])):
        n = len(pose)
        np.testing.assert_array_equal(pose.posture["grip_slide_r"], np.full(n, 0.40))
        np.testing.assert_allclose(pose.hand_targets["right"][0],
                                   tool_point(pos[:n], quat[:n], prof.grips["right"].position + 0.40 * X), atol=1e-9)


def _synthetic_take(prof, slide, n=60):
    """A wandering tool trajectory and the hands its grips put on it, the right hand at `slide` (n,)."""
    rng = np.random.default_rng(3)
    pos = np.cumsum(rng.normal(0, 0.01, (n, 3)), axis=0) + [0.4, -0.2, 1.0]
    quat = quat_from_rotvec(np.cumsum(rng.normal(0, 0.05, (n, 3)), axis=0) + [0.3, -1.2, 0.4])
    hands, rot = {}, {}
    for side in prof.hands:
        p, q = hand_pose(pos, quat, prof.grips[side], slide if side == "right" else 0.0)
        hands[side], rot[side] = p, quat_to_matrix(q)
    return pos, quat, hands, rot


def test_the_import_recovers_a_known_slide():
    axe = load_profile("axe")
    slide = 0.15 * np.sin(np.linspace(0, 3, 60)) + 0.05
    pos, quat, hands, rot = _synthetic_take(axe, slide)
    fit = fit_tool_trajectory(axe, hands, rot)
    np.testing.assert_allclose(fit.slide[:, 1], slide, atol=1e-6)
    np.testing.assert_allclose(fit.slide[:, 0], 0.0)               # the knob hand does not slide
    np.testing.assert_allclose(fit.pos, pos, atol=1e-6)
    np.testing.assert_allclose(np.abs(np.sum(fit.quat * quat, axis=-1)), 1.0, atol=1e-9)
    assert fit.residual.max() < 1e-6
    # a rigid grip cannot follow: the old fit's residual is what the slide explains
    rigid = replace(axe, grips={s: replace(g, slide=None) for s, g in axe.grips.items()})
    assert np.median(fit_tool_trajectory(rigid, hands, rot).residual) > 0.02
    # beyond the grip's range the hand stops at its end, and the residual says by how much
    far = np.full(60, 0.55)
    _, _, hands, rot = _synthetic_take(axe, far)
    fit = fit_tool_trajectory(axe, hands, rot)
    np.testing.assert_allclose(fit.slide[:, 1], 0.40)
    assert 0.05 < np.median(fit.residual) < 0.15


def test_two_sliding_hands_settle_nearest_their_grips():
    """Where both hands slide, the tool could shift along its axis under them: the fit keeps the
    hands nearest their grips' positions (the slides' sum zero for hands moved apart evenly)."""
    axe = load_profile("axe")
    both = replace(axe, grips={s: replace(g, slide=(-0.2, 0.4)) for s, g in axe.grips.items()})
    pos, quat, hands, rot = _synthetic_take(both, np.full(60, 0.1))
    fit = fit_tool_trajectory(both, hands, rot)
    assert fit.residual.max() < 1e-4
    np.testing.assert_allclose(fit.slide, [[-0.05, 0.05]] * 60, atol=1e-4)


def test_mocap_import_prints_the_residual_and_the_take_carries_the_slides(tmp_path):
    take = import_mocap(CHOP, "axe")
    summary = "\n".join(describe(take))
    assert "grips off the real hands median left" in summary and "sliding" in summary and "(max " in summary
    assert "grip_slide_r" in summary
    # the chopper's top hand runs 10 cm up the handle with the axe over his shoulder, down by the block
    s = take.posture["grip_slide_r"]
    assert s.max() > 0.08 and s.min() < -0.03
    assert np.median(take.grip_residual) < 0.01
    npz, _ = write_take(take, tmp_path)
    with np.load(npz, allow_pickle=False) as z:
        np.testing.assert_array_equal(z["grip_slide"][:, 1], s)
        np.testing.assert_array_equal(z["posture_grip_slide_r"], s)


def test_calibrate_fits_the_slide_beside_the_learned_map_and_leaves_it_as_it_is(tmp_path, capsys):
    """`--outputs grip_slide_r,pelvis_yaw` fits the joined function's constants (the shipped ones,
    again) and records the split apart; the learned model's file is not touched."""
    path = _axe(tmp_path)
    consts = ("slide_r", "slide_r_z", "yaw_0", "yaw_hy")
    path.write_text(re.sub(r"(?m)^(slide_r|slide_r_z|yaw_0|yaw_hy) = .*$", r"\1 = 0.0", path.read_text()))
    model = (tmp_path / "axe_posture.npz").read_bytes()
    assert main(["calibrate", "posture", "--tool", str(path), "--from-bvh", str(CHOP), "--outputs",
                 "grip_slide_r,pelvis_yaw"]) == 0
    out = capsys.readouterr().out
    assert "function map's constants" in out and "grip_slide_r    mm" in out
    prof, shipped = load_profile(path), load_profile("axe")
    for c in consts:
        assert prof.constants[c] == pytest.approx(shipped.constants[c], rel=1e-4), c
    assert prof.constants["slide_r_z"] > 0.05          # the hand rises up the handle with the blade
    assert prof.constants["yaw_hy"] > 0.0              # the pelvis turns toward the hands' side
    assert (tmp_path / "axe_posture.npz").read_bytes() == model
    prov = prof.extras["provenance"]
    assert "frames 52-73 of 74" in prov["posture_plus"]["note"] and "grip_slide_r" in prov["posture_plus"]["method"]
    assert prov["posture"] == shipped.extras["provenance"]["posture"]


def test_a_table_fits_the_slide_as_one_more_column(tmp_path, capsys):
    """The spade's lower hand made to slide: `calibrate posture --table` fits its slide over the hands'
    height beside the trunk's columns, and the fitted table moves the hand as the digger's moves."""
    text = (CALIBRATION_DIR / "spade.toml").read_text()
    head = text.index("\n", text.index("[grip.left]")) + 1
    path = tmp_path / "spade.toml"
    path.write_text(text[:head] + "slide = [-0.15, 0.50]\n" + text[head:])
    dig = CALIBRATION_DIR / "mocap" / "cmu_80_05_digging.bvh"
    assert main(["calibrate", "posture", "--tool", str(path), "--from-bvh", str(dig), "--table", "3",
                 "--outputs", "forward_bend,grip_slide_l"]) == 0
    assert "grip_slide_l    mm" in capsys.readouterr().out
    prof = load_profile(path)
    assert prof.posture.outputs == ("forward_bend", "grip_slide_l")
    take = import_mocap(dig, prof)
    fitted = take.posture["grip_slide_l"][:40]
    assert np.ptp(fitted) > 0.05                        # he slides it along the shaft
    pose = take.avatar
    s = pose.posture["grip_slide_l"]
    np.testing.assert_allclose(pose.hand_targets["left"][0],
                               tool_point(pose.tool_pos, pose.tool_quat, prof.grips["left"].position + s[:, None] * X),
                               atol=1e-12)
    assert np.corrcoef(s[:40], fitted)[0, 1] > 0.6     # the map's slide follows his (0.75)


def test_the_naturalness_table_shows_the_slide_against_the_actors():
    from toolpuppet.app.naturalness import score_take
    from toolpuppet.core.mocap_fit import held_out_frames

    nat = score_take(import_mocap(CHOP, "axe"), held_out_frames(74))
    row = nat.rows["blend+IK"]["grip_slide_r"]
    assert row["actor_hi"] - row["actor_lo"] > 0.1 and row["corr"] > 0.5
    assert nat.rows["IK-only"]["grip_slide_r"]["lo"] == nat.rows["IK-only"]["grip_slide_r"]["hi"] == 0.0
    assert "grip_slide_r    mm" in nat.table()


def test_a_joined_function_is_fitted_whole_or_not_at_all(tmp_path, capsys):
    """Naming the slide with a learned output (a knee) mixes the two maps: refused, nothing written."""
    path = _axe(tmp_path)
    before = path.read_bytes()
    assert main(["calibrate", "posture", "--tool", str(path), "--from-bvh", str(CHOP),
                 "--outputs", "knee_l,grip_slide_r"]) == 2
    assert "'grip_slide_r' is authored in the profile" in capsys.readouterr().out
    assert path.read_bytes() == before
