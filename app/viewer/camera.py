"""Orbit camera in the world frame (Z up, X forward, Y left): orbit, pan, zoom, projection.

Matrices are float64 numpy arrays (4, 4) acting on column vectors; they go to GL transposed
(moderngl writes row-major bytes, GLSL reads column-major).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """View matrix: world → camera (camera looks down its −z, y up)."""
    eye, target, up = (np.asarray(v, dtype=float) for v in (eye, target, up))
    f = target - eye
    f /= np.linalg.norm(f)
    s = np.cross(f, up)
    if np.linalg.norm(s) < 1e-9:
        s = np.cross(f, [0.0, 1.0, 0.0])
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = s, u, -f
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def perspective(fov_y_deg: float, aspect: float, near: float, far: float) -> np.ndarray:
    f = 1.0 / math.tan(math.radians(fov_y_deg) / 2.0)
    m = np.zeros((4, 4))
    m[0, 0], m[1, 1] = f / aspect, f
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2.0 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


@dataclass
class OrbitCamera:
    """Looks at `target` from `distance` at azimuth `yaw_deg` (from +X toward +Y) and `pitch_deg`."""

    target: np.ndarray = field(default_factory=lambda: np.array([0.2, 0.3, 0.85]))
    distance: float = 3.0
    yaw_deg: float = -58.0
    pitch_deg: float = 12.0
    fov_y_deg: float = 40.0
    near: float = 0.05
    far: float = 60.0

    def __post_init__(self) -> None:
        self._home = (self.target.copy(), self.distance, self.yaw_deg, self.pitch_deg)

    def set_home(self) -> None:
        """The current view becomes the one `reset` (key R) returns to."""
        self._home = (self.target.copy(), self.distance, self.yaw_deg, self.pitch_deg)

    def fit(self, points, aspect: float, *, yaw_deg: float | None = None, pitch_deg: float | None = None,
            margin: float = 0.88) -> None:
        """Aim and back off so every point projects inside `margin` of the view (NDC |x|, |y| ≤ margin).

        For a point p relative to the target (camera right s, up u, forward f), at distance d it
        lies at depth d + p·f and needs |p·s| ≤ kx (d + p·f), |p·u| ≤ ky (d + p·f) with
        ky = margin · tan(fov/2), kx = aspect · ky: d is the largest such bound. Two passes: the
        second re-centres the target on the points' projected extent.
        """
        if yaw_deg is not None:
            self.yaw_deg = float(yaw_deg)
        if pitch_deg is not None:
            self.pitch_deg = float(pitch_deg)
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        self.target = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
        ky = margin * math.tan(math.radians(self.fov_y_deg) / 2.0)
        kx = aspect * ky
        for k in range(4):
            self.distance = 1.0
            v = self.view()
            s, u, f = v[0, :3], v[1, :3], -v[2, :3]
            p = pts - self.target
            ps, pu, pf = p @ s, p @ u, p @ f
            self.distance = float(max(np.max(np.abs(ps) / kx - pf), np.max(np.abs(pu) / ky - pf), self.near * 4))
            if k == 3:
                break
            # Re-centre: the middle of the projected extent, moved back into the world at the target.
            depth = self.distance + pf
            x, y = ps / depth, pu / depth
            cx, cy = 0.5 * (x.max() + x.min()), 0.5 * (y.max() + y.min())
            self.target = self.target + (s * cx + u * cy) * self.distance
        self.set_home()

    def at_home(self) -> bool:
        t, d, y, p = self._home
        return (np.array_equal(t, self.target) and d == self.distance and y == self.yaw_deg
                and p == self.pitch_deg)

    def reset(self) -> None:
        t, self.distance, self.yaw_deg, self.pitch_deg = self._home
        self.target = t.copy()

    @property
    def eye(self) -> np.ndarray:
        y, p = math.radians(self.yaw_deg), math.radians(self.pitch_deg)
        return self.target + self.distance * np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), math.sin(p)])

    def view(self) -> np.ndarray:
        return look_at(self.eye, self.target)

    def projection(self, aspect: float) -> np.ndarray:
        return perspective(self.fov_y_deg, aspect, self.near, self.far)

    def view_projection(self, width: int, height: int) -> np.ndarray:
        return self.projection(width / max(1, height)) @ self.view()

    # --- mouse ---------------------------------------------------------------------------------
    def orbit(self, dx_px: float, dy_px: float) -> None:
        self.yaw_deg -= 0.3 * dx_px
        self.pitch_deg = float(np.clip(self.pitch_deg + 0.3 * dy_px, -10.0, 89.0))

    def pan(self, dx_px: float, dy_px: float, height_px: int) -> None:
        v = self.view()
        right, up = v[0, :3], v[1, :3]
        scale = 2.0 * self.distance * math.tan(math.radians(self.fov_y_deg) / 2.0) / max(1, height_px)
        self.target = self.target - right * dx_px * scale + up * dy_px * scale

    def zoom(self, steps: float) -> None:
        self.distance = float(np.clip(self.distance * 0.9 ** steps, 0.4, 30.0))


def project(vp: np.ndarray, points: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (…, 2) (x right, y down, pixel centres at +0.5) and depth-in-front mask."""
    p = np.asarray(points, dtype=float)
    h = np.concatenate([p, np.ones(p.shape[:-1] + (1,))], axis=-1) @ vp.T
    w = h[..., 3:4]
    ndc = h[..., :3] / np.where(np.abs(w) < 1e-12, 1e-12, w)
    px = np.stack([(ndc[..., 0] + 1.0) * 0.5 * width, (1.0 - ndc[..., 1]) * 0.5 * height], axis=-1)
    return px, w[..., 0] > 0
