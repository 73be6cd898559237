"""Calibration files: atomic, validated profile updates with provenance; strict example files.

Writing. `write_profile(path, changes, provenance)` applies new leaf tables (``("grip", "right")``
→ ``{"position": …, "rpy_deg": …}``) to a profile, records how each was made under
``[provenance.<calibration>]`` (when, source, method, residual, samples) and sets ``schema`` to
the version this toolpuppet writes. The text is edited section by section, so every table the
calibration did not touch keeps its comments and layout; the edited text is parsed back and must
equal the intended document exactly (else the whole file is written anew by tomli-w, keeping its
leading comment block), and the result is validated as a profile before anything is written.
The file is then replaced atomically (`atomic_write_bytes`: a temporary file in the same folder,
fsync, rename), so a crash at any moment leaves either the old file or the new one, never a mix.

Reading. Profiles are read by `app.profiles.load_profile` (strict: file, key and reason for a
missing key, a wrong type, an out-of-range value, an unknown key or a newer schema). Example pairs
for posture fits are read by `load_examples`, which is as strict.

Example file (``calibrate posture --from``)::

    schema = 1
    tool = "hammer"                 # optional: the profile these are for
    inputs = ["Z"]                  # blend parameters
    outputs = ["bend", "squat"]     # posture parameters
    examples = [ { Z = 0.55, bend = 0.80, squat = 0.85 }, … ]
"""

from __future__ import annotations

import copy
import glob
import io
import json
import os
import re
import stat
import tempfile
import time
import tomllib
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from toolpuppet.core.config_reader import TableReader
from toolpuppet.core.errors import ConfigError
from toolpuppet.core.learned_map import LearnedMap, read_npz
from toolpuppet.core.profile import PROVENANCE_SECTIONS, SCHEMA_VERSION, profile_from_dict

from .profiles import BASE_POSES, CALIBRATION_DIR, read_toml

EXAMPLES_SCHEMA_VERSION = 1
EXAMPLE_VALUE_LIMIT = 1000.0
TOOLPUPPET_VERSION = "0.1.0"


# ----------------------------------------------------------------------------------------------
# atomic writing


STALE_TMP_S = 3600.0     # a temp file of no known writer older than this is a killed write's


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:      # someone else's process
        return True
    return True


def remove_stale_temp_files(path: str | os.PathLike) -> list[Path]:
    """Remove the temp files a killed `atomic_write_bytes(path)` left beside `path`
    (`.NAME.PID.XXXX.tmp` of a process that is gone; one without a PID after STALE_TMP_S); the
    paths removed. A write in progress in a live process is left alone."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    removed = []
    for tmp in folder.glob(f".{glob.escape(path.name)}.*.tmp"):
        middle = tmp.name[len(path.name) + 2:-4].split(".")
        try:
            stale = not _pid_alive(int(middle[0])) if len(middle) == 2 else \
                time.time() - tmp.stat().st_mtime > STALE_TMP_S
            if stale:
                tmp.unlink()
                removed.append(tmp)
        except (ValueError, OSError):
            continue
    return removed


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `path` atomically: temp file beside it, fsync, rename over, fsync folder.

    On any failure before the rename the temporary file is removed and `path` is untouched; the
    temp files of writes that were killed (SIGKILL, a power cut) are removed first
    (`remove_stale_temp_files`: the temp file's name carries its writer's PID).
    A new file gets the permissions a plain open() would give; a replaced one keeps its own.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    remove_stale_temp_files(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if path.exists():
            mode = stat.S_IMODE(path.stat().st_mode)
        else:
            umask = os.umask(0)
            os.umask(umask)
            mode = 0o666 & ~umask
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    try:
        dfd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dfd)
    except OSError:
        pass
    finally:
        os.close(dfd)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def save_learned_model(model: LearnedMap, path: str | os.PathLike) -> None:
    """Write a learned posture model (.npz) atomically, after checking it reads back."""
    buf = io.BytesIO()
    np.savez(buf, **model.to_arrays())
    data = buf.getvalue()
    LearnedMap.from_arrays(read_npz(data, source=str(path)), source=str(path))
    atomic_write_bytes(path, data)


# ----------------------------------------------------------------------------------------------
# provenance


def provenance_entry(method: str, source: str, *, residual: float | None = None,
                     residual_deg: float | None = None, samples: int | None = None,
                     note: str | None = None, when: datetime | None = None) -> dict:
    """A ``[provenance.<calibration>]`` table: method, when (UTC, ISO 8601), source, residual (m
    or posture units), residual_deg, samples, note, and the toolpuppet version that wrote it."""
    when = when or datetime.now(timezone.utc)
    entry: dict[str, Any] = {"method": method, "when": when.isoformat(timespec="seconds"), "source": str(source)}
    if residual is not None:
        entry["residual"] = float(f"{float(residual):.6g}")
    if residual_deg is not None:
        entry["residual_deg"] = float(f"{float(residual_deg):.4g}")
    if samples is not None:
        entry["samples"] = int(samples)
    if note:
        entry["note"] = note
    entry["toolpuppet"] = TOOLPUPPET_VERSION
    return entry


# ----------------------------------------------------------------------------------------------
# TOML text editing

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")
_HEADER = re.compile(r"^\s*\[(?!\[)([^\[\]]+)\]\s*(#.*)?$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k, ensure_ascii=False)


def render_value(v: Any) -> str:
    """One TOML value on one line (arrays and inline tables inline)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if not np.isfinite(f):
            raise ValueError(f"cannot write the non-finite number {f}")
        return repr(f)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(render_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{_key(k)} = {render_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write a {type(v).__name__} to TOML")


def _split_path(text: str) -> tuple[str, ...] | None:
    parts, cur, quote = [], "", None
    for ch in text:
        if quote:
            if ch == quote:
                quote = None
            else:
                cur += ch
        elif ch in "\"'":
            quote = ch
        elif ch == ".":
            parts.append(cur.strip())
            cur = ""
        else:
            cur += ch
    parts.append(cur.strip())
    return tuple(parts) if quote is None else None


def _get(doc: Mapping, path: tuple[str, ...]):
    for p in path:
        doc = doc[p]
    return doc


def _set(doc: dict, path: tuple[str, ...], value) -> None:
    for p in path[:-1]:
        doc = doc.setdefault(p, {})
    doc[path[-1]] = value


def _edit_sections(text: str, target: Mapping, paths: list[tuple[str, ...]]) -> str:
    """Replace (or append) the bodies of the tables `paths` with their values in `target` (a
    sub-table keeps its own section: ``[posture]`` and ``[posture.learned]`` are two paths), and the
    top-level ``schema`` line."""
    lines = text.splitlines()
    for path in paths:
        table = _get(target, path)
        body = [f"{_key(k)} = {render_value(v)}" for k, v in table.items() if not isinstance(v, Mapping)]
        headers = [(i, _split_path(m.group(1))) for i, line in enumerate(lines)
                   if (m := _HEADER.match(line))]
        found = [k for k, (_, p) in enumerate(headers) if p == path]
        if found:
            k = found[0]
            start = headers[k][0] + 1
            end = headers[k + 1][0] if k + 1 < len(headers) else len(lines)
            while end > start and (not lines[end - 1].strip() or lines[end - 1].lstrip().startswith("#")):
                end -= 1
            lines[start:end] = body
        else:
            while lines and not lines[-1].strip():
                lines.pop()
            lines += ["", "[" + ".".join(_key(p) for p in path) + "]", *body]
    if "schema" in target:
        first_header = next((i for i, line in enumerate(lines) if _HEADER.match(line)), len(lines))
        hits = [i for i in range(first_header) if re.match(r"^\s*schema\s*=", lines[i])]
        if hits:
            comment = re.search(r"#.*$", lines[hits[0]])
            lines[hits[0]] = f"schema = {render_value(target['schema'])}" + (f"  {comment.group(0)}" if comment else "")
    return "\n".join(lines) + "\n"


def _dump_whole(text: str, target: Mapping) -> str:
    import tomli_w

    head = []
    for line in text.splitlines():
        if line.lstrip().startswith("#") or not line.strip():
            head.append(line)
        else:
            break
    return "\n".join(head) + ("\n" if head else "") + tomli_w.dumps(target)


def profile_text_with(text: str, changes: Mapping[tuple[str, ...], Mapping],
                      provenance: Mapping[str, Mapping] | None = None) -> tuple[str, dict]:
    """The profile `text` with the leaf tables `changes` replaced and `provenance` entries set.

    Returns (new text, new document). The text is checked to parse back to exactly the document.
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(None, f"not valid TOML ({e})") from None
    target = copy.deepcopy(doc)
    paths = []
    for path, table in changes.items():
        path = tuple(path)
        _set(target, path, {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in table.items()})
        paths.append(path)
    for name, entry in (provenance or {}).items():
        if name not in PROVENANCE_SECTIONS:
            raise ValueError(f"unknown calibration {name!r} for provenance ({', '.join(PROVENANCE_SECTIONS)})")
        _set(target, ("provenance", name), dict(entry))
        paths.append(("provenance", name))
    if paths:
        target["schema"] = max(int(target.get("schema", SCHEMA_VERSION)), SCHEMA_VERSION)
    try:
        new = _edit_sections(text, target, paths)
        ok = tomllib.loads(new) == target
    except (tomllib.TOMLDecodeError, ValueError):
        ok = False
    if not ok:
        new = _dump_whole(text, target)
        if tomllib.loads(new) != target:
            raise RuntimeError("internal error: the rewritten profile does not read back as written")
    return new, target


def _base_poses_for(folder: Path) -> dict:
    p = folder / BASE_POSES
    if not p.exists():
        p = CALIBRATION_DIR / BASE_POSES
    return read_toml(p).get("poses", {})


def write_profile(path: str | os.PathLike, changes: Mapping[tuple[str, ...], Mapping],
                  provenance: Mapping[str, Mapping] | None = None, *,
                  output: str | os.PathLike | None = None) -> Path:
    """Update the profile at `path` with `changes` and `provenance`, validate, write atomically to
    `output` (default: `path` itself). Returns the path written. A profile that would not load
    raises ConfigError naming the file and nothing is written."""
    src = Path(path)
    dest = Path(output) if output is not None else src
    try:
        text = src.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(None, "file not found", file=str(src)) from None
    try:
        new, target = profile_text_with(text, changes, provenance)
        profile_from_dict(target, base_poses=_base_poses_for(dest.parent), base_dir=dest.parent)
    except ConfigError as e:
        raise (e if e.file else e.with_file(str(dest))) from None
    atomic_write_text(dest, new)
    return dest


# ----------------------------------------------------------------------------------------------
# example pairs


@dataclass(frozen=True)
class Examples:
    """Example (blend parameter → posture) pairs: X (M, d) in `inputs` order, Y (M, k)."""

    file: str
    tool: str | None
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    X: np.ndarray
    Y: np.ndarray



def write_profile_reported(path: str | os.PathLike, changes: Mapping[tuple[str, ...], Mapping],
                           provenance: Mapping[str, Mapping], output: str | os.PathLike | None, out, wrote: str) -> int:
    """`write_profile`, reported as the calibrate commands do: "wrote WROTE to FILE" and exit code 0,
    or "not written: why" and 2 (nothing written)."""
    try:
        written = write_profile(path, changes, provenance, output=output)
    except (ConfigError, OSError) as e:
        out(f"not written: {e}")
        return 2
    out(f"wrote {wrote} to {written}")
    return 0


def _names(rd: TableReader, key: str) -> list[str]:
    names = rd.string_list(key)
    if not names:
        raise ConfigError(rd.key(key), "must list at least one name")
    for n in names:
        if not n.isidentifier():
            raise ConfigError(rd.key(key), f"{n!r} is not a valid parameter name")
    if len(set(names)) != len(names):
        raise ConfigError(rd.key(key), f"{next(n for n in names if names.count(n) > 1)!r} is listed twice")
    return names


def examples_from_dict(data: Mapping) -> tuple[str | None, list[str], list[str], np.ndarray, np.ndarray]:
    rd = TableReader(data)
    version = rd.number("schema", lo=1)
    if version != int(version):
        raise ConfigError("schema", f"must be a whole number, not {version}")
    if version > EXAMPLES_SCHEMA_VERSION:
        raise ConfigError("schema", f"version {int(version)} is newer than this toolpuppet reads "
                          f"({EXAMPLES_SCHEMA_VERSION}); upgrade toolpuppet")
    tool = rd.string("tool") if rd.has("tool") else None
    if rd.has("description"):
        rd.string("description")
    inputs, outputs = _names(rd, "inputs"), _names(rd, "outputs")
    both = set(inputs) & set(outputs)
    if both:
        raise ConfigError("outputs", f"{sorted(both)[0]!r} is also an input")
    rows = rd.raw("examples")
    if not isinstance(rows, list):
        raise ConfigError("examples", f"must be a list of tables, not {type(rows).__name__}")
    if len(rows) < 2:
        raise ConfigError("examples", f"needs at least 2 example pairs, got {len(rows)}")
    X = np.empty((len(rows), len(inputs)))
    Y = np.empty((len(rows), len(outputs)))
    for i, row in enumerate(rows):
        t = TableReader(row, f"examples[{i}]")
        for j, n in enumerate(inputs):
            X[i, j] = t.number(n, lo=-EXAMPLE_VALUE_LIMIT, hi=EXAMPLE_VALUE_LIMIT)
        for j, n in enumerate(outputs):
            Y[i, j] = t.number(n, lo=-EXAMPLE_VALUE_LIMIT, hi=EXAMPLE_VALUE_LIMIT)
        t.done()
    rd.done()
    return tool, inputs, outputs, X, Y


def load_examples(path: str | os.PathLike) -> Examples:
    """Read an example file strictly; ConfigError(file, key, reason) for anything wrong."""
    data = read_toml(Path(path))
    try:
        tool, inputs, outputs, X, Y = examples_from_dict(data)
    except ConfigError as e:
        raise e.with_file(str(path)) from None
    return Examples(str(path), tool, tuple(inputs), tuple(outputs), X, Y)
