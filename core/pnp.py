"""Planar PnP: the pose of a flat square marker from its image corners, refined with depth.

Camera frame as depthai and OpenCV use it: x right, y down, z forward (metres here). A planar model
point P = (X, Y, 0) in the marker frame maps to the camera as  x_c = R P + t,  and to pixels as
u = fx·x_c/z_c + cx,  v = fy·y_c/z_c + cy.

    homography_dlt(src, dst)                 H with dst ~ H·src (normalised DLT, N ≥ 4)
    planar_pose_candidates(obj_xy, img_n)    both IPPE solutions (R, t), best reprojection first
    refine_planar_pose(...)                  Gauss–Newton/LM on corners (+ depth on the plane)
    average_poses(R, t)                      chordal-mean rotation and mean translation

IPPE (Collins & Bartoli, "Infinitesimal Plane-Based Pose Estimation", IJCV 2014): with H the
homography from the (centred) model plane to normalised image coordinates, scaled so H₂₂ = 1, the
Jacobian of the plane→image map at the model origin is  J = H[:2,:2] − (H₀₂, H₁₂)ᵀ·H[2,:2]  and the
origin's image is v = (H₀₂, H₁₂). With R_v the rotation taking the optical axis to the ray
(v, 1), B = [I₂ | −v]·R_v[:, :2] and A = B⁻¹J, the largest singular value γ of A scales the 2×2
block R̃ = A/γ of the marker rotation (in the R_v frame); the third row b of its first two columns
is fixed up to a common sign by unit norm and orthogonality, which gives the two solutions (the
planar pose ambiguity). The translation for a rotation R is linear least squares in t.

Refinement (`refine_planar_pose`) minimises, over a left perturbation R ← exp([ω]ₓ)R, t ← t + δt,

    Σᵢ |π(R Pᵢ + t) − pᵢ|² / σ_px²  +  Σⱼ ρ((Z_plane(rⱼ) − zⱼ) / σ_zⱼ)

where rⱼ = (xⱼ, yⱼ, 1) is the ray of a depth sample with measured depth zⱼ, the marker plane is
n·x = d with n = R e₃, d = n·t, so Z_plane(r) = d / (n·r), and ρ is Huber (IRLS weights).
Jacobians (tested against finite differences):
    ∂x_c/∂ω = −[R P]ₓ,  ∂x_c/∂t = I
    ∂Z/∂ω = (n×t)/(n·r) − d·(n×r)/(n·r)²,   ∂Z/∂t = n/(n·r)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rotations import axis_rotation, matrix_to_quat, quat_to_matrix


def skew(v: np.ndarray) -> np.ndarray:
    """[v]ₓ for (…, 3) vectors."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for (…, 3) arrays (np.cross without its axis bookkeeping)."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def so3_exp(w: np.ndarray) -> np.ndarray:
    """exp([w]ₓ) for a (3,) rotation vector."""
    w = np.asarray(w, dtype=float)
    a = float(np.linalg.norm(w))
    if a < 1e-12:
        return np.eye(3) + skew(w)
    return axis_rotation(w / a, a)


def _normalise_points(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hartley normalisation: centroid to 0, mean distance √2. Returns (p', T) with p' = T·p."""
    c = p.mean(axis=0)
    d = np.sqrt(((p - c) ** 2).sum(axis=1)).mean()
    s = np.sqrt(2.0) / d if d > 0 else 1.0
    T = np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])
    return (p - c) * s, T


def homography_dlt(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Homography H (3, 3), H[2, 2] = 1, with dst ~ H·src, from N ≥ 4 correspondences (N, 2).

    Normalised DLT: both point sets are Hartley-normalised, h is the right singular vector of the
    2N×9 system with the smallest singular value, then de-normalised.
    """
    src = np.asarray(src, dtype=float)
    dst = np.asarray(dst, dtype=float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 2 or src.shape[0] < 4:
        raise ValueError("homography_dlt needs two (N, 2) arrays with N >= 4")
    s, Ts = _normalise_points(src)
    d, Td = _normalise_points(dst)
    n = s.shape[0]
    A = np.zeros((2 * n, 9))
    A[0::2, 0:2], A[0::2, 2] = s, 1.0
    A[0::2, 6:8], A[0::2, 8] = -d[:, :1] * s, -d[:, 0]
    A[1::2, 3:5], A[1::2, 5] = s, 1.0
    A[1::2, 6:8], A[1::2, 8] = -d[:, 1:] * s, -d[:, 1]
    h = np.linalg.svd(A)[2][-1]
    H = np.linalg.inv(Td) @ h.reshape(3, 3) @ Ts
    return H / H[2, 2]


def apply_homography(H: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Points (N, 2) mapped by H."""
    p = np.asarray(p, dtype=float)
    q = p @ H[:, :2].T + H[:, 2]
    return q[:, :2] / q[:, 2:3]


def _rotate_z_to(v: np.ndarray) -> np.ndarray:
    """Rotation taking e₃ to the unit vector along v (3,), about the axis e₃ × v."""
    u = v / np.linalg.norm(v)
    ax = np.array([-u[1], u[0], 0.0])          # e3 x u
    s = np.linalg.norm(ax)
    if s < 1e-12:
        return np.eye(3)
    return axis_rotation(ax / s, np.arctan2(s, u[2]))


def translation_for_rotation(R: np.ndarray, obj: np.ndarray, img_n: np.ndarray) -> np.ndarray:
    """Least-squares t for a known R: x_i·(r₃·P_i + t_z) = r₁·P_i + t_x (and y), linear in t."""
    P = obj @ R.T                                   # R P_i, (N, 3)
    n = obj.shape[0]
    A = np.zeros((2 * n, 3))
    b = np.zeros(2 * n)
    A[0::2, 0], A[0::2, 2] = 1.0, -img_n[:, 0]
    A[1::2, 1], A[1::2, 2] = 1.0, -img_n[:, 1]
    b[0::2] = img_n[:, 0] * P[:, 2] - P[:, 0]
    b[1::2] = img_n[:, 1] * P[:, 2] - P[:, 1]
    return np.linalg.lstsq(A, b, rcond=None)[0]


def project_normalised(R: np.ndarray, t: np.ndarray, obj: np.ndarray) -> np.ndarray:
    """Normalised image coordinates (N, 2) of model points obj (N, 3)."""
    X = obj @ R.T + t
    return X[:, :2] / X[:, 2:3]


def planar_pose_candidates(obj_xy: np.ndarray, img_n: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Both IPPE poses of a planar target: [(R, t, rms), …], lowest reprojection RMS first.

    obj_xy (N, 2) model points on the marker plane z = 0 (N ≥ 4, not collinear); img_n (N, 2)
    their normalised image coordinates (K⁻¹·pixel). rms is in normalised units. Solutions that put
    the marker behind the camera are dropped.
    """
    obj_xy = np.asarray(obj_xy, dtype=float)
    img_n = np.asarray(img_n, dtype=float)
    c = obj_xy.mean(axis=0)
    H = homography_dlt(obj_xy - c, img_n)
    v = H[:2, 2]
    J = H[:2, :2] - np.outer(v, H[2, :2])
    Rv = _rotate_z_to(np.array([v[0], v[1], 1.0]))
    B = np.hstack([np.eye(2), -v[:, None]]) @ Rv[:, :2]
    A = np.linalg.solve(B, J)
    ata = A.T @ A
    gamma = np.sqrt(0.5 * (np.trace(ata) + np.sqrt((ata[0, 0] - ata[1, 1]) ** 2 + 4 * ata[0, 1] ** 2)))
    Rt = A / gamma
    b0 = np.sqrt(max(0.0, 1.0 - Rt[0, 0] ** 2 - Rt[1, 0] ** 2))
    b1 = np.sqrt(max(0.0, 1.0 - Rt[0, 1] ** 2 - Rt[1, 1] ** 2))
    if Rt[0, 0] * Rt[0, 1] + Rt[1, 0] * Rt[1, 1] > 0:   # orthogonality: b0·b1 = −(column dot)
        b1 = -b1
    obj = np.hstack([obj_xy, np.zeros((obj_xy.shape[0], 1))])
    out = []
    for sgn in (1.0, -1.0):
        c1 = np.array([Rt[0, 0], Rt[1, 0], sgn * b0])
        c2 = np.array([Rt[0, 1], Rt[1, 1], sgn * b1])
        c1 /= np.linalg.norm(c1)
        c2 = c2 - c1 * (c1 @ c2)
        c2 /= np.linalg.norm(c2)
        R = Rv @ np.stack([c1, c2, _cross(c1, c2)], axis=1)
        t = translation_for_rotation(R, obj, img_n)
        if t[2] <= 0:
            continue
        rms = float(np.sqrt(np.mean((project_normalised(R, t, obj) - img_n) ** 2)))
        out.append((R, t, rms))
    out.sort(key=lambda s: s[2])
    return out


@dataclass(frozen=True)
class PlanarPose:
    """A refined marker pose in the camera frame, with fit statistics.

    R (3, 3), t (3,) marker → camera; rms_px corner reprojection RMS (pixels); depth_rms_m RMS of
    the inlier depth residuals (NaN without depth); depth_used how many depth samples were inliers;
    cov (6, 6) Gauss–Newton covariance of (ω, t) from the stated noise levels.
    """

    R: np.ndarray
    t: np.ndarray
    rms_px: float
    depth_rms_m: float
    depth_used: int
    cov: np.ndarray

    @property
    def quat(self) -> np.ndarray:
        return matrix_to_quat(self.R)


def corner_residuals(R, t, obj, px, K):
    """Pixel residuals (2N,) of model points obj (N, 3) against observed pixels px (N, 2), and
    their Jacobian (2N, 6) w.r.t. (ω, δt) of the left perturbation."""
    fx, fy = K[0, 0], K[1, 1]
    RP = obj @ R.T
    X = RP + t
    z = X[:, 2]
    u = fx * X[:, 0] / z + K[0, 2]
    v = fy * X[:, 1] / z + K[1, 2]
    r = np.empty(2 * len(z))
    r[0::2], r[1::2] = u - px[:, 0], v - px[:, 1]
    dproj = np.zeros((len(z), 2, 3))
    dproj[:, 0, 0], dproj[:, 0, 2] = fx / z, -fx * X[:, 0] / z ** 2
    dproj[:, 1, 1], dproj[:, 1, 2] = fy / z, -fy * X[:, 1] / z ** 2
    dX = np.concatenate([-skew(RP), np.broadcast_to(np.eye(3), (len(z), 3, 3))], axis=2)   # (N, 3, 6)
    return r, (dproj @ dX).reshape(2 * len(z), 6)


def depth_residuals(R, t, rays, z):
    """Plane-depth residuals Z_plane(r_j) − z_j (M,) and their Jacobian (M, 6) w.r.t. (ω, δt).

    rays (M, 3) with third component 1; the marker plane is n·x = d, n = R e₃, d = n·t.
    """
    n = R[:, 2]
    d = n @ t
    nr = rays @ n
    zp = d / nr
    dw = _cross(n, t)[None, :] / nr[:, None] - d * _cross(n[None, :], rays) / nr[:, None] ** 2
    dt = n[None, :] / nr[:, None]
    return zp - z, np.hstack([dw, dt])


def refine_planar_pose(R: np.ndarray, t: np.ndarray, obj_xy: np.ndarray, px: np.ndarray, K: np.ndarray, *,
                       sigma_px: float = 0.3, rays: np.ndarray | None = None, z: np.ndarray | None = None,
                       sigma_z: np.ndarray | float | None = None, huber: float = 2.0,
                       iterations: int = 10) -> PlanarPose:
    """Levenberg–Marquardt on corners (pixels, σ = sigma_px) and optional depth samples.

    rays (M, 3) / z (M,) metres / sigma_z (M,) or scalar metres: depth samples on the marker plane;
    residuals beyond `huber` σ are down-weighted (Huber IRLS), so an occluder in front of part of
    the marker pulls less.
    """
    obj = np.hstack([np.asarray(obj_xy, float), np.zeros((len(obj_xy), 1))])
    px = np.asarray(px, dtype=float)
    use_depth = rays is not None and z is not None and len(z) > 0
    if use_depth:
        rays = np.asarray(rays, float)
        z = np.asarray(z, float)
        sz = np.broadcast_to(np.asarray(sigma_z, float), z.shape)
    R, t = R.copy(), np.asarray(t, float).copy()
    lam = 1e-3

    def cost_terms(R, t):
        rc, Jc = corner_residuals(R, t, obj, px, K)
        rs, Js, w = [rc / sigma_px], [Jc / sigma_px], [np.ones(len(rc))]
        if use_depth:
            rd, Jd = depth_residuals(R, t, rays, z)
            e = rd / sz
            a = np.abs(e)
            wd = np.where(a <= huber, 1.0, huber / np.maximum(a, 1e-12))
            rs.append(e), Js.append(Jd / sz[:, None]), w.append(wd)
        r, Jm, wv = np.concatenate(rs), np.vstack(Js), np.concatenate(w)
        a = np.abs(r)
        rho = np.where(wv < 1.0, 2 * huber * a - huber ** 2, r * r)
        return r, Jm, wv, float(rho.sum())

    r, Jm, w, cost = cost_terms(R, t)
    for _ in range(iterations):
        JW = Jm * w[:, None]
        Hm = JW.T @ Jm
        g = JW.T @ r
        improved = False
        for _try in range(6):
            try:
                delta = -np.linalg.solve(Hm + lam * np.diag(np.diag(Hm) + 1e-9), g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            R2 = so3_exp(delta[:3]) @ R
            t2 = t + delta[3:]
            r2, J2, w2, c2 = cost_terms(R2, t2)
            if c2 <= cost:
                R, t, r, Jm, w = R2, t2, r2, J2, w2
                done = cost - c2 < 1e-7 * max(cost, 1.0)
                cost = c2
                lam = max(lam / 10, 1e-9)
                improved = True
                break
            lam *= 10
        if not improved or done:
            break
    JW = Jm * w[:, None]
    try:
        cov = np.linalg.inv(JW.T @ Jm)
    except np.linalg.LinAlgError:
        cov = np.full((6, 6), np.inf)
    rc, _ = corner_residuals(R, t, obj, px, K)
    rms_px = float(np.sqrt(np.mean(rc ** 2)))
    depth_rms, used = float("nan"), 0
    if use_depth:
        rd, _ = depth_residuals(R, t, rays, z)
        inl = np.abs(rd / sz) <= 3 * huber
        used = int(inl.sum())
        if used:
            depth_rms = float(np.sqrt(np.mean(rd[inl] ** 2)))
    # re-orthonormalise (products of exp maps drift by rounding only)
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    return PlanarPose(R, t, rms_px, depth_rms, used, cov)


def average_poses(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean of N poses (N, 3, 3), (N, 3): the chordal L2 mean rotation (the rotation nearest to
    ΣRᵢ, via SVD) and the mean translation. Also returns each pose's angular deviation from the
    mean (N,) radians and its translation deviation (N,) metres."""
    R = np.asarray(R, float)
    t = np.asarray(t, float)
    U, _, Vt = np.linalg.svd(R.sum(axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    Rm = U @ D @ Vt
    tm = t.mean(axis=0)
    cosang = (np.trace(np.swapaxes(R, -1, -2) @ Rm, axis1=-2, axis2=-1) - 1.0) / 2.0
    ang = np.arccos(np.clip(cosang, -1.0, 1.0))
    return Rm, tm, ang, np.linalg.norm(t - tm, axis=1)


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Angle (radians) of Raᵀ·Rb."""
    c = (np.trace(np.swapaxes(Ra, -1, -2) @ Rb, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def pose_inverse(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Rᵀ, −Rᵀt)."""
    return R.T, -R.T @ t


__all__ = ["PlanarPose", "apply_homography", "average_poses", "corner_residuals", "depth_residuals",
           "homography_dlt", "planar_pose_candidates", "pose_inverse", "project_normalised",
           "refine_planar_pose", "rotation_angle", "skew", "so3_exp", "translation_for_rotation",
           "quat_to_matrix"]
