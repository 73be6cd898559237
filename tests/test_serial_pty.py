"""End to end through a pseudo-terminal: emulator → serial:// driver → ring buffer."""

import os
import time

import numpy as np
import pytest

from toolpuppet.app.emulate_serial import SerialEmulator
from toolpuppet.core.rotations import quat_angle
from toolpuppet.drivers.base import SourceError
from toolpuppet.drivers.ring import RingBuffer
from toolpuppet.drivers.uri import open_source

from polling import driver_threads, wait_for


def match_truth(emu, samples, key_of):
    """Orientation error (deg) of each sample against the emulated frame it came from."""
    truth = list(emu.truth)
    errs = []
    for s in samples:
        key = key_of(s)
        cands = [tr for tr in truth if tr[1] == key and tr[0] <= s.host_time_ns]
        assert cands, f"sample {s.seq} matches no emulated frame"
        tr = max(cands, key=lambda tr: tr[0])
        errs.append(np.degrees(quat_angle(s.orientation, tr[2])))
    return np.array(errs)


@pytest.fixture
def no_leftover_threads():
    before = set(driver_threads())
    yield
    assert wait_for(lambda: not (set(driver_threads()) - before), 2.0), driver_threads()


def test_witmotion_factory_module_configured_and_tracked(tmp_path, no_leftover_threads):
    # A new module: 9600 baud, 10 Hz, quaternion off. The driver finds the baud, configures it.
    emu = SerialEmulator("witmotion", "hammer", garbage=0.05, seed=1, link=str(tmp_path / "ttyWIT"))
    path = emu.start()
    assert emu.baud == 9600 and emu.rate == 10 and not emu.outputs & 0x200
    drv = open_source(f"serial://{path}?protocol=witmotion&rate=100&setbaud=115200")
    ring = RingBuffer(2048)
    try:
        drv.start(ring)
        assert drv.config_report["verified"]
        assert emu.baud == 115200 and emu.rate == 100 and emu.outputs & 0x200 and emu.saved[0x04] == 0x06
        assert wait_for(lambda: ring.written >= 60)
        st = drv.status()
        assert st.connected and st.state == "connected"
        got = ring.read_new()
        errs = match_truth(emu, got, lambda s: s.device_time)
        assert errs.max() <= 0.1, errs.max()
        assert all(s.valid and np.isfinite(s.device_time) for s in got)

        # Unplug: disconnected, no crash; plug back in (saved settings survive the power cycle).
        emu.unplug()
        assert wait_for(lambda: drv.status().state == "disconnected")
        n = ring.written
        time.sleep(0.2)
        assert ring.written == n and drv.running
        emu.replug()
        assert wait_for(lambda: drv.status().state == "connected" and ring.written > n + 20)
        st = drv.status()
        assert st.reconnects == 1 and st.connected
        errs = match_truth(emu, ring.read_new()[-20:], lambda s: s.device_time)
        assert errs.max() <= 0.1
    finally:
        drv.close()
        emu.close()
    assert drv.status().state == "closed"


def test_bno08x_rvc_tracked_unplug_replug(no_leftover_threads, tmp_path):
    emu = SerialEmulator("bno08x-rvc", "bat", dropouts=0.02, corrupt=0.02, seed=2, link=str(tmp_path / "ttyBNO"))
    path = emu.start()
    drv = open_source(f"serial://{path}?protocol=bno08x-rvc&tool=bat")
    ring = RingBuffer(1024)
    try:
        drv.start(ring)
        assert wait_for(lambda: ring.written >= 80)
        got = ring.read_new()
        errs = match_truth(emu, got, lambda s: s.seq % 256)
        assert errs.max() <= 0.1, errs.max()
        assert wait_for(lambda: drv.status().sample_rate_hz > 0)
        st = drv.status()
        assert st.connected and 85 < st.sample_rate_hz < 110      # 100 Hz less 2 % dropouts
        emu.unplug()
        assert wait_for(lambda: not drv.status().connected)
        emu.replug()
        assert wait_for(lambda: drv.status().connected and ring.written > len(got) + 30)
        assert drv.status().reconnects == 1
        st = drv.status()
        assert st.errors >= 0 and st.device_drops >= 0
    finally:
        drv.close()
        emu.close()


def test_corrupted_and_dropped_frames_are_counted(no_leftover_threads):
    emu = SerialEmulator("bno08x-rvc", "hammer", dropouts=0.1, corrupt=0.1, seed=5)
    drv = open_source(f"serial://{emu.start()}?protocol=bno08x-rvc")
    ring = RingBuffer(1024)
    try:
        drv.start(ring)
        assert wait_for(lambda: ring.written >= 100)
        st = drv.status()
        assert st.detail["checksum_errors"] > 0 and st.device_drops > 0 and st.errors > 0
        errs = match_truth(emu, ring.read_new(), lambda s: s.seq % 256)
        assert errs.max() <= 0.1          # no sample from a bad frame
    finally:
        drv.close()
        emu.close()


def test_wrong_baud_gives_no_samples_but_auto_finds_it(no_leftover_threads):
    emu = SerialEmulator("witmotion", "rag", baud=115200, rate=50)
    path = emu.start()
    drv = None
    try:
        drv = open_source(f"serial://{path}?protocol=witmotion&baud=9600")
        ring = RingBuffer(256)
        drv.start(ring)
        assert wait_for(lambda: drv.status().detail["skipped_bytes"] > 500, 5.0)
        # Line noise can, rarely, pass the 8-bit checksum by chance; 20 real samples were sent.
        assert ring.written <= 2
        drv.close()
        drv = open_source(f"serial://{path}?protocol=witmotion")     # baud=auto by default
        drv.start(ring)
        assert drv.baud == 115200
        assert wait_for(lambda: ring.written >= 10)
    finally:
        if drv is not None:
            drv.close()
        emu.close()


def test_missing_port_message_lists_ports_and_what_to_check(tmp_path):
    drv = open_source(f"serial://{tmp_path}/ttyNOPE?protocol=witmotion&baud=9600")
    with pytest.raises(SourceError) as e:
        drv.open()
    msg = str(e.value)
    assert "ttyNOPE" in msg and "serial ports present" in msg and "dialout" in msg
    assert not driver_threads()


def test_permission_denied_names_the_dialout_group(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root opens anything")
    emu = SerialEmulator("witmotion", "hammer", link=str(tmp_path / "ttyP"))
    emu.start()
    try:
        os.chmod(os.path.realpath(emu.path), 0o000)
        with pytest.raises(SourceError, match="dialout"):
            open_source(f"serial://{emu.path}?protocol=witmotion&baud=9600").open()
    finally:
        emu.close()


def test_setup_imu_configures_a_factory_module(no_leftover_threads, tmp_path):
    from toolpuppet.drivers.serial_imu import setup_imu
    emu = SerialEmulator("witmotion", "hammer", link=str(tmp_path / "ttyW"))
    path = emu.start()
    lines = []
    try:
        assert setup_imu(path, out=lines.append) == 0
        assert emu.saved == {0x02: 0x020F, 0x03: 0x09, 0x04: 0x06}      # outputs+quat, 100 Hz, 115200, saved
        assert "read back matches" in lines[-2] and "baud=115200" in lines[-1]
        emu.unplug()
        emu.replug()                                                    # power cycle keeps it
        assert emu.baud == 115200 and emu.rate == 100
        assert setup_imu(path, rate=30, out=lines.append) == 1 and "choose from" in lines[-1]
    finally:
        emu.close()


@pytest.mark.parametrize("emulated, query, advice", [
    ("witmotion", "protocol=witmotion&baud=9600", "at 9600 baud but no valid witmotion packet: try baud=auto"),
    ("bno08x-rvc", "protocol=witmotion&baud=115200", "these are bno08x-rvc packets, use protocol=bno08x-rvc"),
    ("witmotion", "protocol=bno08x-rvc", "these are witmotion packets, use protocol=witmotion"),
    ("bno08x-rvc", "protocol=bno08x-rvc&baud=9600", "the BNO08x in RVC mode sends at 115200 baud, use baud=115200"),
])
def test_bytes_without_packets_say_which_baud_or_protocol_to_try(no_leftover_threads, monkeypatch,
                                                                 emulated, query, advice):
    """A wrong baud= or protocol= gave `connected, 0.0 Hz, 0 samples, 0 errors` and no clue: after
    a window of bytes with no valid packet the status line says what to try (serial_probe.LinkHint)."""
    monkeypatch.setattr("toolpuppet.drivers.serial_probe.HINT_WINDOW_S", 1.0)
    emu = SerialEmulator(emulated, "rag", **({"baud": 115200, "rate": 50} if emulated == "witmotion" else {}))
    path = emu.start()
    drv = open_source(f"serial://{path}?{query}")
    try:
        drv.start(RingBuffer(256))
        assert wait_for(lambda: "hint" in drv.status().detail, 5.0)
        st = drv.status()
        assert advice in st.line() and st.line().count("\n") == 0 and st.detail["hint"].startswith(path)
    finally:
        drv.close()
        emu.close()


def test_the_hint_goes_once_packets_flow(no_leftover_threads, monkeypatch):
    monkeypatch.setattr("toolpuppet.drivers.serial_probe.HINT_WINDOW_S", 0.5)
    emu = SerialEmulator("witmotion", "rag", baud=115200, rate=50)
    drv = open_source(f"serial://{emu.start()}?protocol=witmotion&baud=115200")
    try:
        drv.start(RingBuffer(256))
        time.sleep(1.3)
        assert drv.status().samples > 20 and "hint" not in drv.status().detail and not drv.status().last_error
    finally:
        drv.close()
        emu.close()
