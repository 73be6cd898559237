"""Raw recording and replay: bit-for-bit replays, truncated and damaged sessions, no pickle."""

import json
import os
import time
import warnings

import pytest

from toolpuppet.app.emulate_serial import SerialEmulator
from toolpuppet.drivers.base import SourceError
from toolpuppet.drivers.ring import RingBuffer
from toolpuppet.drivers.session import Recorder, SessionError, SessionTruncatedWarning, read_manifest, read_records
from toolpuppet.drivers.session_replay import replay_samples
from toolpuppet.drivers.uri import open_source


def record_live(tmp_path, protocol, query, seconds=0.8, **emu_kw):
    emu = SerialEmulator(protocol, "hammer", garbage=0.1, corrupt=0.03, seed=4, **emu_kw)
    uri = f"serial://{emu.start()}?protocol={protocol}{query}"
    drv = open_source(uri)
    rec = Recorder(tmp_path / protocol, source_uri=uri, tool="hammer", calibration={"note": "test"})
    drv.record_to(rec)
    live = []
    drv.on_sample = live.append
    try:
        drv.start(RingBuffer(1024))
        time.sleep(seconds)
    finally:
        drv.close()
        rec.close()
        emu.close()
    return tmp_path / protocol, live


@pytest.mark.parametrize("protocol,query", [("witmotion", "&rate=100&setbaud=115200"), ("bno08x-rvc", "")])
def test_recorded_session_replays_bit_for_bit(tmp_path, protocol, query):
    d, live = record_live(tmp_path, protocol, query)
    assert len(live) > 40
    m = read_manifest(d)
    assert m["source_uri"].startswith("serial://") and m["tool"] == "hammer" and m["closed"]
    assert m["streams"][0]["kind"] == "serial-bytes" and m["streams"][0]["protocol"] == protocol
    rep = replay_samples(d)
    assert len(rep) == len(live)
    assert all(a.same_as(b) for a, b in zip(live, rep))
    rep2 = replay_samples(d)                            # deterministic
    assert all(a.same_as(b) for a, b in zip(rep, rep2))
    # TX (configuration) and connect events are kept too.
    types = {r.type for r in read_records(d / "serial.tprec")}
    assert {1, 3} <= types and (protocol != "witmotion" or 2 in types)


def test_replay_source_paced_and_through_the_uri(tmp_path):
    d, live = record_live(tmp_path, "bno08x-rvc", "", seconds=0.5)
    drv = open_source(f"replay://{d}?speed=4")
    ring = RingBuffer(1024)
    t0 = time.monotonic()
    drv.start(ring)
    assert drv.join(5.0)
    took = time.monotonic() - t0
    drv.close()
    got = ring.read_new()
    assert len(got) == len(live) and 0.05 < took < 0.5
    off = drv.host_offset_ns
    assert all(a.same_as(b, host_offset_ns=off) for a, b in zip(got, live))


def test_truncated_session_replays_up_to_the_cut_with_a_warning(tmp_path):
    d, live = record_live(tmp_path, "witmotion", "&rate=100&setbaud=115200")
    f = d / "serial.tprec"
    recs = list(read_records(f))
    rx = [r for r in recs if r.type == 1 and len(r.payload) >= 10]
    cut_rec = rx[len(rx) // 2]
    os.truncate(f, cut_rec.offset + 20 + 5)             # inside that record's payload
    with pytest.warns(SessionTruncatedWarning, match=f"byte offset {cut_rec.offset}"):
        rep = replay_samples(d)
    assert 0 < len(rep) < len(live)
    assert all(a.same_as(b) for a, b in zip(rep, live))
    # And through the URI: the status names the cut.
    drv = open_source(f"replay://{d}?speed=max")
    ring = RingBuffer(4096)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        drv.start(ring)
        assert drv.join(5.0)
    assert drv.status().detail["truncated_at"] == cut_rec.offset and "truncated" in drv.status().last_error
    drv.close()


def test_damaged_record_is_refused_with_its_offset(tmp_path):
    d, _ = record_live(tmp_path, "bno08x-rvc", "", seconds=0.3)
    f = d / "serial.tprec"
    recs = list(read_records(f))
    target = recs[len(recs) // 2]
    data = bytearray(f.read_bytes())
    data[target.offset + 20] ^= 0xFF                    # a payload byte: CRC mismatch
    f.write_bytes(bytes(data))
    with pytest.raises(SessionError, match=f"offset {target.offset}"):
        replay_samples(d)
    data[target.offset + 4:target.offset + 8] = (1 << 30).to_bytes(4, "little")   # absurd length
    f.write_bytes(bytes(data))
    with pytest.raises(SessionError, match="damaged"):
        list(read_records(f))


@pytest.mark.parametrize("manifest,match", [
    ("not json", "not valid JSON"),
    (json.dumps({"format": "something-else"}), "not a toolpuppet-session"),
    (json.dumps({"format": "toolpuppet-session", "version": 99, "streams": []}), "newer"),
    (json.dumps({"format": "toolpuppet-session", "version": 1,
                 "streams": [{"name": "s", "kind": "serial-bytes", "file": "../../etc/passwd"}]}), "refused"),
])
def test_hostile_manifest_refused(tmp_path, manifest, match):
    (tmp_path / "manifest.json").write_text(manifest)
    with pytest.raises(SessionError, match=match):
        read_manifest(tmp_path)
    with pytest.raises(SourceError):
        open_source(f"replay://{tmp_path}").open()


def test_not_a_session(tmp_path):
    with pytest.raises(SourceError, match="not a recorded session"):
        open_source(f"replay://{tmp_path}").open()
    (tmp_path / "x.tprec").write_bytes(b"\x80\x04pickle")
    with pytest.raises(SessionError, match="bad header"):
        list(read_records(tmp_path / "x.tprec"))


def test_sim_source_records_samples_and_replays_them(tmp_path):
    drv = open_source("sim://hammer?rate=200&seed=1")
    rec = Recorder(tmp_path / "s", source_uri=drv.name)
    drv.record_to(rec)
    live = []
    drv.on_sample = live.append
    drv.start(RingBuffer(512))
    time.sleep(0.3)
    drv.close()
    rec.close()
    rep = replay_samples(tmp_path / "s")
    assert len(rep) == len(live) > 20 and all(a.same_as(b) for a, b in zip(live, rep))


def test_recorder_refuses_to_overwrite_a_session(tmp_path):
    Recorder(tmp_path, source_uri="sim://hammer").close()
    with pytest.raises(SessionError, match="already holds"):
        Recorder(tmp_path, source_uri="sim://hammer")


def test_no_pickle_in_the_session_code():
    import toolpuppet.drivers.session as s
    import toolpuppet.drivers.session_replay as r
    src = open(s.__file__).read() + open(r.__file__).read()
    assert "pickle" not in src.replace("unpickled", "") and "allow_pickle=True" not in src and "eval(" not in src


def test_live_records_and_the_session_replays(tmp_path, capsys):
    from toolpuppet.app.live import run_live
    lines = []
    d = tmp_path / "rec"
    assert run_live("sim://hammer?rate=100", "hammer", 1.3, str(d), out=lines.append) == 0
    assert any("connected" in line and "Hz" in line for line in lines)
    m = read_manifest(d)
    assert m["tool"] == "hammer" and "profile_toml" in m["calibration"] and m["closed"]
    rep = replay_samples(d)
    assert len(rep) > 80
    lines.clear()
    assert run_live(f"replay://{d}?speed=max", "hammer", 3.0, out=lines.append) == 0
    assert "finished" in lines[-1]
    assert run_live("serial:///nonexistent/tty?protocol=witmotion&baud=9600", "hammer", 1.0, out=lines.append) == 2
    assert "serial ports present" in lines[-1]
