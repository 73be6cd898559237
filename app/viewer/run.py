"""`run_viewer`: the viewer in a glfw window (window.py) or headless (EGL, here), for `toolpuppet
demo`, `live` and `replay`.

    run_viewer([("sim://hammer_strikes", "hammer")], headless=True, frames=60, screenshot="out.png")

(Apart from app.py so that the window, which drives a `Viewer`, and the viewer do not import
each other.)
"""

from __future__ import annotations

import os
import time

import numpy as np

from .app import Outputs, ViewOptions, Viewer
from .gl import headless_context, save_png


def run_viewer(playlist, *, headless: bool = False, frames: int | None = None, seconds: float | None = None,
               size=(1280, 720), screenshot: str | None = None, cycle_s: float | None = None,
               options: ViewOptions | None = None, samples: int | None = None, fps: float = 60.0,
               loop_kwargs: dict | None = None, hud: bool = True, outputs: Outputs | None = None, out=print) -> int:
    """Run until the window closes, `frames` are drawn or `seconds` pass; 0 on success, 1 when a
    recording stopped early (a full disk; the avatar ran on).

    Without a display (no DISPLAY or WAYLAND_DISPLAY, e.g. over ssh or on a server) the window
    cannot open: the run goes headless instead, saying so, and keeps a screenshot of what it drew.
    """
    if not headless and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        screenshot = screenshot or "toolpuppet-view.png"
        if frames is None and seconds is None:
            seconds = 4.0
        out(f"no display found (DISPLAY is not set): rendering offscreen instead, {seconds or frames} "
            f"{'s' if seconds else 'frames'}, last frame to {screenshot}; set DISPLAY for the window")
        headless = True
    if headless:
        return _run_headless(playlist, frames, seconds, size, screenshot, cycle_s, options, samples, fps, loop_kwargs,
                             hud, outputs, out)
    from .window import run_window
    return run_window(playlist, frames=frames, seconds=seconds, size=size, screenshot=screenshot, cycle_s=cycle_s,
                      options=options, samples=samples, loop_kwargs=loop_kwargs, hud=hud, outputs=outputs, out=out)


def _run_headless(playlist, frames, seconds, size, screenshot, cycle_s, options, samples, fps, loop_kwargs, hud,
                  outputs, out) -> int:
    ctx = headless_context()
    v = Viewer(ctx, size, playlist, cycle_s=cycle_s, options=options, samples=samples,
               loop_kwargs=loop_kwargs, hud=hud, outputs=outputs, out=out)
    if frames is None and seconds is None:
        frames = 1 if screenshot else 60
    end = time.monotonic() + seconds if seconds is not None else float("inf")
    period = 1.0 / fps
    try:
        t_next = time.monotonic()
        while (frames is None or v.frames < frames) and time.monotonic() < end:
            v.frame(dt=period)
            t_next += period
            time.sleep(max(0.0, t_next - time.monotonic()))     # real-time pace: the sources are real-time
        if screenshot:
            if samples is None and v.renderer.samples < 4:   # the still gets antialiasing even on a software GL
                v.renderer.samples = 4
                v.renderer._size = None
                v.renderer.resize(size)
                v.frame(dt=period, advance=False)
            save_png(screenshot, v.renderer.read())
            out(f"wrote {screenshot} ({size[0]}×{size[1]}, {v.frames} frames, {v.loop.tool})")
        st = v.loop.stats
        out(f"headless: {v.frames} frames, core {np.mean(st.core_s) * 1e3:.1f} ms, draw {np.mean(st.draw_s) * 1e3:.1f} ms, "
            f"latency p99 {st.pct(st.latency_s, 99) * 1e3:.1f} ms; {v.loop.driver.status().line()}")
    finally:
        v.close()
        ctx.release()
    return 1 if v.take_failure else 0
