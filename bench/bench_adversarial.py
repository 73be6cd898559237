"""Frame cost over adversarial tool trajectories (prints figures from one run; not a test).

Drives `Animator.animate` one frame per call (as live, both hands where the tool has two) over
the seeded adversarial tool trajectories of core.adversarial (random walk, beyond reach in every
direction, the wrist's limits, the shoulder's gimbal, behind the back, teleports), for every tool.

Prints per tool and trajectory: one-frame p50, p99, max (us) and the share of frames over 1, 2 and
5 ms; then the batch (offline) throughput of the same trajectories, one `animate` call per whole
trajectory, against the built-in motion's batch throughput (the in-reach figure of bench.py).
A profile of one trajectory's one-frame calls with --profile TOOL:TRAJECTORY, of its one batch
`animate` call with --profile-batch TOOL:TRAJECTORY (sorted by own time: the hot functions).

    .venv/bin/python bench/bench_adversarial.py [--frames 1200] [--tools drill,bat] [--profile bat:random_walk]
        [--profile-batch drill:teleport]
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import os
import pstats
import tempfile
import time

import numpy as np

from toolpuppet.app.profiles import SHIPPED_TOOLS, load_profile
from toolpuppet.core import adversarial
from toolpuppet.core.animator import Animator
from toolpuppet.core.motions import motion

TOOLS = SHIPPED_TOOLS
FPS = adversarial.FPS
TRAJECTORIES = adversarial.TRAJECTORIES


def trajectory(name: str, tool: str, n: int, profile) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pos (n, 3), quat (n, 4), t (n,)) of a named trajectory (core.adversarial); seeded by tool and name."""
    return adversarial.trajectory(name, TOOLS.index(tool) if tool in TOOLS else 99, n, profile.work_target)


def frame_times(anim: Animator, pos, quat, t) -> tuple[np.ndarray, np.ndarray, float]:
    """Wall-clock and CPU seconds of each one-frame call (the CPU time leaves out the time the
    process was preempted, which on a shared machine dominates the wall-clock maximum), and the
    share of frames where a hand was out of reach."""
    anim.reset()
    gc.freeze()     # as the live loop does before its frames (app/live_loop.py LiveLoop.start)
    wall, cpu = np.empty(len(t)), np.empty(len(t))
    missed = 0
    for i in range(len(t)):
        c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
        pose = anim.animate(pos[i], quat[i], t[i])
        wall[i], cpu[i] = time.perf_counter_ns() - t0, time.thread_time_ns() - c0
        missed += not all(bool(r[0]) for r in pose.reachable.values())
    return wall * 1e-9, cpu * 1e-9, missed / len(t)


def batch_rate(anim: Animator, pos, quat, t, runs: int = 3) -> float:
    best = []
    for _ in range(runs):
        anim.reset()
        t0 = time.perf_counter()
        anim.animate(pos, quat, t)
        best.append(time.perf_counter() - t0)
    return len(t) / float(np.median(best))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=1200, help="frames per trajectory (default 1200, 20 s)")
    ap.add_argument("--tools", default=",".join(TOOLS))
    ap.add_argument("--trajectories", default=",".join(TRAJECTORIES))
    ap.add_argument("--no-batch", action="store_true", help="skip the batch throughput")
    ap.add_argument("--profile", metavar="TOOL:TRAJECTORY", help="profile one trajectory's one-frame calls")
    ap.add_argument("--profile-batch", metavar="TOOL:TRAJECTORY", help="profile one trajectory's batch animate call")
    args = ap.parse_args()
    tools, trajs = args.tools.split(","), args.trajectories.split(",")
    spec = args.profile or args.profile_batch
    if spec:
        tool, name = spec.split(":")
        prof = load_profile(tool)
        anim = Animator(prof)
        pos, quat, t = trajectory(name, tool, args.frames, prof)
        if args.profile:
            run, order = "frame_times(anim, pos, quat, t)", "cumulative"
        else:
            anim.animate(pos[:5], quat[:5], t[:5])      # warm caches
            anim.reset()
            run, order = "anim.animate(pos, quat, t)", "tottime"
        with tempfile.TemporaryDirectory() as tmp:
            out = os.path.join(tmp, "bench_adversarial.prof")
            cProfile.runctx(run, globals(), locals(), out)
            pstats.Stats(out).sort_stats(order).print_stats(25)
        return
    print(f"one frame per call, {args.frames} frames per trajectory at {FPS:g} Hz: wall-clock us and share of frames"
          " over 1/2/5 ms; the same frames' CPU time (us; the process's own, preemption left out)")
    print(f"  {'tool':7s} {'trajectory':13s} {'p50':>7s} {'p99':>7s} {'max':>7s} {'>1ms':>6s} {'>2ms':>6s} {'>5ms':>6s}"
          f" {'cpu p50':>8s} {'cpu p99':>8s} {'cpu max':>8s} {'unreach':>8s}")
    for tool in tools:
        prof = load_profile(tool)
        anim = Animator(prof)
        for name in trajs:
            pos, quat, t = trajectory(name, tool, args.frames, prof)
            anim.animate(pos[:5], quat[:5], t[:5])      # warm caches
            ft, ct, unreach = frame_times(anim, pos, quat, t)
            ft, ct = ft * 1e6, ct * 1e6
            p50, p99, mx = np.median(ft), np.percentile(ft, 99), ft.max()
            print(f"  {tool:7s} {name:13s} {p50:7.0f} {p99:7.0f} {mx:7.0f} {np.mean(ft > 1e3):6.1%} {np.mean(ft > 2e3):6.1%}"
                  f" {np.mean(ft > 5e3):6.1%} {np.median(ct):8.0f} {np.percentile(ct, 99):8.0f} {ct.max():8.0f}"
                  f" {unreach:8.0%}")
    if args.no_batch:
        return
    print()
    print("batch (offline): frames/s of one animate call per trajectory, and its ratio to the built-in motion's")
    print(f"  {'tool':7s} {'trajectory':13s} {'frames/s':>10s} {'/ in-reach':>10s}")
    for tool in tools:
        prof = load_profile(tool)
        anim = Animator(prof)
        n = max(args.frames, 1200)
        tb = np.arange(n) / FPS
        mp, mq = motion(prof.motions[0])(tb)
        anim.animate(mp[:10], mq[:10], tb[:10])
        base = batch_rate(anim, mp, mq, tb)
        print(f"  {tool:7s} {'(built-in)':13s} {base:10,.0f} {1.0:10.2f}")
        for name in trajs:
            pos, quat, t = trajectory(name, tool, args.frames, prof)
            r = batch_rate(anim, pos, quat, t, runs=1)
            print(f"  {tool:7s} {name:13s} {r:10,.0f} {r / base:10.2f}")


if __name__ == "__main__":
    main()
