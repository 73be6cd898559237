"""Offline replay + export throughput (prints; not a test).

Synthesises a 10-minute, 100 Hz session (a `samples` stream of the hammer motion, recorded with
the session Recorder), then times `replay` decoding + resampling + blend+IK animation, and each
export (BVH, GLB, CSV, NPZ) on its own; prints frames/s and the peak resident memory. With
`--repeats K` the replay + BVH is run K times and the best kept (the machine may be busy). Then,
unless `--no-stages`, a per-stage breakdown of the same work: session decoding through the driver's
parser, resampling, the core Animator, and the BVH writer's channel math, text and file write.

    .venv/bin/python bench/bench_replay.py [--minutes 10] [--repeats 3] [--no-stages]
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from toolpuppet.app import export_bvh
from toolpuppet.app.replay import CHUNK, animate, estimate_rate, export, load_session, replay_session, resample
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


def stages(d: Path, out: Path) -> None:
    """Time each stage of replay + BVH on its own (the same calls replay_session and export make)."""
    import math
    import threading

    from toolpuppet.app.profiles import load_profile
    from toolpuppet.core.animator import Animator
    from toolpuppet.drivers.session_replay import ReplaySource

    def clock(label: str, n: int, f, *a):
        t0 = time.perf_counter()
        r = f(*a)
        dt = time.perf_counter() - t0
        print(f"  {label:<34s} {dt:6.2f} s  {n / dt:>10,.0f} frames/s")
        return r

    def decode():
        src = ReplaySource(str(d), speed=math.inf)
        src.open()
        samples = []
        src.on_sample = samples.append
        src._run(threading.Event())
        src.close()
        return samples

    print("stages (each on its own):")
    samples = decode()                                      # warm the file cache
    n = len(samples)
    samples = clock("decode (driver parser -> samples)", n, decode)
    host = np.array([s.host_time_ns for s in samples], np.int64)
    host_s = (host - host[0]) * 1e-9
    pos = np.array([s.position for s in samples], float)
    quat = np.array([s.orientation for s in samples], float)
    ok = np.array([s.valid for s in samples], bool)
    del samples
    t, p, q, valid = clock("resample to frames", n, lambda: resample(host_s, pos, quat, ok, estimate_rate(host_s)))
    frames = load_session(d)
    prof = load_profile("hammer")
    pose = clock(f"core Animator ({CHUNK}-frame chunks)", len(t), animate, Animator(prof), p, q, t, valid)
    skel = pose.skeleton
    values = clock("BVH channels (T-pose, ZXY, unwrap)", len(t), export_bvh.motion_channels, skel,
                   pose.positions, pose.local_matrices, 1.0)
    values = np.where(np.abs(values) < 5e-7, 0.0, values)
    text = clock("BVH MOTION text", len(t), export_bvh.format_fixed, values, 6)
    clock("BVH file write (text ready)", len(t), out.write_text, text, "ascii")
    del text
    clock("BVH export (all of write_bvh)", len(t), export_bvh.write_bvh, out, pose, frames.rate)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=1, help="replay + BVH runs, the best kept")
    ap.add_argument("--no-stages", action="store_true", help="skip the per-stage breakdown")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp) / "session"
        n = make_session(d, a.minutes)
        best = None
        for _ in range(max(1, a.repeats)):
            rep = None
            t0 = time.perf_counter()
            rep = replay_session(d)
            t_anim = time.perf_counter() - t0
            t1 = time.perf_counter()
            export(rep, Path(tmp) / "out.bvh")
            t_bvh = time.perf_counter() - t1
            if best is None or t_anim + t_bvh < sum(best):
                best = (t_anim, t_bvh)
        t_anim, t_bvh = best
        size = (Path(tmp) / "out.bvh").stat().st_size
        print(f"session: {n} samples, {len(rep.pose)} frames at {rep.rate:g} Hz ({a.minutes:g} min)")
        print(f"decode + resample + animate: {t_anim:.2f} s, {len(rep.pose) / t_anim:,.0f} frames/s")
        print(f"export bvh: {t_bvh:.2f} s, {len(rep.pose) / t_bvh:,.0f} frames/s, {size / 1e6:.1f} MB")
        print(f"replay + BVH end to end: {len(rep.pose) / (t_anim + t_bvh):,.0f} frames/s (target >= 5,000)"
              + (f", best of {a.repeats}" if a.repeats > 1 else ""))
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"peak resident memory after replay + BVH: {peak:,.0f} MiB")
        for ext in ("glb", "csv", "npz"):
            t1 = time.perf_counter()
            export(rep, Path(tmp) / f"out.{ext}")
            dt = time.perf_counter() - t1
            size = (Path(tmp) / f"out.{ext}").stat().st_size
            print(f"export {ext}: {dt:.2f} s, {len(rep.pose) / dt:,.0f} frames/s, {size / 1e6:.1f} MB")
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"peak resident memory: {peak:,.0f} MiB")
        if not a.no_stages:
            del rep
            stages(d, Path(tmp) / "stage.bvh")


if __name__ == "__main__":
    main()
