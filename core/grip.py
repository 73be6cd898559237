"""Grip offsets: tool pose → hand pose(s) (METHOD.md step S102).

A grip is the hand's pose in the tool frame, (p_g, R_g). With the tool at (p_t, R_t) in the world,
the hand is at p_h = p_t + R_t p_g, R_h = R_t R_g. Two-handed tools have one grip per hand.

A sliding grip (`slide = [a, b]` in a profile) lets its hand move along the handle, the tool frame's
x axis: at slide s ∈ [a, b] (m from `position`) the hand is at p_t + R_t (p_g + s x̂), its rotation
unchanged. Real hands do so: an axe's top hand runs down to the knob through the chop, a spade's and
a broom's lower hand slides. The slide is a posture output the profile's map drives
(`SLIDE_OUTPUTS`), so the live frame knows it from the tool pose alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rotations import quat_mul, quat_rotate


@dataclass(frozen=True)
class Grip:
    """The hand's pose in the tool frame: position (3,) m and quaternion (4,) x, y, z, w."""

    position: np.ndarray
    rotation: np.ndarray
    slide: tuple[float, float] | None = None   # m along the tool's x axis from `position`; None: rigid


SLIDE_OUTPUTS = {"left": "grip_slide_l", "right": "grip_slide_r"}
"""The posture outputs that drive each hand's slide along the handle (m)."""


def clamp_slide(s, lo: float, hi: float):
    """A slide (float or array) clamped to its grip's range."""
    if isinstance(s, float):
        return lo if s < lo else (hi if s > hi else s)
    return np.clip(s, lo, hi)


def hand_pose(tool_pos: np.ndarray, tool_quat: np.ndarray, grip: Grip,
              slide: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """World hand position (N, 3) and quaternion (N, 4) for tool poses (N, 3), (N, 4), the hand
    `slide` (N,) m along the handle from the grip's position."""
    point = grip.position + np.multiply.outer(slide, np.array([1.0, 0.0, 0.0]))
    return tool_point(tool_pos, tool_quat, point), quat_mul(tool_quat, grip.rotation)


def tool_point(tool_pos: np.ndarray, tool_quat: np.ndarray, point: np.ndarray) -> np.ndarray:
    """World position (N, 3) of a point given in the tool frame (e.g. the contact point)."""
    return tool_pos + quat_rotate(tool_quat, point)
