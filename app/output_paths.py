"""Checking where an output will go before the work that produces it (a replay, a render, a
calibration): a destination that cannot be written is named at once, not after minutes of work."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from toolpuppet.core.errors import ToolpuppetError

__all__ = ["check_output_file", "check_output_dir"]


def _probe_folder(folder: Path) -> str | None:
    """Why no file can be created in `folder` (a temporary one is made and removed), or None."""
    if not folder.exists():
        return f"folder {folder} does not exist"
    if not folder.is_dir():
        return f"{folder} is not a folder"
    try:
        fd, name = tempfile.mkstemp(dir=folder, prefix=".toolpuppet-write-check-")
    except OSError as e:
        return f"cannot create files in {folder} ({e.strerror or e})"
    os.close(fd)
    os.unlink(name)
    return None


def _existing_ancestor(p: Path) -> Path:
    """The nearest folder above `p` that exists (where mkdir -p would start)."""
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_output_file(path: str | os.PathLike, option: str, *, makes_folders: bool = False) -> None:
    """Raise ToolpuppetError naming `option` unless a file can be written at `path` (its missing
    folders made first when the writer `makes_folders`)."""
    p = Path(path)
    if p.exists() and not p.is_file():
        why = "is a directory" if p.is_dir() else "exists and is not a regular file"
    elif p.exists() and not os.access(p, os.W_OK):
        why = "is not writable"
    else:
        folder = p.parent if str(p.parent) else Path(".")
        why = _probe_folder(_existing_ancestor(folder) if makes_folders else folder)
    if why:
        raise ToolpuppetError(f"{option} {path}: cannot write there: {why}")


def check_output_dir(path: str | os.PathLike, option: str) -> None:
    """Raise ToolpuppetError naming `option` unless `path` is (or can be made) a writable folder."""
    p = Path(path)
    if p.exists():
        why = None if p.is_dir() else "exists and is not a folder"
        why = why or _probe_folder(p)
    else:
        why = _probe_folder(_existing_ancestor(p.parent))
    if why:
        raise ToolpuppetError(f"{option} {path}: cannot write there: {why}")
