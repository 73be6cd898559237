"""`sim://<motion>` — a core tool motion played in real time at a device-like rate, with noise.

    sim://hammer_strikes                 (a motion name, or a tool name: sim://hammer)
    sim://bat_swing?rate=120&noise=0.003&rot_noise=0.5&jitter=2&dropouts=0.01&seed=3
    sim://pivot_rock?hand=right          (grip calibration: the --tool profile's grip held, tool rocked)

Samples arrive every 1/rate s with the arrival time jittered (|N(0, jitter ms)|, as USB and OS
scheduling do); `device_time` is the exact tick time on the motion's clock; position noise is
N(0, noise m) per axis, orientation noise a random rotation with N(0, rot_noise °) per axis; a
dropout loses the sample (its seq is skipped and counted as a device drop).
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from toolpuppet.core.motions import Motion, motion
from toolpuppet.core.rotations import matrix_to_quat, quat_conj, quat_from_rotvec, quat_mul, quat_normalize

from .base import SEED, Driver, Option, SourceError, number_option
from .sample import ToolSample


PIVOT_ROCK = "pivot_rock"
PIVOT_AT = np.array([0.45, -0.25, 1.05])   # where the grip is held: in front of the right shoulder


def pivot_rock_motion(profile=None, hand: str = "right") -> Motion:
    """What `toolpuppet calibrate grip` asks a person for, played by `sim://pivot_rock`: the
    profile's `hand` grip held still at PIVOT_AT while the tool is rocked about it (8 s), then the
    guided pose held (4 s); so the calibration finds that grip again, up to the noise. Without a
    profile (or that grip) the grip is the tool frame's origin, the identity rotation."""
    from toolpuppet.core.calibration import GUIDED_HAND_MATRIX, pivot_rocking_motion
    grip = profile.grips.get(hand) if profile is not None else None
    p = grip.position if grip is not None else np.zeros(3)
    q = grip.rotation if grip is not None else np.array([0.0, 0.0, 0.0, 1.0])
    hold = quat_mul(matrix_to_quat(GUIDED_HAND_MATRIX), quat_conj(q))      # R_tool = R_hand R_gripᵀ
    tool = profile.tool.kind if profile is not None else "generic"
    return pivot_rocking_motion(p, PIVOT_AT, base_quat=hold, hold_quat=hold, name=PIVOT_ROCK, tool=tool)


def find_motion(name: str):
    try:
        return motion(name)
    except KeyError as e:
        raise SourceError(f"sim://: {e.args[0]}, or {PIVOT_ROCK} (the grip calibration's rocking)") from None


class SimSource(Driver):
    scheme = "sim"
    usage = ("sim://<motion, tool or pivot_rock>?rate=HZ&noise=M&rot_noise=DEG&jitter=MS&dropouts=P&seed=N&speed=X"
             "&hand=right|left")
    options = {
        "rate": Option(number_option(0, 10_000, lo_open=True), 100.0, "samples per second"),
        "noise": Option(number_option(0, 1), 0.001, "position noise std, metres"),
        "rot_noise": Option(number_option(0, 180), 0.2, "orientation noise std per axis, degrees"),
        "jitter": Option(number_option(0, 1000), 1.0, "arrival-time jitter std, milliseconds"),
        "dropouts": Option(number_option(0, 0.99), 0.0, "probability a sample is lost"),
        "seed": Option(SEED, 0, "random seed"),
        "speed": Option(number_option(0, 1000, lo_open=True), 1.0, "playback speed (1 = real time)"),
        "seconds": Option(number_option(0, lo_open=True), math.inf, "stop after this much motion time"),
        "hand": Option(str, "right", f"{PIVOT_ROCK}: whose grip of the --tool profile is held", ("right", "left")),
    }

    def __init__(self, motion: str | Motion, *, rate=100.0, noise=0.001, rot_noise=0.2, jitter=1.0, dropouts=0.0,
                 seed=0, speed=1.0, seconds=math.inf, name: str | None = None) -> None:
        self.motion = motion if isinstance(motion, Motion) else find_motion(motion)
        super().__init__(name or f"sim://{self.motion.name}")
        if not (rate > 0 and speed > 0 and 0 <= dropouts < 1 and noise >= 0 and rot_noise >= 0 and jitter >= 0):
            raise SourceError("sim://: rate and speed must be > 0, dropouts in [0, 1), noise/jitter ≥ 0")
        self.rate, self.noise, self.rot_noise, self.jitter = rate, noise, rot_noise, jitter
        self.dropouts, self.speed, self.seconds = dropouts, speed, seconds
        self.rng = np.random.default_rng(seed)

    @classmethod
    def from_uri(cls, uri, *, profile=None, **_context):
        """`profile`: the app's ToolProfile, whose grip `sim://pivot_rock` holds."""
        o = cls.parse_options(uri.query)
        hand = o.pop("hand")
        m = pivot_rock_motion(profile, hand) if uri.target == PIVOT_ROCK else uri.target
        return cls(m, name=uri.text, **o)

    def _run(self, stop: threading.Event) -> None:
        period = 1.0 / self.rate
        t0 = time.monotonic()
        k = 0
        while not stop.is_set():
            t = k * period
            if t > self.seconds:
                return
            due = t0 + t / self.speed + abs(self.rng.normal(0.0, self.jitter * 1e-3))
            wait = due - time.monotonic()
            if wait > 0 and stop.wait(wait):
                return
            k += 1
            if self.dropouts and self.rng.random() < self.dropouts:
                self._device_drops += 1
                continue
            pos, quat = self.motion(t)
            pos, quat = pos[0], quat[0]
            if self.noise:
                pos = pos + self.rng.normal(0.0, self.noise, 3)
            if self.rot_noise:
                quat = quat_normalize(quat_mul(quat, quat_from_rotvec(self.rng.normal(0.0, math.radians(self.rot_noise), 3))))
            self._emit(ToolSample(pos, quat, True, k - 1, t, time.monotonic_ns(), self.name))
