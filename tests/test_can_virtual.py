"""Emulator → python-can virtual bus → can:// driver → ring buffer, with the faults of issue 4."""

import time

import numpy as np
import pytest

from toolpuppet.app.emulate_can import CanRigEmulator
from toolpuppet.drivers import RingBuffer, SourceError, open_source

from can_helpers import capture_groups, channel_name, pose_errors
from polling import driver_threads, wait_for


@pytest.fixture
def no_leftover_threads():
    before = set(driver_threads())
    yield
    assert wait_for(lambda: not (set(driver_threads()) - before), 2.0), driver_threads()


def run(rig, motion, mode, seconds, **emu_kw):
    emu = CanRigEmulator(rig, motion, channel=channel_name(rig), mode=mode, **emu_kw)
    uri = emu.start()
    drv = open_source(uri)
    groups = capture_groups(drv)
    ring = RingBuffer(8192)
    return emu, drv, ring, groups


@pytest.mark.parametrize("rig,motion,mode", [("drill_rail", "drill", "sync"), ("measuring_arm6", "drill", "sync"),
                                             ("measuring_arm6", "hammer", "event")])
def test_pose_matches_rig_fk_of_emulated_joints(rig, motion, mode, no_leftover_threads):
    emu, drv, ring, groups = run(rig, motion, mode, 1.0, speed=3.0)
    try:
        drv.start(ring)
        assert wait_for(lambda: drv.status().samples >= 150, 5.0), drv.status().line()
        st = drv.status()
    finally:
        drv.close()
        emu.close()
    samples = ring.read_new()
    pe, ae = pose_errors(emu, samples, groups)
    assert len(pe) >= 150
    assert pe.max() <= 0.5e-3 and ae.max() <= 0.1, (pe.max(), ae.max())
    # the tool really moved (not a frozen pose), and nothing went wrong on a clean bus
    pos = np.array([s.position for s in samples if s.valid])
    assert np.ptp(pos, axis=0).max() > 0.02
    d = st.detail
    assert st.errors == 0 and d["lost_nodes"] == [] and d["incomplete"] == 0, d
    assert d["nmt_sent"] >= emu.rig.n          # NMT start to every node (again after their boot-up)
    assert all(n["state"] == "operational" for n in d["nodes"].values())


def test_node_stopping_detected_within_three_heartbeats_and_recovers(no_leftover_threads):
    emu, drv, ring, groups = run("drill_rail", "drill", "sync", 0, heartbeat_ms=100)
    try:
        drv.start(ring)
        assert wait_for(lambda: drv.status().samples >= 20)
        t0 = time.monotonic()
        emu.stop_node(3)
        assert wait_for(lambda: 3 in drv.status().detail["lost_nodes"], 1.0)
        detected = time.monotonic() - t0
        assert detected <= 3 * 0.100, detected
        st = drv.status()
        assert "node 3" in st.last_error and st.detail["nodes"][3]["lost"]
        ring.read_new()
        time.sleep(0.2)
        assert not [s for s in ring.read_new() if s.valid]       # no pose while a joint is unknown
        latest = ring.latest()
        assert latest is not None and not latest.valid          # the last word is "invalid": avatar holds
        n_before = drv.status().samples
        emu.revive_node(3)                                     # boot-up → NMT start → PDOs again
        assert wait_for(lambda: drv.status().detail["lost_nodes"] == [] and ring.latest().valid, 2.0)
        st = drv.status()
        assert st.samples > n_before and st.detail["nodes"][3]["bootups"] >= 1 and st.detail["recoveries"] >= 1
    finally:
        drv.close()
        emu.close()


def test_faults_counted_none_fatal(no_leftover_threads):
    emu, drv, ring, groups = run("drill_rail", "drill", "sync", 0)
    try:
        drv.start(ring)
        assert wait_for(lambda: drv.status().samples >= 10)
        emu.inject(0x181, b"\x01\x02")                     # TPDO with DLC 2 (wrong)
        emu.inject(0x702, b"\x05\x05")                     # heartbeat with DLC 2
        emu.inject(0x123, b"\x00")                         # nobody's COB-ID
        emu.inject(0x1A5, b"\x00" * 4)                     # TPDO of a node not in the rig
        emu.inject(0x18FF1234, b"\x00" * 8, extended=True)  # a J1939-style extended frame
        emu.send_emcy(2, 0x5000, 0x81, b"\x01")            # EMCY: device hardware
        emu.error_frame()                                  # a bus error
        assert wait_for(lambda: drv.status().detail["error_frames"] >= 1, 2.0)
        d = drv.status().detail
        assert d["wrong_dlc"] == 2 and d["unknown_ids"] == 3 and d["emcy"] == 1, d
        assert "0x123" in d["unknown_ids_seen"] and "0x5000" in d["emcy_log"][0]
        n = drv.status().samples
        emu.error_frame(bus_off=True)                      # bus-off: the driver re-opens the bus
        assert wait_for(lambda: drv.status().detail["bus_restarts"] == 1 and drv.status().samples > n + 10, 3.0)
        st = drv.status()
        assert st.reconnects >= 1 and st.state == "connected" and st.detail["bus_off"] == 1
        assert st.errors >= 2 + 3 + 2 + 1, st
        assert drv.running
    finally:
        drv.close()
        emu.close()


def test_interface_vanishing_and_returning_survived(no_leftover_threads):
    emu, drv, ring, groups = run("drill_rail", "drill", "sync", 0)
    try:
        drv.start(ring)
        assert wait_for(lambda: drv.status().samples >= 10)
        for k in range(2):
            n = drv.status().samples
            drv.bus.shutdown()                             # the interface goes away under the driver
            assert wait_for(lambda: drv.status().detail["vanished"] >= k + 1, 2.0)
            assert wait_for(lambda: drv.status().samples > n + 10, 3.0), drv.status().line()
        st = drv.status()
        assert st.reconnects >= 2 and st.state == "connected" and drv.running
    finally:
        drv.close()
        emu.close()


def test_event_mode_4_encoders_1khz_no_frame_lost(no_leftover_threads):
    emu = CanRigEmulator("drill_rail", "drill", channel=channel_name("1k"), mode="event", rate=1000,
                         start_operational=True)
    drv = open_source(emu.uri())
    ring = RingBuffer(8192)
    try:
        drv.start(ring)                                    # listening before the first frame is sent
        emu.start()
        time.sleep(2.0)
        emu.close()                                        # stop sending, then let the driver drain
        assert wait_for(lambda: drv.status().detail["tpdo"] >= emu.frames_sent["tpdo"], 3.0)
        st = drv.status()
    finally:
        drv.close()
        emu.close()
    d = st.detail
    assert emu.frames_sent["tpdo"] >= 4 * 1000 * 1.5
    assert d["tpdo"] == emu.frames_sent["tpdo"], (d["tpdo"], emu.frames_sent)          # every frame counted
    assert d["groups"] == emu.snapshots and st.samples == emu.snapshots, str({k: v for k, v in d.items() if k not in ("nodes", "rig_toml")})
    assert d["replaced"] == 0 and d["out_of_window"] == 0 and ring.dropped == 0


def test_open_errors_name_the_interface():
    with pytest.raises(SourceError, match="python-can has no interface 'nosuch'"):
        open_source("can://nosuch/x").open()
    with pytest.raises(SourceError, match="PCAN-Basic"):
        open_source("can://pcan/PCAN_USBBUS1?bitrate=500000").open()
    with pytest.raises(SourceError, match="socketcan"):
        open_source("can://socketcan/can9").open()
    with pytest.raises(SourceError, match="nodes= gives 3 node ids but rig drill_rail has 4 joints"):
        open_source("can://virtual/x?nodes=1,2,3")
    with pytest.raises(SourceError, match="unknown option 'speeed'"):
        open_source("can://virtual/x?speeed=2")
    with pytest.raises(SourceError, match="<interface>/<channel>"):
        open_source("can://virtual")
    with pytest.raises(SourceError, match="no rig named 'gantry'"):
        open_source("can://virtual/x?rig=gantry")


@pytest.mark.parametrize("uri, option", [
    ("can://socketcan/can0?bitrate=1e12", "bitrate"),
    ("can://socketcan/can0?bitrate=1000000000000", "bitrate"),
    ("can://virtual/x?sync=1e9", "sync"),
    ("can://virtual/x?heartbeat_ms=3.2e10", "heartbeat_ms"),        # a year
    ("can://virtual/x?heartbeat_ms=1e400", "heartbeat_ms"),
    ("can://virtual/x?window_ms=86400000", "window_ms"),            # a day
    ("can://virtual/x?retry_max=31536000", "retry_max"),            # a year between re-opens
    ("can://slcan//dev/ttyACM0?sleep_after_open=1e7", "sleep_after_open"),
    ("can://slcan//dev/ttyACM0?tty_baudrate=1e15", "tty_baudrate"),
    ("can://virtual/x?nodes=1,2,3,128", "nodes"),
    ("can://virtual/x?nodes=1,2,3,99999999999999999999", "nodes"),
    ("can://log/replay_logs/can_drill?heartbeat_ms=1e12", "heartbeat_ms"),
])
def test_absurd_numeric_options_are_refused_naming_the_option(uri, option):
    """A number no bus has (a terabit, a heartbeat a year apart) is a clear one-line error naming
    the option, before anything is opened, not a source that waits for ever."""
    with pytest.raises(SourceError) as e:
        open_source(uri)
    text = str(e.value)
    assert f"option {option}=" in text and "\n" not in text, text
