"""A disk that fills while recording: the recording stops and says so (status line, HUD notice, exit
status), the source and the avatar run on, and what was written replays (drivers/session.Recorder)."""

import errno
import os
import resource
import subprocess
import sys
import threading
import time
import warnings

import pytest

from polling import wait_for
from toolpuppet.drivers.ring import RingBuffer
from toolpuppet.drivers.session import SAMPLE, Recorder, SessionTruncatedWarning, read_manifest, read_records
from toolpuppet.drivers.session_replay import replay_samples
from toolpuppet.drivers.uri import open_source


class FullDisk:
    """A stream file that takes `budget` more bytes, then fails as a full disk does: the write
    that crosses the limit puts part of its bytes on disk and raises ENOSPC."""

    def __init__(self, f, budget: int) -> None:
        self.f, self.budget = f, budget

    def write(self, data) -> int:
        if self.budget <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        n = self.f.write(data[:self.budget])
        self.budget -= n
        return n

    def __getattr__(self, name):
        return getattr(self.f, name)


def fill_disk(rec: Recorder, budget: int) -> None:
    for w in rec.streams.values():
        w._f = FullDisk(w._f, budget)


def test_disk_full_stops_the_recording_and_keeps_what_was_written(tmp_path):
    d = tmp_path / "take"
    rec = Recorder(d, source_uri="sim://bat_swing", tool="bat")
    drv = open_source("sim://bat_swing?rate=500")
    drv.record_to(rec)
    fill_disk(rec, 5000)                  # ~50 sample records, then the disk is full
    drv.start(RingBuffer(4096))
    try:
        assert wait_for(lambda: rec.failure is not None, 5.0)
        n = drv.status().samples
        assert wait_for(lambda: drv.status().samples > n + 50, 5.0)    # the source runs on
        assert drv.running
    finally:
        drv.close()
    rec.close()                           # no OSError out of close either
    assert rec.failure == "recording stopped (disk full)"
    m = read_manifest(d)
    assert m["failure"] == "recording stopped (disk full)" and m["closed"] is True
    size = os.path.getsize(d / "sim.tprec")
    assert 0 < size <= 5000 + 16 and size == m["streams"][0]["bytes"]
    with warnings.catch_warnings():
        warnings.simplefilter("error", SessionTruncatedWarning)      # cut back to a whole record
        samples = replay_samples(d)
    # as many samples as whole records before the cut (how many depends on the writer's batches)
    assert len(samples) == sum(r.type == SAMPLE for r in read_records(d / "sim.tprec"))
    assert [s.seq for s in samples] == list(range(len(samples)))


def test_a_full_disk_at_close_keeps_the_first_manifest_and_no_temp_file(tmp_path, monkeypatch):
    d = tmp_path / "take"
    rec = Recorder(d, source_uri="sim://bat_swing", tool="bat")
    drv = open_source("sim://bat_swing?rate=500")
    drv.record_to(rec)
    drv.start(RingBuffer(4096))
    assert wait_for(lambda: drv.status().samples > 60, 10.0)
    drv.close()
    emitted = drv.status().samples

    def no_space(*_a, **_k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("toolpuppet.drivers.session.json.dump", no_space)
    rec.close()
    monkeypatch.undo()
    assert rec.failure == "recording stopped (disk full)"
    assert sorted(p.name for p in d.iterdir()) == ["manifest.json", "sim.tprec"]
    assert read_manifest(d)["closed"] is False and len(replay_samples(d)) == emitted     # all written at close


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_FSIZE as the full disk")
def test_live_console_says_the_recording_stopped_and_runs_on(tmp_path):
    """`live --console --record` with a 20 kB file-size limit (the kernel refuses the write that
    passes it, EFBIG, as it refuses one on a full disk): one line says so, the status lines go on
    with the avatar animated, exit status 1, no traceback, and the take replays."""
    d = tmp_path / "take"

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))

    r = subprocess.run([sys.executable, "-m", "toolpuppet.app.cli", "live", "--console", "--source",
                        "sim://bat_swing?rate=200", "--tool", "bat", "--seconds", "4", "--record", str(d)],
                       capture_output=True, text=True, timeout=60, preexec_fn=limit)
    out = r.stdout + r.stderr
    assert r.returncode == 1 and "Traceback" not in out, out
    lines = out.splitlines()
    said = [k for k, line in enumerate(lines) if line == f"recording stopped (file size limit): {d} keeps what was "
                                                           "written before it"]
    assert len(said) == 1, out
    after = [line for line in lines[said[0]:] if "animated" in line]
    assert after and all(line.endswith("| recording stopped (file size limit)") for line in after), out
    assert lines[-1].startswith("recording stopped (file size limit)")
    assert len(replay_samples(d)) > 100


def test_viewer_ends_the_take_and_says_so_in_the_hud(tmp_path):
    pytest.importorskip("moderngl")
    from toolpuppet.app.viewer.app import Outputs, ViewOptions, Viewer
    from toolpuppet.app.viewer.gl import headless_context
    try:
        ctx = headless_context()
    except Exception as e:
        pytest.skip(f"no EGL: {e}")
    take = tmp_path / "take"
    lines = []
    v = Viewer(ctx, (160, 120), [("sim://bat_swing?rate=500", "bat")], options=ViewOptions(ghost=False), hud=True,
               outputs=Outputs(record=str(take)), out=lines.append)
    try:
        fill_disk(v.takes._rec, 3000)
        end = time.monotonic() + 10
        while v.take_failure is None and time.monotonic() < end:
            v.frame()
            time.sleep(1 / 60)
        frames = v.frames
        for _ in range(5):
            v.frame()
        assert v.frames == frames + 5 and v.loop.driver.running          # the avatar runs on
    finally:
        v.close()
        ctx.release()
    said = f"recording stopped (disk full): {take} keeps what was written before it (it replays)"
    assert v.take_failure == "recording stopped (disk full)" and v.notice == said
    assert lines == [f"recording into {take}", said]                   # no second take started by itself
    with warnings.catch_warnings():
        warnings.simplefilter("error", SessionTruncatedWarning)
        samples = replay_samples(take)
    assert len(samples) == sum(r.type == SAMPLE for r in read_records(take / "sim.tprec"))


def test_a_full_disk_at_the_start_is_one_line_and_exit_2(tmp_path, monkeypatch):
    from toolpuppet.app.live import run_live
    from toolpuppet.drivers import session

    def no_space(*_a, **_k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(session.StreamWriter, "__init__", no_space)     # the stream file cannot be made
    text = []
    assert run_live("sim://bat_swing", "bat", seconds=1.0, record_dir=str(tmp_path / "take"), out=text.append) == 2
    assert text == [f"cannot record into {tmp_path / 'take'}: [Errno 28] No space left on device"]
    assert not [t for t in threading.enumerate() if t.name == "toolpuppet-recorder"]


def test_disk_full_stops_the_can_log_at_a_whole_line_its_sidecar_covers(tmp_path):
    """can.log and can.log.crc (drivers.can_log_crc) on a disk that fills: the recording stops and
    says so (Recorder.failure), the bus runs on, and both files end at the same whole line."""
    from toolpuppet.app.emulate_can import CanRigEmulator
    from toolpuppet.drivers.can_log import CanLogDamageWarning, replay_can_samples
    from toolpuppet.drivers.can_log_crc import MAGIC

    d = tmp_path / "take"
    emu = CanRigEmulator("drill_rail", "drill", channel=f"full-{os.getpid()}-{time.monotonic_ns()}")
    drv = open_source(emu.uri())
    rec = Recorder(d, source_uri=drv.name)
    drv.record_to(rec)
    f = drv._logger.file
    f._log = FullDisk(f._log, 20_000)     # ~500 candump lines, then the disk is full
    try:
        drv.start(RingBuffer(4096))
        emu.start()
        assert wait_for(lambda: rec.failure is not None, 10.0)
        n = drv.status().samples
        assert wait_for(lambda: drv.status().samples > n + 50, 5.0)    # the source runs on
    finally:
        drv.close()
        emu.close()
    rec.close()
    assert rec.failure == "recording stopped (disk full)" and read_manifest(d)["failure"] == rec.failure
    log = (d / "can.log").read_bytes()
    lines = log.splitlines(keepends=True)
    assert 0 < len(log) <= 20_000 and log.endswith(b"\n")
    assert (d / "can.log.crc").read_bytes()[:len(MAGIC)] == MAGIC
    assert os.path.getsize(d / "can.log.crc") == len(MAGIC) + 4 * len(lines)
    with warnings.catch_warnings():
        warnings.simplefilter("error", CanLogDamageWarning)          # every line there and checked
        samples, src = replay_can_samples(d)
    assert len(samples) > 10 and src.status().errors == 0
