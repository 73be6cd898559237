"""`sim://<motion>` — a core tool motion played in real time at a device-like rate, with noise.

    sim://hammer_strikes                 (a motion name, or a tool name: sim://hammer)
    sim://bat_swing?rate=120&noise=0.003&rot_noise=0.5&jitter=2&dropouts=0.01&seed=3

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

from toolpuppet.core.motions import motion
from toolpuppet.core.rotations import quat_from_rotvec, quat_mul, quat_normalize

from .base import SEED, Driver, Option, SourceError, number_option
from .sample import ToolSample


def find_motion(name: str):
    try:
        return motion(name)
    except KeyError as e:
        raise SourceError(f"sim://: {e.args[0]}") from None


class SimSource(Driver):
    scheme = "sim"
    usage = "sim://<motion or tool>?rate=HZ&noise=M&rot_noise=DEG&jitter=MS&dropouts=P&seed=N&speed=X"
    options = {
        "rate": Option(number_option(0, 10_000, lo_open=True), 100.0, "samples per second"),
        "noise": Option(number_option(0, 1), 0.001, "position noise std, metres"),
        "rot_noise": Option(number_option(0, 180), 0.2, "orientation noise std per axis, degrees"),
        "jitter": Option(number_option(0, 1000), 1.0, "arrival-time jitter std, milliseconds"),
        "dropouts": Option(number_option(0, 0.99), 0.0, "probability a sample is lost"),
        "seed": Option(SEED, 0, "random seed"),
        "speed": Option(number_option(0, 1000, lo_open=True), 1.0, "playback speed (1 = real time)"),
        "seconds": Option(number_option(0, lo_open=True), math.inf, "stop after this much motion time"),
    }

    def __init__(self, motion: str, *, rate=100.0, noise=0.001, rot_noise=0.2, jitter=1.0, dropouts=0.0,
                 seed=0, speed=1.0, seconds=math.inf, name: str | None = None) -> None:
        super().__init__(name or f"sim://{motion}")
        self.motion = find_motion(motion)
        if not (rate > 0 and speed > 0 and 0 <= dropouts < 1 and noise >= 0 and rot_noise >= 0 and jitter >= 0):
            raise SourceError("sim://: rate and speed must be > 0, dropouts in [0, 1), noise/jitter ≥ 0")
        self.rate, self.noise, self.rot_noise, self.jitter = rate, noise, rot_noise, jitter
        self.dropouts, self.speed, self.seconds = dropouts, speed, seconds
        self.rng = np.random.default_rng(seed)

    @classmethod
    def from_uri(cls, uri, **_context):
        o = cls.parse_options(uri.query)
        return cls(uri.target, name=uri.text, **o)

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
