"""Replaying a recorded session (`replay://DIR`): which driver decodes each stream kind (the
`REPLAY_KINDS` registry), the replay of serial bytes and recorded samples, and `ReplaySource`,
which picks a session's stream and runs its decoder (format: SESSION_FORMAT.md next to this file;
the files are written and read by drivers/session.py).

    replay = open_source("replay://sessions/take1?speed=max")   # same parser, same samples
    samples = replay_samples("sessions/take1")                  # on the calling thread
"""

from __future__ import annotations

import dataclasses
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .base import Driver, Option, SourceError, SourceStatus, parse_speed, wait_until_due
from .sample import ToolSample
from .session import EVENT, RX, SAMPLE, SAMPLE_PAYLOAD, SessionError, read_manifest, read_records


@dataclass(frozen=True)
class ReplayKind:
    """How `replay://` decodes one stream kind.

    target  "module:function" building the driver that decodes the stream:
            function(directory, stream_entry, *, speed, name) -> Driver (imported only when used,
            so depthai or python-can are needed only by sessions of their kinds)
    rank    which stream `replay://DIR` picks when no `stream=` is given: the highest rank in the
            session (ties: manifest order), so raw input wins over the samples recorded beside it
    """

    target: str
    rank: int
    summary: str

    def opener(self):
        import importlib
        module, _, func = self.target.partition(":")
        return getattr(importlib.import_module(module), func)


REPLAY_KINDS: dict[str, ReplayKind] = {}


def register_replay_kind(kind: str, target: str, rank: int, summary: str) -> None:
    REPLAY_KINDS[kind] = ReplayKind(target, rank, summary)


register_replay_kind("samples", "toolpuppet.drivers.session_replay:RecordStreamReplay", 0,
                     "decoded samples as recorded (sim://, csv://; beside OAK streams)")
register_replay_kind("serial-bytes", "toolpuppet.drivers.session_replay:RecordStreamReplay", 10,
                     "serial IMU bytes through the WitMotion / BNO08x parser")
register_replay_kind("can-frames", "toolpuppet.drivers.can_log:open_replay_stream", 10,
                     "CAN frames (candump log) through the CiA 406 decoder and rig kinematics")
register_replay_kind("oak-detections", "toolpuppet.drivers.oak_session:open_replay_stream", 10,
                     "OAK detections through the tag pose chain (no depthai needed)")
register_replay_kind("oak-frames", "toolpuppet.drivers.oak_session:open_replay_stream", 20,
                     "OAK frames through the host depthai nodes and the tag pose chain")


def pick_replay_stream(manifest: dict, stream: str | None = None, where: str = "") -> tuple[dict, ReplayKind]:
    """The stream `replay://` decodes (by name, or the highest-ranked kind) and its ReplayKind."""
    streams = manifest["streams"]
    if stream is not None:
        streams = [s for s in streams if s["name"] == stream]
    known = [(s, REPLAY_KINDS[s["kind"]]) for s in streams if s["kind"] in REPLAY_KINDS]
    if not known:
        kinds = ", ".join(f"{s['name']} ({s['kind']})" for s in manifest["streams"]) or "none"
        which = f"stream {stream!r}" if stream is not None else "stream"
        raise SourceError(f"{where}: no replayable {which} (streams: {kinds}; replay:// decodes "
                          f"{', '.join(REPLAY_KINDS)})")
    best = max(k.rank for _, k in known)
    return next((s, k) for s, k in known if k.rank == best)


class RecordStreamReplay(Driver):
    """A `serial-bytes` or `samples` stream of a session: its records through the serial parser
    (or the samples as recorded). Built by ReplaySource; see it for speed and host times."""

    scheme = "replay"

    def __init__(self, directory: str, stream: dict, *, speed: float = 1.0, name: str | None = None) -> None:
        super().__init__(name or f"replay://{directory}")
        self.directory, self.stream, self.speed = directory, stream, speed
        self.decoder = None
        self.host_offset_ns = 0
        self.path = Path(directory) / stream["file"]

    def _open(self) -> None:
        if self.stream["kind"] == "serial-bytes":
            from .pivot import PivotModel
            from .serial_decoder import make_decoder
            try:
                pivot = PivotModel.from_dict(self.stream.get("pivot") or {})
            except (ValueError, TypeError) as e:
                raise SourceError(f"{self.directory}: manifest pivot model: {e}") from None
            try:
                self.decoder = make_decoder(str(self.stream.get("protocol")), pivot, self.name,
                                            orientation=str(self.stream.get("orientation", "auto")))
            except (SourceError, ValueError) as e:
                raise SourceError(f"{self.directory}: {e}") from None
        if not self.path.exists():
            raise SourceError(f"{self.directory}: stream file {self.stream['file']} is missing")

    def _run(self, stop: threading.Event) -> None:
        start_now = time.monotonic_ns()
        first = None
        try:
            for rec in read_records(self.path, on_truncated=self._stream_truncated):
                if stop.is_set():
                    return
                if first is None:
                    first = rec.host_ns
                    self.host_offset_ns = 0 if math.isinf(self.speed) else start_now - first
                if not wait_until_due(stop, start_now, (rec.host_ns - first) * 1e-9, self.speed):
                    return
                host = rec.host_ns + self.host_offset_ns
                if rec.type == RX and self.decoder is not None:
                    for s in self.decoder.feed(rec.payload, host):
                        self._emit(s)
                elif rec.type == EVENT and self.decoder is not None:
                    if rec.payload.startswith(b"connected"):
                        self.decoder.reset()
                elif rec.type == SAMPLE and self.decoder is None:
                    v = SAMPLE_PAYLOAD.unpack(rec.payload)         # decode_sample's fields, host time shifted
                    self._emit(ToolSample(np.array(v[0:3]), np.array(v[3:7]), bool(v[7]), int(v[8]), float(v[9]),
                                          host, self.name))
        except SessionError as e:
            self._error(str(e))
            self._set_state("disconnected")
            raise

    def extra_status(self) -> dict:
        d = dict(self.decoder.stats()) if self.decoder is not None else {}
        if self.truncated is not None:
            d["truncated_at"] = self.truncated.offset
        return d


class ReplaySource(Driver):
    """`replay://<session dir>?speed=1|max&stream=NAME` — a recorded session through the same parser.

    The stream is decoded by the driver its kind names in REPLAY_KINDS (serial bytes, CAN frames,
    OAK frames or detections, recorded samples); without `stream=` the session's highest-ranked
    kind is replayed (raw input over recorded samples; OAK frames over detections).
    speed=max: as fast as possible, samples keep their recorded host times (fully deterministic);
    otherwise paced at `speed` × real time with host times shifted onto the current clock (the
    shift is constant, so samples are still the same apart from it: `host_offset_ns`).
    """

    scheme = "replay"
    usage = "replay://<session dir>?speed=1|max&stream=NAME"
    options = {
        "speed": Option(parse_speed, 1.0, "playback speed, or max"),
        "stream": Option(str, None, "which stream to replay (default: the raw input)"),
    }

    def __init__(self, directory: str, *, speed: float = 1.0, stream: str | None = None, name=None) -> None:
        super().__init__(name or f"replay://{directory}")
        self.directory, self.speed, self.stream_name = directory, speed, stream
        self.recorded_clock = math.isinf(speed)
        self.manifest: dict | None = None
        self.stream: dict | None = None
        self.inner: Driver | None = None

    @classmethod
    def from_uri(cls, uri, **_context):
        if not uri.target:
            raise SourceError("replay:// needs a session directory, e.g. replay://sessions/take1")
        return cls(uri.target, name=uri.text, **cls.parse_options(uri.query))

    # what the stream's decoder knows (serial parser statistics, truncation, the pacing offset)
    decoder = property(lambda self: getattr(self.inner, "decoder", None))
    truncated = property(lambda self: getattr(self.inner, "truncated", None))
    host_offset_ns = property(lambda self: getattr(self.inner, "host_offset_ns", 0))

    def _open(self) -> None:
        try:
            self.manifest = m = read_manifest(self.directory)
        except SessionError as e:
            raise SourceError(str(e)) from None
        self.stream, kind = pick_replay_stream(m, self.stream_name, str(self.directory))
        try:
            opener = kind.opener()
        except ImportError as e:
            raise SourceError(f"{self.directory}: stream {self.stream['name']} ({self.stream['kind']}) needs "
                              f"its driver: {e}") from None
        inner = opener(str(self.directory), self.stream, speed=self.speed, name=self.name)
        inner.open()
        inner.on_sample = self._emit
        self.inner = inner

    def _run(self, stop: threading.Event) -> None:
        self.inner._run(stop)

    def _close(self) -> None:
        if self.inner is not None:
            self.inner.close()

    def status(self) -> SourceStatus:
        st = super().status()
        if self.inner is None:
            return st
        i = self.inner.status()
        return dataclasses.replace(st, errors=st.errors + i.errors, device_drops=i.device_drops,
                                   drops=st.ring_drops + i.device_drops, last_error=i.last_error or st.last_error,
                                   detail={**i.detail, **st.detail})

    def extra_status(self) -> dict:
        d = {"session": str(self.directory)}
        if self.stream is not None:
            d.update(stream=self.stream["name"], kind=self.stream["kind"])
        return d


def replay_samples(directory: str | os.PathLike, stream: str | None = None) -> list[ToolSample]:
    """Every sample of a session, replayed as fast as possible on the calling thread."""
    src = ReplaySource(str(directory), speed=math.inf, stream=stream)
    src.open()
    out: list[ToolSample] = []
    src.on_sample = out.append
    src._run(threading.Event())
    src.close()
    return out
