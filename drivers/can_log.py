"""`can://log/<session dir | .log | .asc …>` — a recorded CAN session or a standard log, replayed.

    can://log/replay_logs/can_drill?speed=max               (a recorded session directory)
    can://log//data/capture.log?rig=drill_rail&speed=1      (a candump -l / Vector .asc capture)

Frames come from python-can's LogReader and go through the CanDecoder a live session ran
(drivers.can_decoder), so a replay is deterministic. A session directory is what the live driver's
`record_to` writes: `can.log` (candump format) and the manifest's `can-frames` stream entry, which
keeps the rig file's text, nodes and mode. `replay://DIR` of such a session dispatches here too
(`open_replay_stream`, drivers.session_replay.REPLAY_KINDS).
"""

from __future__ import annotations

import math
import os
import re
import threading
import time
import warnings
from collections import deque
from pathlib import Path

from toolpuppet.core.rig import Rig

from .base import Driver, Option, SourceError, parse_speed, wait_until_due
from .can_decoder import CanDecoder
from .can_log_crc import LineCrc
from .can_uri import COMMON_OPTIONS, load_rig_option, rig_with_nodes, split_target
from .rigs import DEFAULT_RIG, rig_from_text
from .sample import ToolSample, invalid_sample

DAMAGE_WARNINGS = 5          # damaged lines warned about one by one; then one line says there is more


class CanLogDamageWarning(UserWarning):
    """A recorded can.log changed after recording (its CRC sidecar disagrees), naming the line."""


LOG_SUFFIXES = (".log", ".asc", ".blf", ".trc", ".csv", ".log.gz", ".asc.gz")


# --- text log formats, read line by line (a bad line is skipped, not the rest of the log) ------------
CAN_EFF_FLAG, CAN_RTR_FLAG, CAN_ERR_FLAG = 0x80000000, 0x40000000, 0x20000000
_HEX = re.compile(r"[0-9A-Fa-f]*\Z")
_TS = re.compile(r"\((\d+(?:\.\d*)?)\)\Z")
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def _hex_bytes(text: str, what: str = "data") -> bytes:
    if len(text) % 2 or not _HEX.match(text):
        raise ValueError(f"{what} {text!r} is not whole hex bytes")
    return bytes.fromhex(text)


def parse_candump_line(line: str):
    """One candump -l / -L line, `(sec.usec) iface frame [R|T]`, as a python-can Message; None for
    an empty line; ValueError (with the reason) for anything else. frame is `III#data` (11-bit id,
    3 hex digits), `IIIIIIII#data` (29-bit, 8 digits), `…#R[dlc]` (remote), `…##F<data>` (CAN FD,
    F the flags nibble), `…#<8 bytes>_D` (classic frame with raw DLC 9..F); an 8-digit id with
    CAN_ERR_FLAG (0x20000000) is an error frame whose class bits are kept in arbitration_id
    (linux/can/error.h), as python-can's socketcan bus delivers them live."""
    import can
    parts = line.split()
    if not parts:
        return None
    is_rx = True
    if len(parts) == 4 and parts[3].upper() in ("R", "T", "RX", "TX"):
        is_rx = parts[3].upper().startswith("R")
        parts = parts[:3]
    if len(parts) != 3:
        raise ValueError(f"{len(parts)} fields, candump has (time) interface frame [R|T]")
    m = _TS.match(parts[0])
    if not m:
        raise ValueError(f"timestamp {parts[0]!r} is not (seconds.fraction)")
    ts = float(m.group(1))
    ident, sep, body = parts[2].partition("#")
    if not sep or len(ident) not in (3, 8) or not _HEX.match(ident) or not ident:
        raise ValueError(f"frame {parts[2]!r} is not ID#DATA with a 3- or 8-digit hex id")
    raw = int(ident, 16)
    ext = len(ident) == 8
    channel = parts[1]
    if ext and raw & CAN_ERR_FLAG:
        data = _hex_bytes(body)
        return can.Message(timestamp=ts, arbitration_id=raw & 0x1FFFFFFF, is_extended_id=False,
                           is_error_frame=True, data=data, dlc=len(data), channel=channel, is_rx=is_rx)
    if ext and raw & (CAN_EFF_FLAG | CAN_RTR_FLAG):
        raise ValueError(f"id {ident} has flag bits above the 29-bit id")
    if body.startswith("#"):            # CAN FD: ##<flags nibble><data>
        if len(body) < 2 or not _HEX.match(body[1]):
            raise ValueError(f"CAN FD frame {parts[2]!r} lacks its flags digit")
        flags = int(body[1], 16)
        data = _hex_bytes(body[2:])
        if len(data) not in FD_LENGTHS:
            raise ValueError(f"CAN FD frame of {len(data)} bytes (lengths are {FD_LENGTHS})")
        return can.Message(timestamp=ts, arbitration_id=raw, is_extended_id=ext, is_fd=True,
                           bitrate_switch=bool(flags & 1), error_state_indicator=bool(flags & 2),
                           data=data, dlc=len(data), channel=channel, is_rx=is_rx)
    if body[:1] in ("R", "r"):
        rest = body[1:]
        if rest and not (len(rest) == 1 and rest in "012345678"):
            raise ValueError(f"remote frame {parts[2]!r}: length must be one digit 0..8")
        return can.Message(timestamp=ts, arbitration_id=raw, is_extended_id=ext, is_remote_frame=True,
                           dlc=int(rest or 0), channel=channel, is_rx=is_rx)
    body, _, raw_dlc = body.partition("_")
    data = _hex_bytes(body)
    if len(data) > 8:
        raise ValueError(f"classic CAN frame with {len(data)} data bytes (at most 8)")
    if raw_dlc and not (len(data) == 8 and len(raw_dlc) == 1 and raw_dlc in "9ABCDEFabcdef"):
        raise ValueError(f"raw DLC suffix _{raw_dlc} needs 8 data bytes and a DLC 9..F")
    return can.Message(timestamp=ts, arbitration_id=raw, is_extended_id=ext, data=data, dlc=len(data),
                       channel=channel, is_rx=is_rx)


_ASC_FRAME = re.compile(r"(\d+\.\d+)\s+(\d+)\s+(\S+)\s+(Rx|Tx)\s+(\S+)(.*)\Z", re.IGNORECASE)
_ASC_ERROR = re.compile(r"(\d+\.\d+)\s+(\d+)\s+ErrorFrame\b", re.IGNORECASE)
_ASC_EVENT = re.compile(r"\d+\.\d+\s+(\S+)")


class AscParser:
    """Vector ASC, line by line: the header (`date …`, `base hex|dec  timestamps absolute|relative`,
    `[no] internal events logged`, `Begin Triggerblock …`, `// …`) is read wherever it stands and
    never eats a frame; classic `t ch id[x] Rx|Tx d|r dlc bytes…` lines and `t ch ErrorFrame` become
    Messages (time as written, relative to the measurement start); CANFD lines become FD Messages
    with no data (the decoder ignores FD frames); other events (statistics, chip status, J1939,
    `Start of measurement`, `End TriggerBlock`) are skipped silently. A frame line that does not
    parse raises ValueError."""

    HEADER = re.compile(r"(date\b|base\b|(no\s+)?internal\s+events\s+logged|begin\s+triggerblock|"
                        r"end\s+triggerblock|//)", re.IGNORECASE)

    def __init__(self) -> None:
        self.base = 16

    def parse(self, line: str):
        import can
        text = line.strip()
        if not text:
            return None
        if self.HEADER.match(text):
            m = re.match(r"base\s+(hex|dec)\b", text, re.IGNORECASE)
            if m:
                self.base = 16 if m.group(1).lower() == "hex" else 10
            return None
        m = _ASC_ERROR.match(text)
        if m:
            return can.Message(timestamp=float(m.group(1)), is_error_frame=True, channel=int(m.group(2)) - 1)
        m = _ASC_FRAME.match(text)
        if not m:
            ev = _ASC_EVENT.match(text)
            if ev and ev.group(1).upper() == "CANFD":
                return can.Message(timestamp=float(text.split()[0]), is_fd=True)
            if ev:
                return None                 # statistic, chip status, J1939 TP, start of measurement …
            raise ValueError("neither an ASC header, event nor frame line")
        ts, ch, ident, direction, kind, rest = m.groups()
        ext = ident[-1:] in ("x", "X")
        try:
            cob = int(ident[:-1] if ext else ident, self.base)
        except ValueError:
            raise ValueError(f"id {ident!r} is not a number") from None
        if cob > (0x1FFFFFFF if ext else 0x7FF):
            raise ValueError(f"id {ident!r} out of range")
        fields = rest.split()
        if kind.lower() == "r":
            dlc = int(fields[0], self.base) if fields and fields[0].isalnum() else 0
            return can.Message(timestamp=float(ts), arbitration_id=cob, is_extended_id=ext, is_remote_frame=True,
                               dlc=min(dlc, 8), channel=int(ch) - 1, is_rx=direction.lower() == "rx")
        if kind.lower() != "d" or not fields:
            raise ValueError(f"frame type {kind!r} is not d or r")
        try:
            dlc = int(fields[0], self.base)
        except ValueError:
            raise ValueError(f"DLC {fields[0]!r} is not a number") from None
        n = min(dlc, 8)
        if not 0 <= dlc <= 15 or len(fields) - 1 < n:
            raise ValueError(f"DLC {dlc} but {len(fields) - 1} data fields")
        try:
            data = bytes(int(b, self.base) for b in fields[1:1 + n])
        except ValueError:
            raise ValueError(f"data {' '.join(fields[1:1 + n])!r} is not bytes") from None
        return can.Message(timestamp=float(ts), arbitration_id=cob, is_extended_id=ext, data=data, dlc=n,
                           channel=int(ch) - 1, is_rx=direction.lower() == "rx")


def _safe_log_name(name) -> bool:
    return (isinstance(name, str) and "/" not in name and "\\" not in name and not name.startswith(".")
            and name.lower().endswith(LOG_SUFFIXES))


def open_replay_stream(directory: str, stream: dict, *, speed: float = 1.0, name: str | None = None):
    """`replay://DIR` of a CAN session (drivers.session_replay.REPLAY_KINDS, kind `can-frames`): the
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
    options = {**COMMON_OPTIONS, "speed": Option(parse_speed, 1.0, "playback speed, or max")}

    def __init__(self, path: str, rig: Rig | None = None, *, speed: float = 1.0, mode=None, window_ms=None,
                 heartbeat_ms=None, pdo=None, name: str | None = None) -> None:
        super().__init__(name or f"can://log/{path}")
        self.path = Path(path)
        self.speed = speed
        self.recorded_clock = math.isinf(speed)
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
            self.expect_crc = bool(st.get("log_crc"))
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
        self.bad_lines = 0
        self.bad_line_log: deque[str] = deque(maxlen=16)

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

    def _bad_line(self, n: int, why: str, line: str) -> None:
        """A line that is no frame: counted, named (line number) and skipped."""
        self.bad_lines += 1
        text = f"line {n}: {why}: {line.strip()[:80]!r}"
        self.bad_line_log.append(text)
        self._error(f"{self.log_path}: {text}")

    def _text_lines(self):
        """(line number, text) of the log; with a CRC sidecar (drivers.can_log_crc, what the
        recorder writes) a changed line is named, warned about and skipped."""
        crc = LineCrc(self.log_path)
        if crc.problem:
            self._damaged(crc.problem)
        elif self.expect_crc and not crc.active:
            self._damaged(f"{crc.path}: missing (the session recorded one); lines not checked")
        n = 0
        with open(self.log_path, "rb") as f:
            for n, raw in enumerate(f, 1):
                why = crc.check(n, raw)
                text = raw.decode("utf-8", "replace").replace("\r\n", "\n")
                if why:
                    self.bad_lines += 1
                    self.bad_line_log.append(f"line {n}: {why}: {text.strip()[:80]!r}")
                    self._damaged(f"{self.log_path}: line {n}: {why}: {text.strip()[:80]!r}; skipped")
                    continue
                yield n, text
        if crc.active and len(crc.crcs) > n:
            self._damaged(f"{self.log_path}: {n} lines, its checksums cover {len(crc.crcs)}: lines were removed "
                          "or the file was cut short")
        elif crc.unchecked:
            self._damaged(f"{self.log_path}: the last {crc.unchecked} lines have no checksum (the recording was "
                          "cut); replayed unchecked")

    def _damaged(self, text: str) -> None:
        """Damage found in the log: an error in the status and, for the first few, a warning."""
        self._error(text)
        self.damage += 1
        if self.damage <= DAMAGE_WARNINGS:
            warnings.warn(CanLogDamageWarning(text), stacklevel=2)
        elif self.damage == DAMAGE_WARNINGS + 1:
            warnings.warn(CanLogDamageWarning(f"{self.log_path}: more damage; the status counts all of it"),
                          stacklevel=2)

    damage = 0
    expect_crc = False          # the session's manifest says its log has a checksum file

    def messages(self):
        name = str(self.log_path).lower()
        if name.endswith(".log"):
            parse = parse_candump_line
        elif name.endswith(".asc"):
            parse = AscParser().parse
        else:
            import can
            try:
                yield from can.LogReader(str(self.log_path))
            except (ValueError, IndexError, UnicodeDecodeError) as e:
                self._error(f"{self.log_path}: unreadable record after frame {self.frames}: {e}")
            return
        for n, line in self._text_lines():
            try:
                msg = parse(line)
            except ValueError as e:
                self._bad_line(n, str(e), line)
                continue
            if msg is not None:
                yield msg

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
            if not wait_until_due(stop, start, rel, self.speed):
                return
            host = self.origin_ns + int(round(rel * 1e9 / (1.0 if math.isinf(self.speed) else self.speed)))
            self.frames += 1
            for s in dec.feed(msg, host):
                self._emit(s)
        if t_first is not None:
            self._dead_time_to_end(t_first, start, stop)

    def _dead_time_to_end(self, t_first: float, start: int, stop: threading.Event) -> None:
        """The recording went on after the last frame (a node or the whole bus fell silent): the
        heartbeat watch runs to the session's end, and a pose invalid then stays invalid to the end
        (one invalid sample there), so an export keeps the silent span as invalid rows, as live
        showed it."""
        try:
            end = float((self.manifest or {}).get("end_unix"))
        except (TypeError, ValueError):
            return
        rel = end - t_first
        if not (0 < rel < 86400):
            return
        scale = 1.0 if math.isinf(self.speed) else self.speed
        if not wait_until_due(stop, start, rel, self.speed):
            return
        host = self.origin_ns + int(round(rel * 1e9 / scale))
        dec = self.decoder
        for s in dec.tick(end, host):
            self._emit(s)
        if not dec.valid and self._samples and host > self._last_host_ns:
            self._emit(invalid_sample(max(dec.seq, 0), host, self.name))

    origin_ns = 0

    def status(self):
        self._device_drops = self.decoder.device_drops
        return super().status()

    def extra_status(self) -> dict:
        d = self.decoder.stats()
        d.update(log=str(self.log_path), frames_read=self.frames, rig=self.rig.name, bad_lines=self.bad_lines,
                 bad_line_log=list(self.bad_line_log))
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
