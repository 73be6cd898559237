"""`csv://PATH` — a tool trajectory from another tracker (OptiTrack Motive, Vicon, Qualisys, your own).

    csv:///data/take.csv                               time,x,y,z,qx,qy,qz,qw in s, m, Z-up
    csv:///data/motive_take.csv?units=mm&up=y          the common Y-up millimetre rigid-body export
    csv://take.csv?quat=wxyz&time_unit=ms&speed=max    scalar-first quaternions, ms, as fast as possible

Columns are found by header name (case-insensitive; "time"/"t"/"timestamp"/"time (seconds)",
"x"/"pos_x"/"position x"/"tx", "qx"/"rot_x"/"rotation x"/"quat_x" …, "qw"/"rot_w"/"rotation w");
without a header the columns are ``time, x, y, z`` then the quaternion in `quat` order. Lines that
start with '#' and leading metadata lines that are not a header or numbers are skipped. An empty or
non-numeric cell (an occluded marker) gives a sample with valid=False.

Axes: `up=y` converts a right-handed Y-up frame (X left, Y up, Z forward — the Y-up mocap default)
to ours (X forward, Y left, Z up): world (X, Y, Z) = (z, x, y). `axes=` gives any proper signed
permutation instead, e.g. ``axes=z,x,y`` or ``axes=-x,z,y`` (our X, Y, Z from the file's columns).
Rotations are re-expressed with the same change of basis: R' = P R Pᵀ.
"""

from __future__ import annotations

import csv
import math
import threading
import time

import numpy as np

from toolpuppet.core.rotations import matrix_to_quat, quat_normalize, quat_to_matrix

from .base import Driver, Option, SourceError
from .sample import ToolSample

_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
_TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
_ALIASES = {
    "t": ("time", "t", "timestamp", "time (seconds)", "time_s", "seconds"),
    "x": ("x", "pos_x", "position x", "position_x", "tx", "px"),
    "y": ("y", "pos_y", "position y", "position_y", "ty", "py"),
    "z": ("z", "pos_z", "position z", "position_z", "tz", "pz"),
    "qx": ("qx", "rot_x", "rotation x", "rotation_x", "quat_x", "orientation x"),
    "qy": ("qy", "rot_y", "rotation y", "rotation_y", "quat_y", "orientation y"),
    "qz": ("qz", "rot_z", "rotation z", "rotation_z", "quat_z", "orientation z"),
    "qw": ("qw", "rot_w", "rotation w", "rotation_w", "quat_w", "orientation w"),
}


def axes_matrix(spec: str) -> np.ndarray:
    """Signed permutation matrix P with our = P @ file, from e.g. "z,x,y" or "zxy" or "-x,z,y"."""
    text = spec.replace(" ", "").lower()
    parts = text.split(",") if "," in text else _split(text)
    if len(parts) != 3:
        raise ValueError(f"axes={spec!r} needs three axes like z,x,y")
    p = np.zeros((3, 3))
    for row, part in enumerate(parts):
        sign = -1.0 if part.startswith("-") else 1.0
        name = part.lstrip("+-")
        if name not in ("x", "y", "z"):
            raise ValueError(f"axes={spec!r}: {part!r} is not x, y or z")
        p[row, "xyz".index(name)] = sign
    if not np.allclose(np.abs(p).sum(axis=0), 1.0):
        raise ValueError(f"axes={spec!r} must use each of x, y, z once")
    if np.linalg.det(p) < 0:
        raise ValueError(f"axes={spec!r} is a mirror (left-handed); flip the sign of one axis")
    return p


def _split(text: str) -> list[str]:
    out, sign = [], ""
    for ch in text:
        if ch in "+-":
            sign = ch
        else:
            out.append(sign + ch)
            sign = ""
    return out


def _num(cell: str) -> float:
    try:
        return float(cell)
    except ValueError:
        return math.nan


def read_trajectory(path: str, *, units="m", time_unit="s", quat="xyzw", axes: np.ndarray | None = None):
    """(t (N,), pos (N,3), quat (N,4) xyzw, valid (N,)) from a CSV file, converted to our frame."""
    try:
        f = open(path, newline="", encoding="utf-8-sig")
    except OSError as e:
        raise SourceError(f"csv://: cannot read {path!r}: {e.strerror or e}") from None
    with f:
        rows = list(csv.reader(line for line in f if line.strip() and not line.lstrip().startswith("#")))
    cols = None
    data_start = 0
    for k, row in enumerate(rows):
        cells = [c.strip().lower() for c in row]
        found = {key: next((i for i, c in enumerate(cells) if c in names), None) for key, names in _ALIASES.items()}
        if all(v is not None for v in found.values()):
            cols, data_start = found, k + 1
            break
        if len(cells) >= 8 and all(math.isfinite(_num(c)) for c in cells[:8]):
            order = {"xyzw": ("qx", "qy", "qz", "qw"), "wxyz": ("qw", "qx", "qy", "qz")}[quat]
            cols = {"t": 0, "x": 1, "y": 2, "z": 3, **{name: 4 + i for i, name in enumerate(order)}}
            data_start = k
            break
    if cols is None:
        raise SourceError(f"csv://{path}: found no header with time, x, y, z, qx, qy, qz, qw columns "
                          "(and no all-numeric rows of 8 columns)")
    keys = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")
    table = np.array([[_num(r[cols[k]]) if cols[k] < len(r) else math.nan for k in keys] for r in rows[data_start:]],
                     dtype=float).reshape(-1, 8)
    ok_t = np.isfinite(table[:, 0])
    table = table[ok_t]
    if len(table) == 0:
        raise SourceError(f"csv://{path}: no rows with a time value")
    t = table[:, 0] * _TIME_UNITS[time_unit]
    if np.any(np.diff(t) < 0):
        raise SourceError(f"csv://{path}: time goes backwards at row {int(np.argmax(np.diff(t) < 0)) + data_start + 2}")
    pos = table[:, 1:4] * _UNITS[units]
    q = table[:, 4:8]
    norm = np.linalg.norm(q, axis=1)
    valid = np.all(np.isfinite(table[:, 1:]), axis=1) & (np.abs(norm - 1.0) < 0.05)
    q = np.where(valid[:, None], q, [0, 0, 0, 1.0])
    q = quat_normalize(q)
    pos = np.where(valid[:, None], pos, 0.0)
    if axes is not None:
        pos = pos @ axes.T
        q = matrix_to_quat(axes @ quat_to_matrix(q) @ axes.T)
    return t, pos, q, valid


class CsvSource(Driver):
    scheme = "csv"
    usage = "csv://<path>?units=m|cm|mm&up=z|y&axes=X,Y,Z&quat=xyzw|wxyz&time_unit=s|ms|us|ns&speed=1|max&loop=0|1"
    options = {
        "units": Option(str, "m", "position units in the file", tuple(_UNITS)),
        "up": Option(str, "z", "the file's up axis (y: Y-up mocap export, converted)", ("z", "y")),
        "axes": Option(str, None, "our X,Y,Z from the file's axes, e.g. z,x,y or -x,z,y"),
        "quat": Option(str, "xyzw", "quaternion column order without a header", ("xyzw", "wxyz")),
        "time_unit": Option(str, "s", "time column unit", tuple(_TIME_UNITS)),
        "speed": Option(lambda s: math.inf if s == "max" else float(s), 1.0, "playback speed, or max"),
        "loop": Option(lambda s: s in ("1", "true", "yes"), False, "repeat the file (1/0)"),
    }

    def __init__(self, path: str, *, units="m", up="z", axes=None, quat="xyzw", time_unit="s", speed=1.0,
                 loop=False, name=None) -> None:
        super().__init__(name or f"csv://{path}")
        try:
            p = axes_matrix(axes) if axes else (axes_matrix("z,x,y") if up == "y" else None)
        except ValueError as e:
            raise SourceError(f"csv://: {e}") from None
        self.path, self.speed, self.loop = path, speed, loop
        self._kw = dict(units=units, time_unit=time_unit, quat=quat, axes=p)
        self.t = None

    @classmethod
    def from_uri(cls, uri, **_context):
        if not uri.target:
            raise SourceError("csv:// needs a file path, e.g. csv:///data/take.csv")
        return cls(uri.target, name=uri.text, **cls.parse_options(uri.query))

    def _open(self) -> None:
        self.t, self.pos, self.quat, self.valid = read_trajectory(self.path, **self._kw)

    def _run(self, stop: threading.Event) -> None:
        n = len(self.t)
        seq = 0
        lap = 0.0
        span = float(self.t[-1] - self.t[0]) + (float(np.median(np.diff(self.t))) if n > 1 else 0.0)
        start = time.monotonic_ns()
        while not stop.is_set():
            for k in range(n):
                if stop.is_set():
                    return
                rel = lap + float(self.t[k] - self.t[0])
                if math.isfinite(self.speed):
                    due = start + int(rel / self.speed * 1e9)
                    wait = (due - time.monotonic_ns()) * 1e-9
                    if wait > 0 and stop.wait(wait):
                        return
                    host = time.monotonic_ns()
                else:
                    host = start + int(rel * 1e9)   # as fast as possible: the file's own clock
                self._emit(ToolSample(self.pos[k], self.quat[k], bool(self.valid[k]), seq, float(self.t[k]),
                                      host, self.name))
                seq += 1
            if not self.loop:
                return
            lap += span
