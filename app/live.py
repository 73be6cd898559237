"""`toolpuppet live --console`: a source into the ring buffer and the core Animator, status once a
second (the window and `--headless` go through the viewer, app/viewer); recording takes (`Takes`).
"""

from __future__ import annotations

import gc
import math
import time
from pathlib import Path

import numpy as np

from toolpuppet.drivers.base import SourceError
from toolpuppet.drivers.ring import RingBuffer
from toolpuppet.drivers.session import Recorder, SessionError
from toolpuppet.drivers.uri import open_source

from .profiles import BASE_POSES, load_profile, resolve_profile


def calibration_snapshot(tool: str) -> dict:
    """The tool profile and base poses as text, so a session carries the calibration it ran with."""
    path = resolve_profile(tool)
    snap = {"profile_file": str(path), "profile_toml": path.read_text(encoding="utf-8")}
    poses = path.parent / BASE_POSES
    if poses.exists():
        snap["base_poses_toml"] = poses.read_text(encoding="utf-8")
    return snap


class Takes:
    """Recordings of a running source, started and stopped while it runs (the viewer's key C):
    take 1 into `base`, then base-2, base-3 … (skipping directories that already hold a session),
    each a complete session of the source's raw input (drivers/SESSION_FORMAT.md)."""

    def __init__(self, base: str) -> None:
        self.base = base
        self.n = 0
        self.dir: str | None = None
        self._rec = self._driver = None
        self._failed: str | None = None

    @property
    def active(self) -> bool:
        return self._rec is not None

    def start(self, driver, source_uri: str, tool: str, avatar: str | None = None) -> str:
        """Record `driver` (running on the `avatar` file, if any) into the next free take directory;
        raises SessionError or OSError."""
        while True:
            self.n += 1
            d = self.base if self.n == 1 else f"{self.base}-{self.n}"
            if not (Path(d) / "manifest.json").exists():
                break
        rec = Recorder(d, source_uri=source_uri, tool=tool, calibration=calibration_snapshot(tool), avatar=avatar)
        try:
            driver.record_to(rec)
        except BaseException:
            rec.close()
            raise
        self._rec, self._driver, self.dir, self._failed = rec, driver, d, None
        return d

    @property
    def failure(self) -> str | None:
        """Why the take being recorded (or, once stopped, the last one) stopped writing early,
        e.g. "recording stopped (disk full)"; None when it did not."""
        return self._rec.failure if self._rec is not None else self._failed

    def stop(self) -> str | None:
        """End the take (the session is closed, the source keeps running); its directory."""
        if self._rec is None:
            return None
        self._driver.stop_recording()
        self._rec.close()
        self._failed = self._rec.failure
        self._rec = self._driver = None
        return self.dir


def run_live(source_uri: str, tool: str, seconds: float | None = None, record_dir: str | None = None, *,
             delay_ms: float = 20.0, fps: float = 60.0, out=print, vmc: str | None = None,
             avatar: str | None = None) -> int:
    """Run `source_uri` for `tool` (a profile name or file) until Ctrl-C, `seconds`, or a file ends.

    Each frame the pose `delay_ms` in the past is interpolated from the ring buffer (smooth at any
    source rate) and animated. `record_dir` keeps the raw input (drivers/SESSION_FORMAT.md).
    Returns a process exit code: 0 ok, 1 the recording stopped early (a full disk: the source and
    the avatar ran on), 2 the source or the profile could not be opened.
    """
    try:
        profile = load_profile(tool, avatar=avatar)
    except Exception as e:  # ConfigError and file errors carry their message
        out(f"cannot load tool profile {tool!r}: {e}")
        return 2
    try:
        drv = open_source(source_uri, profile=profile, io="process")
    except SourceError as e:
        out(str(e))
        return 2
    rec = None
    if record_dir:
        try:
            rec = Recorder(record_dir, source_uri=source_uri, tool=tool, calibration=calibration_snapshot(tool),
                           avatar=avatar)
            drv.record_to(rec)          # opens the stream file: a full disk fails here too
        except (SessionError, OSError) as e:
            if rec is not None:
                rec.close()
            out(f"cannot record into {record_dir}: {e}")
            return 2
    try:
        from toolpuppet.core.animator import Animator
        animator = Animator(profile)
    except ImportError as e:    # the arm IK may still be under construction
        animator = None
        out(f"animator unavailable ({e}); running the source without animating")
    sender = None
    if vmc is not None:      # VMC over OSC/UDP (app/vmc.py): a sender only, nothing listens
        from .vmc import VmcSender, parse_hostport
        try:
            sender = VmcSender(*parse_hostport(vmc))
        except Exception as e:
            out(str(e))
            return 2
    ring = RingBuffer(4096)
    frames = 0
    try:
        try:
            drv.start(ring)
        except SourceError as e:
            out(str(e))
            return 2
        out(f"live: {drv.name} → {tool}" + (f", recording into {record_dir}" if record_dir else ""))
        t_start = time.monotonic()
        next_print = t_start + 1.0
        end = math.inf if seconds is None else t_start + seconds
        period = 1.0 / fps
        hand_err = []
        told = failure = told_posture = None
        gc.freeze()      # the startup's objects out of the cyclic GC's full collections (LiveLoop.start)

        def report() -> None:
            """The status line, with the frames animated and the worst hand error since the last."""
            line = drv.status().line()
            posture = animator.posture_note() if animator is not None else None
            if posture:
                line += f" | {posture}"
            if hand_err:
                line += f" | animated {frames} frames, hand error {1e3 * max(hand_err):.1f} mm"
                hand_err.clear()
            if failure:
                line += f" | {failure}"
            out(line)

        while True:
            now = time.monotonic()
            if now >= end:
                report()         # where --seconds ends the run
                break
            ring.read_new()      # consume, so drops are counted against the render loop
            s = ring.pose_at(time.monotonic_ns() - int(delay_ms * 1e6))
            if s is not None and animator is not None:
                body = animator.animate(s.position[None], s.orientation[None], np.array([now - t_start]),
                                        valid=np.array([s.valid]))
                hand_err += [float(v[0]) for v in body.hand_pos_err.values()]
                if sender is not None:
                    sender.send_frame(body, 0, now - t_start)
                frames += 1
            failure = rec.failure if rec is not None else None
            if failure != told:       # said at once; the source and the avatar keep running
                out(f"{failure}: {record_dir} keeps what was written before it")
                told = failure
            posture = animator.posture_note() if animator is not None else None
            if posture and told_posture is None:     # said at once, then on every status line
                out(posture)
            told_posture = posture
            if now >= next_print:
                report()
                next_print += 1.0
            if not drv.running and drv.status().state in ("finished", "disconnected"):
                report()
                break
            time.sleep(max(0.0, period - (time.monotonic() - now)))
    except KeyboardInterrupt:
        pass
    finally:
        drv.close()
        if sender is not None:
            sender.close()
        if rec is not None:
            rec.close()
            if rec.failure is None:
                out(f"recorded {record_dir}")
            else:
                out(f"{rec.failure}: {record_dir} holds what was recorded before it (it replays)")
                return 1
    return 0
