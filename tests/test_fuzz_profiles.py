"""Hostile profiles and model files: each is refused with one line naming the file and the key, or
loads and animates without a RuntimeWarning -- never a traceback, a hang or unbounded memory.

The named cases are the ones issue #14 found; the hypothesis tests replace any value of a shipped
profile with any TOML value, and feed random bytes to the TOML reader.
"""

import os
import subprocess
import sys
import tempfile
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
import tomli_w
import tomllib
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from toolpuppet.app.profiles import CALIBRATION_DIR, SHIPPED_TOOLS, load_profile
from toolpuppet.core.animator import Animator
from toolpuppet.core.config_reader import parse_toml
from toolpuppet.core.errors import ConfigError, ToolpuppetError
from toolpuppet.core.learned_map import LearnedMap
from toolpuppet.core.motions import motion

from subprocess_limits import run_limited


def _text(name: str) -> str:
    return (CALIBRATION_DIR / f"{name}.toml").read_text()


def _with(name: str, old: str | None, new: str) -> str:
    """The shipped profile `name` with `old` replaced by `new` (appended when `old` is None)."""
    text = _text(name)
    if old is None:
        return f"{text}\n{new}\n"
    assert old in text, old
    return text.replace(old, new, 1)


def _profile_dir(tmp_path: Path) -> Path:
    """A folder a profile file can go in, with the shared base poses and the hammer's model."""
    for f in ("base_poses.toml", "hammer_posture.npz"):
        (tmp_path / f).write_bytes((CALIBRATION_DIR / f).read_bytes())
    return tmp_path


def _refused(path: Path, key: str | None, reason: str) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_profile(str(path))
    e = info.value
    assert e.file == str(path) and str(e).startswith(f"{path}: ")
    assert "\n" not in str(e) and len(str(e)) < 400
    if key is not None:
        assert e.key == key, str(e)
    assert reason in e.reason, str(e)
    return e


DRILL_BEND = "bend  = [0.80, 0.62, 0.40, 0.10, -0.30]"

# (name, base profile, old text, new text, key, a phrase of the reason)
EDITS = [
    ("big integer", "drill", "length = 0.30", "length = 99999999999999999999", "tool.length", "outside"),
    ("390-digit integer in an expression", "bat_patent", 'twist = "2*atan(L)"', 'twist = "L + ' + "9" * 390 + '"',
     "posture.function.twist", "too large"),
    ("poses = 5", "drill", "schema = 1", "schema = 1\nposes = 5", "poses", "must be a table"),
    ("motions = []", "drill", 'motions = ["drill_push"]', "motions = []", "motions", "at least one"),
    ("unknown motion", "drill", 'motions = ["drill_push"]', 'motions = ["no_such_motion"]', "motions[0]",
     "unknown motion 'no_such_motion'"),
    ("absurd grip", "drill", "position = [0.0, 0.0, 0.0]", "position = [1e300, 0.0, 0.0]", "grip.right.position",
     "implausible"),
    ("L0 = 0", "bat_patent", "L0 = 0.9", "L0 = 0", "posture.function.offset", "not finite"),
    ("1/(L-L)", "bat_patent", 'twist = "2*atan(L)"', 'twist = "1/(L-L)"', "posture.function.twist", "not finite"),
    ("sqrt(-1-L)", "bat_patent", 'twist = "2*atan(L)"', 'twist = "sqrt(-1-L)"', "posture.function.twist", "not finite"),
    ("table of +-1e308", "drill", DRILL_BEND, "bend  = [1e308, -1e308, 0.40, 0.10, -0.30]", "posture.table.bend",
     "exceeds"),
    ("400-digit integer in a table", "drill", DRILL_BEND, "bend  = [1" + "0" * 400 + ", 0.62, 0.40, 0.10, -0.30]",
     "posture.table.bend", "not finite"),
    ("smoothing halflife of 1e-308", "rag", "halflife = 0.2", "halflife = 1e-308", "smoothing.halflife",
     "at least 0.001 s"),
    ("blend origin far away", "rag_patent", "origin = [0, 0, 1.30]", "origin = [0, 0, 1e200]", "blend.Z.origin", "implausible"),
    ("root offset a string", "drill", None, '[poses.stand]\nroot_offset = "abc"', "poses.stand.root_offset",
     "3 finite numbers"),
    ("rotvec_deg a number", "drill", None, "[poses.stand]\nrotvec_deg = 5", "poses.stand.rotvec_deg",
     "must be a table"),
    ("a pose that is a number", "drill", None, "[poses]\nstand = 5", "poses.stand", "must be a table"),
]


@pytest.mark.parametrize("name, base, old, new, key, reason", EDITS, ids=[e[0] for e in EDITS])
def test_hostile_profile_value_is_one_line_naming_the_key(tmp_path, name, base, old, new, key, reason):
    path = _profile_dir(tmp_path) / f"{base}.toml"
    path.write_text(_with(base, old, new))
    _refused(path, key, reason)


def test_swing_arc_is_checked_on_its_wind_up_side_too(tmp_path):
    """A swing's signed arc is negative before contact: sqrt(L) is NaN there, refused at load."""
    path = _profile_dir(tmp_path) / "bat.toml"
    text = _with("bat_patent", 'measure = "target_distance"', 'measure = "swing_arc"\naxis = [0, 0, 1]')
    path.write_text(text.replace('twist = "2*atan(L)"', 'twist = "sqrt(L)"'))
    e = _refused(path, "posture.function.twist", "not finite")
    assert "at L = -" in e.reason


def test_blend_axis_of_1e308_is_the_direction_it_names(tmp_path):
    """[1e308]*3 overflowed the norm to inf and normalised to a zero axis past the non-zero check."""
    path = _profile_dir(tmp_path) / "drill.toml"
    path.write_text(_with("drill", "axis = [0, 0, 1]", "axis = [0, 0, 1e308]"))
    np.testing.assert_allclose(load_profile(str(path)).blend[0].axis, [0, 0, 1])


@pytest.mark.parametrize("data, reason", [
    (_text("drill").encode("utf-16"), "UTF-16"),
    (_text("drill").replace("Pistol", "Pistol \xe9").encode("latin-1"), "byte 0xe9 at offset"),
    ((_text("drill") + "x = " + "[" * 3000 + "]" * 3000 + "\n").encode(), "nested more than"),
    ((_text("drill") + "x = " + "{a = " * 3000 + "1" + "}" * 3000 + "\n").encode(), "nested more than"),
    (b"\x00\x01\x02garbage", "not valid TOML"),
], ids=["utf-16", "latin-1", "deep arrays", "deep tables", "binary"])
def test_unreadable_profile_text_is_named(tmp_path, data, reason):
    path = _profile_dir(tmp_path) / "drill.toml"
    path.write_bytes(data)
    _refused(path, None, reason)


def test_utf8_bom_is_read():
    assert parse_toml(b"\xef\xbb\xbfa = 1") == {"a": 1}


def test_brackets_inside_strings_and_comments_do_not_count_as_nesting():
    deep = "[" * 200
    doc = f'a = "{deep}"  # {deep}\nb = \'{deep}\'\nc = """\n{deep}\n"""\nd = [[1], [2]]\n'
    assert parse_toml(doc.encode())["d"] == [[1], [2]]


def _zip_bomb(path: Path, unpacked: int) -> None:
    """An .npz whose one member is `unpacked` bytes of zeros, deflated (1000:1)."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        with z.open("weights.npy", "w", force_zip64=True) as f:
            np.lib.format.write_array_header_1_0(f, {"descr": "<f8", "fortran_order": False,
                                                     "shape": (unpacked // 8,)})
            chunk = bytes(2**22)
            for _ in range(unpacked // len(chunk)):
                f.write(chunk)


def test_model_file_hazards_are_refused_naming_the_file(tmp_path):
    bomb = tmp_path / "bomb.npz"
    _zip_bomb(bomb, 2**26)            # 64 MiB unpacked from ~65 KB
    with pytest.raises(ConfigError, match=r"bomb.npz: unpacks to 64.0 MiB, more than the 16.0 MiB"):
        LearnedMap.load(bomb)
    lying = tmp_path / "lying.npz"    # the header claims 1e9 floats, the member holds 8 bytes
    with zipfile.ZipFile(lying, "w") as z:
        with z.open("weights.npy", "w") as f:
            np.lib.format.write_array_header_1_0(f, {"descr": "<f8", "fortran_order": False, "shape": (10**9,)})
            f.write(bytes(8))
    with pytest.raises(ConfigError, match=r"lying.npz: weights: declares \(1000000000,\)"):
        LearnedMap.load(lying)
    npy = tmp_path / "model.npy"
    np.save(npy, np.zeros(3))
    with pytest.raises(ConfigError, match="model.npy: is a single .npy array, not an .npz"):
        LearnedMap.load(npy)
    fifo = tmp_path / "model.npz"
    os.mkfifo(fifo)
    with pytest.raises(ConfigError, match="model.npz: is a FIFO"):
        LearnedMap.load(fifo)
    with pytest.raises(ConfigError, match="/dev/zero: is a character device"):
        LearnedMap.load("/dev/zero")
    with pytest.raises(ConfigError, match="is a directory"):
        LearnedMap.load(tmp_path)


def test_profile_naming_a_hostile_model_names_the_model_key(tmp_path):
    d = _profile_dir(tmp_path)
    os.mkfifo(d / "fifo.npz")
    path = d / "hammer.toml"
    path.write_text(_with("hammer", 'model = "hammer_posture.npz"', 'model = "fifo.npz"'))
    e = _refused(path, "posture.learned.model", "FIFO")
    assert "fifo.npz" in str(e)


CLI = [sys.executable, "-m", "toolpuppet.app.cli"]


@pytest.mark.parametrize("make, phrase", [
    ("fifo", "is a FIFO"), ("zero", "/dev/zero: is a character device"), ("dir", "is a directory"),
    ("deep", "nested more than 64 deep"), ("bomb", "a zip bomb"),
])
def test_cli_refuses_hostile_files_in_bounded_time_and_memory(tmp_path, make, phrase):
    """In a subprocess limited to 2 GiB of address space and 60 s: exit 2, one line, no traceback."""
    d = _profile_dir(tmp_path)
    tool = d / "drill.toml"
    if make == "fifo":
        os.mkfifo(tool)
    elif make == "zero":
        tool = Path("/dev/zero")
    elif make == "dir":
        tool = d
    elif make == "deep":
        tool.write_text(_text("drill") + "x = " + "[" * 100_000 + "\n")
    else:
        _zip_bomb(d / "bomb.npz", 2**26)
        tool = d / "hammer.toml"
        tool.write_text(_with("hammer", 'model = "hammer_posture.npz"', 'model = "bomb.npz"'))
    r = run_limited([*CLI, "quality", "--tool", str(tool), "--seconds", "0.5"], memory_mib=2048, seconds=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and phrase in lines[0] and "Traceback" not in r.stderr, r.stderr
    assert r.wall_s < 30


_HOSTILE_VALUES = st.recursive(
    st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**63 - 1)
    | st.sampled_from([0, -1, 10**20, 10**400])
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.sampled_from([1e308, -1e308, 1e-308, 0.0, -0.0])
    | st.text(max_size=12)
    | st.sampled_from(["", "x", "1/(L-L)", "sqrt(-1-L)", "__import__('os')", "no_such_motion", "stand"]),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=8,
)


def _paths(doc, prefix=()):
    """Every key path of a parsed TOML document, tables and leaves."""
    for k, v in doc.items():
        yield prefix + (k,)
        if isinstance(v, dict):
            yield from _paths(v, prefix + (k,))


def _set(doc, path, value):
    for k in path[:-1]:
        doc = doc[k]
    if value is None:
        del doc[path[-1]]
    else:
        doc[path[-1]] = value


_FUZZ_DIR = Path(tempfile.mkdtemp(prefix="toolpuppet-fuzz-"))
_profile_dir(_FUZZ_DIR)


@settings(max_examples=int(os.environ.get("FUZZ_EXAMPLES", 120)), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(SHIPPED_TOOLS), data=st.data(), value=st.none() | _HOSTILE_VALUES)
def test_any_value_anywhere_loads_or_is_refused_naming_its_key(name, data, value):
    doc = tomllib.loads(_text(name))
    path = data.draw(st.sampled_from(sorted(_paths(doc))))
    _set(doc, path, value)
    file = _FUZZ_DIR / f"{name}.toml"
    file.write_text(tomli_w.dumps(doc))
    try:
        profile = load_profile(str(file))
    except ConfigError as e:
        text = str(e)
        assert text.startswith(f"{file}: ") and "\n" not in text and len(text) < 600, text
        return
    # Loaded: it animates a few frames of its own motion without a numpy warning.
    pos, quat = motion(profile.motions[0] if profile.motions else "drill_push")(np.linspace(0, 2, 5))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        pose = Animator(profile).animate(pos, quat, np.linspace(0, 2, 5))
    assert np.all(np.isfinite(pose.positions))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200) | st.text(alphabet="[]{}=\"'#\n ax1.,", max_size=300).map(str.encode))
def test_random_bytes_parse_or_are_refused(data):
    try:
        assert isinstance(parse_toml(data), dict)
    except ConfigError as e:
        assert e.key is None and "\n" not in e.reason


def test_posture_gone_non_finite_at_run_time_is_held_counted_and_said(tmp_path):
    """sqrt(4 - L) is finite wherever the body can reach, so it loads; with the tool tracked 6 m away
    (a wrong unit, a bad sample) it is NaN: the trunk holds its last posture, nothing warns, and the
    animator says how many frames and what the map gave, for the status line and the replay."""
    path = _profile_dir(tmp_path) / "bat.toml"
    path.write_text(_with("bat_patent", 'twist = "2*atan(L)"', 'twist = "sqrt(4 - L)"'))
    profile = load_profile(str(path))
    t = np.linspace(0, 3, 50)
    pos, quat = motion("bat_swing")(t)
    pos = pos.copy()
    pos[20:30, 0] += 6.0
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        batch = Animator(profile)
        pose = batch.animate(pos, quat, t)
        one = Animator(profile)
        frames = [one.animate(pos[i], quat[i], t[i]) for i in range(len(t))]
    assert np.all(np.isfinite(pose.positions)) and all(np.all(np.isfinite(f.positions)) for f in frames)
    held = pose.posture["twist"][19:30]       # smoothed toward the last finite goal, no jump
    assert np.all(np.isfinite(held)) and np.ptp(held) < 0.01
    for a in (batch, one):
        assert a.posture_faults == 10
        assert a.posture_note().startswith("10 frames held the last posture: the posture map gave posture twist = nan at L = 6")
    assert Animator(profile).posture_note() is None


def _readers():
    from toolpuppet.app.avatars.avatar import load_avatar
    from toolpuppet.app.calib_files import load_examples
    from toolpuppet.app.mocap import read_bvh, read_joint_map
    from toolpuppet.drivers.oak_camera import load_extrinsics
    from toolpuppet.drivers.rigs import load_rig

    return {"profile": load_profile, "learned model": LearnedMap.load, "rig": load_rig, "BVH take": read_bvh,
            "joint map": read_joint_map, "posture examples": load_examples, "camera extrinsics": load_extrinsics,
            "avatar": load_avatar}


@pytest.mark.parametrize("reader", sorted(_readers()))
@pytest.mark.parametrize("kind, phrase", [("fifo", "is a FIFO"), ("zero", "is a character device"),
                                          ("dir", "is a directory")])
def test_every_file_reader_refuses_what_is_not_a_file_at_once(tmp_path, reader, kind, phrase):
    """A FIFO hung each of these readers, /dev/zero read without end, a folder gave a traceback."""
    path = {"fifo": tmp_path / "x.toml", "zero": Path("/dev/zero"), "dir": tmp_path}[kind]
    if kind == "fifo":
        os.mkfifo(path)
    with pytest.raises(ToolpuppetError) as info:
        _readers()[reader](path)
    text = str(info.value)
    assert phrase in text and str(path) in text and "\n" not in text, text


def _rig_paths(doc, prefix=()):
    """Every key path of a rig document, into its [[joint]] tables too."""
    for k, v in doc.items():
        yield prefix + (k,)
        if isinstance(v, dict):
            yield from _rig_paths(v, prefix + (k,))
        elif isinstance(v, list):
            for i, item in enumerate(v):
                if isinstance(item, dict):
                    yield from _rig_paths(item, prefix + (k, i))


@settings(max_examples=150, deadline=None)
@given(name=st.sampled_from(["drill_rail", "measuring_arm6"]), data=st.data(), value=st.none() | _HOSTILE_VALUES)
def test_any_value_anywhere_in_a_rig_loads_or_is_refused_naming_its_key(name, data, value):
    from toolpuppet.drivers.rigs import RIGS_DIR, rig_from_text

    doc = tomllib.loads((RIGS_DIR / f"{name}.toml").read_text())
    _set(doc, data.draw(st.sampled_from(sorted(_rig_paths(doc), key=str))), value)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        try:
            rig_from_text(tomli_w.dumps(doc), "rig.toml")
        except ConfigError as e:
            assert str(e).startswith("rig.toml: ") and "\n" not in str(e) and len(str(e)) < 600, str(e)


def test_direction_of_huge_components_normalises_without_overflow():
    from toolpuppet.core.config_reader import TableReader

    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        np.testing.assert_allclose(TableReader({"axis": [1e308, 1e308, -1e308]}).direction("axis"),
                                   np.array([1, 1, -1]) / np.sqrt(3))
    with pytest.raises(ConfigError, match="axis: must be a non-zero vector"):
        TableReader({"axis": [0, 1e-12, 0]}).direction("axis")


def test_live_status_line_says_when_postures_are_held(tmp_path):
    """What the HUD and `live --console` show: the status line carries the held-posture note."""
    import threading
    import time

    from toolpuppet.app.live_loop import LiveLoop
    from toolpuppet.drivers.base import Driver
    from toolpuppet.drivers.sample import ToolSample

    class FarSource(Driver):
        scheme = "far"

        def _run(self, stop: threading.Event) -> None:
            k = 0
            while not stop.is_set():   # the bat 7 m in front of the target: L > 4
                self._emit(ToolSample(np.array([7.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.0, 1.0]), True, k, k / 100,
                                      time.monotonic_ns(), self.name))
                k += 1
                stop.wait(0.01)

    path = _profile_dir(tmp_path) / "bat.toml"
    path.write_text(_with("bat_patent", 'twist = "2*atan(L)"', 'twist = "sqrt(4 - L)"'))
    loop = LiveLoop(FarSource("far://"), str(path), ghost=False)
    with loop:
        assert loop.wait_first_sample(2.0)
        frames = [loop.step() for _ in range(3)]
    assert "frames held the last posture: the posture map gave posture twist = nan at L = " in frames[-1].status_line
