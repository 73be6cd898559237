"""oak:// driver: no depthai, no device, device loss and reconnect, emulated live run, URIs."""

import math
import sys
import time

import pytest

from toolpuppet.drivers import RingBuffer, SourceError, open_source, schemes

dai = pytest.importorskip("depthai")

from toolpuppet.drivers import oak_camera  # noqa: E402
from toolpuppet.drivers.oak_camera import OakSource  # noqa: E402


def test_scheme_registered_and_options_checked():
    assert "oak" in schemes()
    with pytest.raises(SourceError, match="unknown option 'tagsize'"):
        open_source("oak://?tagsize=0.1")
    with pytest.raises(SourceError, match="family"):
        open_source("oak://?family=tag99")
    with pytest.raises(SourceError, match="size"):
        open_source("oak://?size=640by400")
    d = open_source("oak://?tag=5&tag_size=0.1&fps=15&size=1280x800")
    assert (d.rig.tag_id, d.rig.tag_size, d.fps, d.size) == (5, 0.1, 15.0, (1280, 800))


def test_without_depthai_says_which_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "depthai", None)       # import depthai → ImportError
    d = open_source("oak://")
    with pytest.raises(SourceError, match=r"pip install toolpuppet\[oak\]"):
        d.open()


def test_missing_device_fails_promptly_with_a_clear_message():
    if dai.Device.getAllAvailableDevices():
        pytest.skip("an OAK is attached")
    t0 = time.monotonic()
    with pytest.raises(SourceError) as e:
        open_source("oak://").open()
    assert time.monotonic() - t0 < 3.0                       # not depthai's 10 s device search
    assert "no OAK device found" in str(e.value) and "udev" in str(e.value) and "emulate" in str(e.value)
    with pytest.raises(SourceError, match="'1844301'"):
        open_source("oak://1844301").open()


def _queue_exception():
    """A real dai.MessageQueue.QueueException, from a closed queue of a host-only pipeline."""
    with dai.Pipeline(False) as p:
        q = p.create(dai.node.AprilTag).out.createOutputQueue()
        q.close()
        try:
            q.get()
        except Exception as e:  # noqa: BLE001
            return e
    raise AssertionError("closed queue did not raise")


class FlakyOak(OakSource):
    """An OAK whose 'device' is the emulator and which loses the device after 4 frames once."""

    def __init__(self, **kw):
        super().__init__(emulate="rag_wipe", **kw)
        self.connects = 0
        self.exc = _queue_exception()

    def frames(self, stop):
        n = 0
        for item in self._emulated_frames(stop):
            yield item
            n += 1
            if self.connects == 0 and n == 4:      # the device goes away after 4 frames
                raise self.exc

    def _reconnectable(self):
        return True

    def _disconnect(self):
        pass

    def _connect(self, first=False):
        self.connects += 1
        if self.connects == 1:
            raise SourceError("no OAK device found (still unplugged)")


def test_device_lost_then_back(monkeypatch):
    monkeypatch.setattr(oak_camera, "BACKOFF_S", (0.05, 0.05))
    d = FlakyOak(fps=10)
    d.open()                    # the emulator stands in for the device's frames
    ring = RingBuffer()
    d.start(ring)
    states = set()
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        st = d.status()
        states.add(st.state)
        if d.connects == 2 and st.samples >= 7:
            break
        time.sleep(0.01)
    d.close()
    assert type(d.exc).__name__ == "QueueException"
    assert d.connects == 2, st                               # one failed retry, then back
    assert "disconnected" in states and st.state == "connected"
    assert st.reconnects == 1 and st.errors >= 2
    assert st.samples >= 7
    got = ring.read_new()
    assert all(s.valid for s in got)


def test_emulated_live_source_runs_the_chain():
    # the emulator runs on the wall clock and skips the ticks it misses (as a camera whose host
    # falls behind): 2 s of ticks, so a loaded machine still shows a few frames
    d = open_source("oak://?emulate=rag_wipe&seconds=2&fps=10")
    ring = RingBuffer()
    d.start(ring)
    assert d.join(20)
    st = d.status()
    d.close()
    assert st.state == "finished"
    got = ring.read_new()
    assert len(got) >= 3 and all(s.valid for s in got)
    seqs = [s.seq for s in got]
    assert seqs == sorted(set(seqs))
    assert all(not math.isnan(s.device_time) for s in got)
    # the rag is on the wall at x = 0.52
    assert all(abs(s.position[0] - 0.52) < 0.01 for s in got)
    assert st.detail["frames"] == len(got)


def test_device_pipeline_construction_needs_a_device():
    """The device half cannot be built in a host-only pipeline (depthai refuses device nodes)."""
    with dai.Pipeline(False) as p:
        with pytest.raises(RuntimeError, match="host only"):
            oak_camera.build_device_pipeline(dai, p)
