"""Refit the bat's finish posture (the F ≥ 90° column of calibration/bat.toml's [posture.table]) to
the golf clip's fitted frames, against the animated avatar (#13).

    .venv/bin/python scripts/fit_bat_finish.py [--rounds 4] [--write]

Only the fitted frames (core.mocap_fit.fit_frames: the first 70 %) are targets; the held-out ones
are never read. A frame's posture is the table's blend of its L row's two columns, the finish
column's share w = (F − F₃₀)/(F₉₀ − F₃₀) clipped to [0, 1] (the table is linear in F between its two
nodes): m = (1 − w)·a + w·v, a the L column's value. Each finish value v is the weighted least
squares of the actor's values over the fitted frames, less the avatar's own miss of its smoothed
posture there (the pivoting foot moves the ankles' midpoint the shifts are measured from); that
miss depends on v, so the fit animates again, `rounds` times. The
pelvis turn is capped at what the legs allow with the back foot pivoting ([pivot]): the lead foot's
toe-out plus its hip's, knee's and ankle's axial ranges, less a 5° margin. The chest's yaw keeps at least
the pelvis's. `--write` rewrites the column and the provenance in calibration/bat.toml.
"""

from __future__ import annotations

import argparse
import datetime
import re
import tempfile
from pathlib import Path

import numpy as np

from toolpuppet.app.mocap import import_mocap
from toolpuppet.app.profiles import CALIBRATION_DIR, load_profile
from toolpuppet.core.mocap_fit import fit_frames
from toolpuppet.core.naturalness import avatar_posture
from toolpuppet.core.posture_measure import ANGLES, wrap_angle
from toolpuppet.core.skeleton import JOINT_RANGES_DEG

PROFILE = CALIBRATION_DIR / "bat.toml"
CLIP = CALIBRATION_DIR / "mocap" / "cmu_64_01_golf_swing.bvh"
NAMES = ("pelvis_yaw", "chest_yaw", "pelvis_shift_x", "pelvis_shift_y")
MARGIN = np.radians(5.0)


def finish_values(text: str) -> dict[str, float]:
    """The finish column's value of each of NAMES (every row holds the same one)."""
    out = {}
    for name in NAMES:
        line = re.search(rf"^{name}\s*=\s*(\[\[.*\]\])\s*$", text, re.M).group(1)
        out[name] = float(re.findall(r"\[[^\[\]]*,\s*([-\d.]+)\]", line)[0])
    return out


def with_finish(text: str, values: dict[str, float]) -> str:
    """`text` with each NAMES row's finish column set to `values`."""
    for name, v in values.items():
        def sub(m):
            return re.sub(r"(\[[^\[\]]*,\s*)[-\d.]+\]", lambda c: f"{c.group(1)}{v:.3f}]", m.group(0))
        text = re.sub(rf"^{name}\s*=.*$", sub, text, count=1, flags=re.M)
    return text


def pelvis_cap(profile) -> float:
    """The pelvis turn the lead leg allows: its toe-out, hip, knee and ankle axial ranges (the
    pivot turns the lead knee too), less MARGIN."""
    hip, knee, ankle = (JOINT_RANGES_DEG["l_" + j][2][1] for j in ("hip", "knee", "ankle"))
    return float(profile.foot_yaw[0] + np.radians(hip + knee + ankle) - MARGIN)


def animate(text: str):
    """The golf take animated with the profile `text`: (take, profile)."""
    with tempfile.NamedTemporaryFile("w", suffix=".toml", dir=PROFILE.parent, delete=False) as f:
        f.write(text)
    try:
        profile = load_profile(Path(f.name))
        return import_mocap(CLIP, profile), profile
    finally:
        Path(f.name).unlink()


def fit(text: str, rounds: int) -> tuple[dict[str, float], np.ndarray]:
    """The finish values, refined `rounds` times, and the frames fitted on."""
    f0, f1 = profile_f_nodes(text)
    values = finish_values(text)
    for r in range(rounds):
        take, profile = animate(with_finish(text, values))
        pose = take.avatar
        frames = fit_frames(len(take.t))
        f = pose.blend["F"][frames]
        w = np.clip((f - f0) / (f1 - f0), 0.0, 1.0)
        before = profile.posture({"L": pose.blend["L"][frames], "F": np.full(len(frames), f0)})
        measured = avatar_posture(pose)
        for name in NAMES:
            # the avatar's own miss of its smoothed posture (the pivot's feet move the ankles'
            # midpoint the shifts are measured from), taken off the actor's value
            own = measured[name][frames] - pose.posture[name][frames]
            target = take.posture[name][frames] - (wrap_angle(own) if name in ANGLES else own)
            values[name] = float(np.sum(w * (target - (1.0 - w) * before[name])) / np.sum(w * w))
        values["pelvis_yaw"] = min(values["pelvis_yaw"], pelvis_cap(profile))
        values["chest_yaw"] = max(values["chest_yaw"], values["pelvis_yaw"])
        print(f"round {r + 1}: " + ", ".join(f"{k} {v:.3f}" for k, v in values.items()))
    return values, frames


def profile_f_nodes(text: str) -> tuple[float, float]:
    """F's two nodes in the table's `nodes` (the second list)."""
    line = re.search(r"^nodes\s*=\s*\[\[.*\],\s*\[([^\]]*)\]\]", text, re.M).group(1)
    a, b = (float(v) for v in line.split(","))
    return a, b


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--write", action="store_true", help="rewrite calibration/bat.toml")
    args = ap.parse_args()
    text = PROFILE.read_text()
    values, frames = fit(text, args.rounds)
    if not args.write:
        return
    text = with_finish(text, values)
    when = datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat()
    text = re.sub(r'^method = ".*"$', 'method = "finish column (F ≥ 90°): scripts/fit_bat_finish.py, '
                  f'{args.rounds} rounds against the animated avatar, pelvis turn capped at what the lead leg allows '
                  'with the back foot pivoting; the rest hand-tuned"', text, count=1, flags=re.M)
    text = re.sub(r'^when = ".*"$', f'when = "{when}"', text, count=1, flags=re.M)
    text = re.sub(r"^samples = \d+$", f"samples = {len(frames)}", text, count=1, flags=re.M)
    PROFILE.write_text(text)
    print(f"wrote {PROFILE}")


if __name__ == "__main__":
    main()
