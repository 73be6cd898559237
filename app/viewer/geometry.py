"""Mesh primitives with smooth normals (numpy, no GL): spheres, capsule templates, lathes, boxes.

A mesh is (positions (V, 3), normals (V, 3), colours (V, 3), indices (I,)) in float32 / uint32;
`Mesh.merge` bakes several parts (each with its own transform and colour) into one vertex buffer,
so a whole tool draws in one call.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def srgb(hex_or_rgb) -> np.ndarray:
    """An sRGB colour (#rrggbb or 0–1 triple) as linear RGB, for lighting in linear space."""
    if isinstance(hex_or_rgb, str):
        h = hex_or_rgb.lstrip("#")
        c = np.array([int(h[i:i + 2], 16) for i in (0, 2, 4)], dtype=float) / 255.0
    else:
        c = np.asarray(hex_or_rgb, dtype=float)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


@dataclass
class Mesh:
    positions: np.ndarray
    normals: np.ndarray
    indices: np.ndarray
    colors: np.ndarray | None = None

    def transformed(self, rot=np.eye(3), trans=(0.0, 0.0, 0.0), scale=(1.0, 1.0, 1.0), color=None) -> "Mesh":
        """Scaled (per axis), rotated, translated; normals by the inverse transpose."""
        rot, trans, scale = (np.asarray(v, dtype=float) for v in (rot, trans, scale))
        m = rot * scale[None, :]
        p = self.positions @ m.T + trans
        n = self.normals @ np.linalg.inv(m)            # (M⁻ᵀ n)ᵀ = nᵀ M⁻¹
        n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
        c = self.colors if color is None else np.broadcast_to(srgb(color), p.shape)
        return Mesh(p, n, self.indices.copy(), None if c is None else np.array(c))

    @staticmethod
    def merge(parts: list["Mesh"]) -> "Mesh":
        off, idx = 0, []
        for m in parts:
            idx.append(m.indices + off)
            off += len(m.positions)
        cols = [m.colors if m.colors is not None else np.ones_like(m.positions) for m in parts]
        return Mesh(np.concatenate([m.positions for m in parts]), np.concatenate([m.normals for m in parts]),
                    np.concatenate(idx), np.concatenate(cols))

    def interleaved(self) -> np.ndarray:
        """float32 (V, 9): position, normal, colour."""
        c = self.colors if self.colors is not None else np.ones_like(self.positions)
        return np.hstack([self.positions, self.normals, c]).astype("f4")


def _grid_indices(rows: int, cols: int, wrap: bool = True) -> np.ndarray:
    """Two triangles per quad of a (rows × cols) vertex grid; columns wrap around if `wrap`.

    Counter-clockwise seen from the side (column step) × (row step) points to: for the spheres,
    capsules and lathes here (rows up the axis, columns around it) that is outward, so GL's default
    front face is the outside and back faces can be culled.
    """
    idx = []
    cc = cols if wrap else cols - 1
    for r in range(rows - 1):
        for c in range(cc):
            a, b = r * cols + c, r * cols + (c + 1) % cols
            d, e = a + cols, b + cols
            idx += [a, b, d, b, e, d]
    return np.array(idx, dtype=np.uint32)


def _without_degenerate(points: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """The triangles of `idx` whose corners are distinct points (a grid's pole rows collapse)."""
    t = points[idx.reshape(-1, 3)]
    area = np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=-1)
    return idx.reshape(-1, 3)[area > 1e-9].ravel()


def uv_sphere(n_lat: int = 16, n_lon: int = 24) -> Mesh:
    """Unit sphere (radius 1), poles on ±z (no zero-area triangles at the poles)."""
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 1)
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    p = np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], -1).reshape(-1, 3)
    return Mesh(p.astype(float), p.astype(float), _without_degenerate(p, _grid_indices(n_lat + 1, n_lon)))


def capsule_template(n_half: int = 6, n_lon: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Vertices of a unit capsule for the GPU: (V, 4) = direction (x, y, z) and end flag (0 or 1).

    The vertex shader places a vertex at mix(a, b, end) + r_end · R·dir with R taking +z onto b − a;
    the hemisphere of end 0 has dir.z ≤ 0, that of end 1 dir.z ≥ 0, and the side joins the equators
    (a capsule of unit length decides which triangles are degenerate: those at the poles).
    """
    lat0 = np.linspace(-np.pi / 2, 0.0, n_half + 1)
    lat1 = np.linspace(0.0, np.pi / 2, n_half + 1)
    lats = np.concatenate([lat0, lat1])
    ends = np.concatenate([np.zeros(n_half + 1), np.ones(n_half + 1)])
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    la, lo = np.meshgrid(lats, lon, indexing="ij")
    d = np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], -1).reshape(-1, 3)
    e = np.repeat(ends, n_lon)[:, None]
    return np.hstack([d, e]).astype("f4"), _without_degenerate(d + [0.0, 0.0, 1.0] * e, _grid_indices(len(lats), n_lon))


def lathe(xs, rs, n_lon: int = 24, axis: str = "x") -> Mesh:
    """Surface of revolution about the x (or z) axis through radius profile rs(xs); smooth normals.

    A profile that starts or ends at radius 0 is closed there.
    """
    xs, rs = np.asarray(xs, dtype=float), np.asarray(rs, dtype=float)
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    dx = np.gradient(xs)
    dr = np.gradient(rs)
    # Profile normal (in the x–r plane) is (−dr, dx) normalised.
    nx, nr = -dr, dx
    ln = np.hypot(nx, nr)
    nx, nr = nx / ln, nr / ln
    c, s = np.cos(lon), np.sin(lon)
    p = np.stack([np.repeat(xs, n_lon), np.outer(rs, c).ravel(), np.outer(rs, s).ravel()], -1)
    n = np.stack([np.repeat(nx, n_lon), np.outer(nr, c).ravel(), np.outer(nr, s).ravel()], -1)
    if axis == "z":
        p, n = p[:, [1, 2, 0]], n[:, [1, 2, 0]]
    elif axis == "y":
        p, n = p[:, [2, 0, 1]], n[:, [2, 0, 1]]
    return Mesh(p, n, _grid_indices(len(xs), n_lon))


def rounded_profile(x0: float, x1: float, r: float, round_r: float, n: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Profile of a cylinder from x0 to x1 of radius r with edges rounded by round_r, closed ends."""
    a = np.linspace(0, np.pi / 2, n)
    left_x = x0 + round_r * (1 - np.sin(a))
    left_r = (r - round_r) + round_r * np.sin(a)
    right_x = x1 - round_r * (1 - np.cos(a))
    right_r = (r - round_r) + round_r * np.cos(a)
    xs = np.concatenate([[x0], left_x, right_x, [x1]])
    rs = np.concatenate([[0.0], left_r, right_r, [0.0]])
    return xs, rs


def box(half=(0.5, 0.5, 0.5)) -> Mesh:
    """Axis-aligned box with flat faces (24 vertices)."""
    hx, hy, hz = half
    ps, ns, idx = [], [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            nrm = np.zeros(3)
            nrm[axis] = sign
            u, v = [(1, 2), (2, 0), (0, 1)][axis]
            base = len(ps)
            for a, b in [(-1, -1), (1, -1), (1, 1), (-1, 1)]:
                p = np.zeros(3)
                p[axis], p[u], p[v] = sign, a, b
                ps.append(p * [hx, hy, hz])
                ns.append(nrm)
            tri = [0, 1, 2, 0, 2, 3] if sign > 0 else [0, 2, 1, 0, 3, 2]
            idx += [base + t for t in tri]
    return Mesh(np.array(ps), np.array(ns), np.array(idx, dtype=np.uint32))


def rounded_box(half=(0.5, 0.5, 0.5), power: float = 6.0, n_lat: int = 12, n_lon: int = 20) -> Mesh:
    """A superellipsoid |x/a|^p + |y/b|^p + |z/c|^p = 1: a box with smoothly rounded edges."""
    s = uv_sphere(n_lat, n_lon)
    e = 2.0 / power
    d = s.positions
    p = np.sign(d) * np.abs(d) ** e
    # Normal of the implicit surface: ∇ = sign(p) |p|^(power−1) / half (per axis).
    n = np.sign(p) * np.abs(p) ** (power - 1.0) / np.asarray(half)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    return Mesh(p * np.asarray(half), n, s.indices)


def cloth(size_y: float, size_z: float, n: int = 14, bump: float = 0.004, seed: int = 7) -> Mesh:
    """A crumpled square in the y–z plane (x the depth), double-sided by its shader."""
    rng = np.random.default_rng(seed)
    y = np.linspace(-size_y / 2, size_y / 2, n)
    z = np.linspace(-size_z / 2, size_z / 2, n)
    yy, zz = np.meshgrid(y, z, indexing="ij")
    h = np.zeros_like(yy)
    for _ in range(6):
        ky, kz, ph = rng.uniform(10, 40), rng.uniform(10, 40), rng.uniform(0, 6.3)
        h += np.sin(ky * yy + ph) * np.cos(kz * zz + 0.5 * ph)
    edge = np.maximum(np.abs(yy) / (size_y / 2), np.abs(zz) / (size_z / 2))
    h = bump * h / 3.0 - 0.006 * edge ** 4            # edges curl slightly back
    p = np.stack([h, yy, zz], -1).reshape(-1, 3)
    gy, gz = np.gradient(h, y, z)
    nrm = np.stack([-np.ones_like(h), gy, gz], -1).reshape(-1, 3)   # faces −x (toward the person)
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    return Mesh(p, nrm, _grid_indices(n, n, wrap=False))
