"""Finding and reading tool profiles: `--tool NAME` (a profile in calibration/) or a file path."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from toolpuppet.core.config_reader import parse_toml
from toolpuppet.core.errors import ConfigError
from toolpuppet.core.input_files import read_input_file
from toolpuppet.core.profile import ToolProfile, profile_from_dict

CALIBRATION_DIR = Path(__file__).resolve().parent.parent / "calibration"
BASE_POSES = "base_poses.toml"
_NOT_PROFILES = {"base_poses", "hammer_examples"}
SHIPPED_TOOLS = ("drill", "bat", "hammer", "rag", "broom", "spade", "axe")
"""The tool profiles that ship in calibration/, one per tool (each its own kind); `bat_patent` and
`rag_patent` ship beside them as the patent's reference formulas. Tests and benches iterate this."""
MAX_TOML_BYTES = 4 * 2**20
"""The largest profile or examples file read (the shipped ones are < 8 KiB)."""


def read_toml(path: Path, what: str = "TOML file") -> dict:
    """Parse a TOML file; anything wrong with it becomes a ConfigError naming the file (and line)."""
    data = read_input_file(path, limit=MAX_TOML_BYTES, what=what)
    try:
        return parse_toml(data)
    except ConfigError as e:
        raise e.with_file(str(path)) from None


def profile_names(directory: Path = CALIBRATION_DIR) -> list[str]:
    """The profiles shipped in (or saved to) the calibration directory."""
    return sorted(p.stem for p in directory.glob("*.toml")
                  if p.stem not in _NOT_PROFILES and not p.stem.endswith("_examples"))


def resolve_profile(tool: str, directory: Path = CALIBRATION_DIR) -> Path:
    """A profile name from `directory`, or the path of a profile file."""
    path = Path(tool)
    if path.suffix == ".toml" or path.exists():
        return path
    candidate = directory / f"{tool}.toml"
    if not candidate.exists():
        raise ConfigError(None, f"no tool profile named {tool!r}; profiles are {', '.join(profile_names(directory))} "
                          "(or give the path of a .toml file)")
    return candidate


def load_profile(tool: str | Path, directory: Path = CALIBRATION_DIR, *, avatar: str | Path | None = None
                 ) -> ToolProfile:
    """Load and validate a profile; every error names the file, the key and the reason.

    With `avatar` (a .vrm/.glb/.gltf or bone-map .toml file), or the profile's own `avatar = "…"`
    key (relative to the profile's folder), the profile is re-placed on that avatar's skeleton
    (core/workspace.py) and the loaded `Avatar` is `profile.extras["avatar"]`."""
    path = resolve_profile(str(tool), directory)
    data = read_toml(path, "tool profile")
    poses_path = path.parent / BASE_POSES
    if not poses_path.exists():
        poses_path = directory / BASE_POSES
    poses_doc = read_toml(poses_path)
    if not isinstance(poses_doc.get("poses", {}), dict):
        raise ConfigError("poses", "must be a table of [poses.<name>] tables", file=str(poses_path))
    try:
        profile = profile_from_dict(data, base_poses=poses_doc.get("poses", {}), base_dir=path.parent)
    except ConfigError as e:
        if e.file:
            raise
        raise e.with_file(str(path)) from None
    if avatar is None and "avatar_file" in profile.extras:
        try:
            return on_avatar(profile, path.parent / profile.extras["avatar_file"])
        except ConfigError as e:
            raise ConfigError("avatar", str(e), file=str(path)) from None
    return profile if avatar is None else on_avatar(profile, avatar)


def on_avatar(profile: ToolProfile, avatar) -> ToolProfile:
    """`profile` on an avatar: a file path (read once per path and modification time) or an `Avatar`."""
    from toolpuppet.core.workspace import profile_on_skeleton

    from .avatars.avatar import Avatar

    model = avatar if isinstance(avatar, Avatar) else _cached_avatar(Path(avatar))
    placed = profile_on_skeleton(profile, model.skeleton)
    return replace(placed, extras={**placed.extras, "avatar": model})


_AVATARS: dict[tuple[str, int], object] = {}


def _cached_avatar(path: Path):
    from .avatars.avatar import load_avatar

    try:
        key = (str(path.resolve()), path.stat().st_mtime_ns)
    except OSError:
        return load_avatar(path)                 # raises the one-line "file not found"
    if key not in _AVATARS:
        _AVATARS.clear()
        _AVATARS[key] = load_avatar(path)
    return _AVATARS[key]
