"""Rig description files (calibration/rigs/*.toml): find one by name, read and validate it.

A rig file names the joints, their encoders (node, resolution, direction, zero, home), the bus
settings and the kinematics; core.rig.rig_from_dict checks it. The CAN sources, the CAN emulator
and `toolpuppet calibrate-can` load rigs through here, so errors name the file, key and reason.
"""

from __future__ import annotations

import os
from pathlib import Path

from toolpuppet.core.config_reader import config_text, parse_toml
from toolpuppet.core.errors import ConfigError
from toolpuppet.core.input_files import read_input_file
from toolpuppet.core.rig import Rig, rig_from_dict

RIGS_DIR = Path(__file__).resolve().parent.parent / "calibration" / "rigs"
MAX_RIG_BYTES = 2**20
"""The largest rig file read (the shipped ones are < 4 KiB)."""
DEFAULT_RIG = "drill_rail"


def rig_names(directory: Path = RIGS_DIR) -> list[str]:
    return sorted(p.stem for p in Path(directory).glob("*.toml"))


def resolve_rig(name: str, directory: Path = RIGS_DIR) -> Path:
    """A rig name from calibration/rigs (`drill_rail` or `drill-rail`) or the path of a rig file."""
    path = Path(name)
    if path.suffix == ".toml" or path.exists():
        return path
    cand = Path(directory) / f"{name.replace('-', '_')}.toml"
    if not cand.exists():
        raise ConfigError(None, f"no rig named {name!r}; rigs are {', '.join(rig_names(directory))} "
                          "(or give the path of a rig .toml file)")
    return cand


def rig_from_text(text: str, file: str | None = None) -> Rig:
    """Parse and validate a rig description; errors name the file, key and reason."""
    try:
        return rig_from_dict(parse_toml(text))
    except ConfigError as e:
        if e.file or file is None:
            raise
        raise e.with_file(file) from None


def load_rig(name: str | os.PathLike, directory: Path = RIGS_DIR) -> tuple[Rig, Path, str]:
    """(rig, file path, file text) for a rig name or file."""
    path = resolve_rig(str(name), directory)
    try:
        text = config_text(read_input_file(path, limit=MAX_RIG_BYTES, what="rig file"))
    except ConfigError as e:
        raise e if e.file else e.with_file(str(path)) from None
    return rig_from_text(text, str(path)), path, text

