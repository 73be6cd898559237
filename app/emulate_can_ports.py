"""The CAN rig emulator's transports, as (cob_id, data) frames in and out.

`BusPort`: a python-can bus (virtual, in-process; or a real SocketCAN channel).
`SlcanPort`: a pseudo-terminal that answers the SLCAN/Lawicel ASCII protocol as a USB-CAN adapter
does, so another process can attach with no CAN hardware; `unplug()` / `plug()` make it vanish
and come back under the same stable link.

Both stamp `last_arrival` (monotonic s) on each frame they return: when it reached the emulator,
which is when an encoder latches on a SYNC.
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty
from collections import deque

from toolpuppet.app.pty_link import point_link, remove_link

SLCAN_BITRATES = {"S0": 10_000, "S1": 20_000, "S2": 50_000, "S3": 100_000, "S4": 125_000, "S5": 250_000,
                  "S6": 500_000, "S7": 750_000, "S8": 1_000_000, "S9": 83_300}


class BusPort:
    """A python-can bus (virtual or socketcan): frames as (cob_id, data, flags)."""

    def __init__(self, interface: str, channel: str, bitrate: int | None) -> None:
        import can
        # virtual: frames keep the time the emulator stamps them with (the encoders' sampling
        # instant), as a kernel stamps them on arrival on a real bus
        kw = {"preserve_timestamps": True} if interface == "virtual" else {"bitrate": bitrate}
        self.can = can
        self.bus = can.Bus(interface=interface, channel=channel, **kw)
        self.sent = 0

    def send(self, cob: int, data: bytes, *, extended=False, error=False, timestamp: float | None = None) -> bool:
        msg = self.can.Message(arbitration_id=cob, data=data, is_extended_id=extended or error, is_error_frame=error,
                               dlc=len(data), timestamp=time.time() if timestamp is None else timestamp)
        try:
            self.bus.send(msg)
        except self.can.CanError:
            return False
        self.sent += 1
        return True

    def recv(self, timeout: float):
        try:
            m = self.bus.recv(timeout)
        except self.can.CanError:
            return None
        if m is None or m.is_error_frame or m.is_extended_id or m.is_remote_frame:
            return None
        # when it was on the bus (the sender's stamp, kept by the virtual bus), on the monotonic clock
        self.last_arrival = min(time.monotonic(), time.monotonic() - (time.time() - float(m.timestamp)))
        return int(m.arbitration_id), bytes(m.data)

    last_arrival: float | None = None

    def close(self) -> None:
        self.bus.shutdown()


class SlcanPort:
    """A pseudo-terminal that speaks SLCAN (Lawicel ASCII) like a USB-CAN adapter.

    Host commands (each ends in CR): `Sn` bitrate, `O` open, `L` listen-only, `C` close, `V`
    version (`V1013`), `N` serial (`NTP01`), `F` status flags (`F00`), `Z0/Z1` timestamps off/on,
    `tIIIL…` / `TIIIIIIIIL…` transmit (answered `z` / `Z`), `rIIIL` remote; unknown: BEL. Frames on
    the bus reach the host as `tIIILDD…\\r` while the channel is open. `unplug()` closes the
    pty (the host sees the device vanish) and removes the stable link; `replug()` makes a new one.
    """

    def __init__(self, link: str | None = None) -> None:
        self.link = link
        self._lock = threading.Lock()
        self.master: int | None = None
        self.slave: int | None = None
        self._path: str | None = None
        self._buf = bytearray()
        self.opened = False
        self.bitrate: int | None = None
        self.commands: deque[str] = deque(maxlen=64)
        self.sent = 0
        self.overflows = 0
        self._since: float | None = None
        self.last_arrival: float | None = None   # monotonic: when the last frame returned was read
        self.plug()

    @property
    def path(self) -> str:
        return self.link or self._path

    def plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        with self._lock:
            self.master, self.slave = master, slave
            self._path = os.ttyname(slave)
            self._buf.clear()
            self.opened = False
        if self.link:
            point_link(self.link, self._path)

    def unplug(self) -> None:
        with self._lock:
            fds = (self.master, self.slave)
            self.master = self.slave = None
            self.opened = False
        remove_link(self.link)
        for fd in fds:
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass

    def _write(self, data: bytes) -> bool:
        with self._lock:
            fd = self.master
            if fd is None:
                return False
            try:
                n = os.write(fd, data)
            except (BlockingIOError, InterruptedError):
                self.overflows += 1
                return False
            except OSError:
                return False
            if n < len(data):
                self.overflows += 1
            return n == len(data)

    def send(self, cob: int, data: bytes, *, extended=False, error=False, timestamp=None) -> bool:
        if not self.opened or error:
            return False     # SLCAN carries no error frames; the host sees nothing
        line = (f"T{cob:08X}" if extended else f"t{cob:03X}") + f"{len(data)}" + data.hex().upper() + "\r"
        ok = self._write(line.encode("ascii"))
        self.sent += ok
        return ok

    def recv(self, timeout: float):
        """The next CAN frame the host transmitted (commands are answered on the way), or None."""
        end = time.monotonic() + timeout
        while True:
            frame = self._take_line()
            if frame is not None:
                self.last_arrival = self._since
                return frame
            fd = self.master
            left = end - time.monotonic()
            if fd is None:
                time.sleep(max(0.0, min(left, 0.01)))
                return None
            if left <= 0:
                return None
            try:
                r, _, _ = select.select([fd], [], [], left)
            except (OSError, ValueError):
                return None
            if not r:
                return None
            self._since = time.monotonic()       # the bytes are here now: the frames' arrival
            try:
                chunk = os.read(fd, 4096)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:       # the host closed the port: keep the pty, wait for it to reopen
                time.sleep(0.005)
                continue
            self._buf.extend(chunk)

    def _take_line(self):
        while True:
            i = self._buf.find(b"\r")
            if i < 0:
                return None
            line = bytes(self._buf[:i]).decode("ascii", "replace").strip("\n")
            del self._buf[:i + 1]
            frame = self._command(line)
            if frame is not None:
                return frame

    def _command(self, line: str):
        self.commands.append(line)
        if not line:
            self._write(b"\r")
            return None
        c = line[0]
        try:
            if c == "S" and line in SLCAN_BITRATES:
                self.bitrate = SLCAN_BITRATES[line]
            elif c in "OL":
                self.opened = True
            elif c == "C":
                self.opened = False
            elif c == "V":
                self._write(b"V1013\r")
                return None
            elif c == "N":
                self._write(b"NTP01\r")
                return None
            elif c == "F":
                self._write(b"F00\r")
                return None
            elif c in "Zs":
                pass
            elif c in "tT":
                n = 3 if c == "t" else 8
                cob = int(line[1:1 + n], 16)
                dlc = int(line[1 + n])
                data = bytes.fromhex(line[2 + n:2 + n + 2 * dlc])
                if len(data) != dlc or dlc > 8:
                    raise ValueError("length")
                self._write(b"z\r" if c == "t" else b"Z\r")
                return (cob, data) if self.opened and c == "t" else None
            elif c in "rR":
                self._write(b"z\r" if c == "r" else b"Z\r")
                return None
            else:
                raise ValueError("unknown command")
        except (ValueError, IndexError):
            self._write(b"\a")
            return None
        self._write(b"\r")
        return None

    def close(self) -> None:
        self.unplug()
