"""Serial IMU decoding: bytes of a WitMotion WIT or BNO08x UART-RVC stream → ToolSamples.

A `SerialDecoder` runs the protocol's parser (drivers/witmotion.py, drivers/bno08x_rvc.py), turns
the IMU's orientation into the tool's pose through the pivot model (drivers/pivot.py) and rejects
what cannot be a real reading (a quaternion far from unit length, Euler angles out of range, an
insane pose). The live driver (drivers/serial_imu.py) and the replay of a recorded session
(drivers/session_replay.py) feed the same decoder, so a replay runs exactly the code a live run ran.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from . import witmotion as wit
from .base import SourceError
from .bno08x_rvc import Bno08xRvcParser, BnoBanner
from .pivot import PivotModel, euler_zyx_quat
from .sample import ToolSample, pose_is_sane
from .serial_probe import PROTOCOLS

QUAT_NORM_TOL = 0.02      # |‖q‖ − 1| allowed in a device quaternion before it is rejected


class SerialDecoder:
    """Base: `feed(chunk, host_ns) -> list[ToolSample]`; counters for the status line."""

    protocol = ""

    def __init__(self, pivot: PivotModel | None = None, source: str = "") -> None:
        self.pivot = pivot or PivotModel()
        self.source = source
        self.seq = 0
        self.rejected = 0
        self.device_drops = 0

    def _sample(self, imu_quat_xyzw, seq: int, device_time: float, host_ns: int) -> ToolSample | None:
        q = np.asarray(imu_quat_xyzw, dtype=float)
        if not np.all(np.isfinite(q)) or abs(math.sqrt(float(q @ q)) - 1.0) > QUAT_NORM_TOL:
            self.rejected += 1
            return None
        pos, quat = self.pivot.tool_pose(q)
        if not pose_is_sane(pos, quat):
            self.rejected += 1
            return None
        return ToolSample(pos, quat, True, seq, device_time, host_ns, self.source)

    @property
    def checksum_errors(self) -> int:
        return self.parser.checksum_errors

    def stats(self) -> dict:
        p = self.parser
        return {"protocol": self.protocol, "bytes": p.bytes_in, "checksum_errors": p.checksum_errors,
                "skipped_bytes": p.skipped_bytes, "rejected": self.rejected}

    def reset(self) -> None:
        """The link was re-opened: drop a partial packet."""
        self.parser.reset()


def euler_in_range(roll_deg: float, pitch_deg: float, yaw_deg: float) -> bool:
    """Both protocols send Z-Y-X Euler angles with roll and yaw in ±180° and pitch in ±90°: a
    packet outside that is a chance checksum match on noise (one in 256 for an 8-bit sum), to be
    rejected rather than turned into a wrong orientation."""
    return abs(pitch_deg) <= 90.0 and abs(roll_deg) <= 180.0 and abs(yaw_deg) <= 180.0


class WitMotionDecoder(SerialDecoder):
    """WIT packets → samples. Orientation from the quaternion packet (0x59) when the module sends
    it, else from the angle packet (0x53) (`orientation="auto"`; or force "quat" / "angle").

    A sample is emitted when its orientation packet arrives; `device_time` comes from the latest
    time packet (0x50, see witmotion.device_seconds), NaN when time output is off. `seq` counts the
    samples (the protocol has no counter, so drops cannot be detected on the device side).
    """

    protocol = "witmotion"

    def __init__(self, pivot=None, source="", orientation: str = "auto") -> None:
        super().__init__(pivot, source)
        if orientation not in ("auto", "quat", "angle"):
            raise ValueError("orientation must be auto, quat or angle")
        self.parser = wit.WitMotionParser()
        self.orientation = orientation
        self.device_time = math.nan
        self.last = {}                 # latest packet of each type (accel, gyro, registers …)
        self._quat_since_angle = False

    def feed(self, chunk: bytes, host_ns: int) -> list[ToolSample]:
        out = []
        for p in self.parser.feed(chunk):
            t = p.type
            if t == wit.QUAT:
                self._quat_since_angle = True
                if self.orientation != "angle":
                    w, x, y, z = p.values
                    s = self._sample((x, y, z, w), self.seq, self.device_time, host_ns)
                    if s is not None:
                        self.seq += 1
                        out.append(s)
            elif t == wit.ANGLE:
                self.last[t] = p
                use = self.orientation == "angle" or (self.orientation == "auto" and not self._quat_since_angle)
                self._quat_since_angle = False
                if use:
                    r, pi, y, _ = p.values
                    s = None
                    if euler_in_range(r, pi, y):
                        s = self._sample(euler_zyx_quat(r, pi, y), self.seq, self.device_time, host_ns)
                    else:
                        self.rejected += 1
                    if s is not None:
                        self.seq += 1
                        out.append(s)
            elif t == wit.TIME:
                self.device_time = wit.device_seconds(p)
            else:
                self.last[t] = p
        return out


class Bno08xRvcDecoder(SerialDecoder):
    """RVC frames → samples. `seq` is the frame index unwrapped (its gaps are `device_drops`);
    `device_time` = seq / 100 s, the chip's nominal report clock. A banner line (the chip reset)
    restarts the index tracking without counting a gap."""

    protocol = "bno08x-rvc"
    RATE_HZ = 100.0

    def __init__(self, pivot=None, source="") -> None:
        super().__init__(pivot, source)
        self.parser = Bno08xRvcParser()
        self.banners: deque[str] = deque(maxlen=8)
        self.duplicates = 0
        self._frames = 0
        self._last_index: int | None = None

    def feed(self, chunk: bytes, host_ns: int) -> list[ToolSample]:
        out = []
        for f in self.parser.feed(chunk):
            if isinstance(f, BnoBanner):
                self.banners.append(f.text)
                self._last_index = None
                continue
            if not euler_in_range(f.roll_deg, f.pitch_deg, f.yaw_deg):
                self.rejected += 1      # not a frame: its index is noise too
                continue
            if self._last_index is None:
                seq = f.index if self._frames == 0 else self.seq + 1
            else:
                gap = (f.index - self._last_index) % 256
                if gap == 0:
                    self.duplicates += 1
                    continue
                self.device_drops += gap - 1
                seq = self.seq + gap
            self._last_index = f.index
            self._frames += 1
            self.seq = seq
            s = self._sample(euler_zyx_quat(f.roll_deg, f.pitch_deg, f.yaw_deg), seq, seq / self.RATE_HZ, host_ns)
            if s is not None:
                out.append(s)
        return out

    def reset(self) -> None:
        """Re-opened link: a partial frame is dropped and the index gap across it is not a drop."""
        super().reset()
        self._last_index = None

    def stats(self) -> dict:
        d = super().stats()
        d.update(device_drops=self.device_drops, banners=list(self.banners), duplicates=self.duplicates)
        return d


def make_decoder(protocol: str, pivot: PivotModel | None = None, source: str = "", **opts) -> SerialDecoder:
    if protocol == "witmotion":
        return WitMotionDecoder(pivot, source, orientation=opts.get("orientation", "auto"))
    if protocol == "bno08x-rvc":
        return Bno08xRvcDecoder(pivot, source)
    raise SourceError(f"unknown serial protocol {protocol!r}; protocols are {', '.join(PROTOCOLS)}")
