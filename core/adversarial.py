"""Adversarial tool trajectories: seeded, deterministic tool paths a person on stage produces that
leave the built-in motions' comfortable reach (issue #12), for the benches and the tests.

- random_walk  the tool wanders a 3 x 3 x 2 m box around the person (x, y in [-1.5, 1.5] m, z in
               [0, 2] m) at ~1 m/s, its orientation turning slowly (~0.8 rad/s, a random walk);
- beyond_reach the tool 1.3-1.6 m from the chest, sweeping every direction (a spiral over the sphere);
- wrist_limits the tool in front at the work height, spun through every orientation (~3 rad/s);
- gimbal       the tool at shoulder height beside the body (shoulder abduction ~90 deg), rolling;
- behind_back  the tool behind the trunk, 0.2-0.6 m back, low to high;
- teleport     a new random point of the box (>= 2 m from the last) every 10th sample.
"""

from __future__ import annotations

import numpy as np

from .rotations import quat_from_rotvec, quat_mul, quat_normalize

FPS = 60.0
CHEST = np.array([0.0, 0.0, 1.35])
BOX = (np.array([-1.5, -1.5, 0.0]), np.array([1.5, 1.5, 2.0]))
TRAJECTORIES = ("random_walk", "beyond_reach", "wrist_limits", "gimbal", "behind_back", "teleport")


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


def random_walk(rng, n, work_target=None):
    lo, hi = BOX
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


def beyond_reach(rng, n, work_target=None):
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n                        # a spiral over the whole sphere, pole to pole
    az = np.pi * (1.0 + 5.0 ** 0.5) * k / 40.0
    d = np.stack([np.sqrt(1 - z * z) * np.cos(az), np.sqrt(1 - z * z) * np.sin(az), z], 1)
    r = 1.3 + 0.3 * rng.uniform(size=(n, 1)).cumsum(0) % 0.3 / 0.3
    pos = CHEST + r * d
    pos[:, 2] = np.maximum(pos[:, 2], 0.0)
    return pos, _turning(rng, n, 0.5)


def wrist_limits(rng, n, work_target):
    pos = np.broadcast_to(np.asarray(work_target, float) * [0.6, 1.0, 1.0] + [0, 0, 0.1], (n, 3)).copy()
    pos[:, 2] = np.maximum(pos[:, 2], 0.9)
    return pos, _turning(rng, n, 3.0)


def gimbal(rng, n, work_target=None):
    t = np.arange(n) / FPS
    side = np.where((t // 4) % 2 == 0, -1.0, 1.0)   # right side, then left, every 4 s
    pos = np.stack([0.05 * np.sin(0.7 * t), side * (0.55 + 0.1 * np.sin(0.5 * t)), 1.38 + 0.04 * np.sin(1.1 * t)], 1)
    return pos, _turning(rng, n, 1.5)


def behind_back(rng, n, work_target=None):
    t = np.arange(n) / FPS
    pos = np.stack([-0.4 + 0.2 * np.sin(0.6 * t), 0.35 * np.sin(0.37 * t), 1.1 + 0.35 * np.sin(0.45 * t)], 1)
    return pos, _turning(rng, n, 0.8)


def teleport(rng, n, work_target=None):
    lo, hi = BOX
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


def trajectory(name: str, seed: int, n: int, work_target) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pos (n, 3), quat (n, 4), t (n,)) of a named trajectory at `FPS`, seeded by the trajectory and
    `seed`; `work_target` (3) is the profile's work height (where wrist_limits spins the tool)."""
    if name not in TRAJECTORIES:
        raise ValueError(f"unknown trajectory {name!r}; one of {', '.join(TRAJECTORIES)}")
    rng = np.random.default_rng([TRAJECTORIES.index(name), seed])
    pos, quat = globals()[name](rng, n, work_target)
    return pos, quat, np.arange(n) / FPS
