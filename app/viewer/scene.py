"""What a frame shows and where the view stands: `SceneFrame` (the pose, ghost, trail and toggles
of one frame), the work surface a tool acts on, the default view's azimuth and pitch per tool
kind, the points it keeps in frame, and where the ghost stands beside the avatar.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

GHOST_BESIDE_M = 1.1                         # the ghost "beside" the avatar: this far along ±Y
# Default view azimuth per tool kind (from +X toward +Y). Tools on a wall facing the person (normal
# −X) are seen from behind the person's right shoulder, on the wall's lit side; the others from the
# front right.
VIEW_YAW_DEG = {"drill": -128.0, "rag": -128.0}
VIEW_YAW_DEFAULT_DEG = -58.0
VIEW_PITCH_DEG = 12.0


def work_surface(kind: str, target) -> np.ndarray | None:
    """The surface the tool acts on, from its kind (no profile key): (4, 3) quad corners, wound
    counter-clockwise seen from the person, or None.

    drill, rag: the wall, the vertical plane through T facing the person (normal −X), 3.2 m wide
    (wide enough for the ghost beside the avatar too) and 2.4 m high (a room's), standing on the floor (the
    rag's cloth is a few mm thick: its wall sits that much behind T). hammer, bat, broom: none
    (the broom's surface is the floor).
    """
    if target is None or kind not in ("drill", "rag"):
        return None
    t = np.asarray(target, float)
    x = t[0] + (0.006 if kind == "rag" else 0.0)
    y0, y1, z1 = t[1] - 1.6, t[1] + 1.6, 2.4
    # Seen from −X, +Y is to the left: (y1, 0) → (y0, 0) → (y0, z1) → (y1, z1) runs counter-clockwise.
    return np.array([[x, y1, 0.0], [x, y0, 0.0], [x, y0, z1], [x, y1, z1]])


def view_bounds(profile, *, ghost_offset=None) -> np.ndarray:
    """Points the default view keeps in frame: the standing figure's box, the tool's reach around T
    and a patch of the work surface (and the ghost's box when it stands beside)."""
    body = np.array([[x, y, z] for x in (-0.30, 0.45) for y in (-0.42, 0.42) for z in (0.0, 1.80)])
    pts = [body]
    if ghost_offset is not None:
        pts.append(body + np.asarray(ghost_offset, float))
    t = getattr(profile, "work_target", None)
    if t is not None:
        t = np.asarray(t, float)
        reach = float(np.clip(0.3 * getattr(profile.tool, "length", 0.3), 0.15, 0.45))
        box = np.array([[dx, dy, dz] for dx in (-reach, reach) for dy in (-reach, reach) for dz in (-0.2, 0.2)])
        pts.append(np.maximum(t + box, [-np.inf, -np.inf, 0.0]))
    return np.vstack(pts)


def ghost_offset_for(kind: str) -> np.ndarray:
    """The offset of the ghost beside the avatar: along ±Y (along the wall for the wall tools),
    away from the default view's eye (at azimuth yaw its Y side is sign(sin yaw)), so the live
    avatar and its contact point stay in front of the ghost."""
    yaw = np.radians(VIEW_YAW_DEG.get(kind, VIEW_YAW_DEFAULT_DEG))
    return np.array([0.0, -GHOST_BESIDE_M * np.sign(np.sin(yaw)), 0.0])


@dataclass
class SceneFrame:
    """What one frame shows: frame `index` of `pose` (a core BodyPose), optionally a ghost pose."""

    pose: object
    index: int = -1
    ghost: object | None = None
    ghost_index: int = -1
    trail: np.ndarray | None = None            # (N, 3) contact-point history, oldest first
    show_skeleton: bool = False
    show_ghost: bool = True
    show_target: bool = True
    ghost_offset: np.ndarray | None = None     # shift of the ghost (None: drawn over the avatar)
    work_target: np.ndarray | None = None
    extra: dict = field(default_factory=dict)
