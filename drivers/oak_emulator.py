"""OAK-D emulator: renders what the camera sees of a tagged tool on a core motion, with depth.

    frames = OakEmulator(EmulatorConfig(motion="rag_wipe"))
    frame, truth = frames.render(seq=0, t=0.0)       # CameraFrame (mono + depth) and the true poses

The scene (world frame: Z up, X forward, Y left): a wall at x = 0.52 m (the rag motion's wall), the
floor, the tool's tag36h11 tag on a white plate on the back of the rag (`drivers.oak_pose.RAG_TAG_*`),
optionally a world tag on the wall for extrinsics calibration (static, so drawn into the background
once; `oak://?emulate=…` shows it by default: `toolpuppet calibrate camera --source
'oak://?emulate=rag_wipe'` finds it at the command's default pose), and an occluder (a hand-sized
sphere) that passes in front of the tag at given times. Every pixel is a ray through an ideal
pinhole (OpenCV convention, pixel centres at integers); the tags are supersampled 4×4 so edges are
anti-aliased, then the image is blurred (Gaussian, σ = `blur_px`) and gets pixel noise. Depth is
the true z (mm) plus stereo-like noise σ_z = z²·σ_d/(f·B) that grows with distance, random
dropouts (0 = no depth), no depth at depth edges (as a left-right check removes), and occluders.
Frames may be dropped (a gap in `seq`) with probability `drop_prob`.

`live` runs with no camera through the same driver: ``oak://?emulate=rag_wipe`` (see
drivers/oak_camera.py, which is why this lives among the drivers), or ``toolpuppet emulate oak
--motion rag`` (app/emulate_oak.py: the emulated frames through the host chain, against the truth).
Besides the core motions the emulator plays `pivot_rock` (CALIBRATION_MOTIONS), the grip
calibration's rocking and guided pose: ``toolpuppet calibrate grip --tool rag --source
'oak://?emulate=pivot_rock'``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from toolpuppet.core.motions import RAG_WALL_X, motion
from toolpuppet.core.rotations import quat_to_matrix

from .oak_host import CameraFrame, Intrinsics
from .oak_pose import RAG_TAG_R, RAG_TAG_T, CameraRig, stereo_depth_sigma
from .tag36h11 import tag_cells

BLACK, WHITE = 25.0, 225.0


def look_at_camera(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """R_world_cam of a camera at `eye` looking at `target` (camera x right, y down, z forward)."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


# What a person does for `toolpuppet calibrate grip` in front of the camera (core.calibration's
# pivot motion): the rag held by its grip 12 cm in front of the wall patch, rocked about the grip
# (its tag stays in view), then held in the guided pose. The grip is a little off the rag's centre
# (PIVOT_GRIP, rag tool frame) and turned as the rag profile's is, so calibrating `rag` from
# `oak://?emulate=pivot_rock` finds PIVOT_GRIP and about the profile's orientation.
PIVOT_GRIP = np.array([-0.03, 0.015, -0.02])
PIVOT_GRIP_RPY_DEG = np.array([-104.4, 54.5, 126.1])
PIVOT_AT = np.array([RAG_WALL_X - 0.12, -0.22, 1.12])


def _pivot_rock():
    from toolpuppet.core.calibration import GUIDED_HAND_MATRIX, pivot_rocking_motion
    from toolpuppet.core.profile import rpy_quat
    from toolpuppet.core.rotations import matrix_to_quat, quat_conj, quat_mul
    hold = quat_mul(matrix_to_quat(GUIDED_HAND_MATRIX), quat_conj(rpy_quat(PIVOT_GRIP_RPY_DEG)))  # R_hand R_gripᵀ
    return pivot_rocking_motion(PIVOT_GRIP, PIVOT_AT, base_quat=hold, hold_quat=hold, rock_s=20.0, move_s=0.6,
                                hold_s=8.0, name="pivot_rock", tool="rag")


CALIBRATION_MOTIONS = {"pivot_rock": _pivot_rock}
"""Calibration motions the emulator plays besides core.motions.MOTIONS (name → factory)."""


def resolve_motion(name: str):
    """A core motion (by name or tool name) or one of the calibration motions."""
    if name in CALIBRATION_MOTIONS:
        return CALIBRATION_MOTIONS[name]()
    try:
        return motion(name)
    except KeyError as e:
        raise KeyError(f"{e.args[0]}, or a calibration motion: {', '.join(CALIBRATION_MOTIONS)}") from None


@dataclass
class WorldTag:
    """A tag fixed in the world (for calibration): pose tag → world, id, black-square size."""

    tag_id: int = 0
    size: float = 0.16
    R: np.ndarray = field(default_factory=lambda: RAG_TAG_R.copy())     # facing −X, like the rag's tag
    t: np.ndarray = field(default_factory=lambda: np.array([RAG_WALL_X - 0.001, -0.70, 1.45]))


@dataclass
class Occluder:
    """A sphere (radius m) moving from `start` to `end` (world) during [t0, t1] s of motion time."""

    t0: float
    t1: float
    start: np.ndarray
    end: np.ndarray
    radius: float = 0.06
    shade: float = 70.0


@dataclass
class EmulatorConfig:
    motion: str = "rag_wipe"
    width: int = 640
    height: int = 400
    fps: float = 30.0
    camera_eye: tuple = (-0.75, -0.70, 1.60)          # ~1.5 m from the wall patch, above-right of the worker
    camera_target: tuple = (RAG_WALL_X, -0.22, 1.12)
    tag_id: int = 3
    tag_size: float = 0.12
    tag_R: np.ndarray = field(default_factory=lambda: RAG_TAG_R.copy())
    tag_t: np.ndarray = field(default_factory=lambda: RAG_TAG_T.copy())
    world_tag: WorldTag | None = None
    occluders: list = field(default_factory=list)
    blur_px: float = 1.0
    noise_gray: float = 4.0
    disparity_sigma_px: float = 0.1
    baseline_m: float = 0.075
    depth_dropout: float = 0.02
    drop_prob: float = 0.0
    seed: int = 0
    show_tool_tag: bool = True

    def intrinsics(self) -> Intrinsics:
        return Intrinsics.oak_d_mono(self.width, self.height)

    def R_world_cam(self) -> np.ndarray:
        return look_at_camera(self.camera_eye, self.camera_target)

    def rig(self) -> CameraRig:
        return CameraRig(self.tag_id, self.tag_size, self.R_world_cam(), np.asarray(self.camera_eye, float),
                         np.asarray(self.tag_R, float), np.asarray(self.tag_t, float))


@dataclass(frozen=True)
class Truth:
    t: float
    tool_position: np.ndarray
    tool_R: np.ndarray
    R_cam_tag: np.ndarray
    t_cam_tag: np.ndarray
    occluded: bool


def _gauss_blur(img: np.ndarray, sigma: float) -> np.ndarray:
    if sigma <= 0:
        return img
    r = max(1, int(math.ceil(3 * sigma)))
    x = np.arange(-r, r + 1)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    k /= k.sum()
    p = np.pad(img, r, mode="edge")
    tmp = sum(k[i] * p[:, i:i + img.shape[1]] for i in range(2 * r + 1))
    return sum(k[i] * tmp[i:i + img.shape[0], :] for i in range(2 * r + 1))


class OakEmulator:
    """Renders CameraFrames of the configured scene; deterministic for a seed."""

    def __init__(self, cfg: EmulatorConfig | None = None) -> None:
        self.cfg = cfg = cfg or EmulatorConfig()
        self.motion = resolve_motion(cfg.motion)
        self.intr = cfg.intrinsics()
        self.Rwc = cfg.R_world_cam()
        self.C = np.asarray(cfg.camera_eye, float)
        self.rng = np.random.default_rng(cfg.seed)
        W, H = cfg.width, cfg.height
        u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
        self._rays_cam = np.stack([(u - self.intr.cx) / self.intr.fx, (v - self.intr.cy) / self.intr.fy,
                                   np.ones_like(u)], axis=-1)
        self._tool_cells = tag_cells(cfg.tag_id).astype(float) / 255.0
        self._world_cells = tag_cells(cfg.world_tag.tag_id).astype(float) / 255.0 if cfg.world_tag else None
        self._bg_mono, self._bg_z = self._background()

    # --- scene pieces --------------------------------------------------------------------------
    def _background(self):
        """Wall and floor: intensity and camera z for every pixel (static)."""
        d = self._rays_cam @ self.Rwc.T
        big = np.full(d.shape[:2], np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            lw = np.where(d[..., 0] > 1e-9, (RAG_WALL_X - self.C[0]) / d[..., 0], np.inf)
            lf = np.where(d[..., 2] < -1e-9, -self.C[2] / d[..., 2], np.inf)
        lam = np.minimum(np.minimum(lw, lf), big)
        hit = self.C + lam[..., None] * d
        wall = lw <= lf
        tex_w = 125 + 30 * np.sin(hit[..., 1] * 17.0) * np.sin(hit[..., 2] * 23.0)
        tex_f = 90 + 20 * np.sin(hit[..., 0] * 11.0 + hit[..., 1] * 7.0)
        mono = np.where(wall, tex_w, tex_f)
        mono = np.where(np.isfinite(lam), mono, 160.0)
        wt = self.cfg.world_tag
        if wt is not None:        # static: drawn (supersampled) into the background once
            R, tt = self.Rwc.T @ wt.R, self.Rwc.T @ (wt.t - self.C)
            box = self._bbox(R, tt, 0.13)
            if box is not None:
                x0, y0, x1, y1 = box
                base = self._rays_cam[y0:y1, x0:x1]
                zb = lam[y0:y1, x0:x1]
                S = 4
                acc = np.zeros(zb.shape)
                for dy in (np.arange(S) + 0.5) / S - 0.5:
                    for dx in (np.arange(S) + 0.5) / S - 0.5:
                        ll, ab = self._planar(base + np.array([dx / self.intr.fx, dy / self.intr.fy, 0.0]), R, tt)
                        val, inside = self._tag_shade(self._world_cells, wt.size, ab)
                        acc += np.where(inside & (ll > 0) & (ll < zb), val, mono[y0:y1, x0:x1])
                ll, ab = self._planar(base, R, tt)
                _, inside = self._tag_shade(self._world_cells, wt.size, ab)
                mono[y0:y1, x0:x1] = acc / (S * S)
                lam = lam.copy()
                lam[y0:y1, x0:x1] = np.where(inside & (ll > 0) & (ll < zb), ll, zb)
        return mono, lam          # lam == camera z (rays have z = 1)

    def _planar(self, rays_cam, R_cam_p, t_cam_p):
        """Ray hits on the plane z = 0 of a frame (R, t in the camera): z (M,), plane coords (M, 2)."""
        n = R_cam_p[:, 2]
        denom = rays_cam @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = np.where(np.abs(denom) > 1e-12, (n @ t_cam_p) / denom, np.inf)
        pts = lam[..., None] * rays_cam - t_cam_p
        ab = pts @ R_cam_p[:, :2]
        return lam, ab

    def _tag_shade(self, cells, size, ab):
        """Intensity (M,) and inside mask of a tag plate (10 cells, the black square 8 of them)."""
        cell = size / 8.0
        half = 5 * cell
        col = np.floor((ab[..., 0] + half) / cell).astype(int)
        row = np.floor((half - ab[..., 1]) / cell).astype(int)
        inside = (col >= 0) & (col < 10) & (row >= 0) & (row < 10)
        val = cells[np.clip(row, 0, 9), np.clip(col, 0, 9)]
        return BLACK + (WHITE - BLACK) * val, inside

    def _rag(self, ab):
        inside = (np.abs(ab[..., 0]) < 0.10) & (np.abs(ab[..., 1]) < 0.10)
        return 185.0 + 10 * np.sin(ab[..., 0] * 90) * np.cos(ab[..., 1] * 70), inside

    def _objects(self, t: float):
        """Planar objects in the camera frame at motion time t: (R_cam, t_cam, shade fn) and truth."""
        cfg = self.cfg
        pos, q = self.motion(t)
        Rwt = quat_to_matrix(q[0])
        pw = pos[0]
        Rcw = self.Rwc.T
        R_cam_tool = Rcw @ Rwt
        t_cam_tool = Rcw @ (pw - self.C)
        R_cam_tag = R_cam_tool @ cfg.tag_R
        t_cam_tag = R_cam_tool @ cfg.tag_t + t_cam_tool
        objs = []
        # the rag cloth lies on the wall: its plane is the tool's x = 0 plane (normal = tool x)
        R_rag = R_cam_tool @ RAG_TAG_R
        objs.append((R_rag, t_cam_tool + R_cam_tool @ np.array([-0.002, 0.0, 0.0]), self._rag))
        if cfg.show_tool_tag:
            objs.append((R_cam_tag, t_cam_tag, lambda ab: self._tag_shade(self._tool_cells, cfg.tag_size, ab)))
        return objs, (pw, Rwt, R_cam_tag, t_cam_tag)

    def _occluder(self, t: float):
        for o in self.cfg.occluders:
            if o.t0 <= t <= o.t1:
                a = (t - o.t0) / max(o.t1 - o.t0, 1e-9)
                c = np.asarray(o.start, float) * (1 - a) + np.asarray(o.end, float) * a
                return self.Rwc.T @ (c - self.C), o.radius, o.shade
        return None

    def _shade(self, rays, bg_mono, bg_z, objs, occ):
        mono, z = bg_mono.copy(), bg_z.copy()
        for R, tt, fn in objs:
            lam, ab = self._planar(rays, R, tt)
            val, inside = fn(ab)
            hit = inside & (lam > 0) & (lam < z)
            mono = np.where(hit, val, mono)
            z = np.where(hit, lam, z)
        if occ is not None:
            c, r, shade = occ
            # |λ r − c|² = r²: λ² |d|² − 2 λ d·c + |c|² − r² = 0
            dd = np.sum(rays * rays, -1)
            dc = rays @ c
            disc = dc ** 2 - dd * (c @ c - r * r)
            with np.errstate(invalid="ignore"):
                lam = (dc - np.sqrt(np.maximum(disc, 0))) / dd
            hit = (disc > 0) & (lam > 0) & (lam < z)
            mono = np.where(hit, shade, mono)
            z = np.where(hit, lam, z)
        return mono, z

    def _bbox(self, R, tt, half):
        """Pixel box (x0, y0, x1, y1) of a square of half-size `half` on a frame's z = 0 plane
        (for the occluder: R = I gives a camera-facing square), or None if off-screen/behind."""
        intr, cfg = self.intr, self.cfg
        corners = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]]) * half
        pc = corners @ R.T + tt
        if np.any(pc[:, 2] <= 0.05):
            return None
        u = pc[:, 0] / pc[:, 2] * intr.fx + intr.cx
        v = pc[:, 1] / pc[:, 2] * intr.fy + intr.cy
        x0, x1 = max(0, int(u.min()) - 3), min(cfg.width, int(u.max()) + 4)
        y0, y1 = max(0, int(v.min()) - 3), min(cfg.height, int(v.max()) + 4)
        if x1 <= x0 or y1 <= y0:
            return None
        return x0, y0, x1, y1

    # --- rendering -------------------------------------------------------------------------------
    def render(self, seq: int, t: float, timestamp: float | None = None) -> tuple[CameraFrame, Truth]:
        cfg, intr = self.cfg, self.intr
        objs, (pw, Rwt, R_ct, t_ct) = self._objects(t)
        occ = self._occluder(t)
        mono, z = self._bg_mono.copy(), self._bg_z.copy()
        boxes = [self._bbox(R, tt, 0.13) for R, tt, _ in objs]
        if occ is not None:
            boxes.append(self._bbox(np.eye(3), occ[0], occ[1] * 1.5))
        boxes = [b for b in boxes if b is not None]
        if boxes:   # objects only change pixels inside their boxes: shade their union once
            x0, y0 = min(b[0] for b in boxes), min(b[1] for b in boxes)
            x1, y1 = max(b[2] for b in boxes), max(b[3] for b in boxes)
            m, zz = self._shade(self._rays_cam[y0:y1, x0:x1], self._bg_mono[y0:y1, x0:x1],
                                self._bg_z[y0:y1, x0:x1], objs, occ)
            mono[y0:y1, x0:x1], z[y0:y1, x0:x1] = m, zz
        # supersample 4x4 inside the bounding boxes of the tags (anti-aliased edges)
        S = 4
        offs = (np.arange(S) + 0.5) / S - 0.5
        for R, tt, fn in objs[1:]:
            box = self._bbox(R, tt, 0.13)
            if box is None:
                continue
            x0, y0, x1, y1 = box
            acc = np.zeros((y1 - y0, x1 - x0))
            base = self._rays_cam[y0:y1, x0:x1]
            for dy in offs:
                for dx in offs:
                    rays = base + np.array([dx / intr.fx, dy / intr.fy, 0.0])
                    m, _ = self._shade(rays, self._bg_mono[y0:y1, x0:x1], self._bg_z[y0:y1, x0:x1], objs, occ)
                    acc += m
            mono[y0:y1, x0:x1] = acc / (S * S)
        mono = _gauss_blur(mono, cfg.blur_px)
        mono = mono + self.rng.normal(0.0, cfg.noise_gray, mono.shape)
        mono8 = np.clip(np.rint(mono), 0, 255).astype(np.uint8)
        # depth: noise growing with z², dropouts, no depth across depth edges
        zs = z + self.rng.normal(0.0, 1.0, z.shape) * stereo_depth_sigma(np.where(np.isfinite(z), z, 0), intr.fx,
                                                                           cfg.baseline_m, cfg.disparity_sigma_px)
        depth = np.where(np.isfinite(zs) & (zs > 0.1) & (zs < 15.0), np.rint(zs * 1000.0), 0)
        gx = np.abs(np.diff(z, axis=1, prepend=z[:, :1]))
        gy = np.abs(np.diff(z, axis=0, prepend=z[:1, :]))
        depth[(gx > 0.05) | (gy > 0.05)] = 0
        depth[self.rng.random(depth.shape) < cfg.depth_dropout] = 0
        depth16 = depth.astype(np.uint16)
        ts = time.monotonic() if timestamp is None else timestamp
        occluded = False
        if occ is not None:
            c, r, _ = occ
            occluded = bool(np.linalg.norm(np.cross(t_ct / np.linalg.norm(t_ct), c)) < r + cfg.tag_size) and c[2] < t_ct[2]
        frame = CameraFrame(mono8, depth16, intr, int(seq), float(ts), float(t))
        return frame, Truth(float(t), pw, Rwt, R_ct, t_ct, occluded)

    def frames(self, seconds: float, *, start: float = 0.0, timestamps: str = "motion"):
        """(frame, truth) at fps over `seconds`; a dropped frame leaves a gap in seq."""
        n = int(round(seconds * self.cfg.fps))
        t_host0 = time.monotonic()
        for k in range(n):
            t = start + k / self.cfg.fps
            if self.cfg.drop_prob and self.rng.random() < self.cfg.drop_prob:
                continue
            ts = t_host0 + k / self.cfg.fps if timestamps == "motion" else None
            yield self.render(k, t, ts)
