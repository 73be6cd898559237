"""app.calib_files: atomic writes (a crash or kill mid-write keeps the old file), section-preserving
profile updates with provenance, and refusal of malformed profiles and example files."""

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import tomllib

import numpy as np
import pytest

from toolpuppet.app import calib_files
from toolpuppet.app.calib_files import (atomic_write_text, load_examples, provenance_entry, save_learned_model,
                                        write_profile)
from toolpuppet.app.profiles import CALIBRATION_DIR, load_profile
from toolpuppet.core.errors import ConfigError
from toolpuppet.core.learned_map import LearnedMap


@pytest.fixture
def drill(tmp_path):
    p = tmp_path / "drill.toml"
    shutil.copy(CALIBRATION_DIR / "drill.toml", p)
    return p


GRIP = {("grip", "right"): {"position": [0.001, -0.002, 0.003], "rpy_deg": [40.0, -70.0, -30.0]}}


# --- writing -------------------------------------------------------------------------------------

def test_write_profile_changes_only_the_calibrated_tables(drill):
    before = drill.read_text()
    write_profile(drill, GRIP, {"grip_right": provenance_entry("pivot", "sim://x", residual=0.0012, samples=600)})
    after = drill.read_text()
    # Every untouched line is still there, comments included; the grip's header comment too.
    kept = [line for line in before.splitlines() if not line.startswith(("position", "rpy_deg", "schema"))]
    assert all(line in after.splitlines() for line in kept)
    assert "[grip.right]                      # on the pistol grip, thumb up, forearm behind" in after
    prof = load_profile(drill)
    assert np.allclose(prof.grips["right"].position, [0.001, -0.002, 0.003])
    prov = prof.extras["provenance"]["grip_right"]
    assert prov["method"] == "pivot" and prov["source"] == "sim://x" and prov["residual"] == 0.0012
    assert prov["samples"] == 600 and "T" in prov["when"]
    assert tomllib.loads(after)["schema"] == 2
    # Again: the provenance table is replaced, not duplicated.
    write_profile(drill, GRIP, {"grip_right": provenance_entry("pivot", "sim://y")})
    assert drill.read_text().count("[provenance.grip_right]") == 1
    assert load_profile(drill).extras["provenance"]["grip_right"]["source"] == "sim://y"


def test_write_profile_falls_back_to_a_full_rewrite_for_unusual_layouts(tmp_path):
    # The grip written as dotted keys at the top level: no [grip.right] header to edit.
    src = (CALIBRATION_DIR / "hammer.toml").read_text()
    src = src.replace('[grip.right]\nposition = [0.07, -0.025, 0.0]\nrpy_deg = [0.7, -66.0, -1.0]\n', "")
    src = src.replace('motions = ["hammer_strikes"]\n', 'motions = ["hammer_strikes"]\n'
                      'grip.right.position = [0.07, -0.025, 0.0]\ngrip.right.rpy_deg = [0.7, -66.0, -1.0]\n')
    p = tmp_path / "hammer.toml"
    p.write_text(src)
    shutil.copy(CALIBRATION_DIR / "hammer_posture.npz", tmp_path)
    assert np.allclose(load_profile(p).grips["right"].position, [0.07, -0.025, 0.0])
    write_profile(p, GRIP)
    assert np.allclose(load_profile(p).grips["right"].position, [0.001, -0.002, 0.003])
    assert p.read_text().startswith("# Hammer strikes")          # the leading comment survives


def test_write_profile_refuses_a_result_that_would_not_load(drill):
    before = drill.read_bytes()
    with pytest.raises(ConfigError) as e:
        write_profile(drill, {("imu",): {"heading_deg": 400.0}})
    assert str(drill) in str(e.value) and "imu.heading_deg" in str(e.value) and "outside" in str(e.value)
    assert drill.read_bytes() == before


def test_output_elsewhere_leaves_the_source_profile(drill, tmp_path):
    before = drill.read_bytes()
    out = tmp_path / "sub"
    out.mkdir()
    write_profile(drill, GRIP, output=out / "mine.toml")
    assert drill.read_bytes() == before
    assert np.allclose(load_profile(out / "mine.toml").grips["right"].position, [0.001, -0.002, 0.003])


def test_exception_between_write_and_rename_leaves_the_old_file(drill, monkeypatch):
    before = drill.read_bytes()

    def crash(src, dst):
        raise OSError("injected: power lost before the rename")

    monkeypatch.setattr(calib_files.os, "replace", crash)
    with pytest.raises(OSError, match="injected"):
        write_profile(drill, GRIP)
    monkeypatch.undo()
    assert drill.read_bytes() == before
    assert sorted(p.name for p in drill.parent.iterdir()) == ["drill.toml"]      # no temp file left


_KILLED_WRITER = textwrap.dedent("""
    import os, sys, time
    from toolpuppet.app import calib_files
    real_fsync = os.fsync
    def slow_fsync(fd):
        real_fsync(fd)
        if os.fstat(fd).st_size > 0 and not os.path.exists(sys.argv[2]):
            open(sys.argv[2], "w").close()       # the new text is written, not yet renamed
            time.sleep(60)
    calib_files.os.fsync = slow_fsync
    calib_files.write_profile(sys.argv[1], {("grip", "right"): {"position": [0.5, 0.5, 0.5], "rpy_deg": [0.0, 0.0, 0.0]}})
""")


def test_a_writer_killed_midway_leaves_the_old_file(drill, tmp_path):
    before = drill.read_bytes()
    flag = tmp_path / "written"
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(drill), str(flag)])
    try:
        end = time.monotonic() + 20
        while not flag.exists():
            assert proc.poll() is None, "the writer exited early"
            assert time.monotonic() < end, "the writer never reached the write"
            time.sleep(0.02)
        temps = [p for p in drill.parent.iterdir() if p.name.startswith(".drill.toml.")]
        assert temps and b"0.5, 0.5, 0.5" in temps[0].read_bytes()   # it was midway, really
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert drill.read_bytes() == before
    load_profile(drill)                       # still a valid profile
    write_profile(drill, GRIP)                # and the next write works, and removes the killed one's temp
    assert np.allclose(load_profile(drill).grips["right"].position, [0.001, -0.002, 0.003])
    assert [p.name for p in drill.parent.iterdir() if p.name.startswith(".drill.toml.")] == []


def test_stale_temp_files_removed_but_a_live_writers_kept(tmp_path):
    target = tmp_path / "drill.toml"
    target.write_text("x = 1\n")
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    killed = tmp_path / f".drill.toml.{int(dead.stdout)}.abcd1234.tmp"       # its writer is gone
    live = tmp_path / f".drill.toml.{os.getpid()}.efgh5678.tmp"             # a write in progress
    old = tmp_path / ".drill.toml.oldformat.tmp"                             # no PID: by age
    young = tmp_path / ".drill.toml.young123.tmp"
    other = tmp_path / ".rag.toml.999999.abcd1234.tmp"                       # another file's
    for p in (killed, live, old, young, other):
        p.write_text("half")
    os.utime(old, (time.time() - 2 * calib_files.STALE_TMP_S,) * 2)
    atomic_write_text(target, "x = 2\n")
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == sorted([target.name, live.name, young.name, other.name]) and target.read_text() == "x = 2\n"


def test_atomic_write_keeps_permissions_and_learned_models_are_checked(tmp_path):
    p = tmp_path / "f.txt"
    p.write_text("old")
    os.chmod(p, 0o640)
    atomic_write_text(p, "new")
    assert p.read_text() == "new" and (p.stat().st_mode & 0o777) == 0o640
    m = LearnedMap.fit(["Z"], ["bend"], [0.5, 1.0, 1.5], [0.8, 0.3, 0.0])
    save_learned_model(m, tmp_path / "m.npz")
    assert np.allclose(LearnedMap.load(tmp_path / "m.npz")({"Z": 1.0})["bend"], 0.3)


# --- malformed profiles: one test per kind ---------------------------------------------------

PROV = '\n[provenance.grip_right]\nmethod = "pivot"\nwhen = "2025-05-01T10:00:00+00:00"\nsource = "sim://x"\nresidual = 0.001\n'


def broken(drill, old, new, append=""):
    text = (CALIBRATION_DIR / "drill.toml").read_text() + PROV + append
    assert old in text
    drill.write_text(text.replace(old, new, 1))
    with pytest.raises(ConfigError) as e:
        load_profile(drill)
    assert e.value.file == str(drill)
    return e.value


def test_profile_missing_key_refused(drill):
    e = broken(drill, 'when = "2025-05-01T10:00:00+00:00"\n', "")
    assert e.key == "provenance.grip_right.when" and e.reason == "missing required key"


def test_profile_wrong_type_refused(drill):
    e = broken(drill, "residual = 0.001", 'residual = "small"')
    assert e.key == "provenance.grip_right.residual" and "must be a finite number" in e.reason
    e = broken(drill, 'when = "2025-05-01T10:00:00+00:00"', 'when = "last tuesday"')
    assert e.key == "provenance.grip_right.when" and "ISO 8601" in e.reason


def test_profile_out_of_range_refused(drill):
    e = broken(drill, "residual = 0.001", "residual = -0.001")
    assert e.key == "provenance.grip_right.residual" and "outside" in e.reason
    e = broken(drill, "schema = 1", "schema = 1", append="\n[imu]\nheading_deg = 500\n")
    assert e.key == "imu.heading_deg" and "outside" in e.reason


def test_profile_unknown_key_refused(drill):
    e = broken(drill, "residual = 0.001", "residual = 0.001\ncolour = 3")
    assert e.key == "provenance.grip_right.colour" and e.reason == "unknown key"
    e = broken(drill, "[provenance.grip_right]", "[provenance.grip_middle]")
    assert e.key == "provenance.grip_middle" and "unknown key" in e.reason


def test_profile_newer_schema_refused(drill):
    e = broken(drill, "schema = 1", "schema = 3")
    assert e.key == "schema" and "newer" in e.reason and "upgrade" in e.reason


# --- malformed example files: one test per kind --------------------------------------------

EXAMPLES = """schema = 1
tool = "hammer"
inputs = ["Z"]
outputs = ["bend", "squat"]
examples = [
  { Z = 0.55, bend = 0.80, squat = 0.85 },
  { Z = 0.75, bend = 0.50, squat = 0.45 },
  { Z = 0.95, bend = 0.25, squat = 0.12 },
]
"""


def bad_examples(tmp_path, old, new):
    p = tmp_path / "ex.toml"
    assert old in EXAMPLES
    p.write_text(EXAMPLES.replace(old, new, 1))
    with pytest.raises(ConfigError) as e:
        load_examples(p)
    assert e.value.file == str(p) and str(p) in str(e.value)
    return e.value


def test_examples_read(tmp_path):
    p = tmp_path / "ex.toml"
    p.write_text(EXAMPLES)
    ex = load_examples(p)
    assert ex.inputs == ("Z",) and ex.outputs == ("bend", "squat") and ex.tool == "hammer"
    assert ex.X.shape == (3, 1) and np.allclose(ex.Y[1], [0.5, 0.45])
    load_examples(CALIBRATION_DIR / "hammer_examples.toml")          # the shipped one is valid


def test_examples_missing_key_refused(tmp_path):
    e = bad_examples(tmp_path, "bend = 0.25, squat = 0.12", "bend = 0.25")
    assert e.key == "examples[2].squat" and e.reason == "missing required key"
    e = bad_examples(tmp_path, 'outputs = ["bend", "squat"]\n', "")
    assert e.key == "outputs" and e.reason == "missing required key"


def test_examples_wrong_type_refused(tmp_path):
    e = bad_examples(tmp_path, "Z = 0.75", 'Z = "waist"')
    assert e.key == "examples[1].Z" and "must be a finite number" in e.reason
    e = bad_examples(tmp_path, 'inputs = ["Z"]', 'inputs = "Z"')
    assert e.key == "inputs" and "list of strings" in e.reason


def test_examples_out_of_range_refused(tmp_path):
    e = bad_examples(tmp_path, "squat = 0.85", "squat = 1e9")
    assert e.key == "examples[0].squat" and "outside" in e.reason
    e = bad_examples(tmp_path, "schema = 1", "schema = 0")
    assert e.key == "schema" and "outside" in e.reason


def test_examples_unknown_key_refused(tmp_path):
    e = bad_examples(tmp_path, "squat = 0.45 }", "squat = 0.45, twist = 0.1 }")
    assert e.key == "examples[1].twist" and e.reason == "unknown key"
    e = bad_examples(tmp_path, "schema = 1\n", "schema = 1\nauthor = 'me'\n")
    assert e.key == "author" and e.reason == "unknown key"


def test_examples_newer_schema_refused(tmp_path):
    e = bad_examples(tmp_path, "schema = 1", "schema = 2")
    assert e.key == "schema" and "newer" in e.reason
