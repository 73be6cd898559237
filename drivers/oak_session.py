"""Recording and replay of OAK sessions (format: the "OAK camera streams" section of SESSION_FORMAT.md).

A recording uses the session directory, manifest and CRC'd record files of drivers/session.py and
adds three streams:

    oak              kind "samples"          the tool samples as the live run produced them
                                             (`replay://DIR&stream=oak` replays them as recorded)
    oak_detections   kind "oak-detections"   per frame, one RX record: the JSON FrameObservation
                                             (tags, corners, spatial locations, seq, both timestamps)
    oak_frames       kind "oak-frames"       with --record-frames: per frame the rectified mono and
                                             the depth, each an RX record of a 40-byte header and
                                             the zlib-deflated raw little-endian array (lossless)

The manifest entry of oak_detections holds what replay needs: the intrinsics, the rig (camera →
world, tag on the tool, tag id and size), the tag family and the pose settings.

    samples = replay_oak("replay_logs/camera_rag")                    # frames → depthai nodes again
    samples = replay_oak("replay_logs/camera_rag", rerun="detections")  # recorded detections only

`replay://DIR` dispatches here by stream kind (`open_replay_stream`): frames when recorded, else
the detections, as `rerun=auto` does.
"""

from __future__ import annotations

import dataclasses
import math
import os
import struct
import threading
import time
import zlib
from pathlib import Path
from typing import Iterator

import numpy as np

from .base import Driver, SourceError, wait_until_due
from .oak_host import CameraFrame, FrameObservation, HostTagChain, Intrinsics
from .oak_pose import CameraRig, PoseSettings, ToolPoseMapper
from .sample import ToolSample
from .session import RX, MAX_RECORD, SessionError, read_manifest, read_records

KIND_DETECTIONS = "oak-detections"
KIND_FRAMES = "oak-frames"
FRAME_HEAD = struct.Struct("<4sqBBHHHHdd")   # magic, seq, plane, codec, width, height, part, parts, ts, ts_device
FRAME_MAGIC = b"OKF1"
MONO, DEPTH = 1, 2
ZLIB = 1


class OakSessionWriter:
    """Writes the OAK streams of a session into a drivers.session.Recorder (never blocks: the
    recorder's writer thread does the I/O; compression happens on the calling thread)."""

    def __init__(self, recorder, uri: str, *, rig: CameraRig, intrinsics: Intrinsics, record_frames: bool = False,
                 family: str = "tag36h11", settings: PoseSettings | None = None, compress_level: int = 1) -> None:
        info = {"uri": uri, "intrinsics": intrinsics.to_dict(), "rig": rig.to_dict(), "family": family,
                "settings": dataclasses.asdict(settings or PoseSettings())}
        self.samples = recorder.open_stream("oak", "samples", uri=uri)
        self.detections = recorder.open_stream("oak_detections", KIND_DETECTIONS, **info)
        self.frames = recorder.open_stream("oak_frames", KIND_FRAMES, uri=uri, codec="zlib") if record_frames else None
        self.level = compress_level

    def write(self, obs: FrameObservation, frame: CameraFrame | None, sample: ToolSample) -> None:
        host = obs.host_time_ns
        self.samples.sample(sample)
        self.detections.chunk(obs.to_json(), host)
        if self.frames is not None and frame is not None:
            self._plane(frame, MONO, frame.mono, host)
            if frame.depth is not None:
                self._plane(frame, DEPTH, frame.depth, host)

    def _plane(self, frame: CameraFrame, plane: int, arr: np.ndarray, host: int) -> None:
        arr = np.ascontiguousarray(arr, dtype="<u1" if plane == MONO else "<u2")
        data = zlib.compress(arr.tobytes(), self.level)
        step = MAX_RECORD - FRAME_HEAD.size
        parts = max(1, -(-len(data) // step))
        dev = frame.device_time if not math.isnan(frame.device_time) else math.nan
        for k in range(parts):
            head = FRAME_HEAD.pack(FRAME_MAGIC, frame.seq, plane, ZLIB, arr.shape[1], arr.shape[0], k, parts,
                                   frame.timestamp, dev)
            self.frames.chunk(head + data[k * step:(k + 1) * step], host)

    def close(self) -> None:
        pass      # the Recorder closes its streams


# --- reading -------------------------------------------------------------------------------------
@dataclasses.dataclass
class OakSession:
    directory: Path
    manifest: dict
    intrinsics: Intrinsics
    rig: CameraRig
    family: str
    settings: PoseSettings
    detections_file: Path
    frames_file: Path | None
    samples_file: Path | None


def open_oak_session(directory: str | os.PathLike) -> OakSession:
    """The OAK streams of a recorded session (SessionError if it has none or they are damaged)."""
    d = Path(directory)
    m = read_manifest(d)
    det = [s for s in m["streams"] if s["kind"] == KIND_DETECTIONS]
    if not det:
        raise SessionError(f"{d}: no {KIND_DETECTIONS} stream (not an OAK session)")
    s = det[0]
    try:
        intr = Intrinsics.from_dict(s.get("intrinsics") or {})
        rig = CameraRig.from_dict(s.get("rig") or {})
        fields = {f.name for f in dataclasses.fields(PoseSettings)}
        st = PoseSettings(**{k: v for k, v in (s.get("settings") or {}).items() if k in fields})
    except (ValueError, TypeError) as e:
        raise SessionError(f"{d}/manifest.json: OAK stream: {e}") from None
    frames = [x for x in m["streams"] if x["kind"] == KIND_FRAMES]
    samples = [x for x in m["streams"] if x["kind"] == "samples" and x["name"] == "oak"]
    return OakSession(d, m, intr, rig, str(s.get("family", "tag36h11")), st, d / s["file"],
                      d / frames[0]["file"] if frames else None, d / samples[0]["file"] if samples else None)


def iter_detections(sess: OakSession, on_truncated=None) -> Iterator[FrameObservation]:
    """The recorded observations; a stream cut short ends at the cut (`on_truncated(warning)`)."""
    for rec in read_records(sess.detections_file, on_truncated=on_truncated):
        if rec.type != RX:
            continue
        try:
            yield FrameObservation.from_json(rec.payload, sess.intrinsics, rec.host_ns)
        except (ValueError, KeyError, TypeError, UnicodeDecodeError) as e:
            raise SessionError(f"{sess.detections_file}: record at byte offset {rec.offset}: {e}") from None


def iter_frames(sess: OakSession, on_truncated=None) -> Iterator[tuple[CameraFrame, int]]:
    """(frame, host_ns) per recorded frame, mono and depth reassembled and checked; a stream cut
    short ends at the cut (`on_truncated(warning)`)."""
    if sess.frames_file is None:
        raise SessionError(f"{sess.directory}: recorded without --record-frames (no {KIND_FRAMES} stream)")
    W, H = sess.intrinsics.width, sess.intrinsics.height
    pending: dict = {}
    cur_seq, planes, meta = None, {}, None

    def flush():
        if cur_seq is None or MONO not in planes:
            return None
        return CameraFrame(planes[MONO], planes.get(DEPTH), sess.intrinsics, cur_seq, meta[0], meta[1]), meta[2]

    for rec in read_records(sess.frames_file, on_truncated=on_truncated):
        if rec.type != RX:
            continue
        p = rec.payload
        if len(p) < FRAME_HEAD.size:
            raise SessionError(f"{sess.frames_file}: record at byte offset {rec.offset}: too short for a frame header")
        magic, seq, plane, codec, w, h, part, parts, ts, dev = FRAME_HEAD.unpack_from(p)
        if magic != FRAME_MAGIC or plane not in (MONO, DEPTH) or codec != ZLIB or (w, h) != (W, H) or not part < parts:
            raise SessionError(f"{sess.frames_file}: record at byte offset {rec.offset}: bad frame header")
        if seq != cur_seq:
            out = flush()
            if out is not None:
                yield out
            cur_seq, planes, meta = seq, {}, (ts, dev, rec.host_ns)
            pending = {}
        pending.setdefault(plane, []).append(p[FRAME_HEAD.size:])
        if part == parts - 1:
            dtype, size = (np.uint8, W * H) if plane == MONO else (np.dtype("<u2"), 2 * W * H)
            try:
                raw = zlib.decompressobj().decompress(b"".join(pending.pop(plane)), size + 1)
            except zlib.error as e:
                raise SessionError(f"{sess.frames_file}: record at byte offset {rec.offset}: {e}") from None
            if len(raw) != size:
                raise SessionError(f"{sess.frames_file}: record at byte offset {rec.offset}: frame has "
                                   f"{len(raw)} bytes, expected {size}")
            planes[plane] = np.frombuffer(raw, dtype=dtype).reshape(H, W).astype(
                np.uint8 if plane == MONO else np.uint16)
    out = flush()
    if out is not None:
        yield out


def recorded_samples(sess: OakSession) -> list[ToolSample]:
    from .session import SAMPLE, decode_sample
    if sess.samples_file is None:
        return []
    return [decode_sample(r, "") for r in read_records(sess.samples_file) if r.type == SAMPLE]


def replay_oak(directory: str | os.PathLike, rerun: str = "auto", source: str = "") -> list[ToolSample]:
    """Every sample of an OAK session, as fast as possible on the calling thread.

    rerun="frames" feeds the recorded frames through the depthai host nodes again (so changed
    detection settings can be tried on an old session); "detections" uses the recorded
    detections (no depthai needed); "auto" picks frames when the session has them.
    """
    src = OakReplaySource(str(directory), rerun=rerun, speed=math.inf, name=source or None)
    out: list[ToolSample] = []
    src.on_sample = out.append
    src.open()
    try:
        src._run(threading.Event())
    finally:
        src.close()
    return out


def _rerun(text: str) -> str:
    if text not in ("auto", "frames", "detections"):
        raise ValueError("must be auto, frames or detections")
    return text


def open_replay_stream(directory: str, stream: dict, *, speed: float = 1.0, name: str | None = None):
    """`replay://DIR` of an OAK session (drivers.session_replay.REPLAY_KINDS): an `oak-frames` stream
    reruns the frames through the host depthai nodes, an `oak-detections` stream the recorded
    detections (as `oak://?replay=DIR&rerun=frames|detections`)."""
    rerun = {KIND_FRAMES: "frames", KIND_DETECTIONS: "detections"}[stream["kind"]]
    return OakReplaySource(directory, rerun=rerun, speed=speed, name=name)


class OakReplaySource(Driver):
    """An OAK session replayed through the same host chain: `oak://?replay=DIR&rerun=frames`."""

    scheme = "oak"
    usage = "oak://?replay=<session dir>&rerun=auto|frames|detections&speed=1|max"

    def __init__(self, directory: str, *, rerun: str = "auto", speed: float = 1.0, name: str | None = None) -> None:
        super().__init__(name or f"oak://?replay={directory}")
        self.directory, self.rerun, self.speed = directory, _rerun(rerun), speed
        self.session: OakSession | None = None
        self.host_offset_ns = 0

    def _open(self) -> None:
        try:
            self.session = open_oak_session(self.directory)
        except SessionError as e:
            raise SourceError(str(e)) from None
        if self.rerun == "auto":
            self.rerun = "frames" if self.session.frames_file is not None else "detections"
        if self.rerun == "frames" and self.session.frames_file is None:
            raise SourceError(f"{self.directory}: recorded without --record-frames; use rerun=detections")

    def _observations(self, stop) -> Iterator[FrameObservation]:
        """Detections as recorded, or the frames through the host nodes again; where the frames
        were kept for a part of the session only (`emulate oak --frames-for`), the recorded
        detections after the last frame follow."""
        sess = self.session
        if self.rerun == "detections":
            yield from iter_detections(sess, self._stream_truncated)
            return
        last = None
        with HostTagChain(family=sess.family) as chain:
            for frame, host_ns in iter_frames(sess, self._stream_truncated):
                if stop.is_set():
                    return
                last = host_ns
                yield chain.process(frame, host_ns)
        if last is not None:
            yield from (obs for obs in iter_detections(sess, self._stream_truncated) if obs.host_time_ns > last)

    def _run(self, stop: threading.Event) -> None:
        mapper = ToolPoseMapper(self.session.rig, self.session.settings)
        start, first = time.monotonic_ns(), None
        try:
            for obs in self._observations(stop):
                if stop.is_set():
                    return
                if first is None:
                    first = obs.host_time_ns
                    self.host_offset_ns = 0 if math.isinf(self.speed) else start - first
                if not wait_until_due(stop, start, (obs.host_time_ns - first) * 1e-9, self.speed):
                    return
                obs = dataclasses.replace(obs, host_time_ns=obs.host_time_ns + self.host_offset_ns)
                self._emit(mapper.sample(obs, self.name))
        except SessionError as e:
            self._error(str(e))
            self._set_state("disconnected")
            raise

    def extra_status(self) -> dict:
        d = {"session": str(self.directory), "rerun": self.rerun}
        if self.truncated is not None:
            d["truncated_at"] = self.truncated.offset
        return d
