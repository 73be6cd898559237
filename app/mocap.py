"""`toolpuppet mocap import FILE.bvh --tool NAME [--out DIR]`: a real actor as our data.

`import_mocap` reads the BVH (core.bvh), places the actor in our frame scaled to the profile by
leg length (core.mocap), measures his posture (core.posture_measure), fits the tool trajectory that
puts the profile's grips on his hands (a sliding grip's hand where it is along the handle, frame by
frame: its slide joins his posture under the grip's posture output, core.grip.SLIDE_OUTPUTS, for the
map to learn) and computes the profile's blend parameters from it (the Animator's own, pose.blend). `write_take` writes the take: `NAME.npz` (every array, numpy, no
pickle) and `NAME_tool.csv` (the tool trajectory, playable as `csv://NAME_tool.csv`), each
atomically and only once both are built.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolpuppet.core.animator import Animator, BodyPose
from toolpuppet.core.bvh import BvhClip, BvhError, parse_bvh
from toolpuppet.core.errors import ConfigError
from toolpuppet.core.grip import SLIDE_OUTPUTS
from toolpuppet.core.input_files import read_input_file
from toolpuppet.core.mocap import PlacedActor, fit_tool_trajectory, mirror_actor, place_actor
from toolpuppet.core.posture_measure import ANGLES
from toolpuppet.core.profile import ToolProfile

from .calib_files import atomic_write_bytes, atomic_write_text
from .profiles import load_profile, read_toml

MAX_BVH_BYTES = 64 * 1024 * 1024     # ~20 min of a 31-joint clip at 120 fps; more is not a take


@dataclass
class MocapTake:
    """One imported clip: the actor, his posture, the tool trajectory and the profile's view of it."""

    name: str
    file: str
    profile: ToolProfile
    actor: PlacedActor
    posture: dict[str, np.ndarray]         # the vocabulary per frame (rad, m), sliding grips' slides (m)
    tool_pos: np.ndarray                   # (N, 3)
    tool_quat: np.ndarray                  # (N, 4)
    grip_residual: np.ndarray              # (N, H) m: the fitted grips off the real hands
    grip_slide: np.ndarray                 # (N, H) m: each hand's slide along the handle (0: a rigid grip)
    blend: dict[str, np.ndarray]           # the profile's blend parameters per frame
    avatar: BodyPose                       # blend+IK on the tool trajectory

    @property
    def t(self) -> np.ndarray:
        return self.actor.t


def read_bvh(path: str | os.PathLike) -> BvhClip:
    """Parse a BVH file; every problem is one BvhError naming the file."""
    path = str(path)
    try:   # a FIFO, /dev/zero or a folder refused at once, at most MAX_BVH_BYTES read
        data = read_input_file(path, limit=MAX_BVH_BYTES, what="BVH file")
    except ConfigError as e:
        raise BvhError(e.reason, file=path) from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise BvhError(f"byte {e.start}: not UTF-8 text (is this a BVH file?)", file=path) from None
    return parse_bvh(text, path)


def read_joint_map(path: str | os.PathLike) -> dict[str, str]:
    """An explicit joint map: a TOML file whose [joints] table maps roles to the file's joint names."""
    doc = read_toml(Path(path))
    joints = doc.get("joints")
    if not isinstance(joints, dict) or not joints:
        raise ConfigError("joints", "a [joints] table of role = \"joint name\" is required", file=str(path))
    out = {}
    for role, name in joints.items():
        if not isinstance(name, str):
            raise ConfigError(f"joints.{role}", f"must be a joint name (a string), not {name!r}", file=str(path))
        out[role] = name
    return out


def import_mocap(path: str | os.PathLike, tool: str | Path | ToolProfile, *, joint_map: dict[str, str] | None = None,
                 mirror: bool = False) -> MocapTake:
    """Import a BVH clip for a tool profile (module doc); `mirror`: swap the actor's left and right
    (a left-handed actor for a right-handed profile, core.mocap.mirror_actor)."""
    profile = tool if isinstance(tool, ToolProfile) else load_profile(tool)
    clip = read_bvh(path)
    actor = place_actor(clip, profile, joint_map)
    if mirror:
        actor = mirror_actor(actor, profile)
    fit = fit_tool_trajectory(profile, actor.hands, actor.hand_rot)
    avatar = Animator(profile).animate(fit.pos, fit.quat, actor.t)
    # the head follows the tool's contact point, as the profile's head_follow means it
    posture = actor.posture(avatar.contact)
    posture.update({SLIDE_OUTPUTS[s]: fit.slide[:, h] for h, s in enumerate(profile.hands)
                    if profile.grips[s].slide is not None})
    return MocapTake(Path(path).stem, str(path), profile, actor, posture, fit.pos, fit.quat, fit.residual,
                     fit.slide, dict(avatar.blend), avatar)


def take_arrays(take: MocapTake) -> dict[str, np.ndarray]:
    """Every array of a take by a flat name (what `write_take` stores)."""
    out = {"t": take.t, "tool_pos": take.tool_pos, "tool_quat": take.tool_quat,
           "grip_residual": take.grip_residual, "grip_slide": take.grip_slide, "scale": np.array(take.actor.scale),
           "heading": np.array(take.actor.heading)}
    out.update({f"joint_{r}": p for r, p in take.actor.joints.items()})
    out.update({f"hand_{s}": p for s, p in take.actor.hands.items()})
    out.update({f"hand_rot_{s}": r for s, r in take.actor.hand_rot.items()})
    out.update({f"posture_{k}": v for k, v in take.posture.items()})
    out.update({f"blend_{k}": np.asarray(v) for k, v in take.blend.items()})
    return out


def write_take(take: MocapTake, out_dir: str | os.PathLike) -> list[Path]:
    """Write `NAME.npz` and `NAME_tool.csv` into `out_dir` (created if missing), both built first;
    if the second cannot be written the first is put back as it was."""
    folder = Path(out_dir)
    buf = io.BytesIO()
    np.savez(buf, **take_arrays(take))
    lines = [f"# {take.name}: tool trajectory for {take.profile.name} from {take.file} (m, Z up, quaternion x y z w)",
             "time,x,y,z,qx,qy,qz,qw"]
    lines += [",".join(f"{v:.6f}" for v in (t, *p, *q)) for t, p, q in zip(take.t, take.tool_pos, take.tool_quat)]
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(None, f"cannot create the output folder ({e.strerror})", file=str(folder)) from None
    paths = [folder / f"{take.name}.npz", folder / f"{take.name}_tool.csv"]
    before = paths[0].read_bytes() if paths[0].exists() else None
    atomic_write_bytes(paths[0], buf.getvalue())
    try:
        atomic_write_text(paths[1], "\n".join(lines) + "\n")
    except BaseException:        # the pair or nothing: put the first file back as it was
        if before is None:
            paths[0].unlink(missing_ok=True)
        else:
            atomic_write_bytes(paths[0], before)
        raise
    return paths


def describe(take: MocapTake) -> list[str]:
    """The import's summary lines (what the CLI prints)."""
    a, n = take.actor, len(take.t)
    lines = [f"{take.file}: {n} frames, {take.t[-1] + (take.t[1] - take.t[0] if n > 1 else 0):.2f} s; "
             f"up {a.up_axis}, unit {a.unit}, leg {a.leg_length:.2f} units → scale {a.scale:.4f} m/unit "
             f"(stature {take.profile.skeleton.stature:.2f} m by leg length); faced {np.degrees(a.heading):.0f}° "
             f"in the file, turned to +X" + (", mirrored left ↔ right" if a.mirrored else ""),
             f"  tool {take.profile.name}: grips off the real hands median "
             + ", ".join(f"{s} {1000 * np.median(take.grip_residual[:, i]):.0f} mm "
                         f"(max {1000 * np.max(take.grip_residual[:, i]):.0f})"
                         + (" sliding" if take.profile.grips[s].slide is not None else "")
                         for i, s in enumerate(take.profile.hands))]
    if a.travel is not None:
        lines.append(f"  walks: his stance travels {np.linalg.norm(a.travel[-1, :2]):.2f} m; taken relative to it "
                     f"(the avatar stands where he stands)")
    if len(take.profile.hands) == 2:
        gap = np.linalg.norm(a.hands["left"] - a.hands["right"], axis=-1)
        grips = np.linalg.norm(take.profile.grips["left"].position - take.profile.grips["right"].position)
        lines.append(f"  real hands {1000 * np.min(gap):.0f}–{1000 * np.max(gap):.0f} mm apart "
                     f"(median {1000 * np.median(gap):.0f}); the profile's grips {1000 * grips:.0f} mm")
    for k, v in take.posture.items():
        s, u = (np.degrees(1.0), "°") if k in ANGLES else ((100.0, " %") if k == "head_follow" else (1000.0, " mm"))
        if np.isfinite(v).any():
            lines.append(f"  {k:15s} {s * np.nanmin(v):8.1f} … {s * np.nanmax(v):8.1f}{u}")
    for k, v in take.blend.items():
        lines.append(f"  blend {k:9s} {np.min(v):8.3f} … {np.max(v):8.3f}")
    return lines
