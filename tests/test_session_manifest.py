"""Manifests of the wrong shape, size or file type are refused with one line naming the key path
(drivers/manifest.py, drivers/session.read_manifest), through `toolpuppet replay` as a user runs it."""

import json
import os
import shutil
import time
from pathlib import Path

import pytest

from toolpuppet.app.cli import main
from toolpuppet.drivers.session import MAX_MANIFEST, SessionError, read_manifest

LOGS = Path(__file__).resolve().parents[1] / "replay_logs"


def session_copy(tmp_path, name, edit=None) -> Path:
    d = tmp_path / name
    shutil.copytree(LOGS / name, d, ignore=shutil.ignore_patterns("oak_frames.tprec"))
    if edit is not None:
        m = json.loads((d / "manifest.json").read_text())
        if name == "camera_rag":        # the copy leaves the frames out: replay the detections
            m["streams"] = [s for s in m["streams"] if s["kind"] != "oak-frames"]
        edit(m)
        (d / "manifest.json").write_text(json.dumps(m))
    return d


def replay_refused(d, capsys) -> str:
    t0 = time.monotonic()
    assert main(["replay", str(d), "--fast", "--headless"]) == 2
    assert time.monotonic() - t0 < 20
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    return err


@pytest.mark.parametrize("name, edit, where", [
    ("serial_hammer", lambda m: m.update(calibration="x"), "calibration: must be a table, not str"),
    ("serial_hammer", lambda m: m["streams"][0].update(pivot=[1, 2]), "streams[0].pivot: must be a table"),
    ("serial_hammer", lambda m: m["streams"][0].update(pivot="abc"), "streams[0].pivot: must be a table"),
    ("serial_hammer", lambda m: m["streams"][0]["pivot"].update(pivot_world=[1, 2]),
     "streams[0].pivot.pivot_world: must be a list of 3 finite numbers"),
    ("serial_hammer", lambda m: m["streams"][0].update(protocol=7), "streams[0].protocol: must be a string"),
    ("serial_hammer", lambda m: m.update(streams="abc"), "streams: must be a list of tables"),
    ("serial_hammer", lambda m: m.update(streams=[5]), "streams[0]: must be a table"),
    ("serial_hammer", lambda m: m.update(tool=5), "tool: must be a string"),
    ("serial_hammer", lambda m: m.update(version="1"), "version: must be a positive integer"),
    ("can_drill", lambda m: m["streams"][0].update(nodes="abc"), "streams[0].nodes: must be a list of CANopen"),
    ("can_drill", lambda m: m["streams"][0].update(nodes=[1, 300]), "streams[0].nodes"),
    ("can_drill", lambda m: m["streams"][0].update(heartbeat_ms="x"), "streams[0].heartbeat_ms: must be a finite"),
    ("can_drill", lambda m: m["streams"][0].update(window_ms=-5), "streams[0].window_ms: must be > 0"),
    ("camera_rag", lambda m: m["streams"][1]["rig"].update(tag_size=-1), "streams[1].rig.tag_size: must be > 0"),
    ("camera_rag", lambda m: m["streams"][1]["intrinsics"].update(width=10 ** 6), "streams[1].intrinsics.width: 1000000 is outside [1, 4096]"),
    ("camera_rag", lambda m: m["streams"][1]["rig"]["camera_to_world"].update(matrix=[[1, 0, 0], [0, 1], [0, 0, 1]]),
     "streams[1].rig.camera_to_world.matrix[1]: must be a list of 3"),
    ("camera_rag", lambda m: m["streams"][1].update(settings={"sigma_px": "x"}), "streams[1].settings.sigma_px: must be a finite"),
])
def test_wrong_types_named_by_key_path(tmp_path, capsys, name, edit, where):
    d = session_copy(tmp_path, name, edit)
    err = replay_refused(d, capsys)
    assert f"{d}/manifest.json: {where}" in err


def test_deep_nesting_and_size_refused_before_parsing(tmp_path, capsys):
    d = session_copy(tmp_path, "serial_hammer")
    (d / "manifest.json").write_text("[" * 100_000)
    assert "nested too deeply" in replay_refused(d, capsys)
    with open(d / "manifest.json", "wb") as f:       # sparse: 1 GiB on disk costs nothing
        f.truncate(1 << 30)
    t0 = time.monotonic()
    with pytest.raises(SessionError, match="is 1024.0 MiB; a session manifest is at most 16.0 MiB"):
        read_manifest(d)
    assert time.monotonic() - t0 < 2 and MAX_MANIFEST == 16 << 20


@pytest.mark.parametrize("which, why", [("manifest.json", "is a FIFO (named pipe), not a session manifest"),
                                        ("serial.tprec", "not a regular file")])
def test_fifo_in_a_session_refused_without_blocking(tmp_path, capsys, which, why):
    d = session_copy(tmp_path, "serial_hammer")
    os.remove(d / which)
    os.mkfifo(d / which)
    err = replay_refused(d, capsys)
    assert f"{d / which}: {why}" in err


def test_shipped_sessions_pass_the_validation():
    for d in sorted(p for p in LOGS.iterdir() if p.is_dir()):
        assert read_manifest(d)["streams"]
