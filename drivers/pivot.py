"""From an IMU's orientation to a tool pose: mounting rotation + the tool's pivot model.

An orientation-only sensor on a tool gives no position. The method's tools swing about a reference
point (METHOD.md S101: a hammer about the elbow, a bat about the chest, a broom about the top hand),
so the pose is completed by a pivot: a world point P that the tool frame's point p passes through.

    R_tool = Rz(heading) · R_imu · R_mount⁻¹        q_tool = q_heading ⊗ q_imu ⊗ q_mount*
    x_tool = P − R_tool · p

R_imu is the sensor frame in the sensor's reference frame (gravity-aligned Z up; heading arbitrary,
e.g. the BNO08x's heading at reset), R_mount the sensor frame expressed in the tool frame (how the
IMU is glued on), `heading` the yaw of the sensor's reference frame in the world.

ToolProfile has no IMU fields yet, so `PivotModel` carries them with defaults per tool kind
(`DEFAULT_PIVOTS`); a profile's ``extras["imu"]`` table, or URI options, override them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from toolpuppet.core import motions as _m
from toolpuppet.core.rotations import (IDENTITY_QUAT, quat_conj, quat_from_axis_angle, quat_mul,
                                       quat_normalize, quat_rotate)

_X, _Y, _Z = np.eye(3)


def euler_zyx_quat(roll_deg, pitch_deg, yaw_deg) -> np.ndarray:
    """q = Rz(yaw)·Ry(pitch)·Rx(roll) (yaw first, then pitch, then roll about the moved axes)."""
    r, p, y = (np.radians(np.asarray(a, dtype=float)) for a in (roll_deg, pitch_deg, yaw_deg))
    return quat_mul(quat_from_axis_angle(_Z, y), quat_mul(quat_from_axis_angle(_Y, p), quat_from_axis_angle(_X, r)))


@dataclass(frozen=True)
class PivotModel:
    """How an IMU on the tool becomes a tool pose (metres, world frame; quaternion x, y, z, w)."""

    pivot_world: np.ndarray = field(default_factory=lambda: np.array([0.4, 0.0, 1.0]))
    pivot_in_tool: np.ndarray = field(default_factory=lambda: np.zeros(3))
    mount_quat: np.ndarray = field(default_factory=lambda: IDENTITY_QUAT.copy())
    heading_deg: float = 0.0

    def tool_pose(self, imu_quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool position (…, 3) and orientation (…, 4) from IMU orientations (…, 4)."""
        qh = quat_from_axis_angle(_Z, np.radians(self.heading_deg))
        q = quat_normalize(quat_mul(qh, quat_mul(imu_quat, quat_conj(self.mount_quat))))
        pos = self.pivot_world - quat_rotate(q, np.broadcast_to(self.pivot_in_tool, q.shape[:-1] + (3,)))
        return pos, q

    def as_dict(self) -> dict:
        return {"pivot_world": [float(v) for v in self.pivot_world],
                "pivot_in_tool": [float(v) for v in self.pivot_in_tool],
                "mount_quat": [float(v) for v in self.mount_quat], "heading_deg": float(self.heading_deg)}

    @classmethod
    def from_dict(cls, d: dict) -> "PivotModel":
        base = cls()
        def vec(key, n, default):
            v = d.get(key, default)
            a = np.asarray(v, dtype=float)
            if a.shape != (n,) or not np.all(np.isfinite(a)):
                raise ValueError(f"pivot {key} must be {n} finite numbers, not {v!r}")
            return a
        mount = vec("mount_quat", 4, base.mount_quat)
        if "mount_rpy_deg" in d:
            r, p, y = vec("mount_rpy_deg", 3, [0, 0, 0])
            mount = euler_zyx_quat(r, p, y)
        return cls(vec("pivot_world", 3, base.pivot_world), vec("pivot_in_tool", 3, base.pivot_in_tool),
                   quat_normalize(mount), float(d.get("heading_deg", base.heading_deg)))


def _hammer_pivot() -> PivotModel:
    # The hammer motion strokes about the elbow: P = nail − (face − pivot), p = HAMMER_PIVOT.
    return PivotModel(_m.HAMMER_NAILS[0] - (_m.HAMMER_FACE - _m.HAMMER_PIVOT), _m.HAMMER_PIVOT.copy())


DEFAULT_PIVOTS: dict[str, PivotModel] = {
    "hammer": _hammer_pivot(),
    "bat": PivotModel(_m.BAT_CENTRE - np.array([0.0, 0.0, 0.10]), np.array([-0.30, 0.0, 0.0])),
    "drill": PivotModel(np.array([_m.DRILL_WALL_X + 0.10, -0.12, 1.45]) - _m.DRILL_TIP, np.zeros(3)),
    "rag": PivotModel(np.array([_m.RAG_WALL_X, -0.22, 1.18]), np.zeros(3)),
    "broom": PivotModel(np.array([0.29, 0.14, 0.94]), np.array([0.09, 0.0, 0.0])),
    "spade": PivotModel(np.array([0.20, -0.25, 1.03]), np.array([0.05, 0.0, 0.0])),
    "axe": PivotModel(np.array([0.27, -0.29, 1.02]), np.array([0.05, 0.0, 0.0])),    # the knob hand, axe_chop's median
    "generic": PivotModel(),
}


def pivot_for_profile(profile=None, **overrides) -> PivotModel:
    """The pivot model for a ToolProfile (by its tool kind, then its ``extras["imu"]``), then overrides."""
    kind = getattr(getattr(profile, "tool", None), "kind", "generic") if profile is not None else "generic"
    model = DEFAULT_PIVOTS.get(kind, DEFAULT_PIVOTS["generic"])
    extras = getattr(profile, "extras", None) or {}
    if isinstance(extras.get("imu"), dict):
        model = PivotModel.from_dict({**model.as_dict(), **extras["imu"]})
    clean = {k: v for k, v in overrides.items() if v is not None}
    if clean:
        model = PivotModel.from_dict({**model.as_dict(), **clean})
    return model


def pivot_for_tool(tool=None, **overrides) -> PivotModel:
    """Pivot model for a ToolProfile, a tool kind name ("hammer", "bat" …) or None (generic)."""
    if tool is None or not isinstance(tool, str):
        return pivot_for_profile(tool, **overrides)
    if tool not in DEFAULT_PIVOTS:
        raise ValueError(f"no pivot defaults for tool kind {tool!r}; kinds are {', '.join(DEFAULT_PIVOTS)}")
    model = DEFAULT_PIVOTS[tool]
    clean = {k: v for k, v in overrides.items() if v is not None}
    return PivotModel.from_dict({**model.as_dict(), **clean}) if clean else model
