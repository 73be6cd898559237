"""toolpuppet benchmark: prints figures measured in one run (not a test; the machine is noisy).

- animate, one frame per call (both arms, as live): p50 / p99 µs per frame, wall clock and the
  thread's CPU time (which leaves out the time other processes took the core);
- animate, batch: frames/s over a 3,600-frame session (60 s at 60 Hz), the median of 5 runs, wall
  clock and process CPU time;
- per-arm IK against Pinocchio on the identical problem (bench_ik.py: cold, warm, unreachable).

Run: make bench   (or .venv/bin/python bench/bench.py [--quick])
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
import timeit
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_ik import main as ik_main  # noqa: E402

from toolpuppet.app.profiles import SHIPPED_TOOLS, load_profile  # noqa: E402
from toolpuppet.core.animator import Animator  # noqa: E402
from toolpuppet.core.motions import motion  # noqa: E402


def animate_figures(tool: str, frames: int = 3600, single: int = 600, fps: float = 60.0, batches: int = 5,
                    avatar=None) -> dict:
    profile = load_profile(tool, avatar=avatar)
    t = np.arange(frames) / fps
    pos, quat = motion(profile.motions[0])(t)
    anim = Animator(profile)
    anim.animate(pos[:10], quat[:10], t[:10])           # warm caches
    batch_s, batch_cpu = [], []
    for _ in range(batches):                            # the median of a few whole-session batches
        anim.reset()
        c0, t0 = time.process_time(), time.perf_counter()
        anim.animate(pos, quat, t)
        batch_s.append(time.perf_counter() - t0)
        batch_cpu.append(time.process_time() - c0)
    anim.reset()
    times, cpu = np.empty(single), np.empty(single)
    for i in range(single):
        c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
        anim.animate(pos[i:i + 1], quat[i:i + 1], t[i:i + 1])
        times[i], cpu[i] = time.perf_counter_ns() - t0, time.thread_time_ns() - c0
    return {
        "tool": tool, "hands": len(profile.hands),
        "single_p50_us": float(np.median(times) * 1e-3), "single_p99_us": float(np.percentile(times, 99) * 1e-3),
        "cpu_p50_us": float(np.median(cpu) * 1e-3), "cpu_p99_us": float(np.percentile(cpu, 99) * 1e-3),
        "batch_frames_per_s": frames / float(np.median(batch_s)),
        "batch_cpu_frames_per_s": frames / float(np.median(batch_cpu)),
    }


def interpreter_line() -> str:
    """The Python running the bench and its speed on a plain float loop: the one-frame path is
    pure-Python bound, so figures from differently built interpreters do not compare."""
    def loop():
        s = 0.0
        for i in range(100_000):
            s += i * 0.5
        return s
    best = min(timeit.repeat(loop, number=5, repeat=5)) / 5
    return f"python {platform.python_version()} ({sys.executable}): a 100k-step float loop takes {best * 1e3:.1f} ms"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer frames (a smoke run)")
    args = parser.parse_args()
    frames, single = (600, 120) if args.quick else (3600, 600)
    print(interpreter_line())
    print("animate (core.Animator, blend + both arms' IK), per tool")
    print("  (wall clock; then the process's own CPU time, which leaves out preemption on a shared machine)")
    print(f"  {'tool':8s} {'hands':>5s} {'1-frame p50 us':>15s} {'p99 us':>9s} {'batch frames/s':>15s}"
          f" {'cpu p50 us':>11s} {'cpu p99 us':>11s} {'cpu frames/s':>13s}")
    for tool in SHIPPED_TOOLS:
        f = animate_figures(tool, frames, single)
        print(f"  {f['tool']:8s} {f['hands']:5d} {f['single_p50_us']:15.0f} {f['single_p99_us']:9.0f} {f['batch_frames_per_s']:15,.0f}"
              f" {f['cpu_p50_us']:11.0f} {f['cpu_p99_us']:11.0f} {f['batch_cpu_frames_per_s']:13,.0f}")
    print()
    ik_main()


if __name__ == "__main__":
    main()
