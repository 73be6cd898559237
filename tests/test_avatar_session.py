"""A session recorded with `live --avatar FILE --record DIR` replays on that avatar (issue #15)."""

import hashlib
import json

import pytest

from toolpuppet.app.avatars.make_test import write_test_avatars
from toolpuppet.app.live import run_live
from toolpuppet.app.replay import run_replay
from toolpuppet.core.errors import ConfigError
from toolpuppet.drivers.manifest import validate_manifest

def file_sha256(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


SIM = "sim://hammer_strikes?noise=0&rot_noise=0&jitter=0"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A short sim:// session recorded on the test VRM 1.0 avatar: (session dir, avatar path)."""
    base = tmp_path_factory.mktemp("avsess")
    avatar = write_test_avatars(base / "avatars", kinds=("vrm1",))["vrm1"]
    session = base / "session"
    assert run_live(SIM, "hammer", 0.6, str(session), avatar=str(avatar), out=lambda s: None) == 0
    return session, avatar


def _replay(session, tmp_path, **kw):
    lines = []
    path = tmp_path / "out.bvh"
    assert run_replay(str(session), headless=True, exports=[str(path)], out=lines.append, **kw) == 0
    return lines


def test_the_manifest_keeps_the_avatar_path_and_sha256(recorded):
    session, avatar = recorded
    m = json.loads((session / "manifest.json").read_text())
    assert m["avatar"] == {"path": str(avatar), "sha256": file_sha256(avatar)}


def test_replay_without_avatar_uses_the_recorded_one(recorded, tmp_path):
    session, _ = recorded
    lines = _replay(session, tmp_path)
    assert not any(s.startswith("warning") for s in lines)
    assert any("'s rig" in s for s in lines if s.startswith("wrote")), lines


def test_a_changed_avatar_file_warns_once_and_replays_on_ours(recorded, tmp_path):
    session, avatar = recorded
    changed = tmp_path / "session"
    changed.mkdir()
    for f in session.iterdir():
        (changed / f.name).write_bytes(f.read_bytes())
    copy = tmp_path / "avatar.vrm"
    copy.write_bytes(avatar.read_bytes() + b"\0")
    m = json.loads((changed / "manifest.json").read_text())
    m["avatar"]["path"] = str(copy)
    (changed / "manifest.json").write_text(json.dumps(m))
    lines = _replay(changed, tmp_path)
    warn = [s for s in lines if s.startswith("warning")]
    assert len(warn) == 1 and str(copy) in warn[0] and "has changed" in warn[0]
    assert file_sha256(copy) in warn[0] and m["avatar"]["sha256"] in warn[0]
    assert "built-in avatar" in warn[0]
    assert not any("'s rig" in s for s in lines if s.startswith("wrote")), lines
    # an --avatar given overrides the recorded one, without a warning
    lines = _replay(changed, tmp_path, avatar=str(avatar))
    assert not any(s.startswith("warning") for s in lines)
    assert any("'s rig" in s for s in lines if s.startswith("wrote")), lines


def test_a_missing_avatar_file_warns_and_replays_on_ours(recorded, tmp_path):
    session, _ = recorded
    moved = tmp_path / "session"
    moved.mkdir()
    for f in session.iterdir():
        (moved / f.name).write_bytes(f.read_bytes())
    m = json.loads((moved / "manifest.json").read_text())
    m["avatar"]["path"] = str(tmp_path / "gone.vrm")
    (moved / "manifest.json").write_text(json.dumps(m))
    lines = _replay(moved, tmp_path)
    warn = [s for s in lines if s.startswith("warning")]
    assert len(warn) == 1 and "gone.vrm" in warn[0] and "cannot be read" in warn[0], lines
    assert not any("'s rig" in s for s in lines if s.startswith("wrote")), lines


@pytest.mark.parametrize("entry, key", [
    ([], "avatar"), ({"sha256": "0" * 64}, "avatar.path"), ({"path": "a.vrm", "sha256": "xyz"}, "avatar.sha256")])
def test_a_bad_avatar_entry_is_refused_by_its_key(entry, key):
    with pytest.raises(ConfigError) as e:
        validate_manifest({"format": "toolpuppet-session", "version": 1, "streams": [], "avatar": entry})
    assert key in str(e.value)
