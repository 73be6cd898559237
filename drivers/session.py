"""Raw session recording and reading (format: SESSION_FORMAT.md next to this file).

    rec = Recorder("sessions/take1", source_uri=uri, tool="hammer", calibration={...})
    drv.record_to(rec)            # the driver opens its stream: raw serial bytes, or samples
    drv.start(ring) … drv.close()
    rec.close()

    replay = open_source("replay://sessions/take1?speed=max")   # drivers/session_replay.py

Recording never stalls the driver: the driver only appends to an in-memory queue; a writer thread
packs, writes and flushes every 0.1 s and fsyncs every 0.25 s, so a killed session keeps all but
the last ≤ 0.5 s. Files are parsed (JSON manifest, fixed binary records with CRC-32), never
unpickled or executed; anything that does not parse is refused with a message naming the file and
byte offset. A stream cut short (a crash, a kill, a full disk) replays up to the last whole record
with a `SessionTruncatedWarning` naming the offset of the cut.
"""

from __future__ import annotations

import errno
import hashlib
import json
import math
import os
import platform
import stat
import struct
import sys
import threading
import time
import warnings
import zlib
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from toolpuppet.core.errors import ConfigError, ToolpuppetError
from toolpuppet.core.input_files import read_input_file

from .manifest import FORMAT, VERSION, validate_manifest
from .sample import ToolSample

MAGIC = b"TPREC1"
FILE_HEADER = struct.Struct("<6sHII")        # magic, version, flags, reserved: 16 bytes
REC_HEADER = struct.Struct("<BBHIqI")        # type, flags, reserved, length, host_ns, crc32: 20 bytes
MAX_RECORD = 1 << 20                         # 1 MiB: a larger length is refused as damaged
RX, TX, EVENT, CLOCK, SAMPLE = 1, 2, 3, 4, 5
RECORD_TYPES = {RX: "rx", TX: "tx", EVENT: "event", CLOCK: "clock", SAMPLE: "sample"}
SAMPLE_PAYLOAD = struct.Struct("<3d4dBqd")   # position, quaternion xyzw, valid, seq, device_time
CLOCK_PAYLOAD = struct.Struct("<d")          # time.time() at the record's monotonic host_ns
FLUSH_S, FSYNC_S, CLOCK_S = 0.1, 0.25, 1.0
QUEUE_LIMIT = 200_000                        # records waiting for the writer before new ones are dropped


class SessionError(ToolpuppetError):
    """A session that cannot be read (missing, damaged or hostile); the message says where."""


class SessionTruncatedWarning(UserWarning):
    """A stream ends inside a record: replay stops at `offset` (the start of the cut record)."""

    def __init__(self, path: str, offset: int, why: str) -> None:
        self.path, self.offset = path, offset
        super().__init__(f"{path}: truncated at byte offset {offset} ({why}); replaying up to the cut")


@dataclass(frozen=True, slots=True)
class Record:
    type: int
    host_ns: int
    payload: bytes
    offset: int


def _app_version() -> str:
    try:
        from importlib.metadata import version
        return version("toolpuppet")
    except Exception:
        return "unknown"


def _write_json_atomic(path: Path, data: dict) -> None:
    """Write `path` whole or not at all (a full disk leaves the previous file and no temp file)."""
    tmp = path.with_suffix(".json.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(data, f, indent=2, sort_keys=True, allow_nan=False)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_failure(e: OSError) -> str:
    """Why a write failed, in the user's words: "disk full", "file size limit" or the OS's text."""
    if e.errno in (errno.ENOSPC, errno.EDQUOT):
        return "disk full"
    if e.errno == errno.EFBIG:
        return "file size limit"
    return e.strerror or str(e)


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, (np.integer, int, bool, str)) or obj is None:
        return obj.item() if isinstance(obj, np.generic) else obj
    return str(obj)


# --- writing -------------------------------------------------------------------------------------
class StreamWriter:
    """One stream of a session; its methods only queue (safe and non-blocking from any thread)."""

    def __init__(self, recorder: "Recorder", name: str, path: Path) -> None:
        self.recorder, self.name, self.path = recorder, name, path
        self._q: deque = deque()
        self.records = 0
        self.dropped = 0
        self.bytes_written = 0
        # unbuffered: the writer thread batches 0.1 s of records into one write, and on a failed
        # write the file is cut back to the last whole record (`_write`), so nothing half-written
        # can be flushed later
        self._f = open(path, "xb", buffering=0)
        self._write(FILE_HEADER.pack(MAGIC, VERSION, 0, 0))

    def _write(self, blob: bytes) -> None:
        """Write `blob` whole; when that fails (a full disk), cut the file back to where it
        started, so the stream still ends on a whole record and replays, and re-raise."""
        view, done = memoryview(blob), 0
        try:
            while done < len(blob):
                done += self._f.write(view[done:])
        except OSError:
            try:
                os.ftruncate(self._f.fileno(), self.bytes_written)
            except OSError:
                pass
            raise
        self.bytes_written += len(blob)

    def _put(self, rtype: int, host_ns: int, payload: bytes) -> None:
        if self.recorder.failure is not None:
            self.dropped += 1
            return
        if len(self._q) >= QUEUE_LIMIT:
            self.dropped += 1
            return
        self._q.append((rtype, int(host_ns), bytes(payload)))

    def chunk(self, data: bytes, host_ns: int) -> None:
        """Bytes received from the device, as `read()` returned them."""
        self._put(RX, host_ns, data)

    def tx(self, data: bytes, host_ns: int) -> None:
        """Bytes sent to the device (configuration commands)."""
        self._put(TX, host_ns, data)

    def event(self, text: str, host_ns: int) -> None:
        """A connection event (connected / disconnected …); replay acts on "connected"."""
        self._put(EVENT, host_ns, text.encode("utf-8")[:4096])

    def sample(self, s: ToolSample) -> None:
        """A decoded sample (sources without raw bytes: sim, csv)."""
        self._put(SAMPLE, s.host_time_ns, SAMPLE_PAYLOAD.pack(*s.position, *s.orientation, 1 if s.valid else 0,
                                                              s.seq, s.device_time))

    def _drain(self) -> None:
        q, parts = self._q, []
        while q:
            rtype, host_ns, payload = q.popleft()
            for k in range(0, max(1, len(payload)), MAX_RECORD):
                piece = payload[k:k + MAX_RECORD]
                head = REC_HEADER.pack(rtype, 0, 0, len(piece), host_ns, 0)[:16]
                crc = zlib.crc32(piece, zlib.crc32(head))
                parts.append(head + struct.pack("<I", crc) + piece)
        if parts:
            self._write(b"".join(parts))
            self.records += len(parts)

    def _close(self) -> None:
        """Write what is queued (unless recording has failed), fsync and close; raises OSError
        after closing the file."""
        try:
            if self.recorder.failure is None:
                self._drain()
                os.fsync(self._f.fileno())
        finally:
            self._q.clear()
            self._f.close()


def file_sha256(path: str | os.PathLike) -> str:
    """The hex sha256 of a file's bytes (OSError if it cannot be read)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def avatar_entry(path: str | os.PathLike) -> dict:
    """The manifest's `avatar` table: the file's path as given and its sha256."""
    return {"path": str(path), "sha256": file_sha256(path)}


class Recorder:
    """A session directory being recorded: manifest.json plus one record file per stream."""

    def __init__(self, directory: str | os.PathLike, *, source_uri: str, tool: str | None = None,
                 calibration: dict | None = None, extra: dict | None = None, owns_manifest: bool = True,
                 avatar: str | os.PathLike | None = None) -> None:
        """`avatar`: the --avatar file the session runs on, kept as its path as given and its sha256
        (`avatar_entry`), so a replay uses it again. `owns_manifest=False`: write stream files only,
        into a directory whose manifest another Recorder (in the app's process) keeps; a driver's I/O
        process records this way (drivers.io_process) and hands its stream entries over
        (`adopt_streams`)."""
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.owns_manifest = owns_manifest
        if owns_manifest and (self.dir / "manifest.json").exists():
            raise SessionError(f"{self.dir} already holds a recorded session; record into a new directory")
        self.streams: dict[str, StreamWriter] = {}
        self.manifest = {
            "format": FORMAT, "version": VERSION, "app_version": _app_version(),
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "start_unix": time.time(), "start_monotonic_ns": time.monotonic_ns(),
            "source_uri": source_uri, "tool": tool, "calibration": _jsonable(calibration or {}),
            "host": {"python": sys.version.split()[0], "platform": platform.platform()},
            "extra": _jsonable(extra or {}), "streams": [], "closed": False,
        }
        if avatar is not None:
            self.manifest["avatar"] = avatar_entry(avatar)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.failure: str | None = None     # e.g. "recording stopped (disk full)"; then nothing more is written
        self._write_manifest()
        self._thread = threading.Thread(target=self._writer, name="toolpuppet-recorder", daemon=True)
        self._thread.start()

    def _write_manifest(self) -> None:
        if self.owns_manifest:
            _write_json_atomic(self.dir / "manifest.json", self.manifest)

    def adopt_streams(self, entries: list[dict]) -> None:
        """Add or update manifest entries of streams another process writes into this directory."""
        with self._lock:
            known = {e["name"]: e for e in self.manifest["streams"]}
            for entry in entries:
                if entry["name"] in known:
                    known[entry["name"]].update(entry)
                else:
                    self.manifest["streams"].append(dict(entry))
            self._write_manifest()

    def open_stream(self, name: str, kind: str, **info) -> StreamWriter:
        """A new stream: `kind` is "serial-bytes" (RX/TX/EVENT) or "samples" (SAMPLE records);
        `info` is what replay needs to rebuild the decoder (protocol, pivot model …)."""
        if not name.replace("-", "").replace("_", "").isalnum():
            raise ValueError(f"stream name {name!r} must be letters, digits, - or _")
        with self._lock:
            if name in self.streams:
                raise ValueError(f"stream {name!r} already exists")
            w = StreamWriter(self, name, self.dir / f"{name}.tprec")
            self.streams[name] = w
            self.manifest["streams"].append({"name": name, "file": w.path.name, "kind": kind, **_jsonable(info)})
            self._write_manifest()
        return w

    def _writer(self) -> None:
        last_sync = last_clock = time.monotonic()
        while not self._stop.wait(FLUSH_S):
            now = time.monotonic()
            with self._lock:
                streams = list(self.streams.values())
            if now - last_clock >= CLOCK_S and streams:
                streams[0]._put(CLOCK, time.monotonic_ns(), CLOCK_PAYLOAD.pack(time.time()))
                last_clock = now
            try:
                for w in streams:
                    w._drain()
                if now - last_sync >= FSYNC_S:
                    for w in streams:
                        os.fsync(w._f.fileno())
                    last_sync = now
            except OSError as e:
                self._fail(e)
                return

    def _fail(self, e: OSError) -> None:
        """Stop recording after a failed write; the source, the avatar and the files so far live on."""
        if self.failure is None:
            self.failure = f"recording stopped ({write_failure(e)})"
            for w in list(self.streams.values()):
                w._q.clear()

    def close(self) -> None:
        """Write what is queued, close the streams and complete the manifest. Never raises for a
        failed write: `failure` says what stopped the recording (what was written replays)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(5.0)
        with self._lock:
            for w in self.streams.values():
                try:
                    w._close()
                except OSError as e:
                    self._fail(e)
            self.manifest.update(closed=True, end_monotonic_ns=time.monotonic_ns(), end_unix=time.time())
            for entry in self.manifest["streams"]:
                w = self.streams.get(entry["name"])     # None: written by another process (adopt_streams)
                if w is not None:
                    entry.update(records=w.records, bytes=w.bytes_written, dropped=w.dropped)
            if self.failure is not None:
                self.manifest["failure"] = self.failure
            try:
                self._write_manifest()
            except OSError as e:     # the manifest written at the start (closed: false) stays
                self._fail(e)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# --- reading -------------------------------------------------------------------------------------
MAX_MANIFEST = 16 << 20        # bytes; a manifest is a few KiB (a rig's text, a profile snapshot)


def _regular_file(path: Path, what: str) -> None:
    """Refuse `path` unless it is a regular file: a FIFO would block the open, a device never end
    (a stream is read record by record, so not through core.input_files.read_input_file)."""
    st = os.stat(path)
    if not stat.S_ISREG(st.st_mode):
        raise SessionError(f"{path}: not a regular file (a pipe, device or directory) as a session's {what}")


def read_manifest(directory: str | os.PathLike) -> dict:
    """The validated manifest of a session directory (SessionError if missing, damaged or hostile:
    larger than MAX_MANIFEST, not a regular file, not JSON, or a key of the wrong type or range,
    named by its path as drivers.manifest.validate_manifest reports it)."""
    d = Path(directory)
    path = d / "manifest.json"
    if not os.path.lexists(path):
        raise SessionError(f"{d} is not a recorded session (no manifest.json)")
    try:
        data = read_input_file(path, limit=MAX_MANIFEST, what="session manifest")
    except ConfigError as e:
        raise SessionError(str(e)) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SessionError(f"{path}: not UTF-8 at byte offset {e.start}") from None
    try:
        m = json.loads(text)
    except json.JSONDecodeError as e:
        raise SessionError(f"{path}: not valid JSON ({e.msg} at line {e.lineno}, column {e.colno})") from None
    except RecursionError:
        raise SessionError(f"{path}: JSON nested too deeply; refused") from None
    try:
        return validate_manifest(m)
    except ConfigError as e:
        raise SessionError(str(e.with_file(str(path)))) from None


def read_records(path: str | os.PathLike, *, on_truncated=None) -> Iterator[Record]:
    """The records of a stream file, in order.

    A damaged record (bad magic, unknown type, CRC mismatch, absurd length) raises SessionError
    naming the byte offset. A record cut by the end of the file stops the iteration and warns
    (SessionTruncatedWarning; `on_truncated(warning)` is called too).
    """
    try:
        _regular_file(Path(path), "stream")
        f = open(path, "rb")
    except OSError as e:
        raise SessionError(f"{path}: cannot open: {e.strerror or e}") from None
    path = str(path)
    with f:
        head = f.read(FILE_HEADER.size)
        if len(head) < FILE_HEADER.size or head[:6] != MAGIC:
            raise SessionError(f"{path}: not a toolpuppet record stream (bad header)")
        _, version, _, _ = FILE_HEADER.unpack(head)
        if version > VERSION:
            raise SessionError(f"{path}: stream version {version} is newer than this toolpuppet reads ({VERSION})")
        offset = FILE_HEADER.size

        def cut(why: str):
            w = SessionTruncatedWarning(path, offset, why)
            if on_truncated is not None:
                on_truncated(w)
            warnings.warn(w, stacklevel=3)

        while True:
            h = f.read(REC_HEADER.size)
            if not h:
                return
            if len(h) < REC_HEADER.size:
                cut(f"record header has {len(h)} of {REC_HEADER.size} bytes")
                return
            rtype, flags, _res, length, host_ns, crc = REC_HEADER.unpack(h)
            if rtype not in RECORD_TYPES or length > MAX_RECORD:
                raise SessionError(f"{path}: damaged record at byte offset {offset} "
                                   f"(type {rtype}, length {length}); refused")
            payload = f.read(length)
            if len(payload) < length:
                cut(f"record payload has {len(payload)} of {length} bytes")
                return
            if zlib.crc32(payload, zlib.crc32(h[:16])) != crc:
                raise SessionError(f"{path}: damaged record at byte offset {offset} (CRC mismatch); refused")
            yield Record(rtype, host_ns, payload, offset)
            offset += REC_HEADER.size + length


def decode_sample(rec: Record, source: str = "") -> ToolSample:
    v = SAMPLE_PAYLOAD.unpack(rec.payload)
    return ToolSample(np.array(v[0:3]), np.array(v[3:7]), bool(v[7]), int(v[8]), float(v[9]), rec.host_ns, source)
