"""Source URIs: pick a driver by scheme, the way pyserial opens `loop://` or python-can an interface.

    sim://hammer_strikes?rate=100&noise=0.002
    csv:///data/take1.csv?units=mm&up=y&speed=max
    serial:///dev/ttyUSB0?protocol=witmotion&baud=115200
    replay:///sessions/2024-05-01T10-00-00

A driver module registers one line in `_REGISTRY` below: scheme → "module:Class". The class is
imported only when its scheme is used (so an optional dependency such as depthai is needed only by
the people who use `oak://`). The class provides `scheme`, `usage`, `options` (see base.Option) and
`from_uri(parsed: SourceURI, **context)`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from urllib.parse import parse_qsl, unquote, urlsplit

from .base import Driver, SourceError

# scheme → "module:Class", usage. Later issues add their line here (can://, oak://).
_REGISTRY: dict[str, tuple[str, str]] = {}


def register_scheme(scheme: str, target: str, usage: str) -> None:
    """Register a driver class ("toolpuppet.drivers.module:Class") for `scheme://` URIs."""
    _REGISTRY[scheme.lower()] = (target, usage)


register_scheme("sim", "toolpuppet.drivers.sim:SimSource", "sim://<motion or tool>?rate=HZ&noise=M&jitter=MS")
register_scheme("csv", "toolpuppet.drivers.csv_source:CsvSource", "csv://<path>?units=m|mm|cm&up=z|y&speed=1|max")
register_scheme("serial", "toolpuppet.drivers.serial_imu:SerialImuSource",
                "serial://<device>?protocol=witmotion|bno08x-rvc&baud=N&rate=HZ&tool=NAME")
register_scheme("replay", "toolpuppet.drivers.session_replay:ReplaySource", "replay://<session dir>?speed=1|max")
register_scheme("oak", "toolpuppet.drivers.oak_camera:OakSource", "oak://[device-id]?tag=ID&tag_size=M&fps=30&extrinsics=FILE&emulate=MOTION&replay=DIR")
register_scheme("can", "toolpuppet.drivers.can_encoders:CanEncoderSource", "can://<interface>/<channel>?bitrate=N&rig=NAME&nodes=1,2,..&mode=sync|event&sync=HZ | can://log/<session dir or .log/.asc>?speed=1|max")


@dataclass(frozen=True)
class SourceURI:
    """A parsed source URI: scheme, target (device path, file path, motion name) and options."""

    text: str
    scheme: str
    target: str
    query: dict[str, str] = field(default_factory=dict)


def schemes() -> dict[str, str]:
    """Registered schemes and their usage lines."""
    return {s: u for s, (_, u) in _REGISTRY.items()}


def parse_source_uri(text: str) -> SourceURI:
    """Split ``scheme://target?key=value&…``; the target is everything between `//` and `?`."""
    if "://" not in text:
        raise SourceError(f"{text!r} is not a source URI (scheme://…); valid sources: " + _valid_list())
    parts = urlsplit(text)
    scheme = parts.scheme.lower()
    if scheme not in _REGISTRY:
        raise SourceError(f"unknown source scheme {parts.scheme!r} in {text!r}; valid sources: " + _valid_list())
    target = unquote(parts.netloc + parts.path)
    query: dict[str, str] = {}
    for key, value in parse_qsl(parts.query, keep_blank_values=True, strict_parsing=False):
        if key in query:
            raise SourceError(f"option {key!r} given twice in {text!r}")
        query[key] = value
    return SourceURI(text, scheme, target, query)


def driver_class(scheme: str) -> type[Driver]:
    target, _ = _REGISTRY[scheme]
    module, _, cls = target.partition(":")
    try:
        return getattr(importlib.import_module(module), cls)
    except ImportError as e:
        raise SourceError(f"{scheme}:// sources need a package that is not installed: {e}") from None


IO_MODES = ("thread", "process")


def open_source(uri: str, *, io: str = "thread", **context) -> Driver:
    """A driver for `uri`, constructed but not opened (call `.open()` / `.start(ring)`).

    `context` passes app-level settings a driver may use (``profile=ToolProfile`` for the serial
    IMU's pivot model); drivers ignore the ones they do not need. `io="process"` runs the device
    I/O of a driver over a real link (serial port, CAN adapter: `Driver.io_process`) in its own
    process (drivers.io_process), as the live app does; the URI option ``io=thread|process``
    overrides the caller's choice.
    """
    drv, io = build_driver(uri, io, context)
    if io == "process" and drv.io_process:
        from .io_process import ProcessDriver
        return ProcessDriver(uri, drv, context)
    return drv


def build_driver(uri: str, io: str = "thread", context: dict | None = None) -> tuple[Driver, str]:
    """The driver itself (never wrapped) and the I/O mode: `io`, or the URI's ``io=`` option."""
    parsed = parse_source_uri(uri)
    if "io" in parsed.query:
        io = parsed.query["io"]
        query = {k: v for k, v in parsed.query.items() if k != "io"}
        parsed = SourceURI(parsed.text, parsed.scheme, parsed.target, query)
    if io not in IO_MODES:
        raise SourceError(f"option io={io!r} in {uri!r} is not one of {', '.join(IO_MODES)}")
    return driver_class(parsed.scheme).from_uri(parsed, **(context or {})), io


def _valid_list() -> str:
    return "; ".join(u for _, u in _REGISTRY.values())
