"""`oak://` — a Luxonis OAK-D (depthai 3) tracking the AprilTag on the tool.

    oak://                                  the first OAK found
    oak://14442C10D13EABCE00?tag=3&tag_size=0.12&fps=30&extrinsics=calibration/camera_oak.json
    oak://?emulate=rag_wipe                 no camera: the emulator's frames, same chain (see below)
    oak://?replay=sessions/take1&rerun=frames   a recorded session through the host nodes again

On the device: both mono cameras (CAM_B, CAM_C) → StereoDepth with depth aligned to the rectified
right image → host. On the host (drivers.oak_host): the rectified right image into depthai's
AprilTag node (run on the host — on an OAK-D's RVC2 it runs there anyway), depth over each tag
by depthai's SpatialLocationCalculator (run on the host), planar PnP refined with the depth,
then the camera → world extrinsics and the tag → tool offset give the tool pose. Frames are
paired by sequence number; each sample keeps the frame's seq, its device timestamp
(`getTimestampDevice()`, seconds) and its host time (`getTimestamp()`, the host monotonic clock,
as `monotonic_ns`). The IMU (accelerometer + gyroscope, where the OAK has one) is counted in the
status; it is not fused into the pose yet.

Failures: no depthai → "install `pip install toolpuppet[oak]`"; no device → a SourceError at
open within ~0.5 s (the device list is checked first, so depthai's 10 s search never runs); no
USB permission → the udev hint; a device lost mid-session (the pipeline's device-state callback,
`MessageQueue.QueueException`, `XLinkError`) → status "disconnected", error counted, reconnect
with back-off 0.5 s → 5 s, the app keeps running and gets invalid samples meanwhile (none at all:
the ring simply receives nothing, so nothing stale is passed off as fresh).

Emulation: `oak://?emulate=rag_wipe` renders the camera's view with drivers.oak_emulator and runs the
same host chain in real time, so `toolpuppet live --source "oak://?emulate=rag_wipe"` works with
no camera. The emulated scene has a world tag on the wall (id 0, 0.16 m, where `toolpuppet
calibrate camera` expects it by default; `world_tag=0` removes it), so camera calibration can be
tried too; `emulate=pivot_rock` plays the grip calibration's rocking and guided pose:

    toolpuppet calibrate camera --source 'oak://?emulate=rag_wipe' --output /tmp/cam.json
    toolpuppet calibrate grip --tool rag --source 'oak://?emulate=pivot_rock'
    toolpuppet live --tool rag --source 'oak://?emulate=rag_wipe&extrinsics=/tmp/cam.json'
"""

from __future__ import annotations

import datetime
import json
import math
import threading
import time
from pathlib import Path
from typing import Iterator

import numpy as np

from toolpuppet.core.errors import ConfigError
from toolpuppet.core.input_files import read_input_file

from .base import SEED, Driver, Option, SourceError, number_option, parse_speed
from .oak_host import FAMILIES, CameraFrame, HostTagChain, Intrinsics, import_depthai
from .oak_pose import RAG_TAG_R, RAG_TAG_T, CameraRig, PoseSettings, ToolPoseMapper
from .oak_session import OakReplaySource, OakSessionWriter, _rerun

BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 5.0)
PERMISSION_HINT = ("on Linux install the udev rule: echo 'SUBSYSTEM==\"usb\", ATTRS{idVendor}==\"03e7\", "
                   "MODE=\"0666\"' | sudo tee /etc/udev/rules.d/80-movidius.rules && sudo udevadm control "
                   "--reload-rules && sudo udevadm trigger; in a container pass -v /dev/bus/usb:/dev/bus/usb")


def _size(text: str) -> tuple[int, int]:
    w, _, h = text.lower().partition("x")
    w, h = int(w), int(h)
    if not (0 < w <= 4096 and 0 < h <= 4096):
        raise ValueError("must be WxH, e.g. 640x400")
    return w, h


def load_extrinsics(path: str | Path) -> tuple[np.ndarray, np.ndarray, dict]:
    """(R_world_cam, t_world_cam, the file's table) from a calibrate_camera JSON file."""
    from toolpuppet.core.rotations import quat_to_matrix
    p = Path(path)
    try:
        d = json.loads(read_input_file(p, limit=2**20, what="camera extrinsics file").decode("utf-8"))
        e = d["camera_to_world"]
        t = np.asarray(e["position"], float)
        q = np.asarray(e["quat_xyzw"], float)
        if t.shape != (3,) or q.shape != (4,) or not np.all(np.isfinite(t)) or not abs(np.linalg.norm(q) - 1) < 1e-3:
            raise ValueError("camera_to_world needs position [x, y, z] and a unit quat_xyzw")
    except ConfigError as e:
        if not p.exists():
            raise SourceError(f"camera extrinsics {p} not found; run `toolpuppet calibrate camera` first") from None
        raise SourceError(f"camera extrinsics {e}") from None
    except (OSError, ValueError, KeyError, TypeError, RecursionError) as e:
        raise SourceError(f"camera extrinsics {p}: {e}") from None
    return quat_to_matrix(q / np.linalg.norm(q)), t, d


def build_device_pipeline(dai, pipeline, *, size=(640, 400), fps: float = 30.0, imu: bool = True) -> dict:
    """The device half on a device pipeline: mono cameras → StereoDepth (depth aligned to the
    rectified right image) → host queues; plus the IMU. Returns the output queues."""
    left = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_B)
    right = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_C)
    stereo = pipeline.create(dai.node.StereoDepth).build(left.requestOutput(size, fps=fps),
                                                         right.requestOutput(size, fps=fps))
    stereo.setDepthAlign(dai.StereoDepthConfig.AlgorithmControl.DepthAlign.RECTIFIED_RIGHT)
    stereo.setLeftRightCheck(True)
    stereo.setSubpixel(True)
    queues = {"rect": stereo.rectifiedRight.createOutputQueue(4, False),
              "depth": stereo.depth.createOutputQueue(4, False)}
    if imu:
        node = pipeline.create(dai.node.IMU)
        node.enableIMUSensor([dai.IMUSensor.ACCELEROMETER_RAW, dai.IMUSensor.GYROSCOPE_RAW], 200)
        node.setBatchReportThreshold(5)
        node.setMaxBatchReports(20)
        queues["imu"] = node.out.createOutputQueue(50, False)
    return queues


class OakSource(Driver):
    scheme = "oak"
    usage = ("oak://[device-id]?tag=ID&tag_size=M&family=tag36h11&fps=30&size=640x400&extrinsics=FILE"
             "&emulate=MOTION&replay=DIR&rerun=auto|frames|detections")
    options = {
        "family": Option(str, "tag36h11", "AprilTag family", FAMILIES),
        "tag": Option(number_option(0, 586, integer=True), 3, "id of the tool's tag"),
        "tag_size": Option(number_option(0, 2, lo_open=True), 0.12, "black-square side of the tool's tag, metres"),
        "fps": Option(number_option(0, 120, lo_open=True), 30.0, "camera frame rate"),
        "size": Option(_size, (640, 400), "mono resolution WxH"),
        "extrinsics": Option(str, "", "camera→world JSON from `toolpuppet calibrate camera`"),
        "decimate": Option(number_option(1, 8, integer=True), 2, "AprilTag quad decimation (1 = full resolution)"),
        "imu": Option(lambda s: s not in ("0", "false", "no"), True, "enable the OAK's IMU (1/0)"),
        "emulate": Option(str, "", "no camera: emulate one watching this motion (e.g. rag_wipe)"),
        "seconds": Option(number_option(0, lo_open=True), math.inf, "emulate: stop after this much motion time"),
        "seed": Option(SEED, 0, "emulate: random seed"),
        "world_tag": Option(lambda s: s not in ("0", "false", "no"), True,
                            "emulate: show the world tag (tag36h11 id 0, 0.16 m, on the wall) that "
                            "`calibrate camera` needs (1/0)"),
        "replay": Option(str, "", "replay a recorded OAK session directory"),
        "rerun": Option(_rerun, "auto", "replay: frames (depthai nodes again), detections, or auto"),
        "speed": Option(parse_speed, 1.0, "replay: playback speed or max"),
        "record_frames": Option(lambda s: s not in ("0", "false", "no"), False,
                                "when recording, keep the rectified mono and depth frames too"),
    }

    def __init__(self, device_id: str = "", *, family="tag36h11", tag=3, tag_size=0.12, fps=30.0, size=(640, 400),
                 extrinsics="", decimate=2, imu=True, emulate="", seconds=math.inf, seed=0, world_tag=True,
                 record_frames=False,
                 rig: CameraRig | None = None, settings: PoseSettings | None = None, name: str | None = None,
                 **_ignored) -> None:
        super().__init__(name or f"oak://{device_id}")
        self.device_id, self.family, self.fps, self.size = device_id, family, fps, tuple(size)
        self.decimate, self.use_imu, self.emulate, self.seconds, self.seed = decimate, imu, emulate, seconds, seed
        self.record_frames = record_frames
        self.world_tag = world_tag
        self.settings = settings or PoseSettings()
        self.rig = rig or CameraRig(tag, tag_size, R_tool_tag=RAG_TAG_R.copy(), t_tool_tag=RAG_TAG_T.copy())
        self.extrinsics_path = extrinsics
        self._recorder = None
        self._writer = None
        self._dai = None
        self._device = self._pipeline = None
        self._queues: dict = {}
        self._lost = threading.Event()
        self._emulator = None
        self.intrinsics: Intrinsics | None = None
        self.imu_packets = 0
        self.frames_seen = 0
        self.unpaired = 0
        self.device_info = ""

    @classmethod
    def from_uri(cls, uri, **_context):
        o = cls.parse_options(uri.query)
        if o["replay"]:
            return OakReplaySource(o["replay"], rerun=o["rerun"], speed=o["speed"], name=uri.text)
        for k in ("replay", "rerun", "speed"):
            o.pop(k)
        return cls(uri.target, name=uri.text, **o)

    records_while_running = False            # the session writer is set up when the device opens
    io_process = True                        # a camera, or the emulator's rendering and host chain

    def record_to(self, recorder) -> None:
        """Record the detections (and with record_frames the frames) plus the samples."""
        self._recorder = recorder

    def stop_recording(self) -> None:
        self._recorder = self._writer = None
        super().stop_recording()

    # --- open ---------------------------------------------------------------------------------
    def _open(self) -> None:
        if self.extrinsics_path:
            R, t, _ = load_extrinsics(self.extrinsics_path)
            self.rig.R_world_cam, self.rig.t_world_cam = R, t
        if self.emulate:
            from .oak_emulator import EmulatorConfig, OakEmulator, WorldTag
            wt = WorldTag() if self.world_tag else None
            if wt is not None and wt.tag_id == self.rig.tag_id:
                wt = None                           # the tool's own tag: never two of one id in view
            try:
                cfg = EmulatorConfig(motion=self.emulate, fps=self.fps, width=self.size[0], height=self.size[1],
                                     tag_id=self.rig.tag_id, tag_size=self.rig.tag_size, seed=self.seed,
                                     world_tag=wt)
                self._emulator = OakEmulator(cfg)
            except KeyError as e:
                raise SourceError(f"oak://?emulate=: {e.args[0]}") from None
            if not self.extrinsics_path:
                self.rig.R_world_cam, self.rig.t_world_cam = cfg.R_world_cam(), np.asarray(cfg.camera_eye, float)
            self.intrinsics = self._emulator.intr
            self.device_info = f"emulator ({self.emulate})"
        else:
            self._dai = import_depthai(device=True)
            self._connect(first=True)
        if self._recorder is not None:
            self._writer = OakSessionWriter(self._recorder, self.name, rig=self.rig,
                                            intrinsics=self.intrinsics or Intrinsics.oak_d_mono(*self.size),
                                            record_frames=self.record_frames, family=self.family,
                                            settings=self.settings)

    def _find_device(self):
        dai = self._dai
        infos = dai.Device.getAllAvailableDevices()      # ~0.5 s; never depthai's 10 s default search
        if self.device_id:
            infos = [i for i in infos if self.device_id in (i.getDeviceId(), i.name)]
        if not infos:
            which = f"OAK device {self.device_id!r}" if self.device_id else "OAK device"
            raise SourceError(f"no {which} found: check the USB cable (USB3 port) and power; {PERMISSION_HINT}. "
                              "To run without a camera use oak://?emulate=rag_wipe")
        return infos[0]

    def _connect(self, first: bool = False) -> None:
        dai = self._dai
        info = self._find_device()
        try:
            device = dai.Device(info)
        except RuntimeError as e:
            text = str(e)
            hint = f"; {PERMISSION_HINT}" if "PERMISSION" in text.upper() else ""
            raise SourceError(f"cannot open OAK {info.getDeviceId()}: {text}{hint}") from None
        try:
            pipeline = dai.Pipeline(device)
            use_imu = self.use_imu and str(device.getConnectedIMU()).upper() not in ("", "NONE")
            queues = build_device_pipeline(dai, pipeline, size=self.size, fps=self.fps, imu=use_imu)
            self._lost.clear()
            pipeline.setDeviceStateCallback(self._on_device_state)
            pipeline.start()
        except Exception as e:
            try:
                device.close()
            except Exception:
                pass
            raise SourceError(f"OAK {info.getDeviceId()}: pipeline failed to start: {e}") from None
        self._device, self._pipeline, self._queues = device, pipeline, queues
        self.device_info = f"{info.getDeviceId()} {device.getProductName() if hasattr(device, 'getProductName') else ''}"

    def _on_device_state(self, _device, state) -> None:   # depthai's monitor thread: only set a flag
        if str(state).split(".")[-1] in ("DISCONNECTED", "FAILED"):
            self._lost.set()

    def _disconnect(self) -> None:
        p, d = self._pipeline, self._device
        self._pipeline = self._device = None
        self._queues = {}
        for f in ((lambda: p.stop()) if p else None, (lambda: p.__exit__(None, None, None)) if p else None,
                  (lambda: d.close()) if d else None):
            if f is None:
                continue
            try:
                f()
            except Exception:
                pass

    def _close(self) -> None:
        self._disconnect()

    # --- frames -------------------------------------------------------------------------------
    def _device_frames(self, stop) -> Iterator[tuple[CameraFrame, int]]:
        pend_r: dict = {}
        pend_d: dict = {}
        timeout = datetime.timedelta(seconds=0.2)
        while not stop.is_set():
            if self._lost.is_set():
                raise ConnectionError("device state: disconnected")
            q = self._queues
            imu = q.get("imu")
            if imu is not None:
                for m in imu.tryGetAll():
                    self.imu_packets += len(m.packets)
            r = q["rect"].get(timeout)              # None after the timeout
            if r is not None:
                pend_r[r.getSequenceNum()] = r
            for d in q["depth"].tryGetAll():
                pend_d[d.getSequenceNum()] = d
            for seq in sorted(set(pend_r) & set(pend_d)):
                rm, dm = pend_r.pop(seq), pend_d.pop(seq)
                host_ns = time.monotonic_ns()
                if self.intrinsics is None:
                    K = np.asarray(rm.getTransformation().getIntrinsicMatrix(), float)
                    self.intrinsics = Intrinsics.from_matrix(K, rm.getWidth(), rm.getHeight())
                mono = np.asarray(rm.getFrame(), np.uint8).reshape(rm.getHeight(), rm.getWidth())
                depth = np.asarray(dm.getFrame(), np.uint16).reshape(dm.getHeight(), dm.getWidth())
                yield CameraFrame(mono, depth, self.intrinsics, int(seq), rm.getTimestamp().total_seconds(),
                                  rm.getTimestampDevice().total_seconds()), host_ns
            for pend in (pend_r, pend_d):       # a frame without its partner within 8 frames is dropped
                for s in [s for s in pend if pend and s < max(pend) - 8]:
                    pend.pop(s)
                    self.unpaired += 1

    def _emulated_frames(self, stop) -> Iterator[tuple[CameraFrame, int]]:
        """Frames on the wall clock: frame k shows motion time k/fps; when rendering + the host
        chain fall behind, the ticks missed are skipped (seq gaps, counted as drops) as a camera
        whose host cannot keep up would lose them."""
        emu = self._emulator
        period = 1.0 / self.fps
        t0 = time.monotonic()
        k = 0
        while not stop.is_set():
            k = max(k, int((time.monotonic() - t0) / period))
            t = k * period
            if t > self.seconds:
                return
            wait = t0 + t - time.monotonic()
            if wait > 0 and stop.wait(wait):
                return
            k += 1
            if emu.cfg.drop_prob and emu.rng.random() < emu.cfg.drop_prob:
                continue
            frame, _truth = emu.render(k - 1, t, time.monotonic())
            yield frame, time.monotonic_ns()

    def frames(self, stop: threading.Event) -> Iterator[tuple[CameraFrame, int]]:
        """(frame, host receive ns) until stop; used by `_run` and by calibrate_camera."""
        if self._emulator is not None:
            yield from self._emulated_frames(stop)
        else:
            yield from self._device_frames(stop)

    # --- run ----------------------------------------------------------------------------------
    def _run(self, stop: threading.Event) -> None:
        mapper = ToolPoseMapper(self.rig, self.settings)
        last_seq = None
        attempt = 0
        with HostTagChain(family=self.family, decimate=self.decimate) as chain:
            while not stop.is_set():
                try:
                    for frame, host_ns in self.frames(stop):
                        attempt = 0
                        self.frames_seen += 1
                        if last_seq is not None and frame.seq > last_seq + 1:
                            self._device_drops += frame.seq - last_seq - 1
                        last_seq = frame.seq
                        obs = chain.process(frame, host_ns)
                        s = mapper.sample(obs, self.name)
                        if self._writer is not None:
                            self._writer.write(obs, frame if self.record_frames else None, s)
                        self._emit(s)
                    return                                  # emulator finished or stop
                except Exception as e:                      # QueueException, XLinkError, device lost …
                    if not self._reconnectable():
                        raise
                    self._error(f"OAK lost: {type(e).__name__}: {e}")
                    self._set_state("disconnected")
                    self._disconnect()
                    last_seq = None
                while not stop.is_set():                    # reconnect with back-off
                    if stop.wait(BACKOFF_S[min(attempt, len(BACKOFF_S) - 1)]):
                        return
                    attempt += 1
                    try:
                        self._connect()
                        self._set_state("connected")
                        break
                    except SourceError as e:
                        self._error(str(e))

    def _reconnectable(self) -> bool:
        return self._emulator is None          # an emulator's errors are bugs: let them stop the driver

    def extra_status(self) -> dict:
        return {"device": self.device_info, "frames": self.frames_seen, "imu_packets": self.imu_packets,
                "unpaired_frames": self.unpaired, "tag": self.rig.tag_id, "family": self.family}
