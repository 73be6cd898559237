"""Camera → world extrinsics from a world tag of known pose (`toolpuppet calibrate camera`).

A tag fixed in the world (on the wall or the floor, its pose measured: tag → world) is watched
for a few seconds. Every frame gives T_world_cam = T_world_tag · T_cam_tag⁻¹ from the same host
chain the driver uses (depthai AprilTag + SpatialLocationCalculator on the host, planar PnP with
depth); the frames are averaged (chordal mean rotation, mean position) after dropping outliers
(> 3 median absolute deviations), and the residual — each frame's deviation from the mean, and the
corner reprojection RMS — is reported. The result is written atomically (temp file, fsync,
rename) as JSON under calibration/ and read back by `oak://?extrinsics=FILE`.

    result = calibrate_camera("oak://", world_tag_id=0, world_tag_size=0.16,
                              world_tag_position=(0.519, -0.70, 1.45), world_tag_quat=(...), seconds=3)
    print(result.report())
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np

from toolpuppet.app.calib_files import atomic_write_text
from toolpuppet.core.pnp import average_poses
from toolpuppet.core.rotations import matrix_to_quat, quat_to_matrix
from toolpuppet.drivers.base import SourceError
from toolpuppet.drivers.oak_host import CameraFrame, HostTagChain
from toolpuppet.drivers.oak_pose import PoseSettings, estimate_tag_pose

FORMAT = "toolpuppet-camera-extrinsics"


def default_path(name: str = "oak") -> Path:
    """calibration/camera_<name>.json inside the installed toolpuppet.calibration package."""
    import toolpuppet.calibration as cal
    return Path(cal.__file__).parent / f"camera_{name}.json"


@dataclass
class CameraCalibration:
    R_world_cam: np.ndarray
    t_world_cam: np.ndarray
    frames_seen: int
    frames_used: int
    position_rms_m: float          # per-frame camera position deviation from the mean (RMS)
    rotation_rms_deg: float        # per-frame camera rotation deviation from the mean (RMS)
    reprojection_rms_px: float     # corner reprojection RMS of the per-frame fits
    intrinsics: dict
    world_tag: dict
    path: Path | None = None

    def to_dict(self) -> dict:
        return {"format": FORMAT, "version": 1, "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "camera_to_world": {"position": self.t_world_cam.tolist(),
                                    "quat_xyzw": matrix_to_quat(self.R_world_cam).tolist()},
                "intrinsics": self.intrinsics, "world_tag": self.world_tag,
                "frames": {"seen": self.frames_seen, "used": self.frames_used},
                "residual": {"position_rms_m": self.position_rms_m, "rotation_rms_deg": self.rotation_rms_deg,
                             "reprojection_rms_px": self.reprojection_rms_px}}

    def report(self) -> str:
        p, q = self.t_world_cam, matrix_to_quat(self.R_world_cam)
        where = f" → {self.path}" if self.path else ""
        return (f"camera at ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) m, quat xyzw ({q[0]:.5f}, {q[1]:.5f}, {q[2]:.5f}, "
                f"{q[3]:.5f}); {self.frames_used}/{self.frames_seen} frames; residual: position "
                f"{self.position_rms_m * 1e3:.2f} mm RMS, rotation {self.rotation_rms_deg:.3f}° RMS, corners "
                f"{self.reprojection_rms_px:.2f} px RMS{where}")


def extrinsics_from_frames(frames: Iterable[CameraFrame], *, world_tag_id: int, world_tag_size: float,
                           R_world_tag: np.ndarray, t_world_tag: np.ndarray, family: str = "tag36h11",
                           settings: PoseSettings | None = None, min_frames: int = 5) -> CameraCalibration:
    """Average T_world_cam over the frames in which the world tag is seen."""
    Rs, ts, rms = [], [], []
    seen = 0
    intr = None
    with HostTagChain(family=family) as chain:
        for frame in frames:
            seen += 1
            intr = frame.intrinsics
            tp = estimate_tag_pose(chain.process(frame), world_tag_id, world_tag_size, settings)
            if tp is None:
                continue
            R_ct, t_ct = tp.R, tp.t
            R_wc = R_world_tag @ R_ct.T
            Rs.append(R_wc)
            ts.append(t_world_tag - R_wc @ t_ct)
            rms.append(tp.pose.rms_px)
    if len(Rs) < min_frames:
        raise SourceError(f"world tag {world_tag_id} ({family}, {world_tag_size} m) seen in {len(Rs)} of {seen} "
                          f"frames; need at least {min_frames}: check the tag id, size and that it is in view")
    Rs, ts = np.array(Rs), np.array(ts)
    Rm, tm, ang, dev = average_poses(Rs, ts)
    # drop outliers (> 3 MAD in position or angle), then average again
    keep = np.ones(len(Rs), bool)
    for x in (ang, dev):
        med = np.median(x)
        mad = np.median(np.abs(x - med)) + 1e-12
        keep &= x <= med + 3 * 1.4826 * mad + 1e-9
    if keep.sum() >= min_frames:
        Rm, tm, ang, dev = average_poses(Rs[keep], ts[keep])
    used = int(keep.sum()) if keep.sum() >= min_frames else len(Rs)
    return CameraCalibration(Rm, tm, seen, used, float(np.sqrt(np.mean(dev ** 2))),
                             float(np.degrees(np.sqrt(np.mean(ang ** 2)))),
                             float(np.sqrt(np.mean(np.square(rms)))), intr.to_dict() if intr else {},
                             {"id": world_tag_id, "size": world_tag_size, "family": family,
                              "position": np.asarray(t_world_tag, float).tolist(),
                              "quat_xyzw": matrix_to_quat(R_world_tag).tolist()})


def calibrate_camera(source: str = "oak://", *, world_tag_id: int = 0, world_tag_size: float = 0.16,
                     world_tag_position=(0.519, -0.70, 1.45), world_tag_quat=None, seconds: float = 3.0,
                     out: str | os.PathLike | None = None, name: str = "oak", family: str = "tag36h11",
                     frames: Iterable[CameraFrame] | None = None, save: bool = True) -> CameraCalibration:
    """Watch the world tag for `seconds` through `source` (an oak:// URI; `frames` overrides it),
    average the camera → world pose, report the residual and save it (atomically) to `out`
    (default calibration/camera_<name>.json). world_tag_quat (x, y, z, w) is the tag → world
    rotation; default: on a wall facing −X (the rag wall's orientation, as in the emulator)."""
    from toolpuppet.drivers.oak_pose import RAG_TAG_R
    R_wt = RAG_TAG_R.copy() if world_tag_quat is None else quat_to_matrix(np.asarray(world_tag_quat, float))
    t_wt = np.asarray(world_tag_position, float)
    if frames is None:
        frames = _frames_from_source(source, seconds)
    cal = extrinsics_from_frames(frames, world_tag_id=world_tag_id, world_tag_size=world_tag_size,
                                 R_world_tag=R_wt, t_world_tag=t_wt, family=family)
    if save:
        path = Path(out) if out is not None else default_path(name)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, json.dumps(cal.to_dict(), indent=2, allow_nan=False) + "\n")
        cal.path = path
    return cal


def _frames_from_source(source: str, seconds: float):
    from toolpuppet.drivers import open_source
    from toolpuppet.drivers.oak_camera import OakSource
    drv = open_source(source)
    if not isinstance(drv, OakSource):
        raise SourceError(f"calibrate camera needs a live oak:// source, not {source!r}")
    drv.open()
    stop = threading.Event()
    t_end = time.monotonic() + seconds
    try:
        for frame, _ in drv.frames(stop):
            yield frame
            if time.monotonic() >= t_end:
                break
    finally:
        stop.set()
        drv.close()


def emulated_calibration_frames(seconds: float = 2.0, *, fps: float = 15.0, seed: int = 0, **overrides):
    """Frames of the emulator's scene with a world tag on the wall (for tests and the demo)."""
    from toolpuppet.drivers.oak_emulator import EmulatorConfig, OakEmulator, WorldTag
    cfg = EmulatorConfig(fps=fps, seed=seed, world_tag=WorldTag(), **overrides)
    emu = OakEmulator(cfg)
    return cfg, (f for f, _ in emu.frames(seconds))


if __name__ == "__main__":   # python -m toolpuppet.app.calibrate_camera  (emulated)
    cfg, fr = emulated_calibration_frames()
    wt = cfg.world_tag
    c = calibrate_camera(frames=fr, world_tag_id=wt.tag_id, world_tag_size=wt.size, world_tag_position=wt.t,
                         world_tag_quat=matrix_to_quat(wt.R), save=False)
    print(c.report())
    print("true camera position", cfg.camera_eye)
    _ = math
