"""Avatar benchmark: prints figures measured in one run (not a test; the machine is noisy).

- load time of a ~30,000-triangle VRM 1.0 test avatar (read, decode, fit the skeleton, build the
  node rig): median, min and max of several loads; the ~2,600-triangle default likewise;
- one animated frame per call (as live) on a non-default skeleton (the short-legged, long-armed
  VRM 1.0 test avatar and the 1.3 m VRM 0.x child) against our default skeleton: p50 / p99 µs;
- the per-frame retarget onto the avatar's nodes (`Avatar.node_locals`, what a viewer or VMC
  sender runs each frame) and the avatar's own FK of the hands (`Avatar.hand_poses`): p50 µs.

Run: .venv/bin/python bench/bench_avatar.py [--quick]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench import animate_figures, interpreter_line  # noqa: E402

from toolpuppet.app.avatars.avatar import load_avatar  # noqa: E402
from toolpuppet.app.avatars.make_test import write_test_avatars  # noqa: E402
from toolpuppet.app.profiles import load_profile  # noqa: E402
from toolpuppet.core.animator import Animator  # noqa: E402
from toolpuppet.core.motions import motion  # noqa: E402


def load_times(path: Path, n: int) -> tuple[float, float, float, int]:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        a = load_avatar(path)
        times.append(time.perf_counter() - t0)
    tris = sum(len(m.indices) // 3 for m in a.meshes)
    return float(np.median(times)), min(times), max(times), tris


def retarget_us(path: Path, tool: str, n: int) -> tuple[float, float]:
    profile = load_profile(tool, avatar=path)
    avatar = profile.extras["avatar"]
    pos, quat = motion(profile.motions[0])(np.arange(n) / 60.0)
    anim = Animator(profile)
    poses = [anim.animate(pos[i], quat[i], i / 60.0) for i in range(n)]
    loc, fk = [], []
    for p in poses:
        t0 = time.perf_counter()
        avatar.node_locals(p)
        t1 = time.perf_counter()
        avatar.hand_poses(p)
        t2 = time.perf_counter()
        loc.append(t1 - t0)
        fk.append(t2 - t1)
    return float(np.median(loc) * 1e6), float(np.median(fk) * 1e6)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = ap.parse_args()
    loads, single = (3, 200) if args.quick else (7, 600)
    print(interpreter_line())
    with tempfile.TemporaryDirectory() as tmp:
        big = write_test_avatars(Path(tmp) / "big", triangles=30_000, kinds=("vrm1",))["vrm1"]
        small = write_test_avatars(Path(tmp) / "small")
        print("\nload_avatar (read + decode + fit + rig)   median      min      max  triangles  file")
        for label, path in (("VRM 1.0, ~30k triangles", big), ("VRM 1.0, default", small["vrm1"]),
                            ("VRM 0.x, default", small["vrm0"]), ("glTF Mixamo, default", small["mixamo"])):
            med, lo, hi, tris = load_times(path, loads)
            print(f"  {label:<26} {med * 1e3:9.1f} ms {lo * 1e3:7.1f} {hi * 1e3:8.1f} {tris:10,d}  "
                  f"{path.stat().st_size / 1e6:.2f} MB")

        print("\nanimate, one frame per call (p50 / p99 µs)   ours (1.75 m)   VRM 1.0 test   VRM 0.x child   ratio VRM 1.0/ours")
        for tool in ("drill", "hammer", "bat"):
            cells = [animate_figures(tool, frames=600, single=single, batches=1, avatar=a)
                     for a in (None, small["vrm1"], small["vrm0"])]
            text = "   ".join(f"{c['single_p50_us']:6.0f} / {c['single_p99_us']:4.0f}" for c in cells)
            print(f"  {tool:<8} ({cells[0]['hands']} hands)                   {text}   "
                  f"{cells[1]['single_p50_us'] / cells[0]['single_p50_us']:.2f}")

        print("\nper frame on the avatar's nodes (p50 µs)       node_locals   hand_poses (FK)")
        for kind in ("vrm1", "mixamo"):
            loc, fk = retarget_us(small[kind], "drill", single // 2)
            print(f"  {kind:<8} drill                          {loc:10.0f}   {fk:10.0f}")


if __name__ == "__main__":
    main()
