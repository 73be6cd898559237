"""The OAK's host-side chain, shared by the live driver, replay, the emulator and the tests.

    frame (rectified mono GRAY8 + depth RAW16 mm + intrinsics)
      → depthai AprilTag node, run on the host          → tag corners
      → depthai SpatialLocationCalculator, on the host  → depth over a 3×3 grid of ROIs on each tag
      → planar PnP from the corners (core.pnp, IPPE)    → tag pose in the camera frame
      → refined with the depth samples on the tag plane → tag pose (metres; x right, y down, z fwd)
      → camera→world extrinsics, tag→tool offset        → ToolSample (world: Z up, X forward)

    with HostTagChain(family="tag36h11") as chain:             # a host-only depthai pipeline
        obs = chain.process(frame)                             # FrameObservation (tags + spatial)

This module holds the frames and observations and the depthai steps; the pose steps (PnP, depth
refinement, extrinsics, tag → tool: `estimate_tag_pose`, `ToolPoseMapper`) are drivers/oak_pose.py.
`FrameObservation` is what a detections recording stores: replaying it needs no depthai at all
and gives the same samples (the pose math is deterministic numpy).

Conventions (verified against depthai 3.12 in tests/test_oak_host.py):
- depthai's AprilTag corners ``topLeft, topRight, bottomRight, bottomLeft`` are the tag's own
  corners (they turn with the tag): for the tag printed upright, image top-left first, clockwise.
- depthai reports corner pixels and places SpatialLocationCalculator rays with pixel i spanning
  [i, i+1); calibration intrinsics (OpenCV) put pixel i's centre at i. `DAI_PIXEL_OFFSET` (0.5)
  converts: this module works in the OpenCV convention throughout.
- Tag frame: origin at the tag centre, x to the printed tag's right, y up, z out of the printed
  face (toward whoever reads it); right-handed. A tag facing the camera squarely has
  R_cam_tag = diag(1, −1, −1).
"""

from __future__ import annotations

import datetime
import json
import math
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from toolpuppet.core.pnp import apply_homography, homography_dlt

from .base import SourceError

DAI_PIXEL_OFFSET = 0.5
FAMILIES = ("tag36h11", "tag16h5", "tag25h9", "tag36h10", "tagCircle21h7", "tagStandard41h12")
_FAMILY_ENUM = {"tag36h11": "TAG_36H11", "tag16h5": "TAG_16H5", "tag25h9": "TAG_25H9",
                "tag36h10": "TAG_36H10", "tagCircle21h7": "TAG_CIR21H7", "tagStandard41h12": "TAG_STAND41H12"}
GRID = np.array([-0.6, 0.0, 0.6])   # depth ROI centres on the tag, in half-sizes (3 × 3 grid)
ROI_HALF = 0.12                     # ROI half-width as a fraction of the tag's pixel side


def import_depthai(device: bool = False):
    """depthai, or a SourceError saying which extra to install.

    Importing depthai initialises its USB link layer, which warns "USB protocol not available"
    wherever there is no USB (a container, a server). That matters only to a live camera
    (`device=True`); for host nodes alone (replay, the emulator) the import runs with depthai's
    log level at "error" (unless DEPTHAI_LEVEL is set), so that warning is not printed.
    """
    quiet = not device and "depthai" not in sys.modules and "DEPTHAI_LEVEL" not in os.environ
    if quiet:
        os.environ["DEPTHAI_LEVEL"] = "error"
    try:
        import depthai as dai
    except ImportError:
        raise SourceError("oak:// sources and the OAK emulator need depthai 3: "
                          "install it with `pip install toolpuppet[oak]`") from None
    finally:
        if quiet:
            del os.environ["DEPTHAI_LEVEL"]
    if not hasattr(dai, "node") or not hasattr(dai.node, "AprilTag"):
        raise SourceError(f"depthai {getattr(dai, '__version__', '?')} is too old: oak:// needs depthai 3 "
                          "(`pip install toolpuppet[oak]`)")
    return dai


# --- data ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the rectified image (OpenCV convention: pixel i's centre at i)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_matrix(cls, K, width: int, height: int) -> "Intrinsics":
        K = np.asarray(K, dtype=float)
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height))

    @classmethod
    def oak_d_mono(cls, width: int = 640, height: int = 400) -> "Intrinsics":
        """Nominal OAK-D mono camera (OV9282, HFOV ≈ 72°) at `width` × `height`."""
        f = (width / 2) / math.tan(math.radians(71.9 / 2))
        return cls(f, f, (width - 1) / 2, (height - 1) / 2, width, height)

    def to_dict(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "width": self.width, "height": self.height}

    @classmethod
    def from_dict(cls, d: dict) -> "Intrinsics":
        try:
            out = cls(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]), int(d["width"]), int(d["height"]))
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"intrinsics need fx, fy, cx, cy, width, height: {e}") from None
        if not (out.fx > 0 and out.fy > 0 and out.width > 0 and out.height > 0):
            raise ValueError("intrinsics: focal lengths and size must be positive")
        return out

    def normalise(self, px: np.ndarray) -> np.ndarray:
        px = np.asarray(px, dtype=float)
        return np.stack([(px[..., 0] - self.cx) / self.fx, (px[..., 1] - self.cy) / self.fy], axis=-1)


@dataclass(frozen=True)
class CameraFrame:
    """One synchronized frame pair as the host chain takes it.

    mono (H, W) uint8 rectified image; depth (H, W) uint16 millimetres aligned to it (0 = no
    depth) or None; seq the device's frame number; timestamp seconds on the host monotonic clock
    (depthai `getTimestamp()`); device_time seconds on the device clock (`getTimestampDevice()`).
    """

    mono: np.ndarray
    depth: np.ndarray | None
    intrinsics: Intrinsics
    seq: int
    timestamp: float
    device_time: float = math.nan


@dataclass(frozen=True)
class TagDetection:
    """A detected tag: corners (4, 2) pixels, OpenCV convention, in depthai's order TL, TR, BR, BL."""

    id: int
    corners: np.ndarray
    hamming: int = 0
    margin: float = 0.0

    def to_dict(self) -> dict:
        return {"id": self.id, "corners": self.corners.tolist(), "hamming": self.hamming,
                "margin": float(self.margin)}

    @classmethod
    def from_dict(cls, d: dict) -> "TagDetection":
        c = np.asarray(d["corners"], dtype=float)
        if c.shape != (4, 2) or not np.all(np.isfinite(c)):
            raise ValueError("tag corners must be 4 finite (x, y) pairs")
        return cls(int(d["id"]), c, int(d.get("hamming", 0)), float(d.get("margin", 0.0)))


@dataclass(frozen=True)
class SpatialPoint:
    """One SpatialLocationCalculator result: the ROI (pixel bounds x0, y0, x1, y1, half-open),
    the reported coordinates xyz_mm (x right, y down, z forward) and valid-pixel count."""

    tag_id: int
    roi: tuple[int, int, int, int]
    xyz_mm: np.ndarray
    pixels: int

    @property
    def z(self) -> float:
        return float(self.xyz_mm[2]) * 1e-3

    def ray(self, intr: Intrinsics) -> np.ndarray:
        """The ray (x, y, 1) through the mean pixel centre of the ROI (OpenCV convention)."""
        x0, y0, x1, y1 = self.roi
        u, v = (x0 + x1 - 1) / 2.0, (y0 + y1 - 1) / 2.0
        return np.array([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1.0])

    def to_dict(self) -> dict:
        return {"tag": self.tag_id, "roi": list(self.roi), "xyz_mm": self.xyz_mm.tolist(), "n": self.pixels}

    @classmethod
    def from_dict(cls, d: dict) -> "SpatialPoint":
        roi = tuple(int(v) for v in d["roi"])
        xyz = np.asarray(d["xyz_mm"], dtype=float)
        if len(roi) != 4 or xyz.shape != (3,):
            raise ValueError("spatial point needs roi [x0, y0, x1, y1] and xyz_mm [x, y, z]")
        return cls(int(d["tag"]), roi, xyz, int(d.get("n", 0)))


@dataclass(frozen=True)
class FrameObservation:
    """What the depthai nodes found in one frame; what a detections recording keeps."""

    seq: int
    timestamp: float
    device_time: float
    intrinsics: Intrinsics
    tags: tuple[TagDetection, ...] = ()
    spatial: tuple[SpatialPoint, ...] = ()
    host_time_ns: int = 0

    def tag(self, tag_id: int) -> TagDetection | None:
        for t in self.tags:
            if t.id == tag_id:
                return t
        return None

    def to_json(self) -> bytes:
        d = {"seq": self.seq, "ts": self.timestamp, "ts_device": None if math.isnan(self.device_time) else self.device_time,
             "tags": [t.to_dict() for t in self.tags], "spatial": [s.to_dict() for s in self.spatial]}
        return json.dumps(d, separators=(",", ":"), allow_nan=False).encode("utf-8")

    @classmethod
    def from_json(cls, data: bytes, intrinsics: Intrinsics, host_time_ns: int = 0) -> "FrameObservation":
        d = json.loads(data.decode("utf-8"))
        if not isinstance(d, dict):
            raise ValueError("a detections record must be a JSON object")
        dev = d.get("ts_device")
        return cls(int(d["seq"]), float(d["ts"]), math.nan if dev is None else float(dev), intrinsics,
                   tuple(TagDetection.from_dict(t) for t in d.get("tags", [])),
                   tuple(SpatialPoint.from_dict(s) for s in d.get("spatial", [])), host_time_ns)


# --- geometry helpers ------------------------------------------------------------------------------
def tag_model_corners(tag_size: float) -> np.ndarray:
    """Model points (4, 2) on the tag plane in depthai's corner order TL, TR, BR, BL (tag frame x
    right, y up): (−s/2, s/2), (s/2, s/2), (s/2, −s/2), (−s/2, −s/2)."""
    h = tag_size / 2.0
    return np.array([[-h, h], [h, h], [h, -h], [-h, -h]])


def spatial_rois(corners: np.ndarray, width: int, height: int) -> list[tuple[int, int, int, int]]:
    """Pixel ROIs (x0, y0, x1, y1, half-open) for the 3×3 depth grid on a tag, clipped to the image;
    empty ones are dropped."""
    H = homography_dlt(tag_model_corners(2.0), corners)
    g = np.array([[gx, gy] for gy in GRID[::-1] for gx in GRID])
    centres = apply_homography(H, g)
    side = float(np.mean(np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)))
    half = max(1.5, ROI_HALF * side)
    out = []
    for u, v in centres:
        x0, x1 = int(round(u - half + 0.5)), int(round(u + half + 0.5))
        y0, y1 = int(round(v - half + 0.5)), int(round(v + half + 0.5))
        x0, y0, x1, y1 = max(0, x0), max(0, y0), min(width, x1), min(height, y1)
        if x1 > x0 and y1 > y0:
            out.append((x0, y0, x1, y1))
    return out


# --- the depthai host pipeline -----------------------------------------------------------------------
class HostTagChain:
    """A host-only depthai pipeline (`Pipeline(False)`, no device) with the AprilTag and the
    SpatialLocationCalculator nodes run on the host; `process(frame)` feeds one frame through.

    Not thread-safe: one thread calls `process`. Use as a context manager (depthai aborts the
    interpreter if a started pipeline is destroyed without stop).
    """

    def __init__(self, *, family: str = "tag36h11", decimate: int = 2, threads: int = 1,
                 max_hamming: int = 1, refine_edges: bool = True, timeout_s: float = 2.0) -> None:
        if family not in _FAMILY_ENUM:
            raise SourceError(f"unknown tag family {family!r}; families: {', '.join(FAMILIES)}")
        dai = self.dai = import_depthai()
        self.family, self.timeout = family, datetime.timedelta(seconds=timeout_s)
        self.pipeline = p = dai.Pipeline(False)
        self.tag = p.create(dai.node.AprilTag)
        self.tag.setRunOnHost(True)
        self.tag.setNumThreads(int(threads))
        cfg = self.tag.initialConfig
        cfg.setFamily(getattr(dai.AprilTagConfig.Family, _FAMILY_ENUM[family]))
        cfg.quadDecimate = int(decimate)
        cfg.refineEdges = bool(refine_edges)
        cfg.maxHammingDistance = int(max_hamming)
        self.slc = p.create(dai.node.SpatialLocationCalculator)
        self.slc.setRunOnHost(True)
        self.slc.inputConfig.setWaitForMessage(True)      # each depth frame pairs with its own ROIs
        self.q_img = self.tag.inputImage.createInputQueue(4, True)
        self.q_tags = self.tag.out.createOutputQueue(4, True)
        self.q_depth = self.slc.inputDepth.createInputQueue(4, True)
        self.q_cfg = self.slc.inputConfig.createInputQueue(4, True)
        self.q_spatial = self.slc.out.createOutputQueue(4, True)
        p.start()
        self._closed = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.pipeline.stop()
            self.pipeline.wait()
        except Exception:
            pass
        try:
            self.pipeline.__exit__(None, None, None)
        except Exception:
            pass

    def _img(self, arr: np.ndarray, typ, intr: Intrinsics, seq: int, ts: float, dev: float):
        dai = self.dai
        f = dai.ImgFrame()
        f.setType(typ)
        f.setWidth(arr.shape[1])
        f.setHeight(arr.shape[0])
        f.setData(np.ascontiguousarray(arr).view(np.uint8).ravel())
        f.setSequenceNum(int(seq))
        f.setTimestamp(datetime.timedelta(seconds=ts))
        if not math.isnan(dev):
            f.setTimestampDevice(datetime.timedelta(seconds=dev))
        # depthai's own pixel convention: shift the principal point by +0.5 (see module doc)
        K = intr.K
        K[0, 2] += DAI_PIXEL_OFFSET
        K[1, 2] += DAI_PIXEL_OFFSET
        f.setTransformation(dai.ImgTransformation(intr.width, intr.height, K.tolist()))
        return f

    def detect(self, frame: CameraFrame) -> tuple[TagDetection, ...]:
        dai = self.dai
        mono = np.asarray(frame.mono)
        if mono.dtype != np.uint8 or mono.ndim != 2:
            raise ValueError("mono frames must be (H, W) uint8")
        self.q_img.send(self._img(mono, dai.ImgFrame.Type.GRAY8, frame.intrinsics, frame.seq,
                                  frame.timestamp, frame.device_time))
        msg = self.q_tags.get(self.timeout)
        if msg is None:
            raise RuntimeError("AprilTag host node gave no result in time")
        out = []
        for a in msg.aprilTags:
            c = np.array([[a.topLeft.x, a.topLeft.y], [a.topRight.x, a.topRight.y],
                          [a.bottomRight.x, a.bottomRight.y], [a.bottomLeft.x, a.bottomLeft.y]]) - DAI_PIXEL_OFFSET
            out.append(TagDetection(int(a.id), c, int(a.hamming), float(a.decisionMargin)))
        out.sort(key=lambda t: t.id)
        return tuple(out)

    def spatial(self, frame: CameraFrame, tags: tuple[TagDetection, ...]) -> tuple[SpatialPoint, ...]:
        dai = self.dai
        if frame.depth is None or not tags:
            return ()
        depth = np.asarray(frame.depth)
        if depth.dtype != np.uint16 or depth.shape != frame.mono.shape:
            raise ValueError("depth frames must be uint16 millimetres, the size of the mono frame")
        W, H = frame.intrinsics.width, frame.intrinsics.height
        owners, rois, cfgs = [], [], []
        for t in tags:
            for r in spatial_rois(t.corners, W, H):
                d = dai.SpatialLocationCalculatorConfigData()
                d.roi = dai.Rect(dai.Point2f(r[0] / W, r[1] / H), dai.Point2f(r[2] / W, r[3] / H))
                d.depthThresholds.lowerThreshold = 100
                d.depthThresholds.upperThreshold = 20000
                d.calculationAlgorithm = dai.SpatialLocationCalculatorAlgorithm.MEDIAN
                d.stepSize = 1                      # every pixel: the sampled set stays centred on the ROI
                cfgs.append(d)
                owners.append(t.id)
                rois.append(r)
        if not cfgs:
            return ()
        cfg = dai.SpatialLocationCalculatorConfig()
        cfg.setROIs(cfgs)
        cfg.setSequenceNum(int(frame.seq))
        self.q_cfg.send(cfg)
        self.q_depth.send(self._img(depth, dai.ImgFrame.Type.RAW16, frame.intrinsics, frame.seq,
                                    frame.timestamp, frame.device_time))
        msg = self.q_spatial.get(self.timeout)
        if msg is None:
            raise RuntimeError("SpatialLocationCalculator host node gave no result in time")
        locs = msg.getSpatialLocations()
        if len(locs) != len(rois):
            raise RuntimeError(f"SpatialLocationCalculator returned {len(locs)} locations for {len(rois)} ROIs")
        out = []
        for owner, r, s in zip(owners, rois, locs):
            c = s.spatialCoordinates
            out.append(SpatialPoint(owner, r, np.array([c.x, c.y, c.z]), int(s.depthAveragePixelCount)))
        return tuple(out)

    def process(self, frame: CameraFrame, host_time_ns: int | None = None) -> FrameObservation:
        """Tags and spatial locations of one frame."""
        tags = self.detect(frame)
        spatial = self.spatial(frame, tags)
        return FrameObservation(int(frame.seq), float(frame.timestamp), float(frame.device_time), frame.intrinsics,
                                tags, spatial, time.monotonic_ns() if host_time_ns is None else host_time_ns)
