"""replay://DIR dispatches by stream kind (drivers.session_replay.REPLAY_KINDS): CAN frames
through the CAN decoder, OAK frames/detections through the OAK host chain, serial bytes through the
serial parser, recorded samples as they are; `toolpuppet replay` (app.replay.load_session) uses the
same dispatch."""

import json
import shutil
from pathlib import Path

import pytest

from toolpuppet.app.live import run_live
from toolpuppet.app.replay import load_session
from toolpuppet.drivers.base import SourceError
from toolpuppet.drivers.ring import RingBuffer
from toolpuppet.drivers.sample import ToolSample
from toolpuppet.drivers.session import read_manifest
from toolpuppet.drivers.session_replay import REPLAY_KINDS, ReplayKind, ReplaySource, replay_samples
from toolpuppet.drivers.uri import open_source

LOGS = Path(__file__).resolve().parents[1] / "replay_logs"


def same(a, b):
    return len(a) == len(b) > 0 and all(x.same_as(y) for x, y in zip(a, b))


def test_every_recorded_kind_has_a_decoder():
    for kind in ("samples", "serial-bytes", "can-frames", "oak-detections", "oak-frames"):
        assert kind in REPLAY_KINDS and REPLAY_KINDS[kind].opener() is not None
    assert REPLAY_KINDS["oak-frames"].rank > REPLAY_KINDS["oak-detections"].rank > REPLAY_KINDS["samples"].rank


def test_can_session_replays_through_the_can_decoder():
    from toolpuppet.drivers.can_log import replay_can_samples
    got = replay_samples(LOGS / "can_drill")
    direct, _ = replay_can_samples(LOGS / "can_drill")       # can://log/DIR
    assert same(got, direct)
    assert not all(s.valid for s in got)          # the encoder that stops midway: the fault replays too
    src = open_source(f"replay://{LOGS / 'can_drill'}?speed=max")
    ring = RingBuffer(4096)
    src.start(ring)
    assert src.join(20)
    st = src.status()
    src.close()
    assert st.detail["kind"] == "can-frames" and st.samples == len(direct)
    assert st.errors > 0 or st.device_drops > 0   # the bus faults are counted through the dispatch


def test_live_runs_a_can_session_by_replay_uri():
    text = []
    assert run_live(f"replay://{LOGS / 'can_drill'}?speed=max", "drill", seconds=5.0, out=text.append) == 0
    assert not any("no replayable stream" in t for t in text), text


def test_camera_session_replays_its_frames_then_detections_then_samples():
    from toolpuppet.drivers.oak_session import recorded_samples, open_oak_session, replay_oak
    d = LOGS / "camera_rag"
    recorded = recorded_samples(open_oak_session(d))
    src = ReplaySource(str(d), speed=float("inf"))
    src.open()
    assert src.stream["kind"] == "oak-frames"      # default: the raw frames, through the host nodes
    src.close()
    assert same(replay_samples(d), replay_oak(d, "frames"))
    assert same(replay_samples(d), recorded)
    assert same(replay_samples(d, stream="oak_detections"), replay_oak(d, "detections"))
    assert same(replay_samples(d, stream="oak"), recorded)


def test_app_replay_uses_the_same_dispatch():
    assert load_session(LOGS / "can_drill").stream["kind"] == "can-frames"
    assert load_session(LOGS / "camera_rag").stream["kind"] == "oak-frames"
    assert load_session(LOGS / "serial_hammer").stream["kind"] == "serial-bytes"


def test_a_session_of_unknown_kinds_only_is_refused_with_the_kinds(tmp_path):
    d = tmp_path / "s"
    shutil.copytree(LOGS / "can_drill", d)
    m = json.loads((d / "manifest.json").read_text())
    m["streams"][0]["kind"] = "lidar-points"
    (d / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(SourceError, match=r"no replayable stream \(streams: can \(lidar-points\); replay:// decodes"):
        open_source(f"replay://{d}").open()
    with pytest.raises(SourceError, match="no replayable stream 'nope'"):
        open_source(f"replay://{LOGS / 'can_drill'}?stream=nope").open()


class _Fake:
    """A driver module's replay opener for a new kind (what a later driver registers)."""

    opened = []

    @staticmethod
    def open_replay_stream(directory, stream, *, speed, name):
        from toolpuppet.drivers.base import Driver

        class One(Driver):
            def _run(self, stop):
                self._emit(ToolSample([1.0, 2.0, 3.0], [0, 0, 0, 1], True, 7, 0.0, 5, self.name))

        _Fake.opened.append(stream["name"])
        return One(name)


def test_a_registered_kind_is_dispatched_to_its_opener(tmp_path, monkeypatch):
    import sys
    import types
    mod = types.ModuleType("fake_replay_kind")
    mod.open_replay_stream = _Fake.open_replay_stream
    monkeypatch.setitem(sys.modules, "fake_replay_kind", mod)
    monkeypatch.setitem(REPLAY_KINDS, "lidar-points", ReplayKind("fake_replay_kind:open_replay_stream", 15, "x"))
    d = tmp_path / "s"
    shutil.copytree(LOGS / "can_drill", d)
    m = read_manifest(d)
    m["streams"].append({**m["streams"][0], "name": "lidar", "kind": "lidar-points"})
    (d / "manifest.json").write_text(json.dumps(m))
    got = replay_samples(d)                       # rank 15 beats can-frames (10)
    assert _Fake.opened == ["lidar"] and [s.seq for s in got] == [7]
    assert len(replay_samples(d, stream="can")) > 100
