"""python-can's SLCAN bus, made to survive a noisy line and to read it in bulk.

python-can 4's `slcanBus` reads the adapter one byte per system call and raises on the first line
it cannot parse: one garbage byte (0xFF: UnicodeDecodeError) or a bad hex digit (`t1X2\\r`:
ValueError) ends in a disconnect and a re-open, which by its default `sleep_after_open` costs 2 s
(issue #14). `ResyncSlcanBus` changes only the line reader:

* what is waiting on the port is read in one call and split at CR (frame / OK) and BEL (error);
* bytes outside printable ASCII are dropped from a line, and a frame line (t, T, r, R) whose id,
  length digit or data do not fit the Lawicel format is skipped whole: the bus keeps reading from
  the next CR, as an adapter's own parser resyncs. Both are counted (`garbage_bytes`,
  `bad_lines`) with the last bad line kept for the status (`last_bad_line`).

* a frame is stamped with the earliest time it can have arrived: the reader's previous look at
  the port (each look reads all that is waiting, so what a later read gets came after it), or
  the look itself when nothing was waiting (the read then waits for the byte). python-can stamps
  an SLCAN frame when it parses it, so after a stall (a busy host) every frame of the backlog
  would look late: heartbeats "lost", SYNC answers "too late". Reading as it arrives, the stamp is
  within the 1 ms poll of the arrival, and through a backlog it moves on with every read; the
  recording keeps these stamps, so a replay decides the same.

Everything else (opening, bitrate commands, sending, CAN FD lines) is python-can's.
"""

from __future__ import annotations

import re
import time
from collections import deque

import serial
from can.interfaces.slcan import slcanBus

# Classic Lawicel frame lines: t iii l dd…, T iiiiiiii l dd…, r iii l, R iiiiiiii l
_FRAME = {"t": re.compile(r"t[0-9A-Fa-f]{3}([0-8])([0-9A-Fa-f]*)\Z"),
          "T": re.compile(r"T[0-9A-Fa-f]{8}([0-8])([0-9A-Fa-f]*)\Z"),
          "r": re.compile(r"r[0-9A-Fa-f]{3}([0-8])()\Z"),
          "R": re.compile(r"R[0-9A-Fa-f]{8}([0-8])()\Z")}
SEND_TIMEOUT_MIN_S = 1.0
_PRINTABLE = bytes(range(0x20, 0x7F))
_DROP = bytes(b for b in range(256) if b not in _PRINTABLE)


def check_line(text: str) -> str:
    """'' when a line is acceptable, else why a frame line does not fit the format."""
    pattern = _FRAME.get(text[:1])
    if pattern is None:
        return ""
    m = pattern.match(text)
    if m is None:
        return "malformed id or length digit" if len(text) >= 5 else "too short"
    if text[0] in "tT" and len(m.group(2)) != 2 * int(m.group(1)):
        return f"{len(m.group(2))} data digits for length {m.group(1)}"
    return ""


class ResyncSlcanBus(slcanBus):
    """slcanBus with a bulk, resynchronising line reader (module docstring)."""

    def __init__(self, *args, **kwargs) -> None:
        self._raw = bytearray()
        self._lines: deque[str] = deque()
        self.garbage_bytes = 0
        self.bad_lines = 0
        self.faults = 0                  # lines skipped or cleaned: one per noisy line
        self.last_bad_line = ""
        self._looked_at: float | None = None         # time.time() of the last look (all waiting read)
        self._raw_since: float | None = None         # the bound for the bytes in _raw
        self._stamp: float | None = None             # the bound for the line _read returned last
        super().__init__(*args, **kwargs)

    def _split(self) -> None:
        """Complete lines of `_raw` (ending CR or BEL) into `_lines`, cleaned and checked."""
        raw, since = self._raw, self._raw_since
        while True:
            cuts = [k for k in (raw.find(b"\r"), raw.find(b"\a")) if k >= 0]
            if not cuts:
                return
            end = min(cuts)
            line, term = bytes(raw[:end]), raw[end:end + 1].decode()
            del raw[:end + 1]
            clean = line.translate(None, _DROP)
            if len(clean) != len(line):
                self.faults += 1
                self.garbage_bytes += len(line) - len(clean)
                self.last_bad_line = f"{len(line) - len(clean)} garbage byte(s) in {line[:40]!r}"
            text = clean.decode("ascii")
            why = check_line(text)
            if why:
                self.faults += len(clean) == len(line)
                self.bad_lines += 1
                self.last_bad_line = f"bad SLCAN line {text[:40]!r}: {why}; skipped"
                continue
            self._lines.append((text + term, since))

    def _read(self, timeout: float | None) -> str | None:
        deadline = serial.Timeout(timeout)
        port = self.serialPortOrig
        while True:
            if self._lines:
                text, self._stamp = self._lines.popleft()
                return text
            try:
                t = time.time()
                waiting = port.in_waiting
                bound = t if not waiting else self._looked_at
                chunk = port.read(max(1, waiting))
                self._looked_at = t
                if chunk and not self._raw:
                    self._raw_since = bound
            except (serial.SerialException, OSError) as e:
                from can import CanOperationError
                raise CanOperationError(f"Could not read from serial device: {e}") from e
            if chunk:
                self._raw += chunk
                self._split()
                if len(self._raw) > 4096:          # no line end in 4 KiB: noise, not frames
                    self.faults += 1
                    self.garbage_bytes += len(self._raw)
                    self.last_bad_line = f"{len(self._raw)} bytes without a line end; dropped"
                    self._raw.clear()
                continue
            if deadline.expired():
                return None

    def _recv_internal(self, timeout: float | None):
        try:
            msg, filtered = super()._recv_internal(timeout)
        except (ValueError, IndexError) as e:      # a line the checks let through (CAN FD forms)
            self.faults += 1
            self.bad_lines += 1
            self.last_bad_line = f"bad SLCAN line: {e}; skipped"
            return None, False
        if msg is not None and self._stamp is not None:
            msg.timestamp = self._stamp
        return msg, filtered

    def send(self, msg, timeout: float | None = None) -> None:
        """python-can's send with a write timeout of at least 1 s: pyserial checks the deadline
        after a write that already went out, so a short timeout on a busy host reports a failed
        send (and a reconnect) for a frame that was sent."""
        super().send(msg, None if timeout is None else max(timeout, SEND_TIMEOUT_MIN_S))

    def flush(self) -> None:
        self._raw.clear()
        self._lines.clear()
        super().flush()
