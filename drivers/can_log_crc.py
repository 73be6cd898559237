"""can.log integrity: a per-line CRC sidecar, so a changed byte in a recorded CAN log is found.

A `.tprec` record carries its CRC; a candump log cannot (python-can's CanutilsLogReader refuses
any line that is not a frame, comments included, and can-utils' readers expect frames). So the
recorder writes `can.log` exactly as candump does and, beside it, `can.log.crc`:

    magic b"TPCRC1\\n" (7 bytes), then one u32 little-endian per line of can.log:
    zlib.crc32 of the line's bytes including its "\\n"

`CrcLogWriter` is python-can's CanutilsLogWriter writing through `_CrcFile`, which writes each
line and its CRC together. `LineCrc` checks the lines as a reader goes (drivers.can_log): a line
whose CRC differs was changed after recording and is named (line number) and skipped; lines past
the end of the sidecar (a recording killed between the two writes) are unchecked, counted once.
A log without a sidecar (a plain candump capture) is read unchecked.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

MAGIC = b"TPCRC1\n"
SUFFIX = ".crc"
_U32 = struct.Struct("<I")


def sidecar(log_path: str | Path) -> Path:
    return Path(f"{log_path}{SUFFIX}")


class _CrcFile:
    """A text file for CanutilsLogWriter: every write() is one log line; its CRC goes alongside."""

    def __init__(self, log_path: str | Path) -> None:
        self._log = open(log_path, "xb")
        self._crc = open(sidecar(log_path), "xb")
        self._crc.write(MAGIC)

    def write(self, text: str) -> int:
        data = text.encode("ascii")
        self._log.write(data)
        self._crc.write(_U32.pack(zlib.crc32(data)))
        return len(text)

    def flush(self) -> None:
        self._log.flush()
        self._crc.flush()

    def close(self) -> None:
        for f in (self._log, self._crc):
            try:
                f.flush()
            finally:
                f.close()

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
