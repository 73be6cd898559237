"""What every incremental parser of a framed byte stream keeps: the buffer and its counters.

The serial IMU parsers (drivers.witmotion, drivers.bno08x_rvc) get bytes in arbitrary chunks; the
start of a packet that has not fully arrived waits in `_buf` until the next `feed`. Each parser
counts the bytes it was fed, the bytes it discarded while hunting for a header and the candidate
packets whose checksum failed; the status line reports these.
"""

from __future__ import annotations


class FramedParser:
    """Base of a ``feed(bytes) -> list`` parser: the partial-packet buffer and the shared counters."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.checksum_errors = 0
        self.skipped_bytes = 0
        self.bytes_in = 0

    @property
    def buffered(self) -> int:
        """Bytes held back as the start of an incomplete packet."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget a partial packet (after a reconnect); its bytes count as skipped."""
        self.skipped_bytes += len(self._buf)
        self._buf.clear()

    def _skip_to(self, i: int, j: int, n: int) -> int:
        """Discard buf[i:j], the bytes before the header candidate at j (j < 0: none before n, so
        all of buf[i:n]); returns where the scan goes on."""
        end = n if j < 0 else j
        self.skipped_bytes += end - i
        return end
