"""can.log integrity: a per-line CRC sidecar, so a changed byte in a recorded CAN log is found.

A `.tprec` record carries its CRC; a candump log cannot (python-can's CanutilsLogReader refuses
any line that is not a frame, comments included, and can-utils' readers expect frames). So the
recorder writes `can.log` exactly as candump does and, beside it, `can.log.crc`:

    magic b"TPCRC1\\n" (7 bytes), then one u32 little-endian per line of can.log:
    zlib.crc32 of the line's bytes including its "\\n"

`CrcLogWriter` is python-can's CanutilsLogWriter writing through `_CrcFile`, which holds each
line and its CRC and writes both files at each flush; a failed write (a full disk) cuts both back
to the last whole line, so what was written stays checked and replays. `LineCrc` checks the lines
as a reader goes (drivers.can_log): a line whose CRC differs was changed after recording and is
named (line number) and skipped; lines past the end of the sidecar (a recording killed between
the two writes) are unchecked, counted once.
A log without a sidecar (a plain candump capture) is read unchecked.
"""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path

MAGIC = b"TPCRC1\n"
SUFFIX = ".crc"
_U32 = struct.Struct("<I")
FLUSH_BYTES = 1 << 16          # held lines written at once (CanEncoderSource also flushes every 0.25 s)


def sidecar(log_path: str | Path) -> Path:
    return Path(f"{log_path}{SUFFIX}")


class _CrcFile:
    """A text file for CanutilsLogWriter: every write() is one log line; its CRC goes alongside.
    Lines are held and written at flush(); a failed write (a full disk) cuts both files back to
    the last flush that succeeded, so the log ends on a whole line its sidecar covers, and raises."""

    def __init__(self, log_path: str | Path) -> None:
        self._log = open(log_path, "xb", buffering=0)
        self._crc = open(sidecar(log_path), "xb", buffering=0)
        self._lines, self._crcs = bytearray(), bytearray(MAGIC)
        self._done = (0, 0)                  # bytes of log and sidecar on disk, whole lines
        self.flush()

    def write(self, text: str) -> int:
        data = text.encode("ascii")
        self._lines += data
        self._crcs += _U32.pack(zlib.crc32(data))
        if len(self._lines) >= FLUSH_BYTES:
            self.flush()
        return len(text)

    def flush(self) -> None:
        try:
            for f, pending in ((self._log, self._lines), (self._crc, self._crcs)):
                done = 0
                while done < len(pending):
                    done += f.write(pending[done:])
        except OSError:
            for f, size in zip((self._log, self._crc), self._done):
                try:
                    os.ftruncate(f.fileno(), size)
                    f.seek(size)
                except OSError:
                    pass
            raise
        finally:
            self._lines.clear()
            self._crcs.clear()
        self._done = (self._log.tell(), self._crc.tell())

    def close(self) -> None:
        try:
            self.flush()
        finally:
            self._log.close()
            self._crc.close()

    @property
    def closed(self) -> bool:
        return self._log.closed


def crc_log_writer(log_path: str | Path):
    """A python-can Listener writing candump -L lines to `log_path` and their CRCs to the sidecar."""
    from can.io.canutils import CanutilsLogWriter
    return CanutilsLogWriter(_CrcFile(log_path))


class LineCrc:
    """The sidecar of one log, read once; `check(n, raw)` → None (fine or unchecked) or why not."""

    def __init__(self, log_path: str | Path) -> None:
        self.path = sidecar(log_path)
        self.crcs: tuple[int, ...] | None = None
        self.problem = ""
        self.unchecked = 0
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            return
        except OSError as e:
            self.problem = f"{self.path}: unreadable ({e}); lines not checked"
            return
        if not data.startswith(MAGIC):
            self.problem = f"{self.path}: not a can.log checksum file (magic {data[:7]!r}); lines not checked"
            return
        body = data[len(MAGIC):]
        n = len(body) // 4
        self.crcs = struct.unpack(f"<{n}I", body[:4 * n])

    @property
    def active(self) -> bool:
        return self.crcs is not None

    def check(self, n: int, raw: bytes) -> str | None:
        """Line `n` (1-based) as read, bytes including its line end."""
        if self.crcs is None:
            return None
        if n > len(self.crcs):
            self.unchecked += 1
            return None
        if zlib.crc32(raw) != self.crcs[n - 1]:
            return f"checksum mismatch (changed after recording; {self.path.name})"
        return None
