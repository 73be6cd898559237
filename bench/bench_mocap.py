"""Motion-capture import and posture-fit times for the shipped clips (prints; not a test).

Per clip (calibration/mocap/): parsing the BVH, placing the actor (FK, axes, scale, heading),
fitting the tool trajectory, and the whole `import_mocap` (with the Animator's blend+IK pass that
yields the blend parameters); then, per tool, `fit_posture_from_clips` on its clips (the ridge
chosen by leave-one-clip-out or held out by time, then the final fit). Medians of `--repeats` runs
(the machine may be busy: compare figures from one run only).

    .venv/bin/python bench/bench_mocap.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from toolpuppet.app.mocap import import_mocap, read_bvh
from toolpuppet.app.profiles import CALIBRATION_DIR, load_profile
from toolpuppet.core.mocap import fit_tool_trajectory, place_actor
from toolpuppet.core.mocap_fit import fit_posture_from_clips
from toolpuppet.core.posture_measure import MEASURES

CLIPS = {"cmu_64_01_golf_swing.bvh": "bat", "cmu_79_01_chopping_wood.bvh": "axe",
         "cmu_62_08_hammering_nail.bvh": "hammer", "cmu_143_27_washing_window.bvh": "rag",
         "cmu_143_28_sweeping_push_broom.bvh": "broom", "cmu_80_05_digging.bvh": "spade"}


def median_ms(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times)), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    r = args.repeats
    print(f"{'clip':36s} {'frames':>6s} {'parse':>8s} {'place':>8s} {'tool fit':>8s} {'import':>8s}  (ms, median of {r})")
    takes: dict[str, list] = {}
    for file, tool in CLIPS.items():
        path = CALIBRATION_DIR / "mocap" / file
        prof = load_profile(tool)
        t_parse, clip = median_ms(lambda: read_bvh(path), r)
        t_place, actor = median_ms(lambda: place_actor(clip, prof), r)
        t_fit, _ = median_ms(lambda: fit_tool_trajectory(prof, actor.hands, actor.hand_rot), r)
        t_imp, take = median_ms(lambda: import_mocap(path, prof), r)
        takes.setdefault(tool, []).append(take)
        print(f"{file:36s} {clip.n_frames:6d} {t_parse:8.1f} {t_place:8.1f} {t_fit:8.2f} {t_imp:8.1f}")
    print(f"\n{'tool':8s} {'clips':>5s} {'frames':>6s} {'posture fit':>12s}  (ms, median of {r}; "
          f"{len(MEASURES)} outputs, ridge from a grid of 4)")
    for tool, ts in takes.items():
        inputs = load_profile(tool).posture.inputs
        X = [np.stack([np.asarray(t.blend[i], float) for i in inputs], -1) for t in ts]
        Y = [np.stack([t.posture[m] for m in MEASURES], -1) for t in ts]
        t_fit, _ = median_ms(lambda: fit_posture_from_clips(inputs, MEASURES, X, Y), r)
        print(f"{tool:8s} {len(ts):5d} {sum(len(x) for x in X):6d} {t_fit:12.1f}")


if __name__ == "__main__":
    main()
