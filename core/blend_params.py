"""Blend parameters (METHOD.md step S104) from the hand or tool pose.

Each parameter measures one point of the frame — the wrists' midpoint S, the hands' midpoint, the
tool's contact point P or the tool origin — in one of three ways:

* ``axis``: (point − feet midpoint − origin) · axis. The drill's Z (height of S over the feet
  midpoint) is ``point = "wrist_mid", axis = [0, 0, 1]``; the rag's X and Z are the contact
  point's coordinates along the wall and up.
* ``target_distance``: the horizontal distance |(P − T)_xy| from the point to the work target T
  (the patent's L for the bat: unsigned, so a follow-through reads as a second wind-up).
* ``swing_arc``: the signed L of a swing about an axis a through C = feet midpoint + origin: the
  arc length r · φ, r = |(T − C)⊥| and φ ∈ (−π, π] the angle about a from (T − C)⊥ to (p − C)⊥
  (⊥: the part in the plane normal to a), + counter-clockwise about a. Negative on the wind-up side
  of the target, zero at contact, positive through the follow-through, and continuous even where
  the swing misses T. About a vertical axis (a = +z: from the right, through T, to the left seen
  from above) it reads the point's bearing; about the forward axis (a = +x, C at the chest) it
  reads the hands' clock in the frontal plane, which keeps rising through a finish that wraps the
  hands over the lead shoulder, where their bearing about a vertical axis turns back (a golf
  finish puts the club behind the back, pointing at T's side again).

`scale` S = (s_x, s_y, s_z) measures for another body (an avatar, core/workspace.py): the value is
the one the profile's own body would see in the workspace scaled by S about the feet,
(S⁻¹(point − feet midpoint) − origin) · axis, |(P − T)_xy|/s_x and the arc /s_x, so posture maps tuned for the
profile's body keep their meaning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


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
        a = np.asarray(self.axis, dtype=float)
        object.__setattr__(self, "_unit_axis", tuple((a / max(float(np.linalg.norm(a)), 1e-300)).tolist()))


def swing_radius(d: BlendParam, target_from_feet) -> float:
    """r = |(T − C)⊥| of a swing_arc, from T less the feet midpoint (its arc is r times an angle)."""
    t = np.asarray(target_from_feet, dtype=float) - np.asarray(d._axis_origin[1])
    a = np.asarray(d._unit_axis)
    return float(np.linalg.norm(t - (t @ a) * a))


def blend_parameter_components(xp, defs: tuple[BlendParam, ...], points: dict[str, tuple],
                               feet_mid: tuple, target: tuple) -> dict:
    """Every blend parameter by name, on components: points as (x, y, z) of floats (one frame) or arrays (N,);
    axis: (p − feet_mid − origin) · axis; target_distance: sqrt((p − T)_x² + (p − T)_y²);
    swing_arc: r · atan2((p − C) · (a × t), (p − C) · t), t = (T − C)⊥ of length r."""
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
            ux, uy, uz = d._unit_axis
            _, (ox, oy, oz) = d._axis_origin
            cx, cy, cz = feet_mid[0] + ox, feet_mid[1] + oy, feet_mid[2] + oz
            tx, ty, tz = target[0] - cx, target[1] - cy, target[2] - cz
            k = tx * ux + ty * uy + tz * uz
            tx, ty, tz = tx - k * ux, ty - k * uy, tz - k * uz            # (T − C)⊥, length r
            vx, vy, vz = uy * tz - uz * ty, uz * tx - ux * tz, ux * ty - uy * tx    # a × t, length r
            qx, qy, qz = px - cx, py - cy, pz - cz
            phi = xp.atan2(qx * vx + qy * vy + qz * vz, qx * tx + qy * ty + qz * tz)
            out[d.name] = math.sqrt(tx * tx + ty * ty + tz * tz) * d._inv_scale * phi
    return out
