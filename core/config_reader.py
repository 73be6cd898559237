"""Strict reading of config text and tables: the bytes of a TOML file checked before parsing
(UTF-8, nesting depth), then every key checked for type and range, unknown keys refused, each
error naming the key path (the loader adds the file).
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from typing import Any, Mapping, Sequence

import numpy as np

from .errors import ConfigError

_MISSING = object()
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+(\[[0-9]+\])*")   # a TOML bare key, or a list item of one: x[2]

MAX_NESTING = 64
"""Deepest nesting of arrays and inline tables accepted in a TOML file (a profile needs < 6).
tomllib parses nesting by recursion and fails near depth 500 with a RecursionError."""

# What can hold a bracket that is not one: strings (the four TOML kinds) and comments.
_TOML_TOKEN = re.compile(r'"""(?:\\.|[^\\])*?"""|\'\'\'.*?\'\'\'|"(?:\\.|[^"\\\n])*"|\'[^\'\n]*\'|#[^\n]*|[\[\]{}]',
                         re.S)


def config_text(data: bytes) -> str:
    """The text of a config file's bytes: UTF-8 (a byte-order mark dropped; UTF-16/32 named as
    such, a bad byte by its offset and line). Raises ConfigError(None, reason)."""
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise ConfigError(None, "is UTF-16 (or UTF-32) text; TOML files are UTF-8: save it as UTF-8")
    data = data.removeprefix(b"\xef\xbb\xbf")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise ConfigError(None, f"byte 0x{data[e.start]:02x} at offset {e.start} (line {line}) is not UTF-8; "
                                "TOML files are UTF-8: save it as UTF-8") from None


def parse_toml(data: bytes | str) -> dict:
    """Parse a TOML file's bytes (or text), refusing what tomllib would turn into a traceback.

    Bytes are read by `config_text`; arrays and inline tables may nest at most `MAX_NESTING`
    deep, checked by a linear scan before tomllib recurses. Raises ConfigError(None, reason);
    the caller adds the file.
    """
    text = data if isinstance(data, str) else config_text(data)
    depth = 0
    for m in _TOML_TOKEN.finditer(text):
        ch = m.group()
        if ch in "[{":
            depth += 1
            if depth > MAX_NESTING:
                line = text.count("\n", 0, m.start()) + 1
                raise ConfigError(None, f"line {line}: arrays or tables nested more than {MAX_NESTING} deep")
        elif ch in "]}":
            depth = max(depth - 1, 0)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(None, f"not valid TOML ({e})") from None
    except RecursionError:  # nesting the scan could not see (e.g. inside a malformed string)
        raise ConfigError(None, "not valid TOML (nested too deeply)") from None


def _finite(v: Any) -> bool:
    """True for an int or float (not a bool) that is a finite float64 (a 20-digit int is not)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


class TableReader:
    """Reads one table of a config, remembering the keys it took so leftovers can be refused."""

    def __init__(self, data: Any, path: str = "") -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(path or None, f"must be a table, not {type(data).__name__}")
        self.data = data
        self.path = path
        self.taken: set[str] = set()

    def key(self, name: str) -> str:
        part = name if _BARE_KEY.fullmatch(name) else json.dumps(name)   # as TOML would quote it
        return f"{self.path}.{part}" if self.path else part

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = _MISSING) -> Any:
        self.taken.add(name)
        if name not in self.data:
            if default is _MISSING:
                raise ConfigError(self.key(name), "missing required key")
            return default
        return self.data[name]

    def table(self, name: str, default: Any = _MISSING) -> "TableReader":
        return TableReader(self.raw(name, {} if default is not _MISSING else _MISSING), self.key(name))

    def string(self, name: str, default: Any = _MISSING, choices: Sequence[str] | None = None) -> str:
        v = self.raw(name, default)
        if not isinstance(v, str):
            raise ConfigError(self.key(name), f"must be a string, not {type(v).__name__}")
        if choices is not None and v not in choices:
            raise ConfigError(self.key(name), f"{show_value(v)} is not one of {', '.join(choices)}")
        return v

    def number(self, name: str, default: Any = _MISSING, lo: float | None = None,
               hi: float | None = None) -> float:
        v = self.raw(name, default)
        if not _finite(v):
            raise ConfigError(self.key(name), f"must be a finite number, not {show_value(v)}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise ConfigError(self.key(name), f"{v} is outside [{lo}, {hi}]")
        return float(v)

    def vector(self, name: str, size: int, default: Any = _MISSING, limit: float | None = None,
               unit: str = "") -> np.ndarray:
        """A list of `size` finite numbers, each at most `limit` (in `unit`) in magnitude when given."""
        v = self.raw(name, default)
        ok = isinstance(v, (list, tuple)) and len(v) == size and all(_finite(x) for x in v)
        if not ok:
            raise ConfigError(self.key(name), f"must be a list of {size} finite numbers, not {show_value(v)}")
        a = np.array(v, dtype=float)
        if limit is not None and np.max(np.abs(a)) > limit:
            raise ConfigError(self.key(name), f"{show_value(v)} is implausible: each number must be within "
                                              f"±{limit:g}{' ' + unit if unit else ''}")
        return a

    def direction(self, name: str, default: Any = _MISSING) -> np.ndarray:
        """A non-zero 3-vector of finite numbers, returned as a unit vector (scaled by its largest
        component first, so [1e308, 1e308, 1e308] normalises instead of overflowing to inf)."""
        v = self.vector(name, 3, default)
        scale = float(np.max(np.abs(v)))
        if scale < 1e-9:
            raise ConfigError(self.key(name), "must be a non-zero vector")
        v = v / scale
        return v / np.linalg.norm(v)

    def string_list(self, name: str, default: Any = _MISSING) -> list[str]:
        v = self.raw(name, default)
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise ConfigError(self.key(name), f"must be a list of strings, not {show_value(v)}")
        return list(v)

    def done(self) -> None:
        """Refuse any key that was not read."""
        extra = sorted(set(self.data) - self.taken)
        if extra:
            raise ConfigError(self.key(extra[0]), "unknown key")


def show_value(v: Any, width: int = 60) -> str:
    """`repr` of a config value cut to `width` characters, so one bad value stays one short line."""
    r = repr(v)
    if len(r) <= width:
        return r
    return r[:width - 4] + (" ...]" if r[0] == "[" else " ...")


def number_from_text(text: str, *, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
                     integer: bool = False) -> float | int:
    """A command-line or URI number: finite, whole when `integer`, within [lo, hi] (lo excluded
    when `lo_open`). ValueError with the reason (for the caller to name the option) otherwise."""
    kind = "whole number" if integer else "number"
    try:
        v = int(text) if integer else float(text)
    except (TypeError, ValueError):
        raise ValueError(f"{show_value(text)} is not a {kind}") from None
    if not _finite(v):
        raise ValueError(f"{show_value(text)} is not a finite {kind}")
    low = lo is not None and (v <= lo if lo_open else v < lo)
    if low or (hi is not None and v > hi):
        if hi is None:
            want = f"{'>' if lo_open else '≥'} {lo:.12g}"
        elif lo is None:
            want = f"≤ {hi:.12g}"
        else:
            want = f"in {'(' if lo_open else '['}{lo:.12g}, {hi:.12g}]"
        raise ValueError(f"must be {want}, not {text if len(text) <= 40 else show_value(text)}")
    return v
