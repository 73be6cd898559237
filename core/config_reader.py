"""Strict reading of a parsed config table: every key checked for type and range, unknown keys
refused, each error naming the key path (the loader adds the file).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from .errors import ConfigError

_MISSING = object()


class TableReader:
    """Reads one table of a config, remembering the keys it took so leftovers can be refused."""

    def __init__(self, data: Any, path: str = "") -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(path or None, f"must be a table, not {type(data).__name__}")
        self.data = data
        self.path = path
        self.taken: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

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
            raise ConfigError(self.key(name), f"{v!r} is not one of {', '.join(choices)}")
        return v

    def number(self, name: str, default: Any = _MISSING, lo: float | None = None,
               hi: float | None = None) -> float:
        v = self.raw(name, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise ConfigError(self.key(name), f"must be a finite number, not {v!r}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise ConfigError(self.key(name), f"{v} is outside [{lo}, {hi}]")
        return float(v)

    def vector(self, name: str, size: int, default: Any = _MISSING) -> np.ndarray:
        v = self.raw(name, default)
        ok = isinstance(v, (list, tuple)) and len(v) == size and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) for x in v)
        if not ok:
            raise ConfigError(self.key(name), f"must be a list of {size} finite numbers, not {v!r}")
        return np.array(v, dtype=float)

    def string_list(self, name: str, default: Any = _MISSING) -> list[str]:
        v = self.raw(name, default)
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise ConfigError(self.key(name), f"must be a list of strings, not {v!r}")
        return list(v)

    def done(self) -> None:
        """Refuse any key that was not read."""
        extra = sorted(set(self.data) - self.taken)
        if extra:
            raise ConfigError(self.key(extra[0]), "unknown key")
