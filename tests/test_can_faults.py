"""The CAN link's faults (#14), each produced by the emulator: reply delay after SYNC, garbage on the
SLCAN line, EMCY and its reset, pre-operational without boot-up, a node that falls silent, a
reconnect; and what the driver, the status, the session and the replay make of each."""

import time

import numpy as np

from toolpuppet.app.emulate_can import CanRigEmulator
from toolpuppet.drivers import RingBuffer, open_source
from toolpuppet.drivers.session import EVENT, Recorder, read_records

from can_helpers import channel_name
from polling import wait_for


def slcan_rig(tmp_path, **kw):
    emu = CanRigEmulator("drill_rail", "drill", transport="slcan", link=str(tmp_path / "slcan"), **kw)
    return emu, emu.start()


def test_sync_samples_carry_their_sync_time_under_reply_jitter(tmp_path):
    # replies leave 1.2 ms (median) to 34 ms after their SYNC, as on the rig
    emu, uri = slcan_rig(tmp_path, reply_delay_ms=(1.2, 34.0), seed=3)
    drv = open_source(uri, io="process")            # the emulator's thread keeps this interpreter
    ring = RingBuffer(1 << 14)
    try:
        drv.start(ring)
        assert wait_for(lambda: ring.written >= 250, 15.0), drv.status().line()
    finally:
        drv.close()
        emu.close()
    c = emu.conformance(ring.read_new())
    delays = np.array(emu.reply_delays)
    assert np.percentile(delays, 99) > 0.010              # the jitter is there …
    assert c["unmatched"] == 0 and c["n"] >= 200
    # … and the stamps are the SYNCs', not the replies' (stamped on receipt: p50 ≈ 1.2 ms, p95 ≈ 7 ms
    # late). The emulator shares this interpreter, so its own wake-ups (the encoders' latch) jitter
    # on a loaded machine: the percentiles judged here leave room for that; bench/bench_can.py
    # prints p50/p95/max with the emulator unloaded.
    assert np.percentile(np.abs(c["timing_err"]), 50) <= 0.5e-3, np.percentile(c["timing_err"], [50, 95])
    assert np.percentile(c["position_err"], 75) <= 0.5e-3, np.percentile(c["position_err"], [50, 75, 95])


def test_garbage_on_the_slcan_line_resyncs_without_a_reconnect(tmp_path, monkeypatch):
    from toolpuppet.drivers import can_slcan
    opened = []
    real_init = can_slcan.ResyncSlcanBus.__init__
    monkeypatch.setattr(can_slcan.ResyncSlcanBus, "__init__",
                        lambda self, *a, **kw: (opened.append(kw), real_init(self, *a, **kw))[1])
    emu, uri = slcan_rig(tmp_path)
    drv = open_source(uri)                                # (no sleep_after_open given)
    ring = RingBuffer(4096)
    try:
        drv.start(ring)
        assert wait_for(lambda: drv.status().samples >= 30, 5.0), drv.status().line()
        for junk in (b"\xff", b"t1X2\r", b"\xfe\xfe", b"t18"):    # the last one is cut by the next frame's t
            emu.garbage(junk)
            time.sleep(0.05)
        n = drv.status().samples
        assert wait_for(lambda: drv.status().samples >= n + 50, 5.0), drv.status().line()
        st = drv.status()
    finally:
        drv.close()
        emu.close()
    assert opened[0]["sleep_after_open"] == 0.0           # the default for slcan: no 2 s wait at open
    d = st.detail
    assert st.reconnects == 0 and d["opens"] == 1 and st.state == "connected", st.line()
    assert d["line_faults"] >= 3 and st.errors >= 3 and "SLCAN" in " ".join(d["problems"]), d["problems"]


def test_emcy_and_its_reset_reach_status_errors_session_and_replay(tmp_path):
    emu = CanRigEmulator("drill_rail", "drill", channel=channel_name("emcy"))
    drv = open_source(emu.uri())
    rec = Recorder(tmp_path / "take", source_uri=drv.name)
    drv.record_to(rec)
    ring = RingBuffer(4096)
    try:
        drv.start(ring)
        emu.start()
        assert wait_for(lambda: drv.status().samples >= 20, 5.0), drv.status().line()
        errors = drv.status().errors
        emu.send_emcy(2, 0x7300, 0x01)
        assert wait_for(lambda: drv.status().detail["active_emcy"], 2.0)
        st = drv.status()
        assert st.errors == errors + 1 and "node 2 EMCY 0x7300" in st.last_error and "register 0x01" in st.last_error
        assert st.last_error.endswith("(active)") and "EMCY 0x7300" in st.line()      # the HUD shows the line
        emu.emcy_reset(2)
        assert wait_for(lambda: not drv.status().detail["active_emcy"], 2.0)
        st = drv.status()
        assert st.errors == errors + 1 and st.last_error.endswith("; reset"), st.last_error
        assert st.detail["emcy_resets"] == 1 and any("EMCY reset" in e for e in st.detail["events"])
    finally:
        drv.close()
        emu.close()
        rec.close()
    events = [r.payload.decode() for r in read_records(tmp_path / "take" / "can.tprec") if r.type == EVENT]
    assert any("node 2 EMCY 0x7300" in e for e in events) and any("node 2: EMCY reset" in e for e in events)
    rep = open_source(f"can://log/{tmp_path / 'take'}?speed=max")
    rep.start(RingBuffer(4096))
    assert rep.join(10)
    d = rep.status().detail
    rep.close()
    assert d["emcy_errors"] == 1 and d["emcy_resets"] == 1 and d["active_emcy"] == {}


def test_pre_operational_without_boot_up_is_started_again():
    emu = CanRigEmulator("drill_rail", "drill", channel=channel_name("preop"))
    drv = open_source(emu.uri())
    ring = RingBuffer(4096)
    try:
        drv.start(ring)
        emu.start()
        assert wait_for(lambda: drv.status().samples >= 20, 5.0), drv.status().line()
        nmt = drv.status().detail["nmt_sent"]
        emu.preop_node(3)                                  # no boot-up frame: only its heartbeat says 7Fh
        assert wait_for(lambda: drv.status().detail["nmt_sent"] > nmt, 2.0), drv.status().detail
        n = drv.status().samples
        assert wait_for(lambda: drv.status().samples >= n + 30 and emu.nodes[3].state == 0x05, 3.0)
        assert drv.status().detail["nodes"][3]["state"] == "operational"
    finally:
        drv.close()
        emu.close()


def test_a_node_lost_costs_no_drops_in_either_mode_and_recovery_is_no_error():
    drops = {}
    for mode in ("sync", "event"):
        emu = CanRigEmulator("drill_rail", "drill", channel=channel_name(f"drops-{mode}"), mode=mode)
        drv = open_source(emu.uri())
        try:
            drv.start(RingBuffer(4096))
            emu.start()
            assert wait_for(lambda: drv.status().samples >= 30, 5.0), drv.status().line()
            emu.stop_node(4)
            assert wait_for(lambda: drv.status().detail["lost_nodes"] == [4], 3.0)
            time.sleep(0.5)
            emu.revive_node(4)
            assert wait_for(lambda: not drv.status().detail["lost_nodes"], 3.0)
            n = drv.status().samples
            assert wait_for(lambda: drv.status().samples >= n + 20, 3.0)
            st = drv.status()
        finally:
            drv.close()
            emu.close()
        drops[mode] = st.device_drops
        assert "heartbeat back" not in st.last_error, st.last_error    # a recovery is an event, not an error
        assert any("heartbeat back" in e for e in st.detail["events"])
    assert drops["sync"] <= 2 and drops["event"] == 0, drops


def test_silent_node_replay_keeps_the_dead_time_as_invalid_rows(tmp_path):
    from toolpuppet.app.replay import load_session
    emu = CanRigEmulator("drill_rail", "drill", channel=channel_name("dead"))
    drv = open_source(emu.uri())
    rec = Recorder(tmp_path / "take", source_uri=drv.name)
    drv.record_to(rec)
    try:
        drv.start(RingBuffer(4096))
        emu.start()
        assert wait_for(lambda: drv.status().samples >= 50, 5.0)
        for node in emu.nodes:                           # the whole rig falls silent for good
            emu.stop_node(node)
        time.sleep(2.0)
    finally:
        drv.close()
        emu.close()
        rec.close()
    f = load_session(tmp_path / "take")
    last_valid = f.t[np.flatnonzero(f.valid)[-1]]
    # the table runs on to the session's end (~2 s after the rig fell silent), every row invalid
    assert f.t[-1] - last_valid >= 1.7, (f.t[-1], last_valid)
    assert not f.valid[f.t > last_valid + 0.4].any()


def test_rate_is_right_just_after_a_reconnect_and_candump_channels_agree(tmp_path):
    emu, uri = slcan_rig(tmp_path)
    drv = open_source(uri + "&retry_max=0.2")
    rec = Recorder(tmp_path / "take", source_uri=drv.name)
    drv.record_to(rec)
    try:
        drv.start(RingBuffer(4096))
        assert wait_for(lambda: drv.status().samples >= 50, 5.0), drv.status().line()
        emu.unplug()
        assert wait_for(lambda: drv.status().state == "disconnected", 2.0)
        time.sleep(1.5)
        emu.replug()
        assert wait_for(lambda: drv.status().state == "connected" and drv.status().reconnects == 1, 5.0)
        n = drv.status().samples
        assert wait_for(lambda: drv.status().samples >= n + 30, 3.0)
        rate = drv.status().sample_rate_hz
    finally:
        drv.close()
        emu.close()
        rec.close()
    assert rate > 40.0, rate                              # not (samples − 1) / (time since the outage began)
    channels = {line.split()[1] for line in (tmp_path / "take" / "can.log").read_text().splitlines() if line}
    assert channels == {"slcan0"}, channels               # sent and received frames name one interface
