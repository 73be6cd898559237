"""Built-in tool motions: pure functions of time giving the tool pose (N, 3), (N, 4) in the world.

They stand in for a tracked tool in tests, the `sim://` source and the demo. Each is periodic
(`period` seconds) and smooth: positions and orientations are C¹ in time except at a hammer's
impact, where the head stops on the nail as a real one does.

Tool frames (the profiles' grips and contact points are given in them): origin at the handle's
butt or grip, +x along the handle toward the working end, +z the tool's up.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .rotations import look_rotation, matrix_to_quat


@dataclass(frozen=True)
class Motion:
    name: str
    tool: str
    period: float
    pose: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
    description: str

    def __call__(self, t) -> tuple[np.ndarray, np.ndarray]:
        return self.pose(np.atleast_1d(np.asarray(t, dtype=float)))


def _smoothstep(u: np.ndarray) -> np.ndarray:
    """C¹ ease 0→1 on [0, 1] (clamped outside)."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _smootherstep(u: np.ndarray) -> np.ndarray:
    """C² ease 0→1 on [0, 1] (clamped outside): zero velocity and acceleration at both ends."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (u * (6.0 * u - 15.0) + 10.0)


def _segments(t: np.ndarray, period: float, knots: np.ndarray, values: np.ndarray, ease=_smoothstep) -> np.ndarray:
    """Piecewise `ease` (smoothstep) through (knot time, value) pairs over one period, looping.

    `knots` (K,) rise from 0 to `period`; `values` (K, D) with values[-1] == values[0] for a loop.
    Each segment eases in and out, so the velocity is zero at every knot (no pops).
    """
    u = np.mod(t, period)
    i = np.clip(np.searchsorted(knots, u, side="right") - 1, 0, len(knots) - 2)
    w = ease((u - knots[i]) / (knots[i + 1] - knots[i]))[:, None]
    return values[i] * (1.0 - w) + values[i + 1] * w


def _pitch_yaw_rotation(pitch: np.ndarray, yaw: np.ndarray, roll: np.ndarray | float = 0.0) -> np.ndarray:
    """Tool rotation: +x pointing at (yaw about world z, then pitch up), rolled about itself."""
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    forward = np.stack([cp * cy, cp * sy, sp], axis=-1)
    up = np.stack([-sp * cy, -sp * sy, cp], axis=-1)
    roll = np.broadcast_to(np.asarray(roll, dtype=float), pitch.shape)
    left = np.cross(up, forward)
    up = np.cos(roll)[:, None] * up - np.sin(roll)[:, None] * left
    return look_rotation(forward, up)


# --- drill: holes drilled into a wall in front, at several heights -------------------------------
DRILL_WALL_X = 0.57
DRILL_HOLES_Z = np.array([1.25, 1.10, 0.95, 0.80, 0.95, 1.10])
DRILL_TIP = np.array([0.26, 0.0, 0.09])  # bit tip in the drill frame (origin at the pistol grip)


def _drill(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    per_hole = 2.0
    period = per_hole * len(DRILL_HOLES_Z)
    # Within a hole: approach 0.5 s, push the bit 4 cm in over 0.8 s, back out 0.4 s, move 0.3 s.
    k = np.array([0.0, 0.5, 1.3, 1.7, 2.0])
    depth = np.array([[0.10], [0.0], [-0.04], [0.10], [0.10]])
    u = np.mod(t, period)
    hole = (u // per_hole).astype(int)
    local = u - hole * per_hole
    d = _segments(local, per_hole, k, depth)[:, 0]
    z_here = DRILL_HOLES_Z[hole]
    z_next = DRILL_HOLES_Z[(hole + 1) % len(DRILL_HOLES_Z)]
    move = _smoothstep((local - 1.7) / 0.3)
    z = z_here + (z_next - z_here) * move
    y = np.full_like(z, -0.12)
    tip = np.stack([DRILL_WALL_X + d, y, z], axis=-1)
    rot = _pitch_yaw_rotation(np.zeros_like(t), np.zeros_like(t))
    pos = tip - rot @ DRILL_TIP
    return pos, matrix_to_quat(rot)


# --- hammer: strikes on nails at three heights ----------------------------------------------------
HAMMER_NAILS = np.array([[0.64, -0.20, 1.00], [0.64, -0.18, 0.88], [0.64, -0.22, 1.12]])
HAMMER_FACE = np.array([0.30, 0.0, -0.03])    # striking face in the hammer frame
# The stroke pivots about the elbow: where the forearm of a hand in the hammer's grip ends.
HAMMER_PIVOT = np.array([-0.235, 0.0, 0.158])


def _hammer(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    strike, per_nail = 1.1, 3
    period = strike * per_nail * len(HAMMER_NAILS)
    u = np.mod(t, period)
    n = (u // (strike * per_nail)).astype(int)
    phase = np.mod(u, strike) / strike
    # Raise the head 0→32° over 70 % of the stroke (eased), then swing down onto the nail.
    up = np.where(phase < 0.7, np.sin(0.5 * np.pi * phase / 0.7) ** 2,
                  np.cos(0.5 * np.pi * (phase - 0.7) / 0.3) ** 2)
    rot = _pitch_yaw_rotation(np.radians(32.0) * up, np.zeros_like(t))
    # Move to the next nail during the lift of its first stroke.
    first = np.mod(u, strike * per_nail) < strike * 0.7
    w = np.where(first, _smoothstep(phase / 0.7), 1.0)[:, None]
    nail = HAMMER_NAILS[(n - 1) % len(HAMMER_NAILS)] * (1 - w) + HAMMER_NAILS[n] * w
    pivot = nail - (HAMMER_FACE - HAMMER_PIVOT)
    pos = pivot - rot @ HAMMER_PIVOT
    return pos, matrix_to_quat(rot)


# --- bat: swung at a target point T in front ------------------------------------------------------
BAT_CENTRE = np.array([0.05, 0.0, 1.08])  # the swing's axis (through the chest)


def _bat(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    period = 3.0
    # Yaw of the swing about the body axis: wind up to the right, swing through T, recover.
    k = np.array([0.0, 1.3, 1.75, 1.95, 3.0])
    yaw = np.radians(np.array([[-10.0], [-40.0], [8.0], [22.0], [-10.0]]))
    psi = _segments(t, period, k, yaw)[:, 0]
    lag = np.radians(np.array([[10.0], [25.0], [0.0], [-8.0], [10.0]]))
    lag = _segments(t, period, k, lag)[:, 0]
    pitch = np.full_like(psi, np.radians(-8.0))
    rot = _pitch_yaw_rotation(pitch, psi + lag)
    hands_r = 0.27
    knob = BAT_CENTRE + hands_r * np.stack([np.cos(psi), np.sin(psi), np.zeros_like(psi)], -1)
    knob[:, 2] += -0.10 * np.cos(psi)
    return knob, matrix_to_quat(rot)


# --- rag: wiping a wall with the feet fixed --------------------------------------------------------
RAG_WALL_X = 0.52
RAG_PATCH = (-0.12, 1.42)     # the patch's centre on the wall (y, z): in front of the chest, at shoulder height


def _rag(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # Small wiping circles (0.7 Hz) carried slowly across a patch of wall from the right shoulder's
    # line to the body's left, chest to head high, where a person washing a window wipes (the CMU
    # washer's hands: 1.35–1.7 m). Lower, the palm cannot stay on the wall within the wrist's limits.
    w = 2 * np.pi
    y = RAG_PATCH[0] + 0.16 * np.sin(w * t / 8.0) + 0.06 * np.cos(w * 0.7 * t)
    z = RAG_PATCH[1] + 0.09 * np.sin(w * t / 12.0) + 0.06 * np.sin(w * 0.7 * t)
    pos = np.stack([np.full_like(t, RAG_WALL_X), y, z], axis=-1)
    # The rag lies flat on the wall (x into the wall, z up); the hand turns it a little with each
    # circle and leans its fingers toward the side it reaches to (1.5 rad per m along the wall), as
    # a wiping wrist does: the wrist's deviation stays off its limits.
    roll = np.radians(4.0) * np.sin(w * 0.7 * t) - 1.5 * (y - RAG_PATCH[0])
    rot = _pitch_yaw_rotation(np.zeros_like(t), np.zeros_like(t), roll)
    return pos, matrix_to_quat(rot)


# --- broom: push strokes along the floor in front ---------------------------------------------------
BROOM_LENGTH = 1.35
BROOM_STROKE = 1.2                                  # s per push and return (the CMU sweeper's: 0.95 s)
# The handle's top pulled back and pushed forward, as the CMU sweeper pushes (calibration/broom.toml's
# actor): the hands' midpoint 0.16-0.33 m ahead of the feet (R; his −0.01-0.35 m), the lower hand
# 0.86-0.94 m high (his hands 0.75-1.0 m), the head 0.72-1.02 m ahead on the floor. Pulled back
# further, with the hands beside the hips, the top hand's grip turns out of its arm's reach (20-30°
# off at R 0.01-0.1) and its elbow jumps: the clip's hands there hold no handle of this broom's.
# The top pulled back 1.20 m high (at 1.16 m the cold batch IK searches the top arm's limits finely
# on more frames: 14 % more instructions a batch frame than the old side-to-side sweep, now 3 %).
BROOM_TOP_BACK = np.array([0.05, 0.03, 1.20])
BROOM_TOP_PUSHED = np.array([0.20, -0.02, 1.10])
BROOM_HEAD_LIFT = 0.04                              # m the head clears the floor on the way back


def _broom(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    phase = 2 * np.pi * t / BROOM_STROKE
    u = 0.5 - 0.5 * np.cos(phase)                   # 0 pulled back, 1 pushed
    top = BROOM_TOP_BACK + u[:, None] * (BROOM_TOP_PUSHED - BROOM_TOP_BACK)
    # the head on the floor ahead of the top, a handle's length away, lifted on the return
    head_y = 0.05 * np.sin(0.5 * phase)
    head_z = 0.03 + BROOM_HEAD_LIFT * np.maximum(0.0, -np.sin(phase)) ** 2
    ahead = np.sqrt(BROOM_LENGTH**2 - (head_y - top[:, 1]) ** 2 - (head_z - top[:, 2]) ** 2)
    head = np.stack([top[:, 0] + ahead, head_y, head_z], -1)
    d = (head - top) / BROOM_LENGTH
    rot = look_rotation(d, np.broadcast_to([0.0, 0.0, 1.0], d.shape))
    return top, matrix_to_quat(rot)


# --- spade: digging in front: thrust down, lift, toss to the left ----------------------------------
SPADE_LENGTH = 1.40
# (time s, the handle's top x y z, a point the shaft points at x y z, roll about the shaft deg), one
# loop: the hands where the CMU digger's trunk, as calibration/spade.toml maps it, lets them reach.
# The thrust and the lift take their time (1.6 s, 1.4 s): the trunk bends ~40 deg as the blade goes
# down, and a quicker bend would jerk the head and the elbows more than the IK-only arms jerk. The
# blade stops 0.35 m over the ground: a smaller body (the 1.3 m test avatar) sees that as deeper and
# bends further, and lower its shoulder comes down onto the D-grip, out of the hand's reach.
SPADE_KEYS = np.array([
    [0.0, 0.164, -0.261, 1.091, 1.160, 0.389, 0.990, -20.0],    # the blade raised in front, above the sink
    [1.6, 0.381, -0.292, 1.018, 0.666, 0.418, 0.604, -21.3],    # thrust down, the blade 0.35 m over the ground
    [3.0, 0.279, -0.317, 0.992, 1.212, 0.481, 0.859, -15.2],    # levered and lifted with its load
    [3.7, 0.164, -0.362, 1.092, 0.986, 0.449, 1.034, -28.9],    # tossed to the left
    [4.4, 0.164, -0.261, 1.091, 1.160, 0.389, 0.990, -20.0],
])


def _spade(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = _segments(t, SPADE_KEYS[-1, 0], SPADE_KEYS[:, 0], SPADE_KEYS[:, 1:], _smootherstep)
    top, d = v[:, 0:3], v[:, 3:6] - v[:, 0:3]
    pitch = np.arcsin(d[:, 2] / np.linalg.norm(d, axis=-1))
    return top, matrix_to_quat(_pitch_yaw_rotation(pitch, np.arctan2(d[:, 1], d[:, 0]), np.radians(v[:, 6])))


# --- axe: chops onto a low block beside the right foot -------------------------------------------
# Keyframes of the CMU 79_01 chopper's axe (knob position, quaternion x y z w) every 0.1 s from the
# axe resting on the block to the handle raised beside his right shoulder (frames 27-39 of the shipped
# clip imported for calibration/axe.toml, all in the part its posture fit uses).
AXE_KEYS = np.array([
    [0.343, -0.275, 1.030, 0.5467, -0.5453, -0.5586, -0.3028],
    [0.278, -0.286, 1.063, 0.5351, -0.6546, -0.4199, -0.3299],
    [0.228, -0.269, 1.123, 0.5366, -0.7626, -0.2120, -0.2924],
    [0.199, -0.237, 1.210, 0.4990, -0.8302, -0.0063, -0.2484],
    [0.190, -0.188, 1.318, 0.4690, -0.8329, 0.1832, -0.2297],
])


def _catmull_rom(keys: np.ndarray, s: np.ndarray) -> np.ndarray:
    """C¹ curve through the rows of `keys` at s = 0, 1, …, K−1 (ends held: zero slope there)."""
    k = len(keys)
    i = np.clip(np.floor(s).astype(int), 0, k - 2)
    u = (s - i)[:, None]
    p0, p1, p2, p3 = (keys[np.clip(i + d, 0, k - 1)] for d in (-1, 0, 1, 2))
    m1 = np.where((i == 0)[:, None], 0.0, 0.5 * (p2 - p0))
    m2 = np.where((i == k - 2)[:, None], 0.0, 0.5 * (p3 - p1))
    h = (2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, u**3 - u**2)
    return h[0] * p1 + h[1] * m1 + h[2] * p2 + h[3] * m2


def _axe(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    period = 2.4
    # s runs along the keyframes: the lift 1.0 s, a 0.2 s hold at the top, the strike back down the
    # same arc in 0.5 s, 0.7 s with the blade in the block.
    k = np.array([0.0, 1.0, 1.2, 1.7, 2.4])
    top = len(AXE_KEYS) - 1.0
    s = _segments(t, period, k, np.array([[0.0], [top], [top], [0.0], [0.0]]))[:, 0]
    pose = _catmull_rom(AXE_KEYS, s)
    quat = pose[:, 3:] / np.linalg.norm(pose[:, 3:], axis=-1, keepdims=True)
    return pose[:, :3], quat


MOTIONS: dict[str, Motion] = {
    m.name: m
    for m in (
        Motion("drill_push", "drill", 12.0, _drill, "holes drilled into a wall at six heights, 0.55–1.45 m"),
        Motion("hammer_strikes", "hammer", 9.9, _hammer, "three strikes on each of three nails at 0.8–1.15 m"),
        Motion("bat_swing", "bat", 3.0, _bat, "wind-up, swing through the target T, recovery"),
        Motion("rag_wipe", "rag", 24.0, _rag, "wiping circles carried across a wall, feet fixed"),
        Motion("broom_sweep", "broom", 2 * BROOM_STROKE, _broom, "push strokes along the floor in front"),
        Motion("spade_dig", "spade", 4.4, _spade, "thrust down, lever and lift, toss to the left"),
        Motion("axe_chop", "axe", 2.4, _axe, "lift beside the right shoulder, strike down onto a low block, hold"),
    )
}


def motion(name: str) -> Motion:
    """A built-in motion by its name (`drill_push`) or by its tool's name (`drill`)."""
    if name in MOTIONS:
        return MOTIONS[name]
    for m in MOTIONS.values():
        if m.tool == name:
            return m
    raise KeyError(f"unknown motion {name!r}; motions are {', '.join(MOTIONS)} "
                   f"(or a tool: {', '.join(sorted({m.tool for m in MOTIONS.values()}))})")
