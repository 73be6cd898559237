"""The viewer application: a LiveLoop drawn, with the HUD, into a glfw window (window.py) or
offscreen (EGL); viewer/run.py's `run_viewer` picks which.

Window controls: left drag orbit, right (or shift+left) drag pan, wheel zoom; keys: Space pause,
. or → single step (while paused), R reset view, K skeleton, G IK-only ghost, B ghost beside the
avatar or over it (re-frames the view), H HUD, C start/stop a recording take, N next tool,
Esc / Q quit. Closing the window stops the driver thread (LiveLoop.close joins it) and closes the
recording. `Outputs` records the source (as `live --console --record` does) and streams VMC.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from toolpuppet.core.errors import ToolpuppetError
from toolpuppet.drivers.session import SessionError

from ..live_loop import LiveLoop
from .camera import project
from .gl import gl_flush
from .renderer import SceneRenderer
from .scene import SceneFrame, ghost_offset_for

HUD_REFRESH_HZ = 15.0          # the HUD's panels (text, rolling plots) are redrawn this often
KEYS_HELP = ("drag orbit | right-drag pan | wheel zoom | Space pause | . step | R view | K skeleton | G ghost | "
             "B ghost beside/over | H HUD | C record | N next tool | Esc quit")


@dataclass
class ViewOptions:
    ghost: bool = True
    ghost_beside: bool = False      # the ghost offset sideways (along ±Y) instead of over the avatar
    skeleton: bool = False
    hud: bool = True
    paused: bool = False
    step: bool = False


@dataclass
class Outputs:
    """What a viewer run sends out besides the picture: `record` a session directory (the source's
    raw input, from the start; key C stops the take and starts the next, DIR-2 …), `vmc` HOST:PORT
    (every frame's pose over VMC, OSC/UDP)."""

    record: str | None = None
    vmc: str | None = None


@dataclass
class FrameTiming:
    """Where a frame's sample → frame latency went: the loop clock's ns at each step."""

    effective_ns: int         # receive time of the pose the frame shows
    read_ns: int              # the ring buffer read (the step's start)
    core_s: float             # filter + animate
    submit_ns: int            # render() called
    submitted_ns: int         # render() returned: everything submitted and flushed
    overlap_ns: int           # the CPU work done while it rasterises (the ghost) finished
    drawn_ns: int = 0         # after glFinish (or the window's swap)


def _software_renderer(ctx) -> bool:
    r = ctx.info.get("GL_RENDERER", "").lower()
    return any(k in r for k in ("llvmpipe", "softpipe", "swrast", "software"))


class Viewer:
    """Runs a playlist of (source URI, tool) through LiveLoop and draws each frame."""

    def __init__(self, ctx, size, playlist, *, cycle_s: float | None = None, options: ViewOptions | None = None,
                 samples: int | None = None, loop_kwargs: dict | None = None, hud: bool = True,
                 outputs: Outputs | None = None, out=print) -> None:
        from ..live import Takes
        self.ctx = ctx
        if samples is None:
            samples = 0 if _software_renderer(ctx) else 4
        self.renderer = SceneRenderer(ctx, size, samples=samples)
        self.options = options or ViewOptions()
        self.hud = self.labels = None
        if hud:
            from .hud import CachedHud, ImGuiRenderer
            self.hud = CachedHud(ctx, ImGuiRenderer(ctx))
            self.labels = ImGuiRenderer(ctx)
        self._hud_t = -np.inf
        self.playlist = list(playlist)
        self.cycle_s = cycle_s
        self.loop_kwargs = loop_kwargs or {}
        self.out = out
        self.loop: LiveLoop | None = None
        self._k = -1
        self._since = 0.0
        self.last: object | None = None
        self.display_size = size
        self.frames = 0
        self._last_draw_s = float("nan")
        self._pending = None
        self._ghost = self._ghost_for = None
        self.timings: deque[FrameTiming] = deque(maxlen=600)
        outputs = outputs or Outputs()
        self.takes = Takes(outputs.record or time.strftime("sessions/take-%Y%m%d-%H%M%S"))
        self._record = outputs.record is not None     # record each tool's source from its start
        self.notice = ""                              # the last recording/VMC message, for the HUD
        self.take_failure: str | None = None          # why a take stopped early (a full disk)
        self.vmc = None
        if outputs.vmc is not None:
            from ..vmc import VmcSender, parse_hostport
            self.vmc = VmcSender(*parse_hostport(outputs.vmc))
        self.next_tool()

    # --- playlist -------------------------------------------------------------------------------
    def next_tool(self) -> None:
        if self.loop is not None:
            self._stop_take()
            self.loop.close()
        self._k = (self._k + 1) % len(self.playlist)
        uri, tool = self.playlist[self._k]
        self.loop = LiveLoop(uri, tool, ghost=self.options.ghost, **self.loop_kwargs)
        if self._record:
            self._start_take()
        self.loop.start()
        self.loop.wait_first_sample(2.0)
        self.renderer.set_profile(self.loop.profile)
        if self.vmc is not None:
            self.vmc.avatar = self.loop.profile.extras.get("avatar")
        if self.options.ghost_beside:
            self.renderer.fit_view(ghost_beside=True)
        self._since = time.monotonic()
        self.last = None
        self._pending = None
        self._ghost = self._ghost_for = None

    def toggle_ghost_beside(self) -> None:
        """Key B: the ghost beside the avatar (offset sideways) or over it; the view re-frames."""
        self.options.ghost_beside = not self.options.ghost_beside
        self.renderer.fit_view(ghost_beside=self.options.ghost_beside)

    def toggle_recording(self) -> None:
        """Key C: stop the take being recorded, or start the next one (into DIR-2, DIR-3 …)."""
        self._record = not self.takes.active
        if self.takes.active:
            self._stop_take()
        elif not self.loop.driver.records_while_running:
            self._say(f"{self.loop.driver.name} records only from its start: run it with --record DIR")
            self._record = False
        else:
            self._start_take()

    def _start_take(self) -> None:
        try:
            d = self.takes.start(self.loop.driver, self.loop.driver.name, self.loop.tool,
                                 getattr(self.loop, "avatar", None))
        except (SessionError, OSError) as e:
            self._record = False
            self._say(f"cannot record: {e}")
            return
        self._say(f"recording into {d}")

    def _stop_take(self) -> None:
        """End the take; one whose writes failed (a full disk) is said so, and no next take starts."""
        d = self.takes.stop()
        if d is None:
            return
        why = self.takes.failure
        if why is None:
            self._say(f"recorded {d}")
            return
        self._record = False
        self.take_failure = why
        self._say(f"{why}: {d} keeps what was written before it (it replays)")

    def _say(self, text: str) -> None:
        self.notice = text
        self._hud_t = -np.inf            # shown at the next HUD refresh
        self.out(text)

    def close(self) -> None:
        if self.loop is not None:
            self._stop_take()
            self.loop.close()
            self.loop = None
        if self.vmc is not None:
            self.vmc.close()
            self.vmc = None
        if self.hud is not None:
            self.hud.release()
            self.labels.release()
            self.hud = self.labels = None

    # --- one frame --------------------------------------------------------------------------------
    def frame(self, target=None, dt: float = 1 / 60, fb_size=None, advance: bool = True, finish: bool = True):
        """Advance (unless paused) and draw one frame into `target` (None: the offscreen fbo).

        Sample → core → draw with nothing in between. The IK-only ghost is solved after the frame
        is submitted, while it rasterises, for the next frame (it shows the tool pose one frame
        old); the HUD's panels are refreshed after the frame is drawn. `finish=True` waits for the
        GPU (glFinish) so the frame counts as drawn; the window passes False and calls `drawn()`
        after its buffer swap instead.
        """
        if self.cycle_s and len(self.playlist) > 1 and time.monotonic() - self._since > self.cycle_s:
            self.next_tool()
        if self.takes.active and self.takes.failure:       # the avatar runs on
            self._stop_take()
        loop = self.loop
        loop.ghost_enabled = self.options.ghost
        o = self.options
        if advance and (not o.paused or o.step) or self.last is None:
            f = loop.step(ghost=False)
            if f is not None:
                f.ghost = self._ghost if o.ghost else None
                self.last = f
            o.step = False
        f = self.last
        if f is None:
            return None
        if fb_size is not None:
            self.renderer.resize(fb_size)
        scene = SceneFrame(f.pose, 0, ghost=f.ghost, trail=np.array(loop.trail), show_skeleton=o.skeleton,
                           show_ghost=o.ghost and f.ghost is not None,
                           ghost_offset=ghost_offset_for(loop.profile.tool.kind) if o.ghost_beside else None)
        t0 = time.perf_counter()
        hud = None
        if self.hud is not None and o.hud:
            if not self.hud.refreshed:
                self._refresh_hud(f, dt)
            hud = self._hud_overlay(f, dt)
        clock = loop.clock
        submit_ns = clock()
        self.renderer.render(scene, target, hud=hud)
        submitted_ns = clock()
        self._solve_ghost(f)          # CPU work while the frame rasterises (render ends with a flush)
        timing = None if f.drawn_ns else FrameTiming(f.t_effective_ns, f.read_ns, f.core_s, submit_ns,
                                                     submitted_ns, clock())
        self._pending = (f, t0, dt, timing)
        if finish:
            self.ctx.finish()
            self.drawn()
        return f

    def _solve_ghost(self, f) -> None:
        """The IK-only ghost at frame `f`'s tool pose, shown by the next frame."""
        if not self.options.ghost:
            self._ghost = self._ghost_for = None
        elif self._ghost_for is not f:           # (a paused frame redrawn keeps its ghost)
            self._ghost = self.loop.solve_ghost(f)
            self._ghost_for = f

    def drawn(self) -> None:
        """The frame submitted last is on screen (after glFinish, or the window's swap): record its
        latency and draw time, then refresh the HUD's panels (at most HUD_REFRESH_HZ)."""
        if self._pending is None:
            return
        f, t0, dt, timing = self._pending
        self._pending = None
        self._last_draw_s = time.perf_counter() - t0
        if timing is not None:       # a paused or re-rendered frame is not a new sample → frame latency
            self.loop.frame_drawn(f, draw_s=self._last_draw_s)
            timing.drawn_ns = f.drawn_ns
            self.timings.append(timing)
            if self.vmc is not None:
                self._send_vmc(f)
        self.frames += 1
        if self.hud is not None and self.options.hud and time.monotonic() - self._hud_t >= 1.0 / HUD_REFRESH_HZ:
            self._refresh_hud(f, dt)
            gl_flush()                # rasterised while the next frame samples and animates

    def _send_vmc(self, f) -> None:
        try:
            self.vmc.send_frame(f.pose, 0, f.t)
        except ToolpuppetError as e:         # a bad route: say so once and stop sending
            self.vmc.close()
            self.vmc = None
            self._say(f"VMC stopped: {e}")

    def _refresh_hud(self, f, dt) -> None:
        """The HUD's panels (frame rate, source, latency, parameters) into its texture."""
        from .hud import draw_hud
        loop = self.loop
        st = loop.stats
        state = {
            "tool": loop.tool, "profile_desc": getattr(loop.profile, "description", ""),
            "fps": st.fps, "core": float(np.mean(st.core_s)) if st.core_s else np.nan,
            "draw": float(np.mean(st.draw_s)) if st.draw_s else np.nan,
            "latency_p50": st.pct(st.latency_s, 50), "latency_p99": st.pct(st.latency_s, 99),
            "tracking": f.tracking, "status": f.status_line, "params": loop.params, "keys": KEYS_HELP,
            "paused": self.options.paused, "recording": self.takes.dir if self.takes.active else "",
            "vmc": f"{self.vmc.host}:{self.vmc.port} ({self.vmc.sent} frames)" if self.vmc is not None else "",
            "notice": self.notice,
        }
        now = time.monotonic()
        since = now - self._hud_t if np.isfinite(self._hud_t) else dt
        self._hud_t = now
        self.hud.refresh(self.display_size, self.renderer.size, since, lambda: draw_hud(state))

    def _hud_overlay(self, f, dt):
        """The per-frame HUD: the cached panels, and the labels of the contact point and T at
        this frame's projection."""
        loop = self.loop
        dw, dh = self.display_size
        pts = [f.pose.contact[0]]
        names = [("contact", (1.0, 0.85, 0.2, 1.0))]
        if loop.profile.work_target is not None:
            pts.append(np.asarray(loop.profile.work_target, float))
            names.append(("T", (1.0, 0.35, 0.3, 1.0)))
        px, front = project(self.renderer.view_projection(), np.array(pts), dw, dh)
        labels = [(float(x), float(y), n, c) for (x, y), ok, (n, c) in zip(px, front, names) if ok]

        def draw():
            from .hud import draw_labels
            self.hud.composite(self.renderer.size)
            self.labels.new_frame(self.display_size, self.renderer.size, dt)
            draw_labels(labels)
            self.labels.render()
        return draw
