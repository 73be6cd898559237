"""BNO08x (BNO080/085/086) UART-RVC ("robot vacuum cleaner") mode: incremental frame parser.

CEVA/Hillcrest BNO08X datasheet 1000-3927 §1.3.5: 115200 8N1, TX only, 100 Hz fixed. 19-byte frames,
multi-byte fields int16 little-endian:

    0-1   AA AA header
    2     index (u8, +1 per report, wraps 255 → 0)
    3-4   yaw    0.01°        5-6 pitch 0.01°        7-8 roll 0.01°
    9-14  accel x, y, z in mg (× 0.00980665 m/s²)
    15    MI (motion intent, BNO086; else 0)   16 MR (motion request, BNO086; else 0)   17 reserved
    18    checksum = (sum of bytes 2 … 17) & 0xFF

Rotations apply yaw → pitch → roll (R = Rz(yaw)·Ry(pitch)·Rx(roll)); yaw is relative to the
heading at reset. Field order is yaw, pitch, roll as the datasheet says (an old copy of a popular
library swapped pitch and roll; the datasheet's example frame is this module's test vector).

After reset the chip prints ASCII banner lines starting with ``%`` before binary frames; they are
returned as `BnoBanner` records and never mistaken for frames (banner text has no 0xAA byte).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from .framing import FramedParser

HEADER = b"\xaa\xaa"
FRAME_LEN = 19
MG_TO_MS2 = 0.00980665
_frame = struct.Struct("<BhhhhhhBBBB")
_BANNER_MAX = 160
_PRINTABLE = bytes(1 if (0x20 <= b < 0x7F or b in (0x09, 0x0D)) else 0 for b in range(256))


@dataclass(frozen=True, slots=True)
class BnoFrame:
    index: int
    yaw_deg: float
    pitch_deg: float
    roll_deg: float
    accel: tuple[float, float, float]     # m/s²
    accel_mg: tuple[int, int, int]
    motion_intent: int
    motion_request: int
    raw: bytes


@dataclass(frozen=True, slots=True)
class BnoBanner:
    text: str


def decode_frame(frame: bytes) -> BnoFrame:
    """Decode one checked 19-byte frame."""
    idx, yaw, pitch, roll, ax, ay, az, mi, mr, _res, _ck = _frame.unpack_from(frame, 2)
    return BnoFrame(idx, yaw * 0.01, pitch * 0.01, roll * 0.01, (ax * MG_TO_MS2, ay * MG_TO_MS2, az * MG_TO_MS2),
                    (ax, ay, az), mi, mr, bytes(frame))


class Bno08xRvcParser(FramedParser):
    """``feed(bytes) -> list[BnoFrame | BnoBanner]``; resynchronises on AA AA, drops bad checksums.

    Counters: `frames`, `checksum_errors` (candidates whose checksum failed; each costs one byte
    and a rescan), `skipped_bytes`, `banners`, `bytes_in`.
    """

    def __init__(self) -> None:
        super().__init__()
        self.frames = 0
        self.banners = 0

    def _banner_end(self, buf: bytearray, i: int, n: int) -> int:
        """End (exclusive, after the newline) of a banner line at i; 0 = not a banner; -1 = wait."""
        stop = min(n, i + _BANNER_MAX)
        printable = _PRINTABLE
        for k in range(i + 1, stop):
            b = buf[k]
            if b == 0x0A:
                return k + 1
            if not printable[b]:
                return 0
        return -1 if stop == n and n - i < _BANNER_MAX else 0

    def feed(self, data: bytes) -> list:
        self.bytes_in += len(data)
        buf = self._buf
        buf += data
        out: list = []
        n = len(buf)
        i = 0
        while i < n:
            j = buf.find(0xAA, i)
            pct = buf.find(0x25, i, j if j >= 0 else n)  # '%' before the next candidate header
            if pct >= 0:
                self.skipped_bytes += pct - i
                i = pct
                end = self._banner_end(buf, i, n)
                if end < 0:
                    break
                if end == 0:
                    self.skipped_bytes += 1
                    i += 1
                    continue
                out.append(BnoBanner(bytes(buf[i:end]).decode("ascii", "replace").rstrip("\r\n")))
                self.banners += 1
                i = end
                continue
            i = self._skip_to(i, j, n)
            if n - i < 2:                # no header candidate, or its second byte not here yet
                break
            if buf[i + 1] != 0xAA:
                self.skipped_bytes += 1
                i += 1
                continue
            if n - i < FRAME_LEN:
                break
            if (sum(buf[i + 2:i + 18]) & 0xFF) != buf[i + 18]:
                self.checksum_errors += 1
                self.skipped_bytes += 1
                i += 1
                continue
            out.append(decode_frame(buf[i:i + FRAME_LEN]))
            self.frames += 1
            i += FRAME_LEN
        del buf[:i]
        return out
