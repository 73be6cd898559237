"""Blend parameters (METHOD.md step S104) from the hand or tool pose.

Each parameter measures one point of the frame — the wrists' midpoint S, the hands' midpoint, the
tool's contact point P or the tool origin — in one of three ways:

* ``axis``: (point − feet midpoint − origin) · axis. The drill's Z (height of S over the feet
  midpoint) is ``point = "wrist_mid", axis = [0, 0, 1]``; the rag's X and Z are the contact
  point's coordinates along the wall and up.
* ``target_distance``: the horizontal distance |(P − T)_xy| from the point to the work target T
  (the patent's L for the bat: unsigned, so a follow-through reads as a second wind-up).
* ``swing_arc``: the signed L of a swing about a vertical axis through C = feet midpoint + origin:
  the arc length |(T − C)_xy| · φ, φ the angle from T's bearing to the point's about C, wrapped to
  (−π, π] and + in the swing's direction (counter-clockwise seen from above for axis +z, clockwise
  for −z). Negative on the wind-up side of the target, zero at contact, positive through the
  follow-through, and continuous even where the swing misses T.

`scale` S = (s_x, s_y, s_z) measures for another body (an avatar, core/workspace.py): the value is
the one the profile's own body would see in the workspace scaled by S about the feet,
(S⁻¹(point − feet midpoint) − origin) · axis, |(P − T)_xy|/s_x and the arc /s_x, so posture maps tuned for the
profile's body keep their meaning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .rotations import FloatOps

POINTS = ("wrist_mid", "hand_mid", "contact", "tool")
MEASURES = ("axis", "target_distance", "swing_arc")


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
    axis: (p − feet_mid − origin) · axis; target_distance: sqrt((p − T)_x² + (p − T)_y²);
    swing_arc: ±|(T − C)_xy| · wrap(atan2(p − C) − atan2(T − C))."""
    out = {}
    for d in defs:
        px, py, pz = points[d.point]
        if d.measure == "axis":
            (ax, ay, az), (ox, oy, oz) = d._axis_origin
            out[d.name] = (px - feet_mid[0] - ox) * ax + (py - feet_mid[1] - oy) * ay + (pz - feet_mid[2] - oz) * az
        elif d.measure == "target_distance":
            dx, dy = px - target[0], py - target[1]
            out[d.name] = xp.sqrt(dx * dx + dy * dy) * d._inv_scale
        else:
            (_, _, az), (ox, oy, _) = d._axis_origin
            cx, cy = feet_mid[0] + ox, feet_mid[1] + oy
            tx, ty = target[0] - cx, target[1] - cy
            phi = xp.atan2(py - cy, px - cx) - math.atan2(ty, tx)
            phi = (phi + math.pi) % (2.0 * math.pi) - math.pi if xp is FloatOps else np.mod(phi + np.pi, 2.0 * np.pi) - np.pi
            out[d.name] = math.copysign(math.hypot(tx, ty) * d._inv_scale, az) * phi
    return out
