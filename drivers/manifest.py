"""A session's manifest.json checked like a profile: every key a replay uses, for type and range.

    validate_manifest(json.loads(text))    # ConfigError naming the key path, e.g.
                                           # "streams[0].pivot: must be a table, not list"

Only the keys a reader acts on are checked (drivers/SESSION_FORMAT.md lists them); keys it does not
know are kept, so a newer recorder's additions still replay. Pure: no I/O (drivers.session reads
the file, bounds its size and names it in the message).
"""

from __future__ import annotations

import math
from typing import Any, Callable

from toolpuppet.core.config_reader import TableReader
from toolpuppet.core.errors import ConfigError

FORMAT = "toolpuppet-session"
VERSION = 1
MAX_FRAME_SIDE = 4096           # pixels: a larger camera frame is refused as damaged
MAX_TAG_SIZE_M = 2.0


def _integer(r: TableReader, name: str, lo: int | None = None, hi: int | None = None, required=False) -> int | None:
    """An integer key in [lo, hi]; None when it is absent and not required."""
    if not r.has(name) and not required:
        return None
    v = r.raw(name)
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigError(r.key(name), f"must be an integer, not {v!r}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ConfigError(r.key(name), f"{v} is outside [{lo}, {hi}]")
    return v


def _optional(r: TableReader, name: str, read: Callable[..., Any], *args, **kw) -> None:
    if r.has(name):
        read(name, *args, **kw)


def _positive(r: TableReader, name: str, hi: float | None = None, required=False) -> None:
    """A number > 0 (and ≤ hi), when present or required."""
    if r.has(name) or required:
        v = r.number(name, hi=hi)
        if not v > 0:
            raise ConfigError(r.key(name), f"must be > 0, not {v:g}")


def _pose(r: TableReader, name: str) -> None:
    if not r.has(name):
        return
    p = r.table(name)
    _optional(p, "position", p.vector, 3)
    _optional(p, "quat_xyzw", p.vector, 4)
    if p.has("matrix"):
        rows = p.raw("matrix")
        if not (isinstance(rows, list) and len(rows) == 3):
            raise ConfigError(p.key("matrix"), f"must be 3 rows of 3 numbers, not {rows!r}")
        for i, row in enumerate(rows):
            if not (isinstance(row, list) and len(row) == 3 and all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in row)):
                raise ConfigError(f"{p.key('matrix')}[{i}]", f"must be a list of 3 finite numbers, not {row!r}")


def _serial(r: TableReader) -> None:
    r.string("protocol")
    _optional(r, "orientation", r.string)
    _integer(r, "baud", 1)
    if r.has("pivot"):
        p = r.table("pivot")
        for key, n in (("pivot_world", 3), ("pivot_in_tool", 3), ("mount_quat", 4), ("mount_rpy_deg", 3)):
            _optional(p, key, p.vector, n)
        _optional(p, "heading_deg", p.number)


def _oak_detections(r: TableReader) -> None:
    i = r.table("intrinsics")
    for key in ("fx", "fy"):
        _positive(i, key, required=True)
    i.number("cx")
    i.number("cy")
    for key in ("width", "height"):
        _integer(i, key, 1, MAX_FRAME_SIDE, required=True)
    g = r.table("rig")
    _integer(g, "tag_id", 0)
    _positive(g, "tag_size", MAX_TAG_SIZE_M)
    _pose(g, "camera_to_world")
    _pose(g, "tag_in_tool")
    _optional(r, "family", r.string)
    if r.has("settings"):
        s = r.table("settings")
        for key, v in s.data.items():
            if key == "use_depth":
                if not isinstance(v, bool):
                    raise ConfigError(s.key(key), f"must be true or false, not {v!r}")
            elif key == "roi_effective_pixels":
                _integer(s, key, 1)
            else:
                _positive(s, key)


def _can(r: TableReader) -> None:
    for key in ("log", "rig", "rig_toml", "mode", "interface", "channel", "log_format"):
        _optional(r, key, r.string)
    if r.has("nodes"):
        nodes = r.raw("nodes")
        if not (isinstance(nodes, list) and nodes and all(type(n) is int and 1 <= n <= 127 for n in nodes)):
            raise ConfigError(r.key("nodes"), f"must be a list of CANopen node ids 1..127, not {nodes!r}")
    for key in ("heartbeat_ms", "window_ms", "sync_hz"):
        _positive(r, key)
    _integer(r, "pdo", 1, 4)
    _integer(r, "bitrate", 1)


# what each stream kind's replay reads from its manifest entry
KIND_KEYS: dict[str, Callable[[TableReader], None]] = {
    "serial-bytes": _serial,
    "oak-detections": _oak_detections,
    "can-frames": _can,
}


def _stream(r: TableReader) -> None:
    name = r.string("name")
    if not name or not name.replace("-", "").replace("_", "").isalnum():
        raise ConfigError(r.key("name"), f"{name!r} must be letters, digits, - or _")
    f = r.string("file")
    if "/" in f or "\\" in f or f.startswith(".") or not f.endswith(".tprec"):
        raise ConfigError(r.key("file"), f"{f!r} refused (must be a plain NAME.tprec in the session)")
    kind = r.string("kind")
    for key in ("records", "bytes", "dropped"):
        _integer(r, key, 0)
    _optional(r, "uri", r.string)
    if kind in KIND_KEYS:
        KIND_KEYS[kind](r)


def validate_manifest(m: Any) -> dict:
    """`m` (parsed JSON) if it is a manifest this toolpuppet can replay, else a ConfigError naming
    the key path (``streams[1].rig.tag_size``) and what is wrong."""
    if not isinstance(m, dict) or m.get("format") != FORMAT:
        raise ConfigError(None, f"not a {FORMAT} manifest")
    r = TableReader(m)
    v = m.get("version")
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ConfigError("version", f"must be a positive integer, not {v!r}")
    if v > VERSION:
        raise ConfigError("version", f"session format version {v} is newer than this toolpuppet reads "
                                     f"({VERSION}); upgrade toolpuppet")
    for key in ("app_version", "created_utc", "source_uri", "failure"):
        _optional(r, key, r.string)
    if m.get("tool") is not None:
        r.string("tool")
    for key in ("start_unix", "end_unix"):
        _optional(r, key, r.number)
    for key in ("start_monotonic_ns", "end_monotonic_ns"):
        _integer(r, key)
    if r.has("closed") and not isinstance(m["closed"], bool):
        raise ConfigError("closed", f"must be true or false, not {m['closed']!r}")
    for key in ("host", "extra"):
        _optional(r, key, r.table)
    if r.has("calibration"):
        c = r.table("calibration")
        for key in ("profile_file", "profile_toml", "base_poses_toml"):
            _optional(c, key, c.string)
    if r.has("avatar"):
        a = r.table("avatar")
        a.string("path")
        digest = a.string("sha256")
        if len(digest) != 64 or not all(c in "0123456789abcdef" for c in digest):
            raise ConfigError(a.key("sha256"), f"must be 64 lowercase hex digits, not {digest!r}")
    streams = m.get("streams")
    if not isinstance(streams, list):
        raise ConfigError("streams", f"must be a list of tables, not {type(streams).__name__}")
    for k, s in enumerate(streams):
        _stream(TableReader(s, f"streams[{k}]"))
    return m
