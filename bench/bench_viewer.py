"""Viewer benchmark (prints): fps at 1280×720 offscreen, core vs draw time per frame, and the
end-to-end latency from a sim:// sample to the frame that shows it.

    .venv/bin/python bench/bench_viewer.py [--frames 240] [--size 1280x720] [--msaa 0]

Runs the real path: sim:// driver thread → ring → One Euro → Animator (+ the warm IK-only ghost) →
SceneRenderer (EGL) → glFinish, paced by nothing (as fast as it goes) for fps, then paced at 60 Hz
for latency (receive time of the pose drawn → glFinish of its frame).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def run(frames: int, size, samples: int, ghost: bool, paced: bool, hud: bool):
    import moderngl

    from toolpuppet.app.viewer.app import ViewOptions, Viewer

    ctx = moderngl.create_standalone_context(backend="egl", require=330)
    v = Viewer(ctx, size, [("sim://hammer_strikes", "hammer")], options=ViewOptions(ghost=ghost), samples=samples,
               hud=hud, out=lambda *_: None)
    try:
        for _ in range(10):
            v.frame()
        st = v.loop.stats
        st.latency_s.clear(), st.core_s.clear(), st.draw_s.clear()
        t0 = time.perf_counter()
        t_next = time.monotonic()
        for _ in range(frames):
            v.frame()
            if paced:
                t_next += 1 / 60
                time.sleep(max(0.0, t_next - time.monotonic()))
        wall = time.perf_counter() - t0
        return (frames / wall, np.array(st.core_s), np.array(st.draw_s), np.array(st.latency_s),
                ctx.info["GL_RENDERER"], v.loop.driver.status().line())
    finally:
        v.close()
        ctx.release()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--msaa", type=int, default=0)
    a = ap.parse_args()
    size = tuple(int(x) for x in a.size.split("x"))
    print(f"viewer benchmark, {size[0]}x{size[1]} offscreen (EGL), msaa {a.msaa}, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f}")
    for ghost, hud in [(False, False), (False, True), (True, True)]:
        fps, core, draw, lat, renderer, status = run(a.frames, size, a.msaa, ghost, paced=False, hud=hud)
        print(f"  {renderer}: ghost {'on ' if ghost else 'off'} hud {'on ' if hud else 'off'}  {fps:6.1f} fps unpaced | "
              f"core {1e3 * np.median(core):5.1f} ms (p99 {1e3 * np.percentile(core, 99):5.1f}) | "
              f"draw {1e3 * np.median(draw):5.1f} ms (p99 {1e3 * np.percentile(draw, 99):5.1f})")
    fps, core, draw, lat, renderer, status = run(a.frames, size, a.msaa, False, paced=True, hud=True)
    frame = 1 / 60
    print(f"  latency sim sample -> frame drawn, paced at 60 Hz: p50 {1e3 * np.median(lat):.1f} ms, "
          f"p99 {1e3 * np.percentile(lat, 99):.1f} ms = {np.percentile(lat, 99) / frame:.2f} frames (target <= 2)")
    print(f"  source: {status}")


if __name__ == "__main__":
    main()
