"""Blend parameters (METHOD.md step S104) from the hand or tool pose.

Each parameter measures one point of the frame — the wrists' midpoint S, the hands' midpoint, the
tool's contact point P or the tool origin — in one of two ways:

* ``axis``: (point − feet midpoint − origin) · axis. The drill's Z (height of S over the feet
  midpoint) is ``point = "wrist_mid", axis = [0, 0, 1]``; the rag's X and Z are the contact
  point's coordinates along the wall and up.
* ``target_distance``: the horizontal distance |(P − T)_xy| from the point to the work target T
  (the bat's L).

`scale` S = (s_x, s_y, s_z) measures for another body (an avatar, core/workspace.py): the value is
the one the profile's own body would see in the workspace scaled by S about the feet,
(S⁻¹(point − feet midpoint) − origin) · axis and |(P − T)_xy|/s_x, so posture maps tuned for the
profile's body keep their meaning.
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
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        # (S⁻¹(p − f) − o) · a = (p − f − S o) · (S⁻¹ a) for a diagonal S: it folds into the constants
        s = np.asarray(self.scale, dtype=float)
        object.__setattr__(self, "_axis_origin", (tuple((np.asarray(self.axis, dtype=float) / s).tolist()),
                                                  tuple((np.asarray(self.origin, dtype=float) * s).tolist())))
        object.__setattr__(self, "_inv_scale", 1.0 / float(s[0]))


def blend_parameter_components(xp, defs: tuple[BlendParam, ...], points: dict[str, tuple],
                               feet_mid: tuple, target: tuple) -> dict:
    """Every blend parameter by name, on components: points as (x, y, z) of floats (one frame) or arrays (N,);
    axis: (p − feet_mid − origin) · axis; target_distance: sqrt((p − T)_x² + (p − T)_y²)."""
    out = {}
    for d in defs:
        px, py, pz = points[d.point]
        if d.measure == "axis":
            (ax, ay, az), (ox, oy, oz) = d._axis_origin
            out[d.name] = (px - feet_mid[0] - ox) * ax + (py - feet_mid[1] - oy) * ay + (pz - feet_mid[2] - oz) * az
        else:
            dx, dy = px - target[0], py - target[1]
            out[d.name] = xp.sqrt(dx * dx + dy * dy) * d._inv_scale
    return out
