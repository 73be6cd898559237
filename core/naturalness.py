"""The naturalness score: an animated avatar against the real actor doing the same task, frame by
frame, in the posture vocabulary (core.posture_measure) and at the hands.

Per measure: each side's range, the RMS of the difference (angles wrapped to ±180° first), the
correlation over time (Pearson; NaN where either side is constant) and the share of frames where
the avatar's sign agrees with the actor's (over frames where the actor is clearly off zero:
`SIGN_MIN_ANGLE`, `SIGN_MIN_LENGTH`); `head_follow` (a share) where both sides have it. Hands: the median distance of the avatar's hand points from
the real ones, and the share of frames on which every hand's IK reached its target.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from .posture_measure import ANGLES, MEASURES, measure_posture, roles_of, wrap_angle

SIGN_MIN_ANGLE = np.radians(5.0)
SIGN_MIN_LENGTH = 0.02


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    if a.size < 3 or np.std(a) < 1e-12 or np.std(b) < 1e-12:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


FOLLOW = "head_follow"


def avatar_posture(pose) -> dict[str, np.ndarray]:
    """The vocabulary measured on an animated `BodyPose` as on an actor, `head_follow` toward the
    tool's contact point included (the head joint's x axis is its facing)."""
    names = pose.skeleton.names
    head = names.index("head")
    return measure_posture(roles_of(names, pose.positions), head_forward=pose.world_matrices[:, head, :, 0],
                           head=pose.positions[:, head], target=pose.contact)


def compare_measure(name: str, actor: np.ndarray, avatar: np.ndarray) -> dict[str, float]:
    """range (lo, hi) of each, rms, corr and sign agreement of one measure (radians, metres or a
    share), over the frames where both are defined (`head_follow` is not where the target lies
    straight ahead)."""
    ok = np.isfinite(actor) & np.isfinite(avatar)
    if not ok.any():
        nan = float("nan")
        return {"actor_lo": nan, "actor_hi": nan, "lo": nan, "hi": nan, "rms": nan, "corr": nan, "sign": nan}
    actor, avatar = actor[ok], avatar[ok]
    d = avatar - actor
    if name in ANGLES:
        d = wrap_angle(d)
        # ranges of headings unwrapped over many frames: shown by the turn nearest zero on average
        actor = actor - 2.0 * np.pi * np.round(np.mean(actor) / (2.0 * np.pi))
        avatar = avatar - 2.0 * np.pi * np.round(np.mean(avatar) / (2.0 * np.pi))
    floor = SIGN_MIN_ANGLE if name in ANGLES else SIGN_MIN_LENGTH
    clear = np.abs(actor) >= floor
    sign = float(np.mean(np.sign(avatar[clear]) == np.sign(actor[clear]))) if clear.any() else float("nan")
    return {"actor_lo": float(actor.min()), "actor_hi": float(actor.max()), "lo": float(avatar.min()),
            "hi": float(avatar.max()), "rms": float(np.sqrt(np.mean(d * d))), "corr": _corr(actor, avatar),
            "sign": sign}


def compare_posture(actor: Mapping[str, np.ndarray], avatar: Mapping[str, np.ndarray],
                    frames: np.ndarray | None = None, names: Sequence[str] = MEASURES) -> dict[str, dict[str, float]]:
    """`compare_measure` of every measure (and `head_follow` where both sides have it) on `frames`
    (an index or mask; all by default)."""
    sel = slice(None) if frames is None else frames
    names = tuple(names) + ((FOLLOW,) if FOLLOW in actor and FOLLOW in avatar and FOLLOW not in names else ())
    return {k: compare_measure(k, np.asarray(actor[k])[sel], np.asarray(avatar[k])[sel]) for k in names}


def hand_figures(real_hands: Mapping[str, np.ndarray], avatar_hands: Mapping[str, np.ndarray],
                 reachable: Mapping[str, np.ndarray], frames: np.ndarray | None = None) -> dict[str, float]:
    """`hand_median` (m, over every hand and frame) and `reachable` (share of frames where every
    hand reached)."""
    sel = slice(None) if frames is None else frames
    dist = np.concatenate([np.linalg.norm(avatar_hands[s][sel] - real_hands[s][sel], axis=-1) for s in avatar_hands])
    reach = np.all(np.stack([np.asarray(reachable[s])[sel] for s in avatar_hands]), axis=0)
    return {"hand_median": float(np.median(dist)), "reachable": float(np.mean(reach))}


def format_naturalness(rows: Mapping[str, Mapping[str, Mapping[str, float]]],
                       hands: Mapping[str, Mapping[str, float]]) -> str:
    """The side-by-side table: per measure the actor's range, then per run (e.g. "blend+IK",
    "IK-only") its range, RMS error and correlation; then the hands. Degrees and millimetres."""
    runs = list(rows)
    names = list(next(iter(rows.values())))

    def scale(name):
        if name == FOLLOW:
            return 100.0, "%"
        return (np.degrees(1.0), "deg") if name in ANGLES else (1000.0, "mm")

    def rng(lo, hi, s):
        return "-" if not np.isfinite(lo) else f"{s * lo:.0f}..{s * hi:.0f}"

    head = [f"{'measure':15s} {'unit':4s} {'actor':>11s}"] + [f"{r + ' range':>13s} {'rms':>6s} {'corr':>5s}"
                                                               for r in runs]
    lines = ["  ".join(head)]
    lines.append("-" * len(lines[0]))
    for k in names:
        s, u = scale(k)
        a = rows[runs[0]][k]
        cells = [f"{k:15s} {u:4s} {rng(a['actor_lo'], a['actor_hi'], s):>11s}"]
        for r in runs:
            m = rows[r][k]
            corr = "-" if not np.isfinite(m["corr"]) else f"{m['corr']:.2f}"
            rms = "-" if not np.isfinite(m["rms"]) else f"{s * m['rms']:.1f}"
            cells.append(f"{rng(m['lo'], m['hi'], s):>13s} {rms:>6s} {corr:>5s}")
        lines.append("  ".join(cells))
    w = len(f"{'measure':15s} {'unit':4s} {'actor':>11s}")
    for label, key, s, fmt in (("hands median", "hand_median", 1000.0, "{:.0f} mm"),
                               ("reachable", "reachable", 100.0, "{:.0f} %")):
        cells = [f"{label:<{w}s}"] + [f"{fmt.format(s * hands[r][key]):>26s}" for r in runs]
        lines.append("  ".join(cells))
    return "\n".join(lines)
