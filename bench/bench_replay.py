"""Offline replay + export throughput (prints; not a test).

Synthesises a 10-minute, 100 Hz session (a `samples` stream of the hammer motion, recorded with
the session Recorder), then times `replay` decoding + resampling + blend+IK animation, and each
export (BVH, GLB, CSV, NPZ) on its own; prints frames/s and the peak resident memory.

    .venv/bin/python bench/bench_replay.py [--minutes 10]
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from toolpuppet.app.replay import export, replay_session
from toolpuppet.core.motions import MOTIONS
from toolpuppet.drivers.sample import ToolSample
from toolpuppet.drivers.session import Recorder


def make_session(d: Path, minutes: float, rate: float = 100.0) -> int:
    n = int(minutes * 60 * rate)
    t = np.arange(n) / rate
    pos, quat = MOTIONS["hammer_strikes"](t)
    rec = Recorder(d, source_uri="sim://hammer_strikes", tool="hammer")
    w = rec.open_stream("sim", "samples", uri="sim://hammer_strikes")
    for i in range(n):
        w.sample(ToolSample(pos[i], quat[i], True, i, float(t[i]), int(1_000_000_000 + t[i] * 1e9), "sim"))
    rec.close()
    return n


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=10.0)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp) / "session"
        n = make_session(d, a.minutes)
        t0 = time.perf_counter()
        rep = replay_session(d)
        t_anim = time.perf_counter() - t0
        print(f"session: {n} samples, {len(rep.pose)} frames at {rep.rate:g} Hz ({a.minutes:g} min)")
        print(f"decode + resample + animate: {t_anim:.2f} s, {len(rep.pose) / t_anim:,.0f} frames/s")
        for ext in ("bvh", "glb", "csv", "npz"):
            t1 = time.perf_counter()
            export(rep, Path(tmp) / f"out.{ext}")
            dt = time.perf_counter() - t1
            size = (Path(tmp) / f"out.{ext}").stat().st_size
            print(f"export {ext}: {dt:.2f} s, {len(rep.pose) / dt:,.0f} frames/s, {size / 1e6:.1f} MB")
            if ext == "bvh":
                total = t_anim + dt
                print(f"replay + BVH end to end: {len(rep.pose) / total:,.0f} frames/s (target >= 5,000)")
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"peak resident memory: {peak:,.0f} MiB")


if __name__ == "__main__":
    main()
