"""WitMotion "WIT standard protocol" (WT901, JY901, HWT901B, BWT901CL …): parser and register writes.

Wire format (vendor: docs.wit-motion.com HWT905 protocol page; WITMOTION/WitStandardProtocol_JY901):
11-byte packets ``55 TYPE D0 D1 D2 D3 D4 D5 D6 D7 SUM``, SUM = (byte0 + … + byte9) & 0xFF, payload
four signed int16 little-endian ("Data = (short)(DataH<<8 | DataL)") except where noted.

    0x50 time        YY MM DD hh mm ss (u8) ms (u16)         year = 2000 + YY
    0x51 accel       ax ay az T          a = v/32768·16 g, T = v/100 °C
    0x52 gyro        wx wy wz V          w = v/32768·2000 °/s
    0x53 angle       roll pitch yaw VER  angle = v/32768·180 °  (Z-Y-X: yaw, then pitch, then roll)
    0x54 magnetic    hx hy hz T          raw counts
    0x59 quaternion  q0 q1 q2 q3         q = v/32768, q0 is the scalar w
    0x56 pressure    P (int32, Pa) H (int32, cm)             raw integers
    0x57 lon/lat     Lon (int32) Lat (int32)                 raw (NMEA ddmm.mmmmm × 1e5)
    0x58 GPS         height (int16) yaw (u16) speed (int32)  raw (the datasheets disagree on scales)
    0x5F registers   4 × u16             reply to a read command (FF AA 27 reg 00)
    0x55, 0x5A, 0x5B                     decoded as 4 raw int16 (ports, GPS accuracy …)

Parser rules (as the vendor's resolver): drop bytes until 0x55; require a type byte 0x50–0x5B or
0x5F; collect 11 bytes; check SUM; on a bad SUM drop *one* byte and rescan (0x55 also occurs inside
payloads). The scaling assumes the default ranges (±16 g, ±2000 °/s).

Configuration commands are ``FF AA REG LL HH`` (no checksum); unlock ``FF AA 69 88 B5`` first (the
next command must follow within 10 s), save with ``FF AA 00 00 00``. See `config_commands`.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from .framing import FramedParser

HEADER = 0x55
PACKET_LEN = 11
TIME, ACCEL, GYRO, ANGLE, MAG, QUAT, REGISTERS = 0x50, 0x51, 0x52, 0x53, 0x54, 0x59, 0x5F
PRESSURE, LONLAT, GPS = 0x56, 0x57, 0x58
TYPE_NAMES = {0x50: "time", 0x51: "accel", 0x52: "gyro", 0x53: "angle", 0x54: "mag", 0x55: "ports",
              0x56: "pressure", 0x57: "lonlat", 0x58: "gps", 0x59: "quat", 0x5A: "gps_accuracy",
              0x5B: "type_5b", 0x5F: "registers"}
_VALID_TYPE = bytes(1 if (0x50 <= t <= 0x5B or t == 0x5F) else 0 for t in range(256))

ACCEL_SCALE_G = 16.0 / 32768.0
GYRO_SCALE_DPS = 2000.0 / 32768.0
ANGLE_SCALE_DEG = 180.0 / 32768.0
QUAT_SCALE = 1.0 / 32768.0

_h4 = struct.Struct("<hhhh")
_H4 = struct.Struct("<HHHH")
_time = struct.Struct("<BBBBBBH")
_ii = struct.Struct("<ii")
_hHi = struct.Struct("<hHi")


@dataclass(frozen=True, slots=True)
class WitPacket:
    """One decoded packet. `values` depends on `type`:

    time (year, month, day, hour, minute, second, ms) · accel (ax, ay, az g, temp °C) ·
    gyro (wx, wy, wz °/s, raw 4th) · angle (roll, pitch, yaw °, version/temp raw) ·
    mag (hx, hy, hz counts, temp °C) · quat (w, x, y, z) as sent · registers (4 × u16) ·
    pressure (Pa, height cm) · lonlat (lon, lat raw int32) · gps (height int16, yaw u16, speed
    int32, raw) · others: 4 raw int16.
    """

    type: int
    values: tuple
    raw: bytes

    @property
    def name(self) -> str:
        return TYPE_NAMES.get(self.type, hex(self.type))


def decode_packet(frame: bytes) -> WitPacket:
    """Decode one checked 11-byte packet (header, type and SUM already verified)."""
    t = frame[1]
    if t == ACCEL:
        a, b, c, d = _h4.unpack_from(frame, 2)
        v = (a * ACCEL_SCALE_G, b * ACCEL_SCALE_G, c * ACCEL_SCALE_G, d / 100.0)
    elif t == GYRO:
        a, b, c, d = _h4.unpack_from(frame, 2)
        v = (a * GYRO_SCALE_DPS, b * GYRO_SCALE_DPS, c * GYRO_SCALE_DPS, d)
    elif t == ANGLE:
        a, b, c, d = _h4.unpack_from(frame, 2)
        v = (a * ANGLE_SCALE_DEG, b * ANGLE_SCALE_DEG, c * ANGLE_SCALE_DEG, d)
    elif t == QUAT:
        a, b, c, d = _h4.unpack_from(frame, 2)
        v = (a * QUAT_SCALE, b * QUAT_SCALE, c * QUAT_SCALE, d * QUAT_SCALE)
    elif t == TIME:
        yy, mo, dd, hh, mi, ss, ms = _time.unpack_from(frame, 2)
        v = (2000 + yy, mo, dd, hh, mi, ss, ms)
    elif t == MAG:
        a, b, c, d = _h4.unpack_from(frame, 2)
        v = (a, b, c, d / 100.0)
    elif t == REGISTERS:
        v = _H4.unpack_from(frame, 2)
    elif t in (PRESSURE, LONLAT):
        v = _ii.unpack_from(frame, 2)
    elif t == GPS:
        v = _hHi.unpack_from(frame, 2)
    else:
        v = _h4.unpack_from(frame, 2)
    return WitPacket(t, v, bytes(frame))


class WitMotionParser(FramedParser):
    """Incremental parser: ``feed(bytes) -> list[WitPacket]``; keeps a partial packet between calls.

    Counters: `packets` decoded, `checksum_errors` (candidate packets whose SUM failed; each costs
    one byte and a rescan), `skipped_bytes` (bytes discarded while hunting for a packet),
    `bytes_in`. A packet is never emitted unless its SUM matches.
    """

    def __init__(self) -> None:
        super().__init__()
        self.packets = 0

    def feed(self, data: bytes) -> list[WitPacket]:
        self.bytes_in += len(data)
        buf = self._buf
        buf += data
        out: list[WitPacket] = []
        n = len(buf)
        i = 0
        valid_type = _VALID_TYPE
        while True:
            j = buf.find(HEADER, i)
            i = self._skip_to(i, j, n)
            if n - i < 2:                # no header candidate, or its second byte not here yet
                break
            if not valid_type[buf[i + 1]]:
                self.skipped_bytes += 1
                i += 1
                continue
            if n - i < PACKET_LEN:
                break
            if (sum(buf[i:i + 10]) & 0xFF) != buf[i + 10]:
                self.checksum_errors += 1
                self.skipped_bytes += 1
                i += 1
                continue
            out.append(decode_packet(buf[i:i + PACKET_LEN]))
            i += PACKET_LEN
        del buf[:i]
        self.packets += len(out)
        return out


def device_seconds(p: WitPacket) -> float:
    """Seconds on the module's clock from a time packet: ((day·24 + h)·60 + min)·60 + s + ms/1000.

    The day of the month is included so the value grows across midnight; the month and year are not
    (an unset RTC reports month 0), so the device time wraps at a month boundary.
    """
    _, _, dd, hh, mi, ss, ms = p.values
    return float(((dd * 24 + hh) * 60 + mi) * 60 + ss) + ms / 1000.0


# --- configuration: FF AA register writes ---------------------------------------------------------
REG_SAVE, REG_RSW, REG_RRATE, REG_BAUD, REG_READ, REG_KEY = 0x00, 0x02, 0x03, 0x04, 0x27, 0x69
UNLOCK = bytes([0xFF, 0xAA, REG_KEY, 0x88, 0xB5])
SAVE = bytes([0xFF, 0xAA, REG_SAVE, 0x00, 0x00])
RATE_CODES = {0.2: 0x01, 0.5: 0x02, 1: 0x03, 2: 0x04, 5: 0x05, 10: 0x06, 20: 0x07, 50: 0x08, 100: 0x09,
              125: 0x0A, 200: 0x0B}
BAUD_CODES = {4800: 0x01, 9600: 0x02, 19200: 0x03, 38400: 0x04, 57600: 0x05, 115200: 0x06, 230400: 0x07,
              460800: 0x08, 921600: 0x09}
# RSW (output content): bit n of the 16-bit register enables packet 0x50 + n.
OUTPUT_BITS = {"time": 0, "accel": 1, "gyro": 2, "angle": 3, "mag": 4, "ports": 5, "pressure": 6,
               "lonlat": 7, "gps": 8, "quat": 9, "gps_accuracy": 10}
FACTORY_OUTPUTS = ("accel", "gyro", "angle", "mag")          # RSW = 0x001E
TRACKING_OUTPUTS = ("time", "accel", "gyro", "angle", "quat")  # RSW = 0x020F
FACTORY_BAUD, FACTORY_RATE = 9600, 10


def write_command(register: int, value: int) -> bytes:
    """``FF AA REG LL HH`` — write a 16-bit value to a register (the module must be unlocked)."""
    if not (0 <= register <= 0xFF and 0 <= value <= 0xFFFF):
        raise ValueError(f"register 0x{register:02X} / value {value} out of range")
    return bytes([0xFF, 0xAA, register, value & 0xFF, value >> 8])


def read_command(register: int) -> bytes:
    """``FF AA 27 REG 00`` — ask for registers REG…REG+3 (reply: a 0x5F packet)."""
    return write_command(REG_READ, register)


def outputs_value(outputs) -> int:
    """RSW register value for a set of output names (see OUTPUT_BITS)."""
    v = 0
    for name in outputs:
        if name not in OUTPUT_BITS:
            raise ValueError(f"unknown WitMotion output {name!r}; outputs are {', '.join(OUTPUT_BITS)}")
        v |= 1 << OUTPUT_BITS[name]
    return v


def rate_code(rate_hz: float) -> int:
    for hz, code in RATE_CODES.items():
        if abs(hz - rate_hz) < 1e-9:
            return code
    raise ValueError(f"WitMotion output rate {rate_hz:g} Hz is not one the module offers; "
                     f"choose from {', '.join(f'{h:g}' for h in RATE_CODES)} Hz")


def baud_code(baud: int) -> int:
    if baud not in BAUD_CODES:
        raise ValueError(f"WitMotion baud {baud} is not one the module offers; choose from "
                         f"{', '.join(map(str, BAUD_CODES))}")
    return BAUD_CODES[baud]


def packet_bytes_per_sample(outputs) -> int:
    return PACKET_LEN * len(set(outputs))


def max_rate_for_baud(baud: int, outputs) -> float:
    """Highest sample rate the link carries (10 bits per byte on the wire)."""
    return baud / 10.0 / packet_bytes_per_sample(outputs)


def config_commands(*, rate_hz: float | None = None, outputs=None, baud: int | None = None,
                    save: bool = True) -> list[bytes]:
    """The command sequence that configures the module: unlock, writes, save, then baud last.

    The baud change is written last (after the save) because the module answers at the new baud
    from then on; `configure` re-opens the port at the new baud, then unlocks and saves again so
    the new baud survives a power cycle.
    """
    cmds = [UNLOCK]
    if outputs is not None:
        cmds.append(write_command(REG_RSW, outputs_value(outputs)))
    if rate_hz is not None:
        cmds.append(write_command(REG_RRATE, rate_code(rate_hz)))
    if save and len(cmds) > 1:
        cmds.append(SAVE)
    if baud is not None:
        if len(cmds) > 1 or not save:
            cmds.append(UNLOCK)
        cmds.append(write_command(REG_BAUD, baud_code(baud)))
    return cmds if len(cmds) > 1 else []
