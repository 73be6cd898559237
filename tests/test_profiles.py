"""Tool profiles: every shipped one loads; a bad file is refused with file, key and reason."""

import shutil
from pathlib import Path

import numpy as np
import pytest

from toolpuppet.app.profiles import CALIBRATION_DIR, SHIPPED_TOOLS, load_profile, profile_names
from toolpuppet.core.errors import ConfigError
from toolpuppet.core.learned_map import LearnedMap
from toolpuppet.core.posture_map import FunctionMap, JoinedMap, TableMap


def test_shipped_profiles_load_with_their_mapping_kinds():
    assert set(profile_names()) == set(SHIPPED_TOOLS) | {"bat_patent", "rag_patent"}
    assert all(load_profile(n).tool.kind == n for n in SHIPPED_TOOLS)
    kinds = {n: type(load_profile(n).posture) for n in profile_names()}
    assert kinds["drill"] is TableMap
    assert kinds["bat_patent"] is FunctionMap and kinds["rag_patent"] is FunctionMap and kinds["bat"] is TableMap
    assert kinds["hammer"] is JoinedMap and [type(m) for m in load_profile("hammer").posture.maps] == [LearnedMap, TableMap]
    assert load_profile("bat").hands == ("left", "right")
    assert load_profile("hammer").hands == ("right",)


def test_patent_formulas_in_the_reference_profiles():
    bat = load_profile("bat_patent")
    L = np.array([0.0, 0.3, 1.2])
    out = bat.posture({"L": L})
    np.testing.assert_array_equal(out["twist"], 2 * np.arctan(L))
    np.testing.assert_array_equal(out["offset"], (1 / 10) * (L / bat.constants["L0"]))
    rag = load_profile("rag_patent")
    X, Z = np.array([-0.2, 0.1]), np.array([0.3, -0.4])
    c = rag.constants
    out = rag.posture({"X": X, "Z": Z})
    np.testing.assert_array_equal(out["side_bend"], c["k"] * X)
    np.testing.assert_array_equal(out["squat"], c["m"] * Z - c["n"] * X)


def test_tool_argument_takes_a_path_too(tmp_path):
    path = tmp_path / "mydrill.toml"
    shutil.copy(CALIBRATION_DIR / "drill.toml", path)
    assert load_profile(str(path)).name == "drill"
    with pytest.raises(ConfigError, match="no tool profile named 'chainsaw'.*drill"):
        load_profile("chainsaw")


def _edit(tmp_path: Path, old: str, new: str, name: str = "drill") -> Path:
    text = (CALIBRATION_DIR / f"{name}.toml").read_text()
    assert old in text, old
    path = tmp_path / f"{name}.toml"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize("old, new, key, reason", [
    ('kind = "drill"', 'kind = "chainsaw"', "tool.kind", "not one of"),
    ("length = 0.30", 'length = "long"', "tool.length", "finite number"),
    ("length = 0.30", "length = 9.0", "tool.length", "outside"),
    ("contact = [0.26, 0.0, 0.09]", "contact = [0.26, 0.0]", "tool.contact", "3 finite numbers"),
    ("[stance]", "[stance]\ncolour = 3", "stance.colour", "unknown key"),
    ('param = "bend"', 'param = "lean"', "upper.param", "not an output"),
    ('poses = ["stand", "squat"]', 'poses = ["stand", "crouch"]', "lower.poses", "not defined"),
    ("range = [0.0, 1.0]", "range = [1.0, 0.0]", "lower.range", "max > min"),
    ("schema = 1", "schema = 7", "schema", "newer"),
    ('inputs = ["Z"]', 'inputs = ["Q"]', "posture.inputs", "not a blend parameter"),
    ("bend  = [0.80, 0.62, 0.40, 0.10, -0.30]", "bend  = [0.80, 0.62]", "posture.table", ""),
])
def test_malformed_profile_names_file_key_and_reason(tmp_path, old, new, key, reason):
    path = _edit(tmp_path, old, new)
    with pytest.raises(ConfigError) as e:
        load_profile(str(path))
    assert e.value.file == str(path)
    assert e.value.key.startswith(key), e.value
    assert reason in e.value.reason
    assert str(path) in str(e.value) and key in str(e.value)


def test_hammer_trunk_follows_the_actor_at_his_height_and_rises_for_a_higher_nail():
    """The learned part holds the fitted bend outside the clip's heights (its inputs are clamped);
    the joined table still straightens the halves for a higher nail and bends them for a lower one."""
    hammer = load_profile("hammer")
    z = np.array([0.8, 1.0, 1.3])
    out = hammer.posture({"Z": z})
    assert np.all(np.diff(out["bend"]) < -0.1) and np.all(np.diff(out["squat"]) <= 0)
    assert np.degrees(out["forward_bend"]).min() > 10 and np.ptp(out["forward_bend"]) < np.radians(1)
    one = hammer.posture.call_floats({"Z": 1.3})
    assert one == pytest.approx({k: v[-1] for k, v in out.items()}, abs=1e-12)


def test_the_spade_leans_over_its_sinking_blade():
    """spade_dig thrusts the blade down well under the sink and lifts it over 0.9 m, the hands on
    the grips, the trunk bending over it; the fitted map bends the trunk forward and sits the hips
    back the deeper the blade sinks, as the real digger's did, no further once the blade is in the
    ground, and keeps one posture while the blade is carried high."""
    from toolpuppet.core.animator import Animator
    from toolpuppet.core.motions import motion
    from toolpuppet.core.naturalness import avatar_posture

    spade = load_profile("spade")
    mo = motion("spade_dig")
    t = np.arange(int(round(mo.period * 60))) / 60
    pose = Animator(spade).animate(*mo(t), t)
    assert pose.contact[:, 2].min() < 0.4 and pose.contact[:, 2].max() > 0.9
    assert all(e.max() <= 1e-3 for e in pose.hand_pos_err.values())
    assert avatar_posture(pose)["forward_bend"].max() > np.radians(30)
    sinking = spade.posture({"B": np.array([0.0, 0.3, 0.6])})
    assert np.all(np.diff(sinking["forward_bend"]) < -np.radians(10))
    assert np.all(np.diff(sinking["pelvis_shift_x"]) > 0.02)
    assert np.radians(40) < sinking["forward_bend"][0] < np.radians(75)      # leaning over it, not folded
    in_ground = spade.posture({"B": np.array([0.0, -0.1, -0.3])})
    assert np.ptp(in_ground["forward_bend"]) == 0.0
    high = spade.posture({"B": np.array([1.2, 1.6, 2.2])})
    assert np.ptp(high["forward_bend"]) < np.radians(1) and np.ptp(high["pelvis_shift_x"]) < 0.002


@pytest.mark.parametrize("old, new, key, reason", [
    ('plus = "table"', 'plus = "spline"', "posture.learned.plus", "not one of"),
    ('plus = "table"', 'plus = "function"', "posture.function", "missing"),
    ("squat = [", "forward_bend = [0.1, 0.1, 0.1, 0.1, 0.1]\nsquat = [", "posture.table.forward_bend",
     "learned model too"),
    ("nodes = [0.55, 0.75, 0.95, 1.15, 1.35]", "nodes = [0.55, 0.75, 0.95]", "posture.table.bend", "nodes need"),
])
def test_malformed_joined_map_names_its_key(tmp_path, old, new, key, reason):
    shutil.copy(CALIBRATION_DIR / "hammer_posture.npz", tmp_path)
    path = _edit(tmp_path, old, new, name="hammer")
    with pytest.raises(ConfigError) as e:
        load_profile(str(path))
    assert e.value.file == str(path) and e.value.key == key and reason in e.value.reason, e.value


def test_missing_key_and_bad_toml(tmp_path):
    path = _edit(tmp_path, 'name = "drill"\n', "")
    with pytest.raises(ConfigError, match="name: missing required key"):
        load_profile(str(path))
    path = _edit(tmp_path, "[work]", "[work")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_profile(str(path))


def test_bad_function_expression_is_refused_with_its_key(tmp_path):
    path = _edit(tmp_path, 'twist = "2*atan(L)"', 'twist = "__import__(\'os\')"', name="bat_patent")
    with pytest.raises(ConfigError) as e:
        load_profile(str(path))
    assert e.value.key.startswith("posture.function.twist")


def test_optional_imu_table_is_validated(tmp_path):
    path = _edit(tmp_path, "[work]", "[imu]\npivot_world = [0.3, -0.2, 1.0]\nmount_rpy_deg = [0, 90, 0]\n\n[work]")
    assert load_profile(str(path)).extras["imu"] == {"pivot_world": [0.3, -0.2, 1.0], "mount_rpy_deg": [0.0, 90.0, 0.0]}
    path = _edit(tmp_path, "[work]", "[imu]\nmount_rpy_deg = [0, 90]\n\n[work]")
    with pytest.raises(ConfigError, match="imu.mount_rpy_deg"):
        load_profile(str(path))


def test_the_rag_is_wiped_with_the_palm_on_the_wall():
    """#13 item 6: the rag's grip holds the palm (the right hand's +y) toward the wall (+X), within
    50 deg of its normal on every frame of rag_wipe; the old grip had the palm facing sideways,
    97 deg off."""
    from toolpuppet.core.grip import hand_pose
    from toolpuppet.core.motions import motion
    from toolpuppet.core.rotations import quat_to_matrix
    t = np.arange(0, 24, 0.05)
    pos, quat = motion("rag_wipe")(t)
    for name in ("rag", "rag_patent"):
        _, hq = hand_pose(pos, quat, load_profile(name).grips["right"])
        r = quat_to_matrix(hq)
        palm_off = np.degrees(np.arccos(np.clip(r[:, 0, 1], -1, 1)))
        assert palm_off.max() < 50.0, name
