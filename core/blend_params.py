"""Blend parameters (METHOD.md step S104) from the hand or tool pose.

Each parameter measures one point of the frame — the wrists' midpoint S, the hands' midpoint, the
tool's contact point P or the tool origin — in one of two ways:

* ``axis``: (point − feet midpoint − origin) · axis. The drill's Z (height of S over the feet
  midpoint) is ``point = "wrist_mid", axis = [0, 0, 1]``; the rag's X and Z are the contact
  point's coordinates along the wall and up.
* ``target_distance``: the horizontal distance |(P − T)_xy| from the point to the work target T
  (the bat's L).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

POINTS = ("wrist_mid", "hand_mid", "contact", "tool")


@dataclass(frozen=True)
class BlendParam:
    name: str
    point: str
    measure: str
    axis: np.ndarray
    origin: np.ndarray


def blend_points(wrists: np.ndarray, hands: np.ndarray, contact: np.ndarray,
                 tool: np.ndarray) -> dict[str, np.ndarray]:
    """The measurable points (N, 3): `wrists` and `hands` are (N, H, 3) over the gripping hands."""
    return {
        "wrist_mid": wrists.mean(axis=1),
        "hand_mid": hands.mean(axis=1),
        "contact": contact,
        "tool": tool,
    }


def blend_parameters(defs: tuple[BlendParam, ...], points: dict[str, np.ndarray],
                     feet_mid: np.ndarray, target: np.ndarray) -> dict[str, np.ndarray]:
    """Every blend parameter (N,) by name."""
    out = {}
    for d in defs:
        p = points[d.point]
        if d.measure == "axis":
            out[d.name] = (p - feet_mid - d.origin) @ d.axis
        else:
            out[d.name] = np.linalg.norm((p - target)[..., :2], axis=-1)
    return out
