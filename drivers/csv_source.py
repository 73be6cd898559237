"""`csv://PATH` — a tool trajectory from another tracker (OptiTrack Motive, Vicon, Qualisys, your own).

    csv:///data/take.csv                               time,x,y,z,qx,qy,qz,qw in s, m, Z-up
    csv:///data/motive_take.csv?units=mm&up=y          the common Y-up millimetre rigid-body export
    csv://take.csv?quat=wxyz&time_unit=ms&speed=max    scalar-first quaternions, ms, as fast as possible

Columns are found by header name (case-insensitive; "time"/"t"/"timestamp"/"time (seconds)",
"x"/"pos_x"/"position x"/"tx", "qx"/"rot_x"/"rotation x"/"quat_x" …, "qw"/"rot_w"/"rotation w");
without a header the columns are ``time, x, y, z`` then the quaternion in `quat` order. Lines that
start with '#' and leading metadata lines that are not a header or numbers are skipped. An empty cell
(an occluded marker) gives a sample with valid=False; so does a row with text, NaN or infinity in a
cell, a quaternion whose norm is not 1 or a position beyond 30 m, and those rows are counted as
errors in the status (which names the first line of each kind). A file that cannot be a trajectory
is refused with one line naming the file and line or byte offset: not UTF-8, a line over 64 KiB, no
header or numeric row within the first MiB, time going backwards, no valid row, or a scale no room
has (the tool a median of more than 30 m from the origin, rows a median of more than 1 s apart:
the message names the `units=` or `time_unit=` that fits, e.g. a millimetre export without
`units=mm`). Pipes and devices are refused (a FIFO would block the open).

Axes: `up=y` converts a right-handed Y-up frame (X left, Y up, Z forward — the Y-up mocap default)
to ours (X forward, Y left, Z up): world (X, Y, Z) = (z, x, y). `axes=` gives any proper signed
permutation instead, e.g. ``axes=z,x,y`` or ``axes=-x,z,y`` (our X, Y, Z from the file's columns).
Rotations are re-expressed with the same change of basis: R' = P R Pᵀ.
"""

from __future__ import annotations

import csv
import math
import os
import stat
import threading
import time
from array import array
from dataclasses import dataclass, field

import numpy as np

from toolpuppet.core.rotations import matrix_to_quat, quat_normalize, quat_to_matrix

from .base import Driver, Option, SourceError, parse_bool, parse_speed, wait_until_due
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


# Bounds on what is read, so a wrong file (a binary, a log, /dev/zero) is refused in well under a
# second instead of filling memory: a trajectory row is ~100 bytes (a wide Motive export a few
# KiB), and its metadata and header come first.
MAX_LINE = 64 << 10           # bytes in one line
MAX_PREAMBLE = 1 << 20        # bytes before the first row with a time value
MAX_ROWS = 5_000_000          # rows kept (5.8 h at 240 Hz; 320 MB as floats)
MAX_DISTANCE_M = 30.0         # a tracked volume is a few metres: a farther row is not a real pose
MAX_STEP_S = 1.0              # median time between rows; a tracker samples far faster
QUAT_TOLERANCE = 0.05         # |q| must be within 1 ± this

# why a row is not a valid sample (counted; the line of the first of each is kept for the message)
OCCLUDED = "an empty cell (occluded)"
NOT_A_NUMBER = "a cell that is not a number"
NOT_FINITE = "a NaN or infinite value"
BAD_QUAT = "a quaternion whose norm is not 1"
TOO_FAR = f"a position beyond {MAX_DISTANCE_M:g} m"
NO_TIME = "no time value"
_KEYS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")


def _lines(f, where: str):
    """(line number, byte offset, text) of each line that is not blank or a '#' comment; a line
    longer than MAX_LINE or not UTF-8 is a SourceError naming its line and byte offset."""
    offset, number = 0, 0
    while True:
        raw = f.readline(MAX_LINE + 1)
        if not raw:
            return
        number += 1
        if len(raw) > MAX_LINE:
            raise SourceError(f"{where}: line {number} (byte offset {offset}) is longer than {MAX_LINE >> 10} KiB; "
                              "not a trajectory CSV")
        start = 3 if number == 1 and raw.startswith(b"\xef\xbb\xbf") else 0      # a UTF-8 byte-order mark
        body = raw[start:].strip()
        if body and not body.startswith(b"#"):
            try:
                text = body.decode("utf-8")
            except UnicodeDecodeError as e:
                at = offset + raw.index(body) + e.start
                raise SourceError(f"{where}: line {number}, byte offset {at}: byte 0x{body[e.start]:02x} is not "
                                  "UTF-8; save the file as UTF-8") from None
            yield number, offset, text
        offset += len(raw)


def _cells(text: str, number: int, where: str) -> list[str]:
    try:
        return next(csv.reader([text]))
    except csv.Error as e:
        raise SourceError(f"{where}: line {number}: {e}") from None


def _num(cell: str) -> float:
    try:
        return float(cell)
    except ValueError:
        return math.nan


def _find_columns(cells: list[str], quat: str) -> dict[str, int] | None:
    """Column indices from a header row, or the default order for an all-numeric row, else None."""
    names = [c.strip().lower() for c in cells]
    found = {key: next((i for i, c in enumerate(names) if c in aliases), None) for key, aliases in _ALIASES.items()}
    if all(v is not None for v in found.values()):
        return found
    if len(names) >= 8 and all(math.isfinite(_num(c)) for c in names[:8]):
        order = {"xyzw": ("qx", "qy", "qz", "qw"), "wxyz": ("qw", "qx", "qy", "qz")}[quat]
        return {"t": 0, "x": 1, "y": 2, "z": 3, **{name: 4 + i for i, name in enumerate(order)}}
    return None


def _row(cells: list[str], cols: dict[str, int]) -> tuple[list[float], str | None]:
    """The row's 8 numbers and why it is not a valid sample (None when its cells are all numbers)."""
    values, why = [], None
    for key in _KEYS:
        i = cols[key]
        cell = cells[i].strip() if i < len(cells) else ""
        try:
            v = float(cell)
        except ValueError:
            v = math.nan
            why = why or (OCCLUDED if not cell else NOT_A_NUMBER)
        else:
            if not math.isfinite(v):
                why = why or NOT_FINITE
        values.append(v)
    return values, why


@dataclass
class Trajectory:
    """A CSV trajectory in our frame; `rejected` counts the rows that are not valid samples by why
    (OCCLUDED, NOT_A_NUMBER …; NO_TIME rows are dropped) and `first_line` is the file line of the
    first of each."""

    t: np.ndarray            # (N,) seconds
    pos: np.ndarray          # (N, 3) metres
    quat: np.ndarray         # (N, 4) xyzw
    valid: np.ndarray        # (N,) bool
    rejected: dict[str, int] = field(default_factory=dict)
    first_line: dict[str, int] = field(default_factory=dict)

    @property
    def errors(self) -> int:
        """Rows refused as damaged: every reason but an occluded marker."""
        return sum(n for why, n in self.rejected.items() if why != OCCLUDED)

    def summary(self) -> str:
        """e.g. "12 rows with a NaN or infinite value (first at line 40)"; "" when none."""
        return "; ".join(f"{n} row{'s' * (n != 1)} with {why} (first at line {self.first_line[why]})"
                         for why, n in self.rejected.items())


def _likely_unit(value: float, unit: str, table: dict[str, float], limit: float, typical: float) -> str | None:
    """The unit of `table` below `unit` that puts `value` (read in `unit`) within `limit` and
    nearest `typical` (on a log scale); None when none does."""
    raw = value / table[unit]
    fits = [u for u, f in table.items() if f < table[unit] and raw * f <= limit]
    return min(fits, key=lambda u: abs(math.log(raw * table[u] / typical)), default=None)


def read_trajectory(path: str, *, units: str | None = None, time_unit="s", quat="xyzw",
                    axes: np.ndarray | None = None) -> Trajectory:
    """A CSV file's trajectory, converted to our frame (units None: metres, checked for scale).

    Refused with a SourceError naming the file and line: no header or numeric rows within the first
    MAX_PREAMBLE bytes, a line beyond MAX_LINE, non-UTF-8 bytes, time going backwards, no valid
    row at all, or a scale that cannot be a room (the median distance beyond MAX_DISTANCE_M, the
    median time step beyond MAX_STEP_S: the message names the `units=` or `time_unit=` that fits).
    """
    where = f"csv://{path}"
    try:
        mode = os.stat(path).st_mode
        if stat.S_ISFIFO(mode) or stat.S_ISCHR(mode):      # a FIFO would block the open, /dev/zero never end
            raise SourceError(f"{where}: a pipe or device, not a file; csv:// reads a recorded file")
        f = open(path, "rb")
    except OSError as e:
        raise SourceError(f"csv://: cannot read {path!r}: {e.strerror or e}") from None
    cols = None
    values, lines = array("d"), array("q")
    rejected: dict[str, int] = {}
    first_line: dict[str, int] = {}
    good_end = 0                           # byte offset of the last row with a time value
    with f:
        for number, offset, text in _lines(f, where):
            if offset - good_end > MAX_PREAMBLE:
                what = ("row with a time value" if cols else "header with time, x, y, z, qx, qy, qz, qw columns "
                        "(and no all-numeric rows of 8 columns)")
                raise SourceError(f"{where}: no {what} in {MAX_PREAMBLE >> 20} MiB (byte offset {good_end} to "
                                  f"line {number}); not a trajectory CSV")
            cells = _cells(text, number, where)
            if cols is None:
                cols = _find_columns(cells, quat)
                if cols is None or not math.isfinite(_num(cells[0])):
                    continue                  # metadata, or the header row itself
            row, why = _row(cells, cols)
            if not math.isfinite(row[0]):
                why = NO_TIME
            if why is not None:
                rejected[why] = rejected.get(why, 0) + 1
                first_line.setdefault(why, number)
                if why == NO_TIME:
                    continue
            if len(lines) >= MAX_ROWS:
                raise SourceError(f"{where}: more than {MAX_ROWS:,} rows (at line {number}); split the file")
            values.extend(row)
            lines.append(number)
            good_end = offset
    if cols is None:
        raise SourceError(f"{where}: found no header with time, x, y, z, qx, qy, qz, qw columns "
                          "(and no all-numeric rows of 8 columns)")
    if len(lines) == 0:
        raise SourceError(f"{where}: no rows with a time value")
    table = np.frombuffer(values, dtype=float).reshape(-1, 8)
    line_of = np.frombuffer(lines, dtype=np.int64)
    t = table[:, 0] * _TIME_UNITS[time_unit]
    back = np.flatnonzero(np.diff(t) < 0)
    if len(back):
        raise SourceError(f"{where}: time goes backwards at line {line_of[back[0] + 1]}")
    if not math.isfinite(float(t[-1] - t[0])) or t[-1] - t[0] > 1e9:
        raise SourceError(f"{where}: the time column spans {t[-1] - t[0]:.3g} s; not a recording's clock")
    step = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    if step > MAX_STEP_S:
        fit = _likely_unit(step, time_unit, _TIME_UNITS, MAX_STEP_S, 0.01)
        raise SourceError(f"{where}: rows are {step:g} s apart (median; time_unit={time_unit}): no tracker samples "
                          f"that slowly; " + (f"is the time column in {fit}? add time_unit={fit}" if fit else
                                              "check the time column"))
    scale = _UNITS[units or "m"]
    pos = table[:, 1:4] * scale
    q = table[:, 4:8]
    finite = np.all(np.isfinite(table), axis=1)
    norm_ok = np.abs(np.linalg.norm(q, axis=1) - 1.0) < QUAT_TOLERANCE
    distance = np.linalg.norm(pos, axis=1)
    if finite.any():
        median = float(np.median(distance[finite]))
        if median > MAX_DISTANCE_M:
            fit = _likely_unit(median, units or "m", _UNITS, MAX_DISTANCE_M, 1.0)
            raise SourceError(f"{where}: the tool is {median:,.0f} m from the origin (median; units={units or 'm'}), "
                              f"far beyond a tracked room; " + (f"is the file in {fit}? add units={fit}" if fit else
                                                                "its positions are not in m, cm or mm"))
    for why, bad in ((BAD_QUAT, finite & ~norm_ok), (TOO_FAR, finite & norm_ok & (distance > MAX_DISTANCE_M))):
        idx = np.flatnonzero(bad)
        if len(idx):
            rejected[why] = len(idx)
            first_line[why] = int(line_of[idx[0]])
    valid = finite & norm_ok & (distance <= MAX_DISTANCE_M)
    q = quat_normalize(np.where(valid[:, None], q, [0, 0, 0, 1.0]))
    pos = np.where(valid[:, None], pos, 0.0)
    if axes is not None:
        pos = pos @ axes.T
        q = matrix_to_quat(axes @ quat_to_matrix(q) @ axes.T)
    order = [OCCLUDED, NOT_A_NUMBER, NOT_FINITE, BAD_QUAT, TOO_FAR, NO_TIME]
    tr = Trajectory(t, pos, q, valid, {k: rejected[k] for k in order if k in rejected},
                    {k: first_line[k] for k in order if k in rejected})
    if not valid.any():
        raise SourceError(f"{where}: none of its {len(t)} rows is a valid sample: {tr.summary()}")
    return tr


class CsvSource(Driver):
    scheme = "csv"
    usage = "csv://<path>?units=m|cm|mm&up=z|y&axes=X,Y,Z&quat=xyzw|wxyz&time_unit=s|ms|us|ns&speed=1|max&loop=0|1"
    options = {
        "units": Option(str, None, "position units in the file (default m, checked for scale)", tuple(_UNITS)),
        "up": Option(str, "z", "the file's up axis (y: Y-up mocap export, converted)", ("z", "y")),
        "axes": Option(str, None, "our X,Y,Z from the file's axes, e.g. z,x,y or -x,z,y"),
        "quat": Option(str, "xyzw", "quaternion column order without a header", ("xyzw", "wxyz")),
        "time_unit": Option(str, "s", "time column unit", tuple(_TIME_UNITS)),
        "speed": Option(parse_speed, 1.0, "playback speed, or max"),
        "loop": Option(parse_bool, False, "repeat the file (1/0)"),
    }

    def __init__(self, path: str, *, units=None, up="z", axes=None, quat="xyzw", time_unit="s", speed=1.0,
                 loop=False, name=None) -> None:
        super().__init__(name or f"csv://{path}")
        try:
            p = axes_matrix(axes) if axes else (axes_matrix("z,x,y") if up == "y" else None)
        except ValueError as e:
            raise SourceError(f"csv://: {e}") from None
        if not speed > 0:
            raise SourceError(f"csv://: speed must be > 0 or max, not {speed}")
        self.path, self.speed, self.loop = path, speed, loop
        self._kw = dict(units=units, time_unit=time_unit, quat=quat, axes=p)
        self.t = None
        self.trajectory: Trajectory | None = None

    @classmethod
    def from_uri(cls, uri, **_context):
        if not uri.target:
            raise SourceError("csv:// needs a file path, e.g. csv:///data/take.csv")
        return cls(uri.target, name=uri.text, **cls.parse_options(uri.query))

    def _open(self) -> None:
        tr = self.trajectory = read_trajectory(self.path, **self._kw)
        self.t, self.pos, self.quat, self.valid = tr.t, tr.pos, tr.quat, tr.valid
        if tr.errors:      # rows refused as damaged count as errors from the start; the status names them
            self._errors += tr.errors
            self._last_error = tr.summary()

    def extra_status(self) -> dict:
        tr = self.trajectory
        return {} if tr is None else {"rows": len(tr.t), "valid_rows": int(tr.valid.sum()), "rejected": dict(tr.rejected)}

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
                    if not wait_until_due(stop, start, rel, self.speed):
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
