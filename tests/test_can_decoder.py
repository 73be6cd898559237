"""CANopen frames (drivers.canopen) and the rig decoder (CanDecoder) from hand-built frames."""

import math

import can
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from toolpuppet.core.rig import counts_to_joints, joints_to_counts, rig_fk
from toolpuppet.drivers import canopen as co
from toolpuppet.drivers.can_decoder import CanDecoder
from toolpuppet.drivers.rigs import load_rig

RAIL, _, _ = load_rig("drill_rail")
HOME = [j.zero for j in RAIL.joints]          # counts of the home pose


def msg(cob, data=b"", ts=0.0, **kw):
    return can.Message(arbitration_id=cob, data=bytes(data), timestamp=ts, is_extended_id=kw.pop("ext", False), **kw)


def tpdo(node, counts, ts):
    return msg(0x180 + node, int(counts).to_bytes(4, "little"), ts)


# --- frames ----------------------------------------------------------------------------------------
def test_frames_by_hand():
    assert co.nmt_frame(co.NMT_START, 5) == (0x000, b"\x01\x05")
    assert co.nmt_frame(co.NMT_RESET_NODE) == (0x000, b"\x81\x00")
    assert co.decode_nmt(b"\x02\x7f") == (co.NMT_STOP, 127)
    assert co.sync_frame() == (0x080, b"") and co.sync_frame(240) == (0x080, b"\xf0")
    assert co.decode_sync(b"") is None and co.decode_sync(b"\x07") == 7 and co.next_sync_counter(240) == 1
    assert co.heartbeat_frame(3, co.OPERATIONAL) == (0x703, b"\x05")
    assert co.decode_heartbeat(b"\x7f") == co.PREOPERATIONAL and co.decode_heartbeat(b"\x85") == co.OPERATIONAL
    assert co.emcy_frame(2, 0x8110, 0x11, b"\x01") == (0x082, b"\x10\x81\x11\x01\x00\x00\x00\x00")
    e = co.decode_emcy(2, b"\x10\x81\x11\x01\x00\x00\x00\x00")
    assert (e.code, e.register, e.manufacturer) == (0x8110, 0x11, b"\x01\0\0\0\0") and "communication" in e.text()
    # CiA 406: 6004h u32 little-endian in bytes 0..3: 0x00012345 → 45 23 01 00
    assert co.position_frame(5, 0x12345) == (0x185, b"\x45\x23\x01\x00")
    assert co.position_frame(5, 7, pdo=3, extra=b"\xaa\xbb") == (0x385, b"\x07\x00\x00\x00\xaa\xbb")
    assert co.decode_position(b"\xff\xff\xff\xff") == 0xFFFFFFFF
    assert co.decode_position(b"\x01\x00\x00\x00\x10\x00\x05\x07") == 1          # Temposonics-style extras
    for bad, fn in [(b"\x01", co.decode_nmt), (b"\x01\x02", co.decode_sync), (b"", co.decode_heartbeat),
                    (b"\x05\x05", co.decode_heartbeat), (b"\x03", co.decode_heartbeat),
                    (b"\x01\x02\x03", co.decode_position), (b"\x00" * 7, lambda d: co.decode_emcy(1, d)),
                    (b"\xf1", co.decode_sync)]:
        with pytest.raises(co.FrameError):
            fn(bad)
    with pytest.raises(ValueError):
        co.nmt_frame(co.NMT_START, 128)


@pytest.mark.parametrize("cob,kind,node", [(0x000, "nmt", 0), (0x080, "sync", 0), (0x081, "emcy", 1),
                                           (0x1FF, "tpdo1", 127), (0x285, "tpdo2", 5), (0x485, "tpdo4", 5),
                                           (0x205, "rpdo1", 5), (0x585, "sdo_tx", 5), (0x605, "sdo_rx", 5),
                                           (0x705, "heartbeat", 5), (0x780, "unknown", 0), (0x100, "unknown", 0),
                                           (0x7E5, "unknown", 0x65)])
def test_classify(cob, kind, node):
    assert co.classify(cob) == (kind, node)


# --- decoder: sync mode ------------------------------------------------------------------------------
def alive(dec, ts):
    for n in RAIL.nodes:
        dec.feed(msg(0x700 + n, b"\x05", ts), 0)


def test_one_sync_one_pose():
    dec = CanDecoder(RAIL)
    alive(dec, 0.0)
    q = np.array([0.3, 0.1, 0.05, math.radians(20)])
    c = joints_to_counts(RAIL, q)
    out = dec.feed(msg(0x080, b"", 0.010), 111)
    for i, n in enumerate(RAIL.nodes):
        out += dec.feed(tpdo(n, c[i], 0.0102 + i * 1e-4), 222 + i)
    assert len(out) == 1
    s = out[0]
    p, qq = rig_fk(RAIL, counts_to_joints(RAIL, c))
    assert s.valid and np.allclose(s.position, p) and np.allclose(s.orientation, qq)
    assert s.seq == 0 and s.device_time == 0.010 and s.host_time_ns == 111      # stamped with the SYNC (latch) time
    assert np.allclose(s.position, rig_fk(RAIL, q)[0], atol=1e-6)


def test_missing_answer_no_pose_and_repeat_starts_next_sync():
    dec = CanDecoder(RAIL)
    alive(dec, 0.0)
    out = dec.feed(msg(0x080, b"", 0.01), 0)
    for n in (1, 2, 3):                           # node 4 does not answer SYNC 0
        out += dec.feed(tpdo(n, HOME[n - 1], 0.011), 0)
    out += dec.feed(msg(0x080, b"", 0.02), 0)
    for n in (1, 2, 3, 4):
        out += dec.feed(tpdo(n, HOME[n - 1], 0.021), 0)
    assert [s.seq for s in out if s.valid] == [1]
    assert dec.counters["replaced"] == 1 and dec.counters["startup_incomplete"] == 1
    # after a good vector, a short SYNC is a device drop and turns the pose invalid
    out = dec.feed(msg(0x080, b"", 0.03), 0) + dec.feed(tpdo(1, HOME[0], 0.031), 0)
    out += dec.feed(msg(0x080, b"", 0.04), 0) + dec.feed(tpdo(1, HOME[0], 0.041), 0)
    assert [s.valid for s in out] == [False] and dec.counters["incomplete"] == 1 and dec.device_drops == 1


def test_answers_late_behind_the_next_sync_are_matched_by_order():
    dec = CanDecoder(RAIL)
    alive(dec, 0.0)
    out = []
    # our SYNCs 0 and 1 go out before the adapter delivers the answers to SYNC 0
    out += dec.feed(msg(0x080, b"", 0.010), 0) + dec.feed(msg(0x080, b"", 0.020), 0)
    for k, base in ((0, 0.021), (1, 0.025)):
        for n in RAIL.nodes:
            out += dec.feed(tpdo(n, HOME[n - 1] + k, base), 0)
    assert [s.seq for s in out] == [0, 1] and [s.device_time for s in out] == [0.010, 0.020]
    assert dec.counters["incomplete"] == 0 and dec.counters["replaced"] == 0


def test_heartbeat_loss_bootup_and_limits():
    dec = CanDecoder(RAIL, heartbeat_ms=100)
    alive(dec, 0.0)
    dec.feed(msg(0x080, b"", 0.01), 0)
    out = [s for n in RAIL.nodes for s in dec.feed(tpdo(n, HOME[n - 1], 0.011), 0)]
    assert out[0].valid
    for n in (1, 2, 3):
        dec.feed(msg(0x700 + n, b"\x05", 0.2), 0)
    assert dec.lost_nodes == []
    out = dec.tick(0.2501, 5)                      # node 4: 250 ms without a heartbeat = 2.5 periods
    assert dec.lost_nodes == [4] and len(out) == 1 and not out[0].valid and "node 4" in dec.problems[-1]
    dec.feed(msg(0x080, b"", 0.26), 0)
    assert not [s for n in RAIL.nodes for s in dec.feed(tpdo(n, HOME[n - 1], 0.261), 0)]   # no pose while lost
    dec.feed(msg(0x704, b"\x00", 0.27), 0)        # boot-up: back, and asks for an NMT start
    assert dec.lost_nodes == [] and dec.pending_starts == [4] and dec.node[4].bootups == 1
    dec.feed(msg(0x080, b"", 0.28), 0)
    far = joints_to_counts(RAIL, RAIL.upper) + 100_000          # lift 0.9 m: beyond 0.8 + 5 %
    out = [s for n in RAIL.nodes for s in dec.feed(tpdo(n, far[n - 1] if n == 1 else HOME[n - 1], 0.281), 0)]
    assert dec.counters["out_of_limits"] == 1 and not [s for s in out if s.valid]


def test_fault_frames_counted():
    dec = CanDecoder(RAIL)
    alive(dec, 0.0)
    dec.feed(msg(0x181, b"\x01\x02", 0.01), 0)
    dec.feed(msg(0x702, b"", 0.01), 0)
    dec.feed(msg(0x084, b"\x00" * 4, 0.01), 0)
    dec.feed(msg(0x123, b"", 0.01), 0)
    dec.feed(msg(0x1A0, b"\x00" * 4, 0.01), 0)                     # node 32: not in the rig
    dec.feed(msg(0x181, b"\x00" * 4, 0.01, is_remote_frame=True), 0)
    dec.feed(msg(0x18FF0001, b"", 0.01, ext=True), 0)
    dec.feed(msg(0x40, b"\x00" * 8, 0.01, ext=True, is_error_frame=True), 0)
    dec.feed(msg(0x80, b"\x00" * 8, 0.01, ext=True, is_error_frame=True), 0)
    dec.feed(msg(0x581, b"\x43\x00\x10\x00\x92\x01\x02\x00", 0.01), 0)
    dec.feed(msg(0x084, b"\x00\x50\x01\x00\x00\x00\x00\x00", 0.01), 0)
    c = dec.counters
    assert (c["wrong_dlc"], c["unknown_ids"], c["error_frames"], c["bus_off"], c["sdo"], c["emcy"]) == (3, 4, 2, 1, 1, 1)
    assert dec.bus_off and dec.faults == 3 + 4 + 2 + 1 + 1           # the EMCY error (5000h) too
    assert "0x5000" in dec.emcy_log[-1] and "bus-off" in " ".join(dec.problems)


def test_event_mode_window():
    dec = CanDecoder(RAIL, mode="event", window_ms=2.0)
    alive(dec, 0.0)
    out = []
    for n, t in zip(RAIL.nodes, (0.0100, 0.0105, 0.0110, 0.0115)):
        out += dec.feed(tpdo(n, HOME[n - 1], t), 0)
    assert len(out) == 1 and out[0].valid and out[0].device_time == 0.0115
    # three readings, then the fourth 5 ms later: the first three are too old to pair with it
    for n, t in zip(RAIL.nodes, (0.0200, 0.0201, 0.0202, 0.0250)):
        out += dec.feed(tpdo(n, HOME[n - 1], t), 0)
    assert len(out) == 1 and dec.counters["out_of_window"] == 3


# --- random frames ------------------------------------------------------------------------------------
IDS = st.one_of(st.sampled_from([0x000, 0x080, 0x181, 0x182, 0x183, 0x184, 0x701, 0x702, 0x703, 0x704,
                                 0x081, 0x082, 0x281, 0x581]), st.integers(0, 0x7FF))
FRAME = st.tuples(IDS, st.binary(min_size=0, max_size=8), st.floats(0.0, 0.02), st.booleans(),
                  st.integers(0, 3))


@settings(max_examples=300, deadline=None)
@given(st.lists(FRAME, max_size=120), st.sampled_from(["sync", "event"]))
def test_random_frames_never_crash_nor_pose_from_inconsistent_data(frames, mode):
    dec = CanDecoder(RAIL, mode=mode, window_ms=5.0)
    vectors = []
    dec.on_group = lambda seq, counts, q: vectors.append(list(counts))
    last = {}                       # newest position payload of each node
    t = 0.0
    for cob, data, dt, ext, special in frames:
        t += dt
        m = msg(cob, data, t, ext=ext and special == 1, is_error_frame=special == 2 and ext)
        n_before = len(vectors)
        out = dec.feed(m, int(t * 1e9))
        if not m.is_extended_id and not m.is_error_frame and 0x181 <= cob <= 0x184 and 4 <= len(data) <= 8:
            last[cob - 0x180] = int.from_bytes(data[:4], "little")
        out += dec.tick(t + 0.001, 0)
        valid = [s for s in out if s.valid]
        assert len(valid) == len(vectors) - n_before <= 1
        for s in valid:
            counts = vectors[-1]
            # the vector holds one reading per joint, each the newest that node sent
            assert counts == [last[n] for n in RAIL.nodes]
            assert dec.lost_nodes == []
            q = counts_to_joints(RAIL, counts)
            p, qq = rig_fk(RAIL, q)
            assert np.allclose(s.position, p) and np.allclose(s.orientation, qq)
            assert np.all(np.isfinite(s.position)) and abs(np.linalg.norm(s.orientation) - 1) < 1e-9
            span = RAIL.upper - RAIL.lower
            assert np.all(q >= RAIL.lower - 0.05 * span - 1e-12) and np.all(q <= RAIL.upper + 0.05 * span + 1e-12)
    assert sum(dec.counters[k] for k in ("tpdo", "heartbeat", "emcy", "sync", "nmt", "sdo", "rpdo", "other",
                                         "unknown_ids", "wrong_dlc", "error_frames", "bad_frames")) == len(frames)


def test_latch_clock_follows_the_lower_envelope_and_a_lost_reading():
    from toolpuppet.drivers.can_latch import LatchClock
    rng = np.random.default_rng(7)
    period = 0.010
    latch = 1e9 + np.arange(600) * period * 1e9 + 2e3 * np.arange(600)      # a timer 0.02 % off nominal
    latch = np.delete(latch, 300)                                          # one reading lost
    delay = np.minimum(34e6, 1.2e6 * np.exp(1.11 * rng.standard_normal(len(latch))))   # ns, heavy tail
    clock = LatchClock(period)
    err = np.array([clock.update(int(t + d)) - t for t, d in zip(latch, delay)]) * 1e-6   # ms
    raw = delay * 1e-6
    settled = np.r_[err[50:299], err[299 + LatchClock.WINDOW + 2:]]
    assert np.all(err <= raw + 1e-6)                      # never later than the receive time
    assert np.percentile(np.abs(settled), 95) < 0.3 * np.percentile(raw, 95)
    after = err[299 + LatchClock.WINDOW + 2:299 + 60]    # soon after the loss (the leak alone would
    assert np.median(np.abs(settled)) < 0.5 and np.abs(after).max() < 2.5   # take ~200: 7 ms off here)


def test_latch_clock_is_not_biased_late_between_fast_arrivals():
    # frames of one node arrive in bus order (never overtaking), after a heavy-tailed delay: the
    # estimate sits on the lower envelope; an upward leak between fast arrivals would stamp late
    from toolpuppet.drivers.can_latch import LatchClock, frame_bits
    rng = np.random.default_rng(11)
    period = 0.010
    latch = 1e9 + np.arange(1500) * period * 1e9 - 1.5e3 * np.arange(1500)     # a timer 0.015 % fast
    delay = np.minimum(34e6, 1.2e6 * np.exp(1.11 * rng.standard_normal(len(latch))))
    recv = np.maximum.accumulate(latch + delay)
    clock = LatchClock(period)
    err = (np.array([clock.update(int(t)) for t in recv]) - latch)[100:] * 1e-6     # ms
    assert np.all(err <= (recv - latch)[100:] * 1e-6 + 1e-6)
    assert np.median(np.abs(err)) < 0.2 and np.percentile(np.abs(err), 95) < 0.45
    assert frame_bits(4) == 76 and frame_bits(8) == 108       # a TPDO is 152 µs at 500 kbit/s at the soonest
