"""One tracked-tool sample, as every driver produces it and the ring buffer stores it."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


@dataclass(frozen=True, eq=False)
class ToolSample:
    """The tool's pose at one instant.

    position       (3,) metres, world frame (Z up, X forward, Y left)
    orientation    (4,) unit quaternion x, y, z, w: tool frame → world
    valid          False when the source knows the pose is not usable (occluded marker, rejected
                   packet, disconnected); consumers hold the last valid pose
    seq            the source's sample number (device counter where the device has one, unwrapped)
    device_time    seconds on the device's own clock (NaN when the device sends none)
    host_time_ns   ``time.monotonic_ns()`` when the bytes that completed the sample were received
    source         the source's name (its URI unless given another)
    """

    position: np.ndarray
    orientation: np.ndarray
    valid: bool = True
    seq: int = 0
    device_time: float = math.nan
    host_time_ns: int = 0
    source: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", np.asarray(self.position, dtype=float).reshape(3))
        object.__setattr__(self, "orientation", np.asarray(self.orientation, dtype=float).reshape(4))

    @property
    def host_time(self) -> float:
        """Host receive time in seconds (monotonic clock)."""
        return self.host_time_ns * 1e-9

    def same_as(self, other: "ToolSample", *, host_offset_ns: int = 0) -> bool:
        """Bit-for-bit equality of every field (host time compared after subtracting an offset)."""
        return (
            np.array_equal(self.position, other.position)
            and np.array_equal(self.orientation, other.orientation)
            and self.valid == other.valid
            and self.seq == other.seq
            and (self.device_time == other.device_time
                 or (math.isnan(self.device_time) and math.isnan(other.device_time)))
            and self.host_time_ns - host_offset_ns == other.host_time_ns
        )


def invalid_sample(seq: int = 0, host_time_ns: int = 0, source: str = "") -> ToolSample:
    """A placeholder sample that carries no pose (valid=False)."""
    return ToolSample(np.zeros(3), _IDENTITY.copy(), False, seq, math.nan, host_time_ns, source)


def pose_is_sane(position: np.ndarray, orientation: np.ndarray, *, norm_tol: float = 1e-3) -> bool:
    """Finite position, finite quaternion of unit norm (within `norm_tol`)."""
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(orientation))):
        return False
    return abs(float(np.dot(orientation, orientation)) - 1.0) <= 2.0 * norm_tol
