"""Frame cost over adversarial tool trajectories (prints figures from one run; not a test).

Drives `Animator.animate` one frame per call (as live, both hands where the tool has two) over
seeded, deterministic tool trajectories a person on stage produces, for every tool:

- random_walk  the tool wanders a 3 x 3 x 2 m box around the person (x, y in [-1.5, 1.5] m, z in
               [0, 2] m) at ~1 m/s, its orientation turning slowly (~0.8 rad/s, a random walk);
- beyond_reach the tool 1.3-1.6 m from the chest, sweeping every direction (a spiral over the sphere);
- wrist_limits the tool in front at the work height, spun through every orientation (~3 rad/s);
- gimbal       the tool at shoulder height beside the body (shoulder abduction ~90 deg), rolling;
- behind_back  the tool behind the trunk, 0.2-0.6 m back, low to high;
- teleport     a new random point of the box (>= 2 m from the last) every 10th sample.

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
from toolpuppet.core.animator import Animator
from toolpuppet.core.motions import motion
from toolpuppet.core.rotations import quat_from_rotvec, quat_mul, quat_normalize

TOOLS = SHIPPED_TOOLS
FPS = 60.0
CHEST = np.array([0.0, 0.0, 1.35])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _turning(rng: np.random.Generator, n: int, rate: float, q0=None) -> np.ndarray:
    """Quaternions (n, 4) turning at about `rate` rad/s about a slowly wandering axis."""
    q = np.empty((n, 4))
    cur = quat_normalize(rng.normal(size=4)) if q0 is None else np.asarray(q0, float)
    axis = _unit(rng.normal(size=3))
    for i in range(n):
        axis = axis + 0.15 * rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        cur = quat_normalize(quat_mul(cur, quat_from_rotvec(axis * rate / FPS)))
        q[i] = cur
    return q


def random_walk(rng, n):
    lo, hi = np.array([-1.5, -1.5, 0.0]), np.array([1.5, 1.5, 2.0])
    pos = np.empty((n, 3))
    p = rng.uniform(lo, hi)
    v = _unit(rng.normal(size=3))
    for i in range(n):
        v = v + 0.08 * rng.normal(size=3)
        v /= np.linalg.norm(v)
        p = p + v / FPS                          # 1 m/s
        out = (p < lo) | (p > hi)
        v[out] = -v[out]                         # bounce off the box's walls
        p = np.clip(p, lo, hi)
        pos[i] = p
    return pos, _turning(rng, n, 0.8)


def beyond_reach(rng, n):
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n                        # a spiral over the whole sphere, pole to pole
    az = np.pi * (1.0 + 5.0 ** 0.5) * k / 40.0
    d = np.stack([np.sqrt(1 - z * z) * np.cos(az), np.sqrt(1 - z * z) * np.sin(az), z], 1)
    r = 1.3 + 0.3 * rng.uniform(size=(n, 1)).cumsum(0) % 0.3 / 0.3
    pos = CHEST + r * d
    pos[:, 2] = np.maximum(pos[:, 2], 0.0)
    return pos, _turning(rng, n, 0.5)


def wrist_limits(rng, n, profile):
    pos = np.broadcast_to(np.asarray(profile.work_target, float) * [0.6, 1.0, 1.0] + [0, 0, 0.1], (n, 3)).copy()
    pos[:, 2] = np.maximum(pos[:, 2], 0.9)
    return pos, _turning(rng, n, 3.0)


def gimbal(rng, n):
    t = np.arange(n) / FPS
    side = np.where((t // 4) % 2 == 0, -1.0, 1.0)   # right side, then left, every 4 s
    pos = np.stack([0.05 * np.sin(0.7 * t), side * (0.55 + 0.1 * np.sin(0.5 * t)), 1.38 + 0.04 * np.sin(1.1 * t)], 1)
    return pos, _turning(rng, n, 1.5)


def behind_back(rng, n):
    t = np.arange(n) / FPS
    pos = np.stack([-0.4 + 0.2 * np.sin(0.6 * t), 0.35 * np.sin(0.37 * t), 1.1 + 0.35 * np.sin(0.45 * t)], 1)
    return pos, _turning(rng, n, 0.8)


def teleport(rng, n):
    lo, hi = np.array([-1.5, -1.5, 0.0]), np.array([1.5, 1.5, 2.0])
    pos = np.empty((n, 3))
    p = rng.uniform(lo, hi)
    for i in range(n):
        if i % 10 == 0:
            while True:
                c = rng.uniform(lo, hi)
                if np.linalg.norm(c - p) >= 2.0:
                    p = c
                    break
        pos[i] = p
    quat = quat_normalize(rng.normal(size=(n // 10 + 1, 4))).repeat(10, 0)[:n]
    return pos, quat


TRAJECTORIES = ("random_walk", "beyond_reach", "wrist_limits", "gimbal", "behind_back", "teleport")


def trajectory(name: str, tool: str, n: int, profile) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pos (n, 3), quat (n, 4), t (n,)) of a named trajectory; seeded by tool and name."""
    rng = np.random.default_rng([TRAJECTORIES.index(name), TOOLS.index(tool) if tool in TOOLS else 99])
    if name == "wrist_limits":
        pos, quat = wrist_limits(rng, n, profile)
    else:
        pos, quat = globals()[name](rng, n)
    return pos, quat, np.arange(n) / FPS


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
