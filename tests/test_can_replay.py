"""Recorded CAN sessions and standard logs (candump .log, Vector .asc) through the same decoder."""

import json
import time
from pathlib import Path

import can
import numpy as np
import pytest

from toolpuppet.app.emulate_can import CanRigEmulator
from toolpuppet.core.rig import counts_to_joints, rig_fk
from toolpuppet.drivers import RingBuffer, SourceError, open_source
from toolpuppet.drivers.can_log import replay_can_samples
from toolpuppet.drivers.rigs import load_rig

from can_helpers import channel_name
from polling import wait_for

SHIPPED = Path(__file__).resolve().parent.parent / "replay_logs" / "can_drill"


def test_live_recording_replays_into_the_same_samples(tmp_path):
    sess = tmp_path / "take"
    emu = CanRigEmulator("measuring_arm6", "hammer", channel=channel_name("rec"), speed=2.0)
    from toolpuppet.drivers.session import Recorder
    drv = open_source(emu.uri())
    rec = Recorder(sess, source_uri=drv.name, tool="hammer")
    drv.record_to(rec)
    live = []
    drv.on_sample = live.append
    try:
        drv.start(RingBuffer(8192))
        emu.start()
        assert wait_for(lambda: drv.status().samples >= 100, 5.0)
        emu.stop_node(14)
        assert wait_for(lambda: drv.status().detail["lost_nodes"] == [14], 1.0)
        emu.revive_node(14)
        assert wait_for(lambda: drv.status().detail["recoveries"] == 1 and drv.status().samples >= 150, 3.0)
    finally:
        drv.close()
        emu.close()
        rec.close()
    live_stats = drv.status().detail
    m = json.loads((sess / "manifest.json").read_text())
    st = [s for s in m["streams"] if s["kind"] == "can-frames"][0]
    assert st["log"] == "can.log" and "[[joint]]" in st["rig_toml"] and st["nodes"] == [11, 12, 13, 14, 15, 16]
    # python-can's own reader opens the recording; every frame the driver saw is in it
    frames = list(can.LogReader(str(sess / "can.log")))
    assert len(frames) == live_stats["frames"]
    assert sum(1 for f in frames if 0x181 <= f.arbitration_id <= 0x1FF) == live_stats["tpdo"]
    replayed, src = replay_can_samples(sess)
    live_valid = [s for s in live if s.valid]
    rep_valid = [s for s in replayed if s.valid]
    assert len(rep_valid) == len(live_valid) >= 140
    for a, b in zip(live_valid, rep_valid):
        assert a.seq == b.seq and np.array_equal(a.position, b.position) and np.array_equal(a.orientation, b.orientation)
        assert abs(a.device_time - b.device_time) < 1e-6                  # log timestamps keep microseconds
    d = src.decoder.stats()
    for k in ("tpdo", "heartbeat", "groups", "incomplete", "lost_nodes", "recoveries", "wrong_dlc", "unknown_ids"):
        assert d[k] == live_stats[k], k
    # deterministic: a second replay gives the same samples, host times included
    again, _ = replay_can_samples(sess)
    assert len(again) == len(replayed) and all(x.same_as(y) for x, y in zip(again, replayed))


def test_shipped_session_replays_deterministically():
    a, src = replay_can_samples(SHIPPED)
    b, _ = replay_can_samples(SHIPPED)
    assert len(a) == len(b) > 200 and all(x.same_as(y) for x, y in zip(a, b))
    d = src.decoder.stats()
    # the faults recorded in the take are found again: wrong DLC, unknown id, EMCY, a node lost and back
    assert d["wrong_dlc"] == 1 and d["unknown_ids"] == 1 and d["emcy"] == 1
    assert d["lost_nodes"] == [] and d["recoveries"] == 1 and d["nodes"][4]["lost_events"] == 1
    assert any(not s.valid for s in a)                       # the pose turned invalid while node 4 was gone
    # independently of the decoder: each valid pose is FK of the 4 answers to its SYNC in the log
    rig, _, _ = load_rig("drill_rail")
    rounds, cur = [], None
    for msg in can.LogReader(str(SHIPPED / "can.log")):
        if msg.arbitration_id == 0x080:
            cur = {}
            rounds.append(cur)
        elif 0x181 <= msg.arbitration_id <= 0x184 and cur is not None and len(msg.data) == 4:
            cur[msg.arbitration_id - 0x180] = int.from_bytes(msg.data, "little")
    complete = [r for r in rounds if len(r) == 4]
    valid = [s for s in a if s.valid]
    assert len(valid) == len(complete)
    for s, r in zip(valid, complete):
        p, q = rig_fk(rig, counts_to_joints(rig, [r[1], r[2], r[3], r[4]]))
        assert np.allclose(s.position, p, atol=1e-12) and np.allclose(s.orientation, q, atol=1e-12)


def test_shipped_session_as_a_source_uri_paced():
    drv = open_source(f"can://log/{SHIPPED}?speed=4")
    ring = RingBuffer(4096)
    t0 = time.monotonic()
    drv.start(ring)
    assert drv.join(5.0)
    took = time.monotonic() - t0
    drv.close()
    assert 0.5 < took < 2.5                                  # a 3 s take at 4× speed
    assert ring.written > 200 and drv.status().state == "closed"


CANDUMP = """\
(1700000000.000000) can0 701#00
(1700000000.001000) can0 701#05
(1700000000.002000) can0 702#05
(1700000000.010000) can0 080#
(1700000000.010400) can0 181#40420F00
(1700000000.010800) can0 182#80841E00
(1700000000.011200) can0 183#20A10700
(1700000000.011600) can0 184#64000000
(1700000000.020000) can0 080#
(1700000000.020400) can0 181#50C30F00
(1700000000.020800) can0 182#
(1700000000.021000) can0 7FF#0102
(1700000000.021200) can0 183#20A10700
(1700000000.021600) can0 184#64000000
(1700000000.021700) can0 20000080#0000000000000000
"""


def test_candump_capture_plays_as_a_source(tmp_path):
    f = tmp_path / "capture.log"
    f.write_text(CANDUMP)
    drv = open_source(f"can://log/{f}?rig=drill_rail&speed=max&heartbeat_ms=1000")
    out = []
    drv.on_sample = out.append
    drv.start(RingBuffer(64))
    assert drv.join(2.0)
    d = drv.status().detail
    drv.close()
    # SYNC 1: every encoder reads its zero count → the home pose; SYNC 2: 0x182 has DLC 0 → no pose
    assert len(out) == 1 and out[0].valid and np.allclose(out[0].position, [0.30, -0.12, 0.60])
    assert d["wrong_dlc"] == 1 and d["unknown_ids"] == 1 and d["error_frames"] == 1
    assert d["nodes"][1]["bootups"] == 1


def test_asc_capture_from_the_emulator(tmp_path):
    f = tmp_path / "bus.asc"
    emu = CanRigEmulator("drill_rail", "drill", channel=channel_name("asc"), mode="event", rate=200,
                         start_operational=True, record=str(f))
    emu.start()
    time.sleep(0.6)
    emu.close()
    assert "Begin Triggerblock" in f.read_text()
    samples, src = replay_can_samples(f, load_rig("drill_rail")[0], mode="event")
    d = src.decoder.stats()
    assert d["tpdo"] == emu.frames_sent["tpdo"] and len(samples) == emu.snapshots > 50
    assert all(s.valid for s in samples)


def test_log_source_errors(tmp_path):
    with pytest.raises(SourceError, match="no such CAN log file"):
        open_source(f"can://log/{tmp_path}/none.log?rig=drill_rail").open()
    (tmp_path / "manifest.json").write_text('{"format": "toolpuppet-session", "version": 1, "streams": '
                                            '[{"name": "can", "kind": "can-frames", "file": "can.tprec", '
                                            '"log": "../../etc/passwd.log"}]}')
    with pytest.raises(SourceError, match="refused"):
        open_source(f"can://log/{tmp_path}")
    bad = tmp_path / "junk.log"
    bad.write_text("(1.0) can0 181#0102030\nthis is not candump\n")
    samples, src = replay_can_samples(bad, load_rig("drill_rail")[0])
    assert samples == [] and src.status().errors >= 1
