"""Lock-free single-producer / single-consumer ring buffer of tool samples (numpy-backed).

The producer (a driver thread) never blocks and never waits for the consumer: when the buffer is
full the oldest sample is overwritten, and the consumer counts it as dropped when it finds it gone.

Torn reads are prevented by per-slot versioning (a seqlock per slot). Write number n (0, 1, 2 …)
goes to slot n mod capacity and stamps the slot's version as

    2n + 1   while the fields are being written,   then   2n + 2   when the write is complete.

A reader that wants sample n reads the version, copies the fields, and reads the version again; the
copy is good only if both reads equal 2n + 2. Anything else means the slot was (being) overwritten
by sample n + capacity, so sample n is lost and is counted as a drop, never returned half-written.
Under CPython the GIL orders these memory operations; no lock is ever taken.

The storage can live in shared memory (`share()` on the consumer's side, `attach()` on the
producer's), so the producer may be another process (drivers.io_process: a driver's device I/O in
its own process, out of reach of the render loop's GIL). The counter of samples pushed is then a
shared int64 as well. Across processes the seqlock relies on stores becoming visible in program
order, as x86-64 guarantees (total store order).

Accounting is exact: every sample pushed is, in the end, either returned by `read_new` exactly once
or counted once in `dropped` (or still pending).
"""

from __future__ import annotations

import math
from multiprocessing import shared_memory

import numpy as np

from toolpuppet.core.rotations import quat_slerp

from .sample import ToolSample

# Column layout of the float table.
_P, _Q, _DT, _V = slice(0, 3), slice(3, 7), 7, 8
_NF = 9


class RingBuffer:
    """Fixed-capacity ring of ToolSamples: one producer (`push`), one consumer (`read_new`).

    `latest` and `pose_at` never move the consumer's cursor and may be called from any thread.
    """

    def __init__(self, capacity: int = 4096, source: str = "") -> None:
        if capacity < 2:
            raise ValueError("ring buffer capacity must be at least 2")
        self.capacity = int(capacity)
        self.source = source
        self._shm: shared_memory.SharedMemory | None = None
        self._bind(bytearray(self._nbytes(self.capacity)))
        self._cursor = 0          # next sample the consumer wants (consumer only)
        self._dropped = 0         # consumer only
        self._delivered = 0       # consumer only

    @staticmethod
    def _nbytes(capacity: int) -> int:
        return 8 * (1 + capacity * (1 + 2 + _NF))

    def _bind(self, buf) -> None:
        """Lay the arrays over `buf`: head (1 int64), versions, (seq, host_time_ns), float table."""
        c = self.capacity
        self._hdr = np.ndarray((1,), np.int64, buf, 0)         # samples ever pushed (producer only)
        self._ver = np.ndarray((c,), np.int64, buf, 8)
        self._i = np.ndarray((c, 2), np.int64, buf, 8 + 8 * c)
        self._f = np.ndarray((c, _NF), np.float64, buf, 8 + 24 * c)

    @property
    def _head(self) -> int:
        return int(self._hdr[0])

    # --- shared memory ------------------------------------------------------------------------
    @property
    def shared_name(self) -> str | None:
        """The shared-memory block's name once `share()` was called (for `attach`)."""
        return self._shm.name if self._shm is not None else None

    def share(self) -> str:
        """Move the storage, samples kept, into a new shared-memory block; returns its name.

        The consumer keeps using this object; a producer process calls `attach(name, capacity)`.
        """
        if self._shm is None:
            shm = shared_memory.SharedMemory(create=True, size=self._nbytes(self.capacity))
            old = (self._hdr, self._ver, self._i, self._f)
            self._shm = shm
            self._bind(shm.buf)
            for new, was in zip((self._hdr, self._ver, self._i, self._f), old):
                new[...] = was
        return self._shm.name

    def unlink_shared(self) -> None:
        """Remove the block's name (the mappings stay valid); call once the producer attached."""
        if self._shm is not None:
            try:
                self._shm.unlink()
            except FileNotFoundError:
                pass

    @classmethod
    def attach(cls, name: str, capacity: int, source: str = "") -> "RingBuffer":
        """The producer's view of a ring another process `share()`d (push only)."""
        ring = cls.__new__(cls)
        ring.capacity, ring.source = int(capacity), source
        ring._shm = shared_memory.SharedMemory(name=name)
        ring._bind(ring._shm.buf)
        ring._cursor = ring._dropped = ring._delivered = 0
        return ring

    # --- producer -----------------------------------------------------------------------------
    def push_values(self, position, orientation, valid: bool, seq: int, device_time: float,
                    host_time_ns: int) -> None:
        """Store one sample (the producer's fast path). Never blocks."""
        n = self._head
        slot = n % self.capacity
        self._ver[slot] = 2 * n + 1
        row = self._f[slot]
        row[_P] = position
        row[_Q] = orientation
        row[_DT] = device_time
        row[_V] = 1.0 if valid else 0.0
        self._i[slot, 0] = seq
        self._i[slot, 1] = host_time_ns
        self._ver[slot] = 2 * n + 2
        self._hdr[0] = n + 1

    def push(self, sample: ToolSample) -> None:
        if sample.source:
            self.source = sample.source
        self.push_values(sample.position, sample.orientation, sample.valid, sample.seq,
                         sample.device_time, sample.host_time_ns)

    # --- counters -----------------------------------------------------------------------------
    @property
    def written(self) -> int:
        """Samples pushed so far."""
        return self._head

    @property
    def dropped(self) -> int:
        """Samples overwritten before the consumer read them (as found by `read_new`)."""
        return self._dropped

    @property
    def delivered(self) -> int:
        """Samples returned by `read_new` so far."""
        return self._delivered

    @property
    def pending(self) -> int:
        """Samples pushed but not yet read or counted as dropped (≤ capacity)."""
        return min(self._head - self._cursor, self.capacity)

    # --- reading ------------------------------------------------------------------------------
    def _snapshot(self, start: int, stop: int):
        """Consistent copies of samples [start, stop) plus a mask of the ones still intact."""
        idx = np.arange(start, stop, dtype=np.int64)
        slots = idx % self.capacity
        expect = 2 * idx + 2
        before = self._ver[slots]
        f = self._f[slots]
        i = self._i[slots]
        after = self._ver[slots]
        ok = (before == expect) & (after == expect)
        return f, i, ok

    def _make(self, f_row, i_row) -> ToolSample:
        return ToolSample(f_row[_P].copy(), f_row[_Q].copy(), bool(f_row[_V] != 0.0), int(i_row[0]),
                          float(f_row[_DT]), int(i_row[1]), self.source)

    def read_new_arrays(self, max_samples: int | None = None) -> dict[str, np.ndarray]:
        """Samples pushed since the last read, as arrays (consumer only).

        Returns ``position (N,3), orientation (N,4), valid (N,), seq (N,), device_time (N,),
        host_time_ns (N,)``. Samples overwritten meanwhile are added to `dropped`.
        """
        head = self._head
        oldest = head - self.capacity
        if self._cursor < oldest:
            self._dropped += oldest - self._cursor
            self._cursor = oldest
        stop = head if max_samples is None else min(head, self._cursor + max_samples)
        f, i, ok = self._snapshot(self._cursor, stop)
        self._dropped += int(np.count_nonzero(~ok))
        self._delivered += int(np.count_nonzero(ok))
        self._cursor = stop
        f, i = f[ok], i[ok]
        return {"position": f[:, _P], "orientation": f[:, _Q], "valid": f[:, _V] != 0.0,
                "seq": i[:, 0], "device_time": f[:, _DT], "host_time_ns": i[:, 1]}

    def read_new(self, max_samples: int | None = None) -> list[ToolSample]:
        """Samples pushed since the last read, oldest first (consumer only)."""
        a = self.read_new_arrays(max_samples)
        return [ToolSample(a["position"][k], a["orientation"][k], bool(a["valid"][k]), int(a["seq"][k]),
                           float(a["device_time"][k]), int(a["host_time_ns"][k]), self.source)
                for k in range(len(a["seq"]))]

    def latest(self, *, valid_only: bool = False) -> ToolSample | None:
        """The newest intact sample (the newest valid one with `valid_only`), or None."""
        for _ in range(8):
            head = self._head
            if head == 0:
                return None
            start = max(0, head - (self.capacity if valid_only else 1))
            f, i, ok = self._snapshot(start, head)
            if valid_only:
                ok &= f[:, _V] != 0.0
            hits = np.flatnonzero(ok)
            if hits.size:
                k = hits[-1]
                return self._make(f[k], i[k])
            if not valid_only:
                continue  # the newest slot was being rewritten; try the new head
            return None
        return None

    def pose_at(self, host_time_ns: int, *, window: int = 512) -> ToolSample | None:
        """The pose at host time `host_time_ns`, interpolated between the valid samples around it.

        Position is interpolated linearly and orientation by slerp (core.rotations.quat_slerp)
        between the two valid samples whose receive times bracket the request. A request before
        the oldest sample kept returns the oldest; after the newest, the newest (held, never
        extrapolated). The result's `seq` is the later bracketing sample's, `host_time_ns` the
        requested time, `device_time` interpolated. None when no valid sample is available.
        """
        head = self._head
        if head == 0:
            return None
        start = max(0, head - min(self.capacity, max(2, window)))
        f, i, ok = self._snapshot(start, head)
        ok &= f[:, _V] != 0.0
        f, i = f[ok], i[ok]
        if len(f) == 0:
            return None
        t = i[:, 1]
        k = int(np.searchsorted(t, host_time_ns, side="right"))
        if k == 0 or k == len(t):
            j = 0 if k == 0 else len(t) - 1
            return ToolSample(f[j, _P].copy(), f[j, _Q].copy(), True, int(i[j, 0]), float(f[j, _DT]),
                              int(host_time_ns), self.source)
        a, b = k - 1, k
        span = t[b] - t[a]
        u = 0.0 if span <= 0 else (host_time_ns - t[a]) / span
        pos = f[a, _P] + u * (f[b, _P] - f[a, _P])
        quat = quat_slerp(f[a, _Q], f[b, _Q], u)
        da, db = f[a, _DT], f[b, _DT]
        dev = da + u * (db - da) if math.isfinite(da) and math.isfinite(db) else math.nan
        return ToolSample(pos, quat, True, int(i[b, 0]), float(dev), int(host_time_ns), self.source)
