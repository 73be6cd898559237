"""can.log integrity (#14): a changed hex digit or a flipped bit in a recorded CAN log is found and
named by its line, while the log stays a plain candump file python-can reads."""

import shutil
import subprocess
import sys
import warnings

import can
import pytest

from toolpuppet.app.emulate_can_run import record_can_session
from toolpuppet.drivers.can_log import CanLogDamageWarning, replay_can_samples
from toolpuppet.drivers.can_log_crc import MAGIC

from can_helpers import channel_name


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    d = tmp_path_factory.mktemp("can") / "take"
    record_can_session(str(d), seconds=1.5, faults=False, channel=channel_name("crc"))
    return d


def copy(session, tmp_path):
    d = tmp_path / "copy"
    shutil.copytree(session, d)
    return d


def replay(d):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        samples, src = replay_can_samples(d)
    return samples, src, [str(w.message) for w in caught if issubclass(w.category, CanLogDamageWarning)]


def test_recorded_log_has_a_checksum_per_line_and_stays_candump(session):
    lines = (session / "can.log").read_bytes().splitlines(keepends=True)
    crc = (session / "can.log.crc").read_bytes()
    assert crc.startswith(MAGIC) and len(crc) == len(MAGIC) + 4 * len(lines)
    assert len(list(can.CanutilsLogReader(str(session / "can.log")))) == len(lines)   # python-can reads it all
    samples, src, warned = replay(session)
    assert warned == [] and src.status().errors == 0 and len(samples) > 100


@pytest.mark.parametrize("how", ["hex digit", "bit flip", "timestamp"])
def test_a_changed_line_is_named_and_skipped(session, tmp_path, how):
    d = copy(session, tmp_path)
    log = d / "can.log"
    lines = log.read_bytes().splitlines(keepends=True)
    k = next(i for i, l in enumerate(lines) if b" 181#" in l and i > 40)     # a position frame
    line = bytearray(lines[k])
    if how == "hex digit":
        at = line.index(b"#") + 2
        line[at] = ord("7" if line[at] != ord("7") else "8")
    elif how == "bit flip":
        at = line.index(b"#") + 1
        line[at] ^= 0x01                                   # '0' ↔ '1', 'A' ↔ '@' …
    else:
        at = line.index(b".") + 3
        line[at] = ord("9" if line[at] != ord("9") else "1")
    lines[k] = bytes(line)
    log.write_bytes(b"".join(lines))
    clean, _, _ = replay(session)
    samples, src, warned = replay(d)
    assert len(warned) == 1 and f"line {k + 1}:" in warned[0] and "checksum mismatch" in warned[0], warned
    st = src.status()
    assert st.errors == 1 and f"line {k + 1}" in st.last_error
    assert len(samples) >= len(clean) - 2                 # one frame skipped: at most that joint vector lost
    if how != "bit flip":                                # (a flipped id digit may make a non-frame)
        assert len(list(can.CanutilsLogReader(str(log)))) == len(lines)


def test_removed_lines_and_a_cut_recording_are_told_apart(session, tmp_path):
    d = copy(session, tmp_path)
    log, crc = d / "can.log", d / "can.log.crc"
    lines = log.read_bytes().splitlines(keepends=True)
    log.write_bytes(b"".join(lines[:-10]))               # the log lost its tail
    _, _, warned = replay(d)
    assert len(warned) == 1 and "lines were removed or the file was cut short" in warned[0], warned
    log.write_bytes(b"".join(lines))
    crc.write_bytes(crc.read_bytes()[:-4 * 3])           # killed between the two writes: 3 lines unchecked
    samples, src, warned = replay(d)
    assert len(warned) == 1 and "the last 3 lines have no checksum" in warned[0], warned
    assert len(samples) == len(replay(session)[0])       # nothing skipped
    crc.unlink()                                          # the manifest says there was one
    _, _, warned = replay(d)
    assert len(warned) == 1 and "can.log.crc: missing" in warned[0], warned


def test_replay_command_warns_in_one_line(session, tmp_path):
    d = copy(session, tmp_path)
    log = d / "can.log"
    lines = log.read_bytes().splitlines(keepends=True)
    k = next(i for i, l in enumerate(lines) if b" 182#" in l and i > 40)
    line = bytearray(lines[k])
    at = line.rindex(b" ") - 1                          # the last data digit (before " R")
    line[at] = ord("F" if line[at] != ord("F") else "E")
    lines[k] = bytes(line)
    log.write_bytes(b"".join(lines))
    r = subprocess.run([sys.executable, "-c", "import sys; from toolpuppet.app.cli import main; "
                        "sys.exit(main(sys.argv[1:]))", "replay", str(d), "--tool", "drill"],
                       capture_output=True, text=True, timeout=300)
    out = r.stdout + r.stderr
    assert r.returncode == 0 and "Traceback" not in out, out
    assert f"toolpuppet: warning: {log}: line {k + 1}: checksum mismatch" in out, out
