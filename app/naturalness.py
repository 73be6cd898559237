"""`toolpuppet naturalness --bvh FILE --tool NAME [--report DIR]`: the avatar against a real actor.

The clip is imported (app.mocap), its tool trajectory is animated by blend+IK and by the IK-only
baseline, both avatars are measured in the posture vocabulary exactly as the actor is (a sliding
grip's slide too: the import's fit against the avatar's), and the figures go side by side
(core.naturalness). `--report DIR` writes `naturalness.txt`, `naturalness.json`
and, with matplotlib, `posture.png` (each measure over time, actor against both avatars) and
`hands.png` (each avatar hand's distance from the real hand).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolpuppet.core.animator import SIDE_PREFIX, BodyPose
from toolpuppet.core.baseline import IKOnlyAnimator
from toolpuppet.core.grip import SLIDE_OUTPUTS
from toolpuppet.core.naturalness import avatar_posture, compare_posture, format_naturalness, hand_figures
from toolpuppet.core.posture_measure import ANGLES, MEASURES

from .calib_files import atomic_write_text
from .mocap import MocapTake, import_mocap
from .report import MISSING_MATPLOTLIB, have_matplotlib

RUNS = ("blend+IK", "IK-only")


@dataclass
class Naturalness:
    """A scored clip: the take, both avatars and their posture, and the figures on `frames`."""

    take: MocapTake
    poses: dict[str, BodyPose]
    posture: dict[str, dict[str, np.ndarray]]
    rows: dict[str, dict[str, dict[str, float]]]
    hands: dict[str, dict[str, float]]
    frames: np.ndarray

    def table(self) -> str:
        return format_naturalness(self.rows, self.hands)


def avatar_hands(pose: BodyPose) -> dict[str, np.ndarray]:
    return {s: pose.position(SIDE_PREFIX[s] + "hand") for s in pose.hand_targets}


def score_take(take: MocapTake, frames: np.ndarray | None = None) -> Naturalness:
    """Animate the take's tool trajectory both ways (the whole clip, so smoothing starts where the
    clip does) and score the frames `frames` (indices; all by default)."""
    frames = np.arange(len(take.t)) if frames is None else np.asarray(frames)
    base = IKOnlyAnimator(take.profile).animate(take.tool_pos, take.tool_quat, take.t)
    poses = {"blend+IK": take.avatar, "IK-only": base}
    posture = {r: avatar_posture(p) for r, p in poses.items()}
    # a sliding grip's slide, the actor's (the import's fit) against each avatar's (0: at the grip)
    slides = tuple(n for n in SLIDE_OUTPUTS.values() if n in take.posture)
    for r, p in poses.items():
        posture[r].update({n: np.asarray(p.posture.get(n, np.zeros(len(take.t)))) for n in slides})
    rows = {r: compare_posture(take.posture, posture[r], frames, (*MEASURES, *slides)) for r in RUNS}
    hands = {r: hand_figures(take.actor.hands, avatar_hands(p), p.reachable, frames) for r, p in poses.items()}
    return Naturalness(take, poses, posture, rows, hands, frames)


def naturalness(path: str | os.PathLike, tool: str, *, joint_map: dict[str, str] | None = None,
                frames: np.ndarray | None = None, mirror: bool = False) -> Naturalness:
    """Import `path` for `tool` (mirrored left ↔ right with `mirror`) and score it (`score_take`)."""
    return score_take(import_mocap(path, tool, joint_map=joint_map, mirror=mirror), frames)


def heading_line(nat: Naturalness) -> str:
    take = nat.take
    return (f"{take.file} as {take.profile.name}: {len(nat.frames)} of {len(take.t)} frames "
            f"({take.t[nat.frames[0]]:.2f}-{take.t[nat.frames[-1]]:.2f} s) scored")


def write_report(nat: Naturalness, directory: str | os.PathLike) -> list[str]:
    """The table and figures as text and JSON, and the plots where matplotlib is installed; returns
    what it wrote (or why the plots were not)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    atomic_write_text(d / "naturalness.txt", heading_line(nat) + "\n\n" + nat.table() + "\n")
    clean = lambda v: v if math.isfinite(v) else None  # noqa: E731
    doc = {"clip": nat.take.file, "tool": nat.take.profile.name, "frames": nat.frames.tolist(),
           "posture": {r: {k: {f: clean(v) for f, v in m.items()} for k, m in rows.items()}
                       for r, rows in nat.rows.items()},
           "hands": {r: {k: clean(v) for k, v in h.items()} for r, h in nat.hands.items()},
           "units": "rad, m"}
    atomic_write_text(d / "naturalness.json", json.dumps(doc, indent=2, sort_keys=True))
    lines = [f"wrote {d / 'naturalness.txt'}, {d / 'naturalness.json'}"]
    if not have_matplotlib():
        return lines + [MISSING_MATPLOTLIB]
    _plots(nat, d)
    return lines + [f"wrote {d / 'posture.png'}, {d / 'hands.png'}"]


def _plots(nat: Naturalness, d: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = nat.take.t
    meta = {"Software": None}
    fig, axes = plt.subplots(5, 2, figsize=(11, 11), sharex=True)
    for ax, k in zip(axes.ravel(), MEASURES):
        s, u = (np.degrees(1.0), "deg") if k in ANGLES else (1000.0, "mm")
        ax.plot(t, s * nat.take.posture[k], "k-", lw=2, label="actor")
        for r, style in zip(RUNS, ("-", "--")):
            ax.plot(t, s * nat.posture[r][k], style, label=r)
        if len(nat.frames) < len(t):
            ax.axvspan(t[nat.frames[0]], t[nat.frames[-1]], color="0.9", lw=0, zorder=0)
        ax.set_ylabel(f"{k} ({u})", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle(f"{Path(nat.take.file).name} as {nat.take.profile.name}: the real actor against the avatar")
    fig.tight_layout()
    fig.savefig(d / "posture.png", dpi=80, metadata=meta)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(9, 3.5))
    for r, style in zip(RUNS, ("-", "--")):
        for s, p in avatar_hands(nat.poses[r]).items():
            ax.plot(t, 1000 * np.linalg.norm(p - nat.take.actor.hands[s], axis=-1), style, label=f"{r} {s}")
    ax.set_ylabel("avatar hand to real hand (mm)")
    ax.set_xlabel("t (s)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(d / "hands.png", dpi=80, metadata=meta)
    plt.close(fig)
