"""WitMotion and BNO08x-RVC parsers: vendor example values, hand-built packets, random streams."""

import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from toolpuppet.core.rotations import quat_angle, quat_normalize
from toolpuppet.drivers import witmotion as wit
from toolpuppet.drivers.bno08x_rvc import Bno08xRvcParser, BnoBanner, BnoFrame
from toolpuppet.drivers.pivot import euler_zyx_quat
from toolpuppet.drivers.serial_decoder import Bno08xRvcDecoder, WitMotionDecoder


def wit_pkt(kind, words, fmt="<hhhh"):
    body = bytes([0x55, kind]) + struct.pack(fmt, *words)
    return body + bytes([sum(body) & 0xFF])


def bno_pkt(index, yaw, pitch, roll, ax, ay, az, mi=0, mr=0):
    body = struct.pack("<BhhhhhhBBB", index, yaw, pitch, roll, ax, ay, az, mi, mr, 0)
    return b"\xaa\xaa" + body + bytes([sum(body) & 0xFF])


# --- WitMotion: vendor example values ------------------------------------------------------------
ANGLE_FRAME = bytes.fromhex("55534AEBA6F9BAC20000F8")   # from the vendor's decoded log row (hardware.md)


def test_wit_angle_frame_from_vendor_log_row():
    (p,) = wit.WitMotionParser().feed(ANGLE_FRAME)
    assert p.type == wit.ANGLE and p.name == "angle"
    roll, pitch, yaw, _ = p.values
    assert roll == pytest.approx(-29.1248, abs=1e-4)
    assert pitch == pytest.approx(-8.9319, abs=1e-4)
    assert yaw == pytest.approx(-86.1658, abs=1e-4)


def test_wit_quaternion_is_w_first_and_agrees_with_the_angles():
    # The same vendor log row: q = 0.69147, -0.23465, 0.11609, -0.67328 (w first).
    words = [round(v * 32768) for v in (0.69147, -0.23465, 0.11609, -0.67328)]
    dec = WitMotionDecoder()
    (s,) = dec.feed(wit_pkt(wit.QUAT, words), 1)
    q_angles = euler_zyx_quat(-29.125, -8.937, -86.166)
    assert np.degrees(quat_angle(s.orientation, quat_normalize(q_angles))) < 0.05
    assert s.orientation[3] == pytest.approx(0.69147, abs=1e-3)   # w last in our storage


@pytest.mark.parametrize("kind,words,expect", [
    (wit.ACCEL, (2048, -2048, 16384, 3650), (1.0, -1.0, 8.0, 36.5)),          # v/32768·16 g, T/100
    (wit.GYRO, (16384, -32768, 0, 0), (1000.0, -2000.0, 0.0, 0)),             # v/32768·2000 °/s
    (wit.ANGLE, (16384, -8192, 32767, 0), (90.0, -45.0, 32767 * 180 / 32768, 0)),
    (wit.MAG, (-100, 200, 300, 2500), (-100, 200, 300, 25.0)),
])
def test_wit_scaling(kind, words, expect):
    (p,) = wit.WitMotionParser().feed(wit_pkt(kind, words))
    assert p.values == pytest.approx(expect)


def test_wit_time_and_register_packets():
    t = wit_pkt(wit.TIME, (24, 3, 2, 1, 2, 3, 456), "<BBBBBBH")
    r = wit_pkt(wit.REGISTERS, (0x020F, 0x0009, 0x0006, 0xFFFF), "<HHHH")
    p1, p2 = wit.WitMotionParser().feed(t + r)
    assert p1.values == (2024, 3, 2, 1, 2, 3, 456)
    assert wit.device_seconds(p1) == ((2 * 24 + 1) * 60 + 2) * 60 + 3 + 0.456
    assert p2.values == (0x020F, 0x0009, 0x0006, 0xFFFF)   # unsigned


def test_wit_bad_checksum_dropped_and_counted():
    good = wit_pkt(wit.ANGLE, (1, 2, 3, 4))
    bad = bytearray(good)
    bad[-1] ^= 0xFF
    p = wit.WitMotionParser()
    out = p.feed(bytes(bad) + good)
    assert [x.raw for x in out] == [good]
    assert p.checksum_errors == 1


def test_wit_config_commands_are_vendor_bytes():
    assert wit.UNLOCK == bytes.fromhex("FFAA6988B5")
    assert wit.SAVE == bytes.fromhex("FFAA000000")
    # acc+gyro+angle+quat is FF AA 02 0E 02 (hardware.md / WT901 datasheet)
    assert wit.write_command(wit.REG_RSW, wit.outputs_value(("accel", "gyro", "angle", "quat"))) == bytes.fromhex("FFAA020E02")
    assert wit.outputs_value(wit.FACTORY_OUTPUTS) == 0b00011110
    cmds = wit.config_commands(rate_hz=100, outputs=wit.TRACKING_OUTPUTS, baud=115200)
    assert cmds == [wit.UNLOCK, bytes.fromhex("FFAA020F02"), bytes.fromhex("FFAA030900"), wit.SAVE,
                    wit.UNLOCK, bytes.fromhex("FFAA040600")]
    assert wit.read_command(0x02) == bytes.fromhex("FFAA270200")
    with pytest.raises(ValueError, match="choose from"):
        wit.rate_code(30)
    with pytest.raises(ValueError, match="choose from"):
        wit.baud_code(12345)


def test_wit_factory_default_bandwidth():
    # 9600 baud carries at most ~21 samples/s of the factory 4-packet group (44 B).
    assert 20 < wit.max_rate_for_baud(9600, wit.FACTORY_OUTPUTS) < 22


def test_wit_decoder_rejects_non_unit_quaternion():
    dec = WitMotionDecoder()
    assert dec.feed(wit_pkt(wit.QUAT, (16384, 0, 0, 0)), 0) == []       # |q| = 0.5
    assert dec.rejected == 1
    (s,) = dec.feed(wit_pkt(wit.QUAT, (32767, 0, 0, 0)), 0)
    assert s.valid and np.isclose(np.linalg.norm(s.orientation), 1.0)


def test_wit_decoder_uses_angles_until_quaternions_arrive():
    dec = WitMotionDecoder()
    a = wit_pkt(wit.ANGLE, (0, 0, 16384, 0))          # yaw 90°
    out = dec.feed(a + a, 0)
    assert len(out) == 2                               # quaternion output off: angles drive
    q = wit_pkt(wit.QUAT, (23170, 0, 0, 23170))        # yaw 90° as a quaternion
    out = dec.feed(a + q + a + q, 0)
    assert len(out) == 3                               # the first angle, then quaternions only
    assert [s.seq for s in out] == [2, 3, 4]


# --- BNO08x RVC --------------------------------------------------------------------------------
DATASHEET_FRAME = bytes.fromhex("AAAADE01009 2FF25088DFEECFFD103000000E7".replace(" ", ""))


def test_bno_datasheet_frame():
    (f,) = Bno08xRvcParser().feed(DATASHEET_FRAME)
    assert isinstance(f, BnoFrame)
    assert f.index == 222
    assert f.yaw_deg == pytest.approx(0.01)
    assert f.pitch_deg == pytest.approx(-1.10)
    assert f.roll_deg == pytest.approx(20.85)
    assert f.accel_mg == (-371, -20, 977)
    assert f.accel[2] == pytest.approx(977 * 0.00980665)


def test_bno_pitch_and_roll_not_swapped():
    (f,) = Bno08xRvcParser().feed(bno_pkt(0, 100, 200, 300, 0, 0, 1000))
    assert (f.yaw_deg, f.pitch_deg, f.roll_deg) == pytest.approx((1.0, 2.0, 3.0))


def test_bno_banner_skipped_and_reported():
    p = Bno08xRvcParser()
    banner = b"%Hillcrest Labs 10003608\r\n%SW Ver 3.2.13\r\n"
    out = p.feed(banner[:10]) + p.feed(banner[10:] + DATASHEET_FRAME)
    assert [type(x) for x in out] == [BnoBanner, BnoBanner, BnoFrame]
    assert out[0].text == "%Hillcrest Labs 10003608"
    assert p.checksum_errors == 0


def test_bno_bad_checksum_and_index_gaps():
    dec = Bno08xRvcDecoder()
    frames = [bno_pkt(i % 256, 0, 0, 0, 0, 0, 1000) for i in range(250, 262)]
    bad = bytearray(frames[3])
    bad[-1] ^= 0x01
    stream = b"".join(frames[:3]) + bytes(bad) + b"".join(frames[4:6]) + b"".join(frames[8:])
    out = dec.feed(stream, 0)
    assert [s.seq for s in out] == [250, 251, 252, 254, 255, 258, 259, 260, 261]   # unwrapped past 255
    assert dec.device_drops == 3 and dec.parser.checksum_errors == 1
    assert out[0].device_time == pytest.approx(2.50)


# --- properties ------------------------------------------------------------------------------------
int16 = st.integers(-32768, 32767)
wit_packets = st.builds(lambda k, w: wit_pkt(k, w), st.sampled_from([0x51, 0x52, 0x53, 0x54, 0x59]),
                        st.tuples(int16, int16, int16, int16))
bno_packets = st.builds(lambda i, a: bno_pkt(i, *a), st.integers(0, 255),
                        st.tuples(int16, int16, int16, int16, int16, int16))


def no_header(b: bytes, header: int) -> bytes:
    return bytes(x for x in b if x != header)


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=600), st.lists(st.integers(1, 50), max_size=20))
def test_random_bytes_never_raise(data, cuts):
    for parser in (wit.WitMotionParser(), Bno08xRvcParser()):
        pos = 0
        for c in cuts + [len(data)]:
            parser.feed(data[pos:pos + c])
            pos += c
        parser.feed(data[pos:])
        assert parser.buffered <= max(19, 160)
        assert parser.bytes_in == len(data)


@settings(max_examples=120, deadline=None)
@given(st.lists(st.tuples(wit_packets, st.binary(max_size=25)), min_size=1, max_size=12), st.data())
def test_wit_resyncs_after_garbage_and_any_split(items, data):
    stream = b"".join(no_header(g, 0x55) + p for p, g in items)
    cut = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=8)))
    parser = wit.WitMotionParser()
    out, prev = [], 0
    for c in cut + [len(stream)]:
        out += parser.feed(stream[prev:c])
        prev = c
    assert [p.raw for p in out] == [p for p, _ in items]
    assert parser.checksum_errors == 0


def test_wit_split_at_every_byte_boundary():
    pkts = [wit_pkt(k, (k, -k, 3 * k, 7)) for k in (0x51, 0x52, 0x53, 0x59)] + [ANGLE_FRAME]
    stream = b"\x00\x13garbage" + b"".join(pkts)
    whole = [p.raw for p in wit.WitMotionParser().feed(stream)]
    assert whole == pkts
    for cut in range(len(stream) + 1):
        p = wit.WitMotionParser()
        assert [x.raw for x in p.feed(stream[:cut]) + p.feed(stream[cut:])] == whole
    p = wit.WitMotionParser()
    assert [x.raw for b in stream for x in p.feed(bytes([b]))] == whole   # one byte at a time


def test_bno_split_at_every_byte_boundary():
    frames = [DATASHEET_FRAME] + [bno_pkt(i, i * 7, -i, 3 * i, 1, 2, 3) for i in range(1, 5)]
    stream = b"%SW Ver 1\r\n" + b"\x01\x02" + b"".join(frames)
    whole = [f.raw for f in Bno08xRvcParser().feed(stream) if isinstance(f, BnoFrame)]
    assert whole == frames
    for cut in range(len(stream) + 1):
        p = Bno08xRvcParser()
        got = [f.raw for f in p.feed(stream[:cut]) + p.feed(stream[cut:]) if isinstance(f, BnoFrame)]
        assert got == whole


@settings(max_examples=120, deadline=None)
@given(st.lists(st.tuples(bno_packets, st.binary(max_size=30)), min_size=1, max_size=10), st.data())
def test_bno_resyncs_after_garbage_and_any_split(items, data):
    stream = b"".join(no_header(g, 0xAA) + p for p, g in items)
    cut = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=8)))
    parser = Bno08xRvcParser()
    out, prev = [], 0
    for c in cut + [len(stream)]:
        out += parser.feed(stream[prev:c])
        prev = c
    assert [f.raw for f in out if isinstance(f, BnoFrame)] == [p for p, _ in items]


@settings(max_examples=120, deadline=None)
@given(st.lists(wit_packets, min_size=2, max_size=8), st.data())
def test_wit_corrupted_packet_never_emitted_and_next_one_recovered(pkts, data):
    k = data.draw(st.integers(0, len(pkts) - 1))
    j = data.draw(st.integers(1, 10))                 # any byte but the header
    bad = bytearray(pkts[k])
    bad[j] ^= data.draw(st.integers(1, 255))
    # A 0x55 left inside the damaged packet could, rarely, start a false frame (the protocol has no
    # stronger check); keep the test to the cases the vendor rules guarantee.
    if 0x55 in bad[1:]:
        return
    stream = b"".join(pkts[:k]) + bytes(bad) + b"".join(pkts[k + 1:])
    p = wit.WitMotionParser()
    out = [x.raw for x in p.feed(stream)]
    assert bytes(bad) not in out
    assert out == pkts[:k] + pkts[k + 1:]
    assert p.checksum_errors >= 1 or not (0x50 <= bad[1] <= 0x5B or bad[1] == 0x5F)
