"""Viewer benchmark (prints): fps at 1280×720 offscreen, core vs draw time per frame, the draw split
per render pass, and the end-to-end latency from a sim:// sample to the frame that shows it, split
into its parts; then the skinned-mesh path: an avatar file's load time, one-frame core time on its
skeleton and frames per second drawing its own skinned mesh, against the mannequin in the same run.

    .venv/bin/python bench/bench_viewer.py [--frames 240] [--size 1280x720] [--msaa 0]
                                           [--avatar FILE ...] [--triangles 30000]

Without --avatar the skinned part runs on the project's test avatars (app/avatars/make_test.py)
written with --triangles triangles each.

Runs the real path: sim:// driver thread → ring → One Euro → Animator (+ the warm IK-only ghost) →
SceneRenderer (EGL) → glFinish, paced by nothing (as fast as it goes) for fps, then paced at 60 Hz
for latency (receive time of the pose drawn → glFinish of its frame). The per-pass figures come
from a separate run with `SceneRenderer.passes` on (a glFinish around every pass, so they add up to
more than an overlapped frame: read them as shares).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def run(frames: int, size, samples: int, ghost: bool, hud: bool, *, paced: bool = False, passes: bool = False):
    from toolpuppet.app.viewer.app import ViewOptions, Viewer
    from toolpuppet.app.viewer.gl import headless_context

    ctx = headless_context()
    v = Viewer(ctx, size, [("sim://hammer_strikes", "hammer")], options=ViewOptions(ghost=ghost), samples=samples,
               hud=hud, out=lambda *_: None)
    try:
        for _ in range(10):
            v.frame()
        st = v.loop.stats
        st.latency_s.clear(), st.core_s.clear(), st.draw_s.clear()
        v.timings.clear()
        per_pass: dict[str, list[float]] = {}
        v.renderer.passes.enabled = passes
        t0 = time.perf_counter()
        t_next = time.monotonic()
        for _ in range(frames):
            v.renderer.passes.ms = {}
            v.frame()
            for name, ms in v.renderer.passes.ms.items():
                per_pass.setdefault(name, []).append(ms)
            if paced:
                t_next += 1 / 60
                time.sleep(max(0.0, t_next - time.monotonic()))
        wall = time.perf_counter() - t0
        return {"fps": frames / wall, "core": np.array(st.core_s), "draw": np.array(st.draw_s),
                "latency": np.array(st.latency_s), "timings": list(v.timings), "passes": per_pass,
                "draws": v.renderer.frame_draw_calls, "renderer": ctx.info["GL_RENDERER"],
                "status": v.loop.driver.status().line()}
    finally:
        v.close()
        ctx.release()


def skinned(files, size, samples: int, frames: int, tool: str = "drill") -> None:
    """Load time, one-frame core time and draw rate of each avatar file's skinned mesh (SceneRenderer
    on a pose solved beforehand, render + glFinish per frame), the mannequin first for reference."""
    from toolpuppet.app.avatars.avatar import load_avatar
    from toolpuppet.app.profiles import load_profile
    from toolpuppet.app.viewer.renderer import SceneRenderer
    from toolpuppet.app.viewer.scene import SceneFrame
    from toolpuppet.app.viewer.skinned import avatar_skinned
    from toolpuppet.core import Animator, motion
    from toolpuppet.app.profiles import on_avatar

    r = SceneRenderer.headless(size, samples=samples)

    def rate(pose) -> float:
        for k in range(5):
            r.render(SceneFrame(pose, index=k))
        r.ctx.finish()
        t0 = time.perf_counter()
        for k in range(frames):
            r.render(SceneFrame(pose, index=k % len(pose)))
            r.ctx.finish()
        return frames / (time.perf_counter() - t0)

    t = np.arange(120) / 60.0
    try:
        for path in [None, *files]:
            if path is None:
                prof = load_profile(tool)
                name, tris, load_ms = "mannequin (ours)", "", ""
                r.set_avatar(None)
            else:                 # file → Avatar → skinned mesh → on the GPU
                t0 = time.perf_counter()
                av = load_avatar(path)
                mesh = avatar_skinned(av)
                r.set_avatar(mesh)
                load_ms = f"load {1e3 * (time.perf_counter() - t0):6.0f} ms"
                prof = on_avatar(load_profile(tool), av)
                name, tris = os.path.basename(str(path)), f"{mesh.mesh.n_triangles} triangles"
            anim = Animator(prof)
            pos, q = motion(prof.motions[0])(t)
            pose = anim.animate(pos, q, t)
            core = []
            for i in range(len(t)):
                t1 = time.perf_counter()
                anim.animate(pos[i], q[i], t[i])
                core.append(time.perf_counter() - t1)
            r.set_profile(prof)
            print(f"  {name:<22} {tris:<16} {load_ms:<14} core {1e3 * np.median(core):5.2f} ms/frame | "
                  f"{rate(pose):6.1f} fps ({tool}, {r.size[0]}x{r.size[1]}, load average {os.getloadavg()[0]:.1f})")
    finally:
        r.release()


def _ms(x) -> str:
    return f"{1e3 * np.median(x):5.1f} ms (p99 {1e3 * np.percentile(x, 99):5.1f})"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--msaa", type=int, default=0)
    ap.add_argument("--avatar", action="append", default=[], metavar="FILE", help="a VRM/glTF avatar (repeatable)")
    ap.add_argument("--triangles", type=int, default=30000, help="triangles of each test avatar (without --avatar)")
    ap.add_argument("--skinned-only", action="store_true", help="only the skinned-mesh part")
    a = ap.parse_args()
    size = tuple(int(x) for x in a.size.split("x"))
    print(f"viewer benchmark, {size[0]}x{size[1]} offscreen (EGL), msaa {a.msaa}, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f}, LP_NUM_THREADS {os.environ.get('LP_NUM_THREADS', 'CPUs - 1')}")
    if not a.skinned_only:
        mannequin(a, size)
    files = a.avatar
    if not files:
        import tempfile

        from toolpuppet.app.avatars.make_test import write_test_avatars
        files = list(write_test_avatars(tempfile.mkdtemp(prefix="bench_avatars_"), a.triangles).values())
    print(f"  skinned mesh (GPU skinning, textured toon), {min(a.frames, 120)} frames each:")
    skinned(files, size, a.msaa, min(a.frames, 120))


def mannequin(a, size) -> None:
    for ghost, hud in [(False, False), (False, True), (True, True)]:
        r = run(a.frames, size, a.msaa, ghost, hud)
        print(f"  {r['renderer']}: ghost {'on ' if ghost else 'off'} hud {'on ' if hud else 'off'}  {r['fps']:6.1f} fps unpaced | "
              f"core {_ms(r['core'])} | draw {_ms(r['draw'])}")
    r = run(min(a.frames, 120), size, a.msaa, True, True, passes=True)
    print(f"  per pass, ghost and hud on (median ms, glFinish around each; {r['draws']} draw calls):")
    print("    " + "  ".join(f"{name} {np.median(ms):.2f}" for name, ms in r["passes"].items()))
    frame = 1 / 60
    for ghost in (False, True):
        r = run(a.frames, size, a.msaa, ghost, True, paced=True)
        lat = r["latency"]
        t = r["timings"]
        part = lambda f: np.median([f(x) for x in t]) * 1e-6
        print(f"  latency sim sample -> frame drawn, paced at 60 Hz, ghost {'on ' if ghost else 'off'} hud on: "
              f"p50 {1e3 * np.median(lat):.1f} ms = {np.median(lat) / frame:.2f} frames, "
              f"p99 {1e3 * np.percentile(lat, 99):.1f} ms = {np.percentile(lat, 99) / frame:.2f} frames (target <= 2)")
        print(f"    made of (medians, ms): sample age when read {part(lambda x: x.read_ns - x.effective_ns):.1f} "
              f"(interpolation delay 10) + core {1e3 * np.median([x.core_s for x in t]):.1f} "
              f"+ scene and HUD set-up {part(lambda x: x.submit_ns - x.read_ns) - 1e3 * np.median([x.core_s for x in t]):.1f} "
              f"+ submit {part(lambda x: x.submitted_ns - x.submit_ns):.1f} "
              f"+ ghost solve while it rasterises {part(lambda x: x.overlap_ns - x.submitted_ns):.1f} "
              f"+ until glFinish {part(lambda x: x.drawn_ns - x.overlap_ns):.1f}")
    print(f"  source: {r['status']}")


if __name__ == "__main__":
    main()
