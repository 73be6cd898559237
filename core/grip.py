"""Grip offsets: tool pose → hand pose(s) (METHOD.md step S102).

A grip is the hand's pose in the tool frame, (p_g, R_g). With the tool at (p_t, R_t) in the world,
the hand is at p_h = p_t + R_t p_g, R_h = R_t R_g. Two-handed tools have one grip per hand.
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


def hand_pose(tool_pos: np.ndarray, tool_quat: np.ndarray, grip: Grip) -> tuple[np.ndarray, np.ndarray]:
    """World hand position (N, 3) and quaternion (N, 4) for tool poses (N, 3), (N, 4)."""
    return tool_point(tool_pos, tool_quat, grip.position), quat_mul(tool_quat, grip.rotation)


def tool_point(tool_pos: np.ndarray, tool_quat: np.ndarray, point: np.ndarray) -> np.ndarray:
    """World position (N, 3) of a point given in the tool frame (e.g. the contact point)."""
    return tool_pos + quat_rotate(tool_quat, point)
