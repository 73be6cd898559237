"""`can://log/<session dir | .log | .asc …>` — a recorded CAN session or a standard log, replayed.

    can://log/replay_logs/can_drill?speed=max               (a recorded session directory)
    can://log//data/capture.log?rig=drill_rail&speed=1      (a candump -l / Vector .asc capture)

Frames come from python-can's LogReader and go through the CanDecoder a live session ran
(drivers.can_decoder), so a replay is deterministic. A session directory is what the live driver's
`record_to` writes: `can.log` (candump format) and the manifest's `can-frames` stream entry, which
keeps the rig file's text, nodes and mode. `replay://DIR` of such a session dispatches here too
(`open_replay_stream`, drivers.session.REPLAY_KINDS).
"""

from __future__ import annotations

import math
import os
import threading
import time
from pathlib import Path

from toolpuppet.core.rig import Rig

from .base import Driver, Option, SourceError
from .can_decoder import CanDecoder
from .can_uri import COMMON_OPTIONS, load_rig_option, rig_with_nodes, split_target
from .rigs import DEFAULT_RIG, rig_from_text
from .sample import ToolSample

LOG_SUFFIXES = (".log", ".asc", ".blf", ".trc", ".csv", ".log.gz", ".asc.gz")


def _speed(text: str) -> float:
    if text in ("max", "fast"):
        return math.inf
    v = float(text)
    if not v > 0:
        raise ValueError("must be > 0, or max")
    return v


def _safe_log_name(name) -> bool:
    return (isinstance(name, str) and "/" not in name and "\\" not in name and not name.startswith(".")
            and name.lower().endswith(LOG_SUFFIXES))


def open_replay_stream(directory: str, stream: dict, *, speed: float = 1.0, name: str | None = None):
    """`replay://DIR` of a CAN session (drivers.session.REPLAY_KINDS, kind `can-frames`): the
    session's log through CanDecoder with the rig, nodes and mode kept in the manifest, as
    `can://log/DIR` does."""
    return CanLogSource(directory, None, speed=speed, name=name)


class CanLogSource(Driver):
    """`can://log/<session dir | .log | .asc …>?speed=1|max&rig=…` — frames from a log through CanDecoder.

    A session directory (recorded by `record_to`) brings its own rig (the rig file's text kept in
    the manifest), nodes and mode; a bare log (candump -l, Vector ASC, …) uses the URI options.
    speed=max replays as fast as possible with host times derived from the frame timestamps, so
    two replays give identical samples; speed=1 paces at recorded time (host times shifted onto
    the current clock).
    """

    scheme = "can"
    usage = "can://log/<session dir or log file>?speed=1|max&rig=NAME"
    options = {**COMMON_OPTIONS, "speed": Option(_speed, 1.0, "playback speed, or max")}

    def __init__(self, path: str, rig: Rig | None = None, *, speed: float = 1.0, mode=None, window_ms=None,
                 heartbeat_ms=None, pdo=None, name: str | None = None) -> None:
        super().__init__(name or f"can://log/{path}")
        self.path = Path(path)
        self.speed = speed
        self.manifest: dict | None = None
        self.log_path = self.path
        self.base_ns: int | None = None
        self.t_unix0: float | None = None
        opts = dict(mode=mode, window_ms=window_ms, heartbeat_ms=heartbeat_ms, pdo=pdo)
        if self.path.is_dir():
            from .session import SessionError, read_manifest
            try:
                self.manifest = m = read_manifest(self.path)
            except SessionError as e:
                raise SourceError(str(e)) from None
            streams = [s for s in m["streams"] if s.get("kind") == "can-frames"]
            if not streams:
                kinds = ", ".join(f"{s['name']} ({s['kind']})" for s in m["streams"]) or "none"
                raise SourceError(f"{self.path}: no can-frames stream (streams: {kinds})")
            st = streams[0]
            if not _safe_log_name(st.get("log")):
                raise SourceError(f"{self.path}: manifest log file name {st.get('log')!r} refused "
                                  f"(must be a plain name ending {', '.join(LOG_SUFFIXES)})")
            self.log_path = self.path / st["log"]
            if rig is None:
                rig = rig_from_text(str(st.get("rig_toml", "")), f"{self.path}/manifest.json rig_toml") \
                    if st.get("rig_toml") else load_rig_option(str(st.get("rig", DEFAULT_RIG)))[0]
                if st.get("nodes"):
                    rig = rig_with_nodes(rig, tuple(int(n) for n in st["nodes"]))
            for k in ("mode", "window_ms", "heartbeat_ms", "pdo"):
                if opts[k] is None and st.get(k) is not None:
                    opts[k] = st[k]
            try:
                self.base_ns = int(m["start_monotonic_ns"])
                self.t_unix0 = float(m["start_unix"])
            except (KeyError, TypeError, ValueError):
                self.base_ns = None
        if rig is None:
            rig = load_rig_option(DEFAULT_RIG)[0]
        self.rig = rig
        try:
            self.decoder = CanDecoder(rig, self.name, **opts)
        except ValueError as e:
            raise SourceError(f"{self.name}: {e}") from None
        self.frames = 0

    @classmethod
    def from_uri(cls, uri, **_context):
        _, path = split_target(uri.target)
        o = cls.parse_options(uri.query)
        rig = None
        if "rig" in uri.query or "nodes" in uri.query or not Path(path).is_dir():
            rig = rig_with_nodes(load_rig_option(o["rig"])[0], o["nodes"])
        return cls(path, rig, speed=o["speed"], mode=o["mode"], window_ms=o["window_ms"],
                   heartbeat_ms=o["heartbeat_ms"], pdo=int(o["pdo"]) if o["pdo"] else None, name=uri.text)

    def _open(self) -> None:
        if not self.log_path.is_file():
            raise SourceError(f"{self.log_path}: no such CAN log file")
        if not str(self.log_path).lower().endswith(LOG_SUFFIXES):
            raise SourceError(f"{self.log_path}: not a log python-can reads (suffixes {', '.join(LOG_SUFFIXES)})")

    def messages(self):
        import can
        try:
            yield from can.LogReader(str(self.log_path))
        except (ValueError, IndexError, UnicodeDecodeError) as e:
            self._error(f"{self.log_path}: unreadable line after frame {self.frames}: {e}")

    def _run(self, stop: threading.Event) -> None:
        start = time.monotonic_ns()
        t_first = None
        dec = self.decoder
        for msg in self.messages():
            if stop.is_set():
                return
            ts = float(msg.timestamp)
            if t_first is None:
                t_first = ts
                if math.isinf(self.speed):
                    if self.base_ns is not None and self.t_unix0 is not None and abs(ts - self.t_unix0) < 86400:
                        self.origin_ns = self.base_ns + int(round((ts - self.t_unix0) * 1e9))
                    else:
                        self.origin_ns = int(round(ts * 1e9))
                else:
                    self.origin_ns = start
            rel = ts - t_first
            if not math.isinf(self.speed):
                wait = (start + rel / self.speed * 1e9 - time.monotonic_ns()) * 1e-9
                if wait > 0 and stop.wait(wait):
                    return
            host = self.origin_ns + int(round(rel * 1e9 / (1.0 if math.isinf(self.speed) else self.speed)))
            self.frames += 1
            for s in dec.feed(msg, host):
                self._emit(s)

    origin_ns = 0

    def status(self):
        self._device_drops = self.decoder.device_drops
        return super().status()

    def extra_status(self) -> dict:
        d = self.decoder.stats()
        d.update(log=str(self.log_path), frames_read=self.frames, rig=self.rig.name)
        return d


def replay_can_samples(path: str | os.PathLike, rig: Rig | None = None, **opts) -> tuple[list[ToolSample], CanLogSource]:
    """Every sample of a CAN log or session, replayed as fast as possible on the calling thread."""
    src = CanLogSource(str(path), rig, speed=math.inf, **opts)
    src.open()
    out: list[ToolSample] = []
    src.on_sample = out.append
    src._run(threading.Event())
    src.close()
    return out, src
