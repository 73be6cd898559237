"""Which protocol and baud a serial line speaks: the baud probe at connect (`probe_baud`), and
what to try when a running link gives bytes but no valid packets (`LinkHint`: a wrong `baud=`, a
wrong `protocol=`, or a silent line), shown on the status line and the HUD."""

from __future__ import annotations

import time

from . import witmotion as wit
from .bno08x_rvc import Bno08xRvcParser, BnoBanner

PROTOCOLS = ("witmotion", "bno08x-rvc")
PROBE_BAUDS = (115200, 9600, 230400, 460800, 921600, 57600, 38400, 19200, 4800)


def _parser(protocol: str):
    return wit.WitMotionParser() if protocol == "witmotion" else Bno08xRvcParser()


def _packets(parser, data: bytes) -> int:
    """Packets with a good checksum in `data` (a BNO08x banner is not one)."""
    return sum(1 for r in parser.feed(data) if not isinstance(r, BnoBanner))


def speaks(protocol: str, data: bytes) -> bool:
    """Whether `data` holds `protocol` packets: at least 3 with good checksums, more than bad ones."""
    parser = _parser(protocol)
    good = _packets(parser, data)
    return good >= 3 and good > parser.checksum_errors


def probe_baud(ser, protocol: str, candidates=PROBE_BAUDS, dwell: float = 0.35) -> int | None:
    """The baud at which `protocol` packets arrive with good checksums, or None."""
    for baud in candidates:
        ser.baudrate = baud
        ser.reset_input_buffer()
        parser = _parser(protocol)
        good = 0
        end = time.monotonic() + dwell
        while time.monotonic() < end:
            data = ser.read(max(1, ser.in_waiting))
            if data:
                good += _packets(parser, data)
            if good >= 3 and good > parser.checksum_errors:
                return baud
    return None


HINT_WINDOW_S = 3.0       # a link that gives bytes but no packets for this long gets a hint
HINT_KEEP = 4096          # bytes of such a window kept to tell which protocol they are


class LinkHint:
    """Says what to try when a serial link gives bytes but no valid packets (a wrong baud or
    protocol) or nothing at all, judged over windows of HINT_WINDOW_S; `text` is "" while packets
    flow. A couple of samples a window do not count: noise passes an 8-bit checksum by chance."""

    def __init__(self, port: str, protocol: str, baud: int) -> None:
        self.port, self.protocol = port, protocol
        self.text = ""
        self.restart(time.monotonic(), baud)

    def restart(self, now: float, baud: int) -> None:
        """A new connection (or window) at `baud` begins at `now`."""
        self.baud = baud
        self.t0, self.bytes, self.samples, self.kept = now, 0, 0, bytearray()

    def feed(self, data: bytes, samples: int, now: float) -> bool:
        """Count a read; True when a window ended and `text` changed."""
        self.bytes += len(data)
        self.samples += samples
        if len(self.kept) < HINT_KEEP:
            self.kept += data[:HINT_KEEP - len(self.kept)]
        if now - self.t0 < HINT_WINDOW_S:
            return False
        old = self.text
        self.text = self._advice(now - self.t0) if self.samples <= 2 else ""
        self.restart(now, self.baud)
        return self.text != old

    def _advice(self, span: float) -> str:
        head = f"{self.port}: {self.bytes} bytes in {span:.0f} s at {self.baud} baud but no valid {self.protocol} packet"
        if self.bytes == 0:
            return (f"{self.port}: no bytes in {span:.0f} s at {self.baud} baud: check the module's power and its "
                    "TX → the adapter's RX")
        other = next(p for p in PROTOCOLS if p != self.protocol)
        if speaks(other, bytes(self.kept)):
            return f"{head}: these are {other} packets, use protocol={other}"
        if self.protocol == "bno08x-rvc":
            if self.baud != 115200:
                return f"{head}: the BNO08x in RVC mode sends at 115200 baud, use baud=115200"
            return (f"{head}: is the BNO08x in RVC mode (PS0 high, PS1 low)? A WitMotion module needs "
                    "protocol=witmotion&baud=auto")
        return (f"{head}: try baud=auto (probes {', '.join(map(str, PROBE_BAUDS))}), or protocol=bno08x-rvc "
                "for a BNO08x")
