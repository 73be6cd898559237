"""Ring buffer: latest, interpolation, exact drop accounting, no torn samples under a 10 kHz producer."""

import sys
import threading
import time

import numpy as np
import pytest

from toolpuppet.core.rotations import quat_from_axis_angle, quat_slerp
from toolpuppet.drivers.ring import RingBuffer
from toolpuppet.drivers.sample import ToolSample

Z = np.array([0.0, 0.0, 1.0])


def sample_for(seq: int) -> tuple:
    """Every field derived from seq, so a torn sample (fields from two writes) is detectable."""
    q = quat_from_axis_angle(Z, 0.001 * seq)
    return (np.array([seq, 2.0 * seq, -seq], float), q, seq % 7 != 3, seq, seq * 0.01, 1_000_000 * seq)


def consistent(s: ToolSample) -> bool:
    p, q, v, seq, dt, h = sample_for(s.seq)
    return (np.array_equal(s.position, p) and np.array_equal(s.orientation, q) and s.valid == v
            and s.device_time == dt and s.host_time_ns == h)


def test_latest_and_read_new():
    r = RingBuffer(8)
    assert r.latest() is None and r.read_new() == []
    for k in range(5):
        r.push_values(*sample_for(k))
    assert r.latest().seq == 4
    got = r.read_new()
    assert [s.seq for s in got] == [0, 1, 2, 3, 4] and all(consistent(s) for s in got)
    assert r.read_new() == [] and r.dropped == 0 and r.delivered == 5


def test_overwrite_counts_exact_drops():
    r = RingBuffer(8)
    for k in range(30):
        r.push_values(*sample_for(k))
    got = r.read_new()
    assert [s.seq for s in got] == list(range(22, 30))
    assert r.dropped == 22 and r.delivered + r.dropped == r.written


def test_latest_valid_only_skips_invalid():
    r = RingBuffer(8)
    for k in range(4):      # seq 3 is invalid
        r.push_values(*sample_for(k))
    assert r.latest().seq == 3 and r.latest(valid_only=True).seq == 2


def test_pose_at_interpolates_with_slerp_and_holds_at_the_ends():
    r = RingBuffer(16)
    qa, qb = quat_from_axis_angle(Z, 0.0), quat_from_axis_angle(Z, 1.0)
    r.push_values([0, 0, 0], qa, True, 0, 0.0, 1000)
    r.push_values([9, 9, 9], qa, False, 1, 0.0, 1500)      # invalid: skipped by interpolation
    r.push_values([1, 2, 3], qb, True, 2, 1.0, 2000)
    s = r.pose_at(1250)
    assert np.allclose(s.position, [0.25, 0.5, 0.75])
    assert np.allclose(s.orientation, quat_slerp(qa, qb, 0.25))
    assert s.device_time == pytest.approx(0.25) and s.seq == 2 and s.host_time_ns == 1250
    assert np.allclose(r.pose_at(0).position, [0, 0, 0])        # before: oldest
    assert np.allclose(r.pose_at(10**9).position, [1, 2, 3])    # after: held, not extrapolated
    assert RingBuffer(4).pose_at(0) is None


def test_a_slot_being_written_is_never_returned():
    r = RingBuffer(4)
    for k in range(3):
        r.push_values(*sample_for(k))
    r._ver[1] += 1          # seq 1's slot is now "being written" (odd version)
    got = r.read_new()
    assert [s.seq for s in got] == [0, 2] and r.dropped == 1


def test_10khz_producer_slow_consumer_no_blocking_exact_drops_no_torn():
    r = RingBuffer(256)
    n_total = 10_000                       # one second at 10 kHz
    stop = threading.Event()
    push_times = []

    def producer():
        t0 = time.perf_counter()
        for k in range(n_total):
            due = t0 + k * 1e-4
            while time.perf_counter() < due:   # paced to 10 kHz
                pass
            a = time.perf_counter()
            r.push_values(*sample_for(k))
            push_times.append(time.perf_counter() - a)
        stop.set()

    got = []
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)            # switch threads often: maximise interleavings
    try:
        th = threading.Thread(target=producer)
        th.start()
        while not stop.is_set():
            got += r.read_new()
            for _ in range(3):             # readers that never move the cursor, concurrently
                s = r.latest()
                assert s is None or consistent(s)
                p = r.pose_at(int(1_000_000 * len(got)))
                assert p is None or np.all(np.isfinite(p.position))
            time.sleep(0.05)               # the slow consumer: 500 samples arrive per sleep, the ring holds 256
        th.join()
    finally:
        sys.setswitchinterval(old)
    got += r.read_new()
    seqs = [s.seq for s in got]
    assert all(consistent(s) for s in got), "torn sample"
    assert seqs == sorted(set(seqs))
    assert len(got) + r.dropped == n_total == r.written
    assert r.dropped > 0                   # the consumer really was too slow
    assert np.percentile(push_times, 99) < 1e-3   # the producer never waits for the consumer
