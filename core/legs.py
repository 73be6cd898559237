"""Planted feet: analytic two-bone leg IK that keeps each ankle on its ground point while the
lower body blends (METHOD.md: "the feet stay planted").

For hip H, ankle target A, thigh a and shank b: the knee flexion follows from the law of cosines
on d = |A − H|; the knee lies in the plane of H→A and the pelvis's forward axis, bending forward.
A blended pose whose legs would have to be longer than `max_extension` of their length (a wide
stance, a pelvis shifted sideways) first lowers the pelvis by δ = v − sqrt(L² − h²) for the worse
leg (h, v: horizontal and vertical hip→ankle distances, L: the allowed length). The ankle's world
rotation is set to the foot's planted orientation, so the sole stays flat and the toe does not slide.
Both legs are solved at once (a leading (N, 2) batch).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .rotations import ArrayOps, c_matvec, c_tmatmul
from .skeleton import Skeleton


def _unpack(a: np.ndarray) -> tuple:
    return tuple(a[..., i] for i in range(a.shape[-1]))


def c_leg_frames(xp, hip, ankle, thigh: float, shank: float, forward, foot_y=None, twist=0.0):
    """Knee position (3), thigh and shank world rotations and the knee's local rotation (thighᵀ
    shank; 9-tuples, row-major) for a leg from `hip` to `ankle`, bending toward `forward`;
    components are floats (one leg) or arrays (a batch).

    With u the unit hip→ankle direction and f the unit part of `forward` normal to it, the thigh
    leaves H along t = cos α u + sin α f, cos α = (a² + d² − b²) / (2 a d) (d clamped just inside
    [|a − b|, a + b]). Both bones lie in the plane with normal n = f × u, so their frames are
    [t × n, n, −t] and [s × n, n, −s] (bones hang along −z; x points forward in the leg's plane).
    With `foot_y` (the planted foot's lateral axis) the shank turns about itself by `twist` (a
    share, 0..1) of the angle δ from n to the foot's lateral axis about s: the knee's axial
    rotation takes that share of the turn the ankle would take alone.

    Both bones share the axis n (s ⊥ n as well), so the knee's local rotation is a turn about n:
    rows (c, 0, w), (0, 1, 0), (−w, 0, c) with c = t·s, w = n·(t × s), times the twist's turn
    about z, far cheaper than the full product.
    """
    hx, hy, hz = hip
    ax, ay, az = ankle
    dx, dy, dz = ax - hx, ay - hy, az - hz
    d = xp.sqrt(dx * dx + dy * dy + dz * dz)
    ux, uy, uz = dx / d, dy / d, dz / d
    d = xp.clip(d, abs(thigh - shank) + 1e-6, thigh + shank - 1e-6)
    fx, fy, fz = forward
    k = fx * ux + fy * uy + fz * uz
    fx, fy, fz = fx - k * ux, fy - k * uy, fz - k * uz
    k = xp.sqrt(fx * fx + fy * fy + fz * fz)
    fx, fy, fz = fx / k, fy / k, fz / k
    cos_a = xp.clip((thigh**2 + d * d - shank**2) / (2 * thigh * d), -1.0, 1.0)
    sin_a = xp.sqrt(1.0 - cos_a * cos_a)
    tx, ty, tz = cos_a * ux + sin_a * fx, cos_a * uy + sin_a * fy, cos_a * uz + sin_a * fz
    kx, ky, kz = hx + thigh * tx, hy + thigh * ty, hz + thigh * tz
    sx, sy, sz = (ax - kx) / shank, (ay - ky) / shank, (az - kz) / shank
    nx, ny, nz = fy * uz - fz * uy, fz * ux - fx * uz, fx * uy - fy * ux
    r_thigh = (ty * nz - tz * ny, nx, -tx, tz * nx - tx * nz, ny, -ty, tx * ny - ty * nx, nz, -tz)
    cx, cy, cz = sy * nz - sz * ny, sz * nx - sx * nz, sx * ny - sy * nx     # s × n
    c = tx * sx + ty * sy + tz * sz
    w = nx * (ty * sz - tz * sy) + ny * (tz * sx - tx * sz) + nz * (tx * sy - ty * sx)
    if foot_y is None:
        r_knee = (c, 0.0, w, 0.0, 1.0, 0.0, -w, 0.0, c)
    else:
        yx, yy, yz = foot_y
        turn = twist * xp.atan2(cx * yx + cy * yy + cz * yz, nx * yx + ny * yy + nz * yz)
        ct, st = xp.cos(turn), xp.sin(turn)
        nx, ny, nz = ct * nx + st * cx, ct * ny + st * cy, ct * nz + st * cz     # n turned about s
        cx, cy, cz = sy * nz - sz * ny, sz * nx - sx * nz, sx * ny - sy * nx
        ss = sx * sx + sy * sy + sz * sz           # s × (s × n) = −|s|² n: s is unit unless d was clamped
        r_knee = (ct * c, st * c, w, -st * ss, ct, 0.0, -ct * w, -st * w, c)
    r_shank = (cx, nx, -sx, cy, ny, -sy, cz, nz, -sz)
    return (kx, ky, kz), r_thigh, r_shank, r_knee


class LegShares(NamedTuple):
    """Per leg (left, right) values that override the solver's on a frame: each knee's
    knee_follows_foot, each leg's share of the pelvis's height (`load`, summing to 1) and the share
    of the ankle's axial turn its knee takes (`knee_twist`)."""

    follow: tuple
    load: tuple
    knee_twist: tuple


class LegSolver:
    """Plants both feet of a skeleton (indices and bone lengths looked up once)."""

    def __init__(self, skel: Skeleton, max_extension: float = 0.995, knee_follows_foot: float = 0.0) -> None:
        """`knee_follows_foot`: 0 bends each knee toward the pelvis's forward axis, 1 toward its
        foot's, between on their bisector-like mix, so a turned pelvis shares the turn between the
        hip's and the ankle's axial ranges."""
        self.hip, self.knee, self.ankle = (skel.indices(["l_" + j, "r_" + j]) for j in ("hip", "knee", "ankle"))
        self._hip_off = tuple(tuple(o) for o in skel.offsets[self.hip].tolist())
        self.thigh = skel.length("l_knee")
        self.shank = skel.length("l_ankle")
        self.reach = max_extension * (self.thigh + self.shank)
        self.knee_follows_foot = float(knee_follows_foot)

    def hip_distance(self, xp, knee):
        """Hip → ankle distance d = √(a² + b² + 2ab cos κ) of a leg whose knee flexes by κ, at most
        the allowed reach."""
        a, b = self.thigh, self.shank
        return xp.minimum(xp.sqrt(a * a + b * b + 2.0 * a * b * xp.cos(knee)), self.reach)

    def plant_components(self, xp, pelvis_pos, pelvis_rot, ankles, foot_rot, knees=None,
                         shares: LegShares | None = None):
        """`plant` on components: pelvis position (3) and rotation (9), the two ankles' positions
        ((3), (3)) and planted foot rotations ((9), (9)); floats for one frame, arrays for N.
        `knees` (left, right flexion, rad), when given, sets the pelvis height instead of
        pelvis_pos's: the mean of the heights at which each leg flexes its knee so, weighted by
        `shares.load` where given, by halves otherwise: the legs that carry the weight hold the
        pelvis up, an unloaded leg reaches from where its hip is. `shares`, when given, also sets
        each leg's knee_follows_foot instead of the solver's and its knee's axial share
        (`LegShares`, `c_leg_frames`).

        Returns the (lowered) pelvis position and, per leg, the hip, knee and ankle local
        rotations (9-tuples) and their world rotations and positions (the thigh's, shank's and
        foot's frames; hip, knee, ankle)."""
        px, py, pz = pelvis_pos
        r2 = self.reach**2
        offs = [c_matvec(pelvis_rot, off) for off in self._hip_off]
        if knees is not None:
            pz = 0.0
            for (ox, oy, oz), ank, kn, w in zip(offs, ankles, knees, (0.5, 0.5) if shares is None else shares.load):
                dx, dy = px + ox - ank[0], py + oy - ank[1]
                d = self.hip_distance(xp, kn)
                pz = pz + w * (ank[2] + xp.sqrt(xp.maximum(d * d - dx * dx - dy * dy, 0.0)) - oz)
        hips = []
        drop = 0.0
        for (ox, oy, oz), ank in zip(offs, ankles):
            hx, hy, hz = px + ox, py + oy, pz + oz
            hips.append((hx, hy, hz))
            dx, dy = hx - ank[0], hy - ank[1]
            h2 = xp.minimum(dx * dx + dy * dy, r2)
            drop = xp.maximum(drop, hz - ank[2] - xp.sqrt(r2 - h2))
        fw = (pelvis_rot[0], pelvis_rot[3], pelvis_rot[6])
        out = []
        for k, ((hx, hy, hz), ank, foot) in enumerate(zip(hips, ankles, foot_rot)):
            hip = (hx, hy, hz - drop)
            forward, foot_y, twist = fw, None, 0.0
            f = self.knee_follows_foot if shares is None else shares.follow[k]
            if shares is not None or f:
                forward = (fw[0] + f * (foot[0] - fw[0]), fw[1] + f * (foot[3] - fw[1]), fw[2] + f * (foot[6] - fw[2]))
            if shares is not None:
                foot_y, twist = (foot[1], foot[4], foot[7]), shares.knee_twist[k]
            knee, r_thigh, r_shank, r_knee = c_leg_frames(xp, hip, ank, self.thigh, self.shank, forward, foot_y,
                                                          twist)
            out.append(((c_tmatmul(pelvis_rot, r_thigh), r_knee, c_tmatmul(r_shank, foot)),
                        (r_thigh, r_shank, foot), (hip, knee, ank)))
        return (px, py, pz - drop), out

    def plant(self, pelvis_pos: np.ndarray, local_rot: np.ndarray, ankles: np.ndarray,
              foot_rot: np.ndarray) -> np.ndarray:
        """Rewrite hip, knee and ankle local rotations in place; return the (lowered) pelvis.

        `pelvis_pos` (N, 3) and `local_rot[:, 0]` place the pelvis; `ankles` (N, 2, 3) and
        `foot_rot` (N, 2, 3, 3) are the planted ankles and feet, left then right.
        """
        n = local_rot.shape[0]
        ankles = np.broadcast_to(ankles, (n, 2, 3))
        foot_rot = np.broadcast_to(foot_rot, (n, 2, 3, 3)).reshape(n, 2, 9)
        pelvis, legs = self.plant_components(
            ArrayOps, _unpack(np.broadcast_to(pelvis_pos, (n, 3))), _unpack(local_rot[:, 0].reshape(n, 9)),
            [_unpack(ankles[:, k]) for k in range(2)], [_unpack(foot_rot[:, k]) for k in range(2)])
        for k, (rots, _, _) in enumerate(legs):
            for idx, r in zip((self.hip[k], self.knee[k], self.ankle[k]), rots):
                local_rot[:, idx] = np.stack(np.broadcast_arrays(*r), axis=-1).reshape(n, 3, 3)
        return np.stack(pelvis, axis=-1)
