"""The OAK chain's pose steps, pure numpy (no depthai): a `FrameObservation` (tag corners and depth
samples, drivers/oak_host.py) → the tag's pose in the camera frame → the tool's pose in the world.

    pose = estimate_tag_pose(obs, tag_id=3, tag_size=0.12)     # TagPose (corners-only and refined)
    sample = ToolPoseMapper(rig).sample(obs, source="oak://")  # ToolSample

Planar PnP from the corners (core.pnp, IPPE) gives both candidate poses; the depth samples on the
tag plane pick the branch and refine it (`PoseSettings`: the noise levels and gates). `CameraRig`
holds the camera→world extrinsics and the tag's place on the tool. Conventions as in
drivers/oak_host.py (tag frame x right, y up, z out of the printed face; camera x right, y down,
z forward).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from toolpuppet.core.pnp import PlanarPose, planar_pose_candidates, refine_planar_pose
from toolpuppet.core.rotations import matrix_to_quat, quat_to_matrix

from .oak_host import FrameObservation, tag_model_corners
from .sample import ToolSample


def stereo_depth_sigma(z: np.ndarray, focal_px: float, baseline_m: float = 0.075,
                       disparity_sigma_px: float = 0.1) -> np.ndarray:
    """Per-pixel stereo depth noise σ_z = z²·σ_d / (f·B) (metres), the OAK-D's 7.5 cm baseline."""
    return np.asarray(z, float) ** 2 * disparity_sigma_px / (focal_px * baseline_m)


@dataclass(frozen=True)
class TagPose:
    """A tag's pose in the camera frame (tag → camera), from its corners and refined with depth.

    corners_only: the PnP pose (IPPE + LM on corners); pose: refined with the depth samples (equal
    to corners_only when the frame had no usable depth); ambiguity: reprojection RMS ratio of the
    best to the second IPPE solution (near 1 = the flip is ambiguous from corners alone).
    """

    tag_id: int
    pose: PlanarPose
    corners_only: PlanarPose
    depth_points: int
    ambiguity: float

    @property
    def R(self) -> np.ndarray:
        return self.pose.R

    @property
    def t(self) -> np.ndarray:
        return self.pose.t


@dataclass
class PoseSettings:
    """Noise levels and gates of the pose fit."""

    sigma_px: float = 0.25              # corner noise, pixels
    baseline_m: float = 0.075           # stereo baseline (OAK-D)
    disparity_sigma_px: float = 0.1     # per-pixel subpixel disparity noise
    roi_effective_pixels: int = 9       # independent depth samples per ROI (stereo noise is correlated)
    depth_gate_m: float = 0.05          # depth samples farther than this from the corners' plane are occluders
    max_rms_px: float = 2.0             # a fit worse than this is rejected (invalid sample)
    use_depth: bool = True


def estimate_tag_pose(obs: FrameObservation, tag_id: int, tag_size: float,
                      settings: PoseSettings | None = None) -> TagPose | None:
    """The pose of tag `tag_id` in `obs`, or None if it was not seen or the fit is implausible."""
    st = settings or PoseSettings()
    det = obs.tag(tag_id)
    if det is None:
        return None
    intr = obs.intrinsics
    model = tag_model_corners(tag_size)
    cands = planar_pose_candidates(model, intr.normalise(det.corners))
    if not cands:
        return None
    K = intr.K
    refined = [refine_planar_pose(R, t, model, det.corners, K, sigma_px=st.sigma_px) for R, t, _ in cands]
    amb = 0.0
    if len(refined) > 1:
        amb = (refined[0].rms_px + 1e-9) / (refined[1].rms_px + 1e-9)
    pts = [s for s in obs.spatial if s.tag_id == tag_id and s.z > 0]
    best_c = min(refined, key=lambda p: p.rms_px)
    best, used = best_c, 0
    if st.use_depth and pts:
        rays = np.array([s.ray(intr) for s in pts])
        z = np.array([s.z for s in pts])
        n_eff = np.array([max(1, min(s.pixels, st.roi_effective_pixels)) for s in pts])
        sz = np.maximum(stereo_depth_sigma(z, intr.fx, st.baseline_m, st.disparity_sigma_px) / np.sqrt(n_eff), 5e-4)
        # both IPPE branches, scored on corners + depth: the depth settles the planar flip
        scored = []
        for c in refined:
            n = c.R[:, 2]
            zp = (n @ c.t) / (rays @ n)
            keep = np.abs(zp - z) <= st.depth_gate_m
            if keep.sum() < 3:
                continue
            e = np.minimum(np.abs(zp - z)[keep] / sz[keep], 3.0)
            scored.append((8 * (c.rms_px / st.sigma_px) ** 2 + float(e @ e), c, keep))
        if scored:
            _, c, keep = min(scored, key=lambda s: s[0])
            best = refine_planar_pose(c.R, c.t, model, det.corners, K, sigma_px=st.sigma_px,
                                      rays=rays[keep], z=z[keep], sigma_z=sz[keep])
            used = best.depth_used
    if not (best.rms_px <= st.max_rms_px and np.all(np.isfinite(best.t)) and best.t[2] > 0):
        return None
    return TagPose(tag_id, best, best_c, used, amb)


# --- rig: extrinsics and tag → tool ------------------------------------------------------------------
@dataclass
class CameraRig:
    """Where the camera is and how the tag sits on the tool.

    R_world_cam, t_world_cam: camera → world (world Z up, X forward, Y left); R_tool_tag,
    t_tool_tag: tag frame → tool frame (the tag's pose on the tool); tag_id / tag_size the tool's tag.
    """

    tag_id: int = 0
    tag_size: float = 0.12
    R_world_cam: np.ndarray = field(default_factory=lambda: np.eye(3))
    t_world_cam: np.ndarray = field(default_factory=lambda: np.zeros(3))
    R_tool_tag: np.ndarray = field(default_factory=lambda: np.eye(3))
    t_tool_tag: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def tool_pose(self, R_cam_tag: np.ndarray, t_cam_tag: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool pose in the world (R, p) from a tag pose in the camera."""
        R_wt = self.R_world_cam @ R_cam_tag
        p_wt = self.R_world_cam @ t_cam_tag + self.t_world_cam
        R_tag_tool = self.R_tool_tag.T
        R = R_wt @ R_tag_tool
        p = p_wt - R @ self.t_tool_tag
        return R, p

    def to_dict(self) -> dict:
        return {"tag_id": self.tag_id, "tag_size": self.tag_size,
                "camera_to_world": {"position": self.t_world_cam.tolist(),
                                    "quat_xyzw": matrix_to_quat(self.R_world_cam).tolist(),
                                    "matrix": self.R_world_cam.tolist()},
                "tag_in_tool": {"position": self.t_tool_tag.tolist(),
                                "quat_xyzw": matrix_to_quat(self.R_tool_tag).tolist(),
                                "matrix": self.R_tool_tag.tolist()}}

    @classmethod
    def from_dict(cls, d: dict) -> "CameraRig":
        def pose(key):
            e = d.get(key) or {}
            p = np.asarray(e.get("position", [0, 0, 0]), float)
            q = np.asarray(e.get("quat_xyzw", [0, 0, 0, 1]), float)
            if p.shape != (3,) or q.shape != (4,) or not np.all(np.isfinite(p)) or not abs(np.linalg.norm(q) - 1) < 1e-3:
                raise ValueError(f"{key}: needs position [x, y, z] and a unit quat_xyzw")
            if "matrix" in e:      # the exact matrix, so a replay computes bit-for-bit what live did
                M = np.asarray(e["matrix"], float)
                if M.shape != (3, 3) or not np.allclose(M @ M.T, np.eye(3), atol=1e-6) or np.linalg.det(M) < 0:
                    raise ValueError(f"{key}: matrix must be a 3x3 rotation")
                return M, p
            return quat_to_matrix(q / np.linalg.norm(q)), p
        Rw, tw = pose("camera_to_world")
        Rt, tt = pose("tag_in_tool")
        return cls(int(d.get("tag_id", 0)), float(d.get("tag_size", 0.12)), Rw, tw, Rt, tt)


# Tag on the back of the rag (the face away from the wall): tag z = −tool x, tag x = −tool y,
# tag y = tool z; 1 cm behind the rag's contact point.
RAG_TAG_R = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
RAG_TAG_T = np.array([-0.01, 0.0, 0.0])


class ToolPoseMapper:
    """FrameObservation → ToolSample through a CameraRig; invalid when the tag is missing."""

    def __init__(self, rig: CameraRig, settings: PoseSettings | None = None) -> None:
        self.rig, self.settings = rig, settings or PoseSettings()
        self.last: TagPose | None = None

    def sample(self, obs: FrameObservation, source: str = "") -> ToolSample:
        tp = estimate_tag_pose(obs, self.rig.tag_id, self.rig.tag_size, self.settings)
        self.last = tp
        dev = obs.device_time
        if tp is None:   # not seen (occluded, out of view) or rejected: never the last pose again
            return ToolSample(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), False, obs.seq, dev, obs.host_time_ns, source)
        R, p = self.rig.tool_pose(tp.R, tp.t)
        return ToolSample(p, matrix_to_quat(R), True, obs.seq, dev, obs.host_time_ns, source)
