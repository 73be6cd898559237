"""Conformance of the serial IMU parsers against an independent generator of protocol-true streams.

The generator here is written from the vendor documents only (WitMotion WT901/WTGAHRS2 datasheets,
WIT standard protocol; CEVA BNO08X datasheet 1000-3927 §1.3.5) and shares no code with the parsers
or with app/emulate_serial.py. Expected values are computed from the documented scale factors:

    WitMotion  accel = v/32768·16 g, T = v/100 °C; gyro = v/32768·2000 °/s; angle = v/32768·180 °;
               quaternion = v/32768 (q0 = w); time YY MM DD hh mm ss (u8) ms (u16), year 2000+YY;
               pressure P (int32, Pa) and height H (int32, cm); lon/lat int32 each;
               GPS height (int16) / GPS yaw (int16) / ground speed (int32); GPS accuracy
               satellites + PDOP/HDOP/VDOP (int16 ·0.01).
    BNO08x RVC AA AA, index u8, yaw/pitch/roll int16 ·0.01 °, accel int16 mg, MI, MR, 0, checksum
               = sum(bytes 2..17) & 0xFF.
"""

import os
import random
import threading
import time

import numpy as np
import pytest

from toolpuppet.core.rotations import quat_angle
from toolpuppet.drivers import witmotion as wit
from toolpuppet.drivers.bno08x_rvc import Bno08xRvcParser, BnoBanner
from toolpuppet.drivers.pivot import euler_zyx_quat
from toolpuppet.drivers.ring import RingBuffer
from toolpuppet.drivers.serial_decoder import Bno08xRvcDecoder, WitMotionDecoder
from toolpuppet.drivers.uri import open_source

from polling import wait_for


# --- independent generator: WitMotion ------------------------------------------------------------
def le16(v):
    v &= 0xFFFF
    return bytes([v & 0xFF, v >> 8])


def le32(v):
    v &= 0xFFFFFFFF
    return bytes([v & 0xFF, (v >> 8) & 0xFF, (v >> 16) & 0xFF, v >> 24])


def wit_frame(kind, payload):
    assert len(payload) == 8
    head = bytes([0x55, kind]) + payload
    return head + bytes([sum(head) % 256])


def s16(rng):
    """A signed 16-bit raw value, biased towards the extremes and towards bytes 0x55 / 0xAA."""
    r = rng.random()
    if r < 0.1:
        return rng.choice((-32768, 32767, -1, 0, 1))
    if r < 0.25:
        return i16(rng.choice((0x5555, 0x5551, 0x0055, 0x5500, 0x55AA, 0xAAAA, 0x25AA)))
    return rng.randint(-32768, 32767)


def i16(v):
    """Raw unsigned 16-bit to signed (what a (short) cast in the vendor C code does)."""
    v &= 0xFFFF
    return v - 0x10000 if v >= 0x8000 else v


def wit_unit_quat(rng):
    q = np.array([rng.gauss(0, 1) for _ in range(4)])
    q /= np.linalg.norm(q)
    return [max(-32768, min(32767, int(round(c * 32768)))) for c in q]


class WitPkt:
    """One generated packet: its bytes and what a conforming parser must decode it to."""

    def __init__(self, kind, payload, expect):
        self.kind, self.raw, self.expect = kind, wit_frame(kind, payload), expect


def gen_wit_packet(kind, rng):
    if kind == 0x50:                                     # time
        yy, mo, dd, hh, mi, ss, ms = (rng.randint(0, 99), rng.randint(1, 12), rng.randint(1, 31),
                                      rng.randint(0, 23), rng.randint(0, 59), rng.randint(0, 59),
                                      rng.randint(0, 999))
        return WitPkt(kind, bytes([yy, mo, dd, hh, mi, ss]) + le16(ms), (2000 + yy, mo, dd, hh, mi, ss, ms))
    if kind in (0x51, 0x52, 0x53, 0x54):
        w = [i16(s16(rng)) for _ in range(4)]
        pay = b"".join(le16(x) for x in w)
        if kind == 0x51:
            exp = (w[0] / 32768 * 16, w[1] / 32768 * 16, w[2] / 32768 * 16, w[3] / 100)
        elif kind == 0x52:
            exp = (w[0] / 32768 * 2000, w[1] / 32768 * 2000, w[2] / 32768 * 2000, w[3])
        elif kind == 0x53:                               # the module's pitch stays within ±90°
            w[1] = rng.randint(-16384, 16384)
            pay = b"".join(le16(x) for x in w)
            exp = (w[0] / 32768 * 180, w[1] / 32768 * 180, w[2] / 32768 * 180, w[3])
        else:
            exp = (w[0], w[1], w[2], w[3] / 100)
        return WitPkt(kind, pay, exp)
    if kind == 0x55:                                     # port status D0..D3
        w = [rng.randint(0, 0xFFFF) for _ in range(4)]
        return WitPkt(kind, b"".join(le16(x) for x in w), None)
    if kind == 0x56:                                     # pressure Pa (int32), height cm (int32)
        p, h = rng.randint(30000, 110000), rng.randint(-50000, 900000)
        return WitPkt(kind, le32(p) + le32(h), (p, h))
    if kind == 0x57:                                     # longitude, latitude (int32, ddmm.mmmmm ×1e5)
        lon, lat = rng.randint(-180_0000000, 180_0000000), rng.randint(-90_0000000, 90_0000000)
        return WitPkt(kind, le32(lon) + le32(lat), (lon, lat))
    if kind == 0x58:                                     # GPS height (int16), yaw (u16), ground speed (int32)
        gh, gy, gv = rng.randint(-3000, 30000), rng.randint(0, 36000), rng.randint(0, 2_000_000)
        return WitPkt(kind, le16(gh) + le16(gy) + le32(gv), (gh, gy, gv))
    if kind == 0x59:                                     # quaternion, w first
        q = wit_unit_quat(rng)
        return WitPkt(kind, b"".join(le16(x) for x in q), tuple(c / 32768 for c in q))
    if kind == 0x5A:                                     # satellites, PDOP, HDOP, VDOP
        sn, pd, hd, vd = rng.randint(0, 40), rng.randint(50, 3000), rng.randint(50, 3000), rng.randint(50, 3000)
        return WitPkt(kind, le16(sn) + le16(pd) + le16(hd) + le16(vd), (sn, pd, hd, vd))
    raise ValueError(kind)


# What real modules put out per sample: the enabled packets in ascending type order
# (a WTGAHRS2 capture: 51 52 53 54 56 57 58 59 5A 51 …; RSW bit n = packet 0x50 + n).
FACTORY = (0x51, 0x52, 0x53, 0x54)                      # RSW 0x001E
TRACKING = (0x50, 0x51, 0x52, 0x53, 0x59)              # RSW 0x020F
EVERYTHING = tuple(range(0x50, 0x5B))                   # RSW 0x07FF
GAHRS2 = (0x51, 0x52, 0x53, 0x54, 0x56, 0x57, 0x58, 0x59, 0x5A)


def wit_stream(rng, n_samples, kinds, *, garbage=0.15, flips=0.05, lone55=0.1, truncate=True):
    """(bytes, the valid packets in order, number of damaged packets)."""
    out = bytearray()
    good, damaged = [], 0
    if garbage:
        out += bytes(rng.randint(0, 255) for _ in range(rng.randint(0, 30)))
    for _ in range(n_samples):
        for k in kinds:
            p = gen_wit_packet(k, rng)
            r = rng.random()
            if r < flips:
                b = bytearray(p.raw)
                pos = rng.randrange(11)
                b[pos] ^= 1 << rng.randrange(8)
                out += b
                damaged += 1
                continue
            if r < flips + lone55:
                out.append(0x55)                         # a lone header byte right before a packet
            elif r < flips + lone55 + garbage:
                out += bytes(rng.choice((0x55, 0x51, 0x53, 0x59, 0x00, 0xFF, rng.randint(0, 255)))
                             for _ in range(rng.randint(1, 12)))
            out += p.raw
            good.append(p)
    if truncate:
        tail = gen_wit_packet(kinds[0], rng).raw
        out += tail[:rng.randint(1, 10)]
    return bytes(out), good, damaged


def chunks(data, rng, max_len=40):
    i = 0
    while i < len(data):
        n = rng.choice((1, 1, 2, 3, 10, 11, 12, rng.randint(1, max_len)))
        yield data[i:i + n]
        i += n


def feed_all(parser, data, rng):
    out = []
    for c in chunks(data, rng):
        out += parser.feed(c)
    return out


def match_allowing_chance_sums(got_raw, good_raw):
    """Decoded vs sent packets. An 8-bit SUM passes by chance once in 256 (a lone header byte
    right before a packet: once in 128), and such a false packet swallows the real one it
    overlaps; the parsers follow the vendor rule (drop one byte on a bad SUM) and accept that.
    Returns (false packets, lost packets); everything else must match, in order."""
    good_set = set(good_raw)
    false = [g for g in got_raw if g not in good_set]
    got_set = set(got_raw)
    lost = [g for g in good_raw if g not in got_set]
    assert [g for g in got_raw if g in good_set] == [g for g in good_raw if g in got_set]
    assert len(lost) <= 2 * len(false)            # a false packet overlaps at most two real ones
    assert len(false) <= max(2, 0.02 * len(good_raw))
    return false, lost


def assert_values(kind, got, expect):
    if expect is None:
        return
    assert len(got) == len(expect), (hex(kind), got, expect)
    for g, e in zip(got, expect):
        assert g == pytest.approx(e, rel=1e-12, abs=1e-12), (hex(kind), got, expect)


# --- WitMotion: a real capture -------------------------------------------------------------------
# Raw packets a WTGAHRS2 sent (published by github.com/heyjdp, "witmotion_WTGAHRS2_c_code_linux",
# read from /dev/ttyUSB one byte at a time); his program printed VERS 18155 for the angle packet.
def _capture():
    rows = ["55 51 32 00 69 00 01 08 10 0c 66", "55 52 00 00 00 00 00 00 10 0c c3",
            "55 53 1f 02 02 ff d6 05 eb 46 d6", "55 54 cb 00 61 0a 31 ee 00 00 fe",
            "55 56 6b 8a 01 00 c8 0b 00 00 74", "55 57 c2 57 e4 13 63 2a 98 14 f5",
            "55 58 18 01 ae 2e 00 00 00 00 a2", "55 59 9c 7f 6f 03 af fe 32 09 23",
            "55 5a 11 00 82 00 50 00 64 00 f6", "55 51 32 00 6a 00 00 08 10 0c 66",
            "55 52 00 00 00 00 00 00 10 0c c3", "55 53 1e 02 02 ff d6 05 eb 46 d5",
            "55 54 ca 00 7b 0a 29 ee 00 00 0f"]
    return [bytes.fromhex(r) for r in rows]


def test_real_wtgahrs2_capture_decodes_with_the_documented_scales():
    rows = _capture()
    assert all(sum(r[:10]) % 256 == r[10] for r in rows)          # the capture is checksum-clean
    p = wit.WitMotionParser()
    got = p.feed(b"".join(rows))
    assert [g.type for g in got] == [r[1] for r in rows] and p.checksum_errors == 0 and p.skipped_bytes == 0
    acc, _, ang, mag, pres, lonlat, _, quat, _ = got[:9]
    assert acc.values == pytest.approx((50 * 16 / 32768, 105 * 16 / 32768, 2049 * 16 / 32768, 30.88))
    assert ang.values[:3] == pytest.approx((543 * 180 / 32768, -254 * 180 / 32768, 1494 * 180 / 32768))
    assert ang.values[3] == 18155                                 # the version the vendor tool showed
    assert mag.values[:3] == (203, 2657, -4559)
    w, x, y, z = quat.values
    assert w == pytest.approx(32668 / 32768) and abs(np.linalg.norm(quat.values) - 1) < 1e-3
    # The quaternion the module sent with these angles is w-first, Z-Y-X (yaw, pitch, roll).
    q_angles = euler_zyx_quat(*ang.values[:3])                    # x, y, z, w
    q_sent = np.array([x, y, z, w])
    assert np.degrees(quat_angle(q_sent / np.linalg.norm(q_sent), q_angles)) < 0.05
    # Pressure packet: P (int32, Pa) and H (int32, cm) — 101 003 Pa, 30.16 m.
    assert pres.values == (0x00018A6B, 0x0BC8)
    assert lonlat.values == (0x13E457C2, 0x14982A63)


# --- WitMotion: generated streams ----------------------------------------------------------------
@pytest.mark.parametrize("kinds", [FACTORY, TRACKING, EVERYTHING, GAHRS2], ids=["factory", "tracking", "all", "gahrs2"])
@pytest.mark.parametrize("seed", range(6))
def test_wit_generated_stream_nothing_valid_lost(kinds, seed):
    rng = random.Random(seed * 100 + len(kinds))
    data, good, damaged = wit_stream(rng, 60, kinds)
    p = wit.WitMotionParser()
    got = feed_all(p, data, rng)
    match_allowing_chance_sums([g.raw for g in got], [g.raw for g in good])
    by_raw = {e.raw: e for e in good}
    for g in got:
        e = by_raw.get(g.raw)
        if e is not None:
            assert g.type == e.kind
            assert_values(e.kind, g.values, e.expect)
    assert p.checksum_errors >= damaged
    # Every byte is accounted for: decoded, skipped (counted), or the truncated tail still waiting.
    assert p.bytes_in == len(data) == 11 * len(got) + p.skipped_bytes + p.buffered
    assert 0 < p.buffered < 11


def test_wit_every_type_at_the_documented_scale():
    rng = random.Random(7)
    for kind in EVERYTHING:
        for _ in range(200):
            pk = gen_wit_packet(kind, rng)
            (got,) = wit.WitMotionParser().feed(pk.raw)
            assert got.type == kind
            assert_values(kind, got.values, pk.expect)


def test_wit_extreme_words_and_0x55_bytes_inside_payloads():
    for kind in (0x51, 0x52, 0x53, 0x54, 0x59):
        for words in ((-32768, 32767, -1, 0), (0x5555, 0x5555, 0x5555, 0x5555), (0x55, 0x5500, 0x5551, 0x5355)):
            raw = wit_frame(kind, b"".join(le16(w) for w in words))
            stream = raw + bytes([0x55]) + raw + raw[:7]          # a lone 0x55 between packets, cut tail
            p = wit.WitMotionParser()
            got = [q for i in range(len(stream)) for q in p.feed(stream[i:i + 1])]
            assert [g.raw for g in got] == [raw, raw]
            assert p.skipped_bytes == 1 and p.buffered == 7


def test_wit_decoder_sample_per_quaternion_in_module_order():
    rng = random.Random(3)
    data, good, _ = wit_stream(rng, 80, TRACKING, garbage=0.0, flips=0.0, lone55=0.0)
    d = WitMotionDecoder()
    samples = [s for c in chunks(data, rng) for s in d.feed(c, 0)]
    quats = [g for g in good if g.kind == 0x59]
    angles = [g for g in good if g.kind == 0x53]
    # auto: the first angle packet gives a sample until the first quaternion, then quaternions only
    assert len(samples) == len(quats) + 1
    first = euler_zyx_quat(*angles[0].expect[:3])
    assert np.degrees(quat_angle(samples[0].orientation, d.pivot.tool_pose(first)[1])) < 1e-4
    for s, q in zip(samples[1:], quats):
        w, x, y, z = q.expect
        n = np.sqrt(w * w + x * x + y * y + z * z)
        ref = d.pivot.tool_pose(np.array([x, y, z, w]) / n)[1]
        assert np.degrees(quat_angle(s.orientation, ref)) < 1e-4
    assert d.rejected == 0


# --- independent generator: BNO08x RVC -----------------------------------------------------------
def rvc_frame(index, yaw, pitch, roll, ax, ay, az, mi=0, mr=0):
    body = bytes([index & 0xFF]) + b"".join(le16(v) for v in (yaw, pitch, roll, ax, ay, az)) + bytes([mi, mr, 0])
    return b"\xaa\xaa" + body + bytes([sum(body) % 256])


def rvc_stream(rng, n, *, start_index=250, garbage=0.1, flips=0.05, banner=True, truncate=True):
    out = bytearray()
    if banner:
        out += b"%Hillcrest Labs 10003608\r\n%SW Ver 3.2.9\r\n"
    good, damaged = [], 0
    idx = start_index
    for _ in range(n):
        # yaw and roll within ±180°, pitch ±90° (the chip's ranges), accel any int16
        vals = [rng.randint(-18000, 18000), rng.randint(-9000, 9000), rng.randint(-18000, 18000)]
        vals += [i16(s16(rng)) for _ in range(3)]
        if rng.random() < 0.1:
            vals[3] = i16(0xAAAA)                               # AA AA inside the payload
        mi, mr = rng.choice(((0, 0), (0, 0), (1, 2), (7, 0)))
        raw = rvc_frame(idx, *vals, mi=mi, mr=mr)
        r = rng.random()
        if r < flips:
            b = bytearray(raw)
            b[rng.randrange(19)] ^= 1 << rng.randrange(8)
            out += b
            damaged += 1
        else:
            if r < flips + garbage:
                out += bytes(rng.choice((0xAA, 0xAA, 0x00, 0x25, rng.randint(0x0B, 255))) for _ in range(rng.randint(1, 8)))
            out += raw
            good.append((raw, idx, vals, mi, mr))
        idx = (idx + 1) % 256
    if truncate:
        out += rvc_frame(idx, 1, 2, 3, 4, 5, 6)[:rng.randint(1, 18)]
    return bytes(out), good, damaged


@pytest.mark.parametrize("seed", range(10))
def test_rvc_generated_stream_nothing_valid_lost(seed):
    rng = random.Random(seed)
    data, good, damaged = rvc_stream(rng, 300)
    p = Bno08xRvcParser()
    got = feed_all(p, data, rng)
    banners = [g for g in got if isinstance(g, BnoBanner)]
    frames = [g for g in got if not isinstance(g, BnoBanner)]
    assert [b.text for b in banners] == ["%Hillcrest Labs 10003608", "%SW Ver 3.2.9"]
    match_allowing_chance_sums([f.raw for f in frames], [g[0] for g in good])
    by_raw = {g[0]: g for g in good}
    for f in frames:
        if f.raw not in by_raw:
            continue
        raw, idx, v, mi, mr = by_raw[f.raw]
        assert f.index == idx and (f.motion_intent, f.motion_request) == (mi, mr)
        assert (f.yaw_deg, f.pitch_deg, f.roll_deg) == pytest.approx((v[0] / 100, v[1] / 100, v[2] / 100), abs=1e-12)
        assert f.accel_mg == tuple(v[3:6])
        assert f.accel == pytest.approx(tuple(a * 9.80665 / 1000 for a in v[3:6]), rel=1e-12)
    assert p.checksum_errors >= damaged
    banner_bytes = len(b"%Hillcrest Labs 10003608\r\n%SW Ver 3.2.9\r\n")
    assert p.bytes_in == len(data) == 19 * len(frames) + banner_bytes + p.skipped_bytes + p.buffered
    assert 0 < p.buffered < 19


def test_rvc_index_wrap_is_not_a_drop_and_a_lost_frame_is():
    frames = [rvc_frame(i % 256, 0, 0, 0, 0, 0, 1000) for i in range(250, 262)]
    bad = bytearray(frames[8])
    bad[5] ^= 0x10                                           # frame index 2 (after the wrap) damaged
    d = Bno08xRvcDecoder()
    s = d.feed(b"".join(frames[:8]) + bytes(bad) + b"".join(frames[9:]), 0)
    assert [x.seq for x in s] == [250, 251, 252, 253, 254, 255, 256, 257, 259, 260, 261]
    assert d.device_drops == 1 and d.parser.checksum_errors == 1


def test_rvc_datasheet_frame_after_lone_aa_bytes():
    ds = bytes.fromhex("AAAADE010092FF25088DFEECFFD103000000E7")
    for pre in (b"\xaa", b"\xaa\xaa", b"\xaa\xaa\xaa", b"%", b"%\xaa", b"\xaa\xaa\xde"):
        p = Bno08xRvcParser()
        (f,) = [x for x in p.feed(pre + ds + ds[:5]) if not isinstance(x, BnoBanner)]
        assert (f.index, f.yaw_deg, f.pitch_deg, f.roll_deg, f.accel_mg) == (222, 0.01, -1.10, 20.85, (-371, -20, 977))


# --- the whole serial source over a pty ----------------------------------------------------------
def _pty_feed(data, rng, path_ready):
    master, slave = os.openpty()
    path = os.ttyname(slave)
    stop = threading.Event()

    def writer():
        path_ready.wait()
        time.sleep(0.1)
        for c in chunks(data, rng, 64):
            if stop.is_set():
                return
            os.write(master, c)
            time.sleep(0.0005 if rng.random() < 0.9 else 0.01)
    t = threading.Thread(target=writer, daemon=True)
    t.start()
    return master, slave, path, stop, t


def test_serial_source_over_pty_with_generated_witmotion_stream():
    rng = random.Random(11)
    data, good, _ = wit_stream(rng, 150, EVERYTHING)
    ready = threading.Event()
    master, slave, path, stop, t = _pty_feed(data, rng, ready)
    drv = open_source(f"serial://{path}?protocol=witmotion&baud=115200&orientation=quat")
    ring = RingBuffer(4096)
    try:
        drv.start(ring)
        ready.set()
        quats = [g for g in good if g.kind == 0x59]
        assert wait_for(lambda: ring.written >= len(quats), 10.0), (ring.written, len(quats))
        t.join(5.0)
        time.sleep(0.2)
        got = ring.read_new()
        assert len(got) == len(quats)
        pivot = drv.decoder.pivot
        for s, q in zip(got, quats):
            w, x, y, z = q.expect
            ref = pivot.tool_pose(np.array([x, y, z, w]) / np.sqrt(w * w + x * x + y * y + z * z))[1]
            assert np.degrees(quat_angle(s.orientation, ref)) < 1e-4
        times = [g for g in good if g.kind == 0x50]
        assert got[-1].device_time == pytest.approx(wit.device_seconds(wit.decode_packet(times[-1].raw)))
        st = drv.status()
        assert st.detail["checksum_errors"] > 0 and st.detail["skipped_bytes"] > 0
    finally:
        stop.set()
        drv.close()
        os.close(master)
        os.close(slave)


def test_serial_source_over_pty_with_generated_rvc_stream():
    rng = random.Random(12)
    data, good, damaged = rvc_stream(rng, 300, flips=0.03)
    ready = threading.Event()
    master, slave, path, stop, t = _pty_feed(data, rng, ready)
    drv = open_source(f"serial://{path}?protocol=bno08x-rvc")
    ring = RingBuffer(4096)
    try:
        drv.start(ring)
        ready.set()
        assert wait_for(lambda: ring.written >= len(good), 10.0), (ring.written, len(good))
        t.join(5.0)
        time.sleep(0.2)
        got = ring.read_new()
        assert len(got) == len(good)
        pivot = drv.decoder.pivot
        for s, (raw, idx, v, _, _) in zip(got, good):
            assert s.seq % 256 == idx
            ref = pivot.tool_pose(euler_zyx_quat(v[2] / 100, v[1] / 100, v[0] / 100))[1]
            assert np.degrees(quat_angle(s.orientation, ref)) < 1e-4
        st = drv.status()
        assert st.detail["checksum_errors"] >= damaged and st.detail["banners"] == [
            "%Hillcrest Labs 10003608", "%SW Ver 3.2.9"]
    finally:
        stop.set()
        drv.close()
        os.close(master)
        os.close(slave)


def test_angles_outside_the_devices_ranges_are_rejected_not_turned_into_orientations():
    """An 8-bit checksum passes on noise once in 256: a 'packet' whose pitch is beyond ±90° (or roll
    or yaw beyond ±180°) cannot come from either device and is rejected (counted), and an RVC
    one's index is not taken as a gap either."""
    wd = WitMotionDecoder(orientation="angle")
    ok = wit_frame(0x53, le16(1000) + le16(2000) + le16(3000) + le16(0))
    bad = wit_frame(0x53, le16(1000) + le16(0x6000) + le16(3000) + le16(0))    # pitch 135°
    got = wd.feed(ok + bad + ok, 0)
    assert len(got) == 2 and wd.rejected == 1
    bd = Bno08xRvcDecoder()
    frames = [rvc_frame(10, 100, 200, 300, 0, 0, 1000), rvc_frame(77, 100, 12000, 300, 0, 0, 1000),
              rvc_frame(11, 100, 200, 300, 0, 0, 1000)]
    got = bd.feed(b"".join(frames), 0)
    assert len(got) == 2 and bd.rejected == 1 and bd.device_drops == 0
    assert [s.seq for s in got] == [10, 11]
