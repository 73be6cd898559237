"""The glfw window around `Viewer`: input, HiDPI (framebuffer vs window size), resize, clean close."""

from __future__ import annotations

import time

import numpy as np

from toolpuppet.core.errors import ToolpuppetError

from .app import Outputs, ViewOptions, Viewer
from .gl import leave_a_core_for_python, save_png


class WindowError(ToolpuppetError):
    """The window cannot open (no display, no OpenGL 3.3): the message says what to do."""


def run_window(playlist, *, frames=None, seconds=None, size=(1280, 720), screenshot=None, cycle_s=None,
               options: ViewOptions | None = None, samples=None, loop_kwargs=None, hud=True,
               outputs: Outputs | None = None, out=print) -> int:
    import glfw
    import moderngl

    leave_a_core_for_python()
    if not glfw.init():
        raise WindowError("cannot initialise GLFW: no display? (set DISPLAY, or use --headless)")
    viewer = None
    try:
        glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 3)
        glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 3)
        glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
        glfw.window_hint(glfw.OPENGL_FORWARD_COMPAT, True)
        glfw.window_hint(glfw.SCALE_TO_MONITOR, True)
        win = glfw.create_window(int(size[0]), int(size[1]), "toolpuppet", None, None)
        if not win:
            raise WindowError("cannot create an OpenGL 3.3 window")
        glfw.make_context_current(win)
        glfw.swap_interval(1)
        ctx = moderngl.create_context()
        fb = glfw.get_framebuffer_size(win)
        viewer = Viewer(ctx, fb, playlist, cycle_s=cycle_s, options=options, samples=samples,
                        loop_kwargs=loop_kwargs, hud=hud, outputs=outputs, out=out)
        viewer.display_size = glfw.get_window_size(win)
        cam, opt = viewer.renderer.camera, viewer.options
        drag = {"button": None, "x": 0.0, "y": 0.0}

        def hud_wants_mouse() -> bool:
            if viewer.hud is None:
                return False
            from imgui_bundle import imgui
            viewer.hud.gui.activate()
            return imgui.get_io().want_capture_mouse

        def on_button(w, button, action, mods):
            if action == glfw.PRESS and not hud_wants_mouse():
                drag["button"] = "pan" if (button == glfw.MOUSE_BUTTON_RIGHT or button == glfw.MOUSE_BUTTON_MIDDLE
                                           or mods & glfw.MOD_SHIFT) else "orbit"
                drag["x"], drag["y"] = glfw.get_cursor_pos(w)
            elif action == glfw.RELEASE:
                drag["button"] = None
            if viewer.hud is not None:
                from imgui_bundle import imgui
                viewer.hud.gui.activate()
                imgui.get_io().add_mouse_button_event(min(button, 4), action == glfw.PRESS)

        def on_move(w, x, y):
            if viewer.hud is not None:
                from imgui_bundle import imgui
                viewer.hud.gui.activate()
                imgui.get_io().add_mouse_pos_event(float(x), float(y))
            if drag["button"] is None:
                return
            dx, dy = x - drag["x"], y - drag["y"]
            drag["x"], drag["y"] = x, y
            if drag["button"] == "orbit":
                cam.orbit(dx, dy)
            else:
                cam.pan(dx, dy, glfw.get_window_size(w)[1])

        def on_scroll(w, sx, sy):
            if not hud_wants_mouse():
                cam.zoom(sy)

        def on_key(w, key, scancode, action, mods):
            if action not in (glfw.PRESS, glfw.REPEAT):
                return
            if key in (glfw.KEY_ESCAPE, glfw.KEY_Q):
                glfw.set_window_should_close(w, True)
            elif key == glfw.KEY_SPACE:
                opt.paused = not opt.paused
            elif key in (glfw.KEY_PERIOD, glfw.KEY_RIGHT):
                opt.paused, opt.step = True, True
            elif key == glfw.KEY_R:
                cam.reset()
            elif key == glfw.KEY_K:
                opt.skeleton = not opt.skeleton
            elif key == glfw.KEY_G:
                opt.ghost = not opt.ghost
            elif key == glfw.KEY_B:
                viewer.toggle_ghost_beside()
            elif key == glfw.KEY_H:
                opt.hud = not opt.hud
            elif key == glfw.KEY_C:
                viewer.toggle_recording()
            elif key == glfw.KEY_N:
                viewer.next_tool()

        glfw.set_mouse_button_callback(win, on_button)
        glfw.set_cursor_pos_callback(win, on_move)
        glfw.set_scroll_callback(win, on_scroll)
        glfw.set_key_callback(win, on_key)

        end = time.monotonic() + seconds if seconds is not None else float("inf")
        t_prev = time.monotonic()
        while not glfw.window_should_close(win):
            if frames is not None and viewer.frames >= frames or time.monotonic() >= end:
                break
            glfw.poll_events()
            fb = glfw.get_framebuffer_size(win)
            if fb[0] == 0 or fb[1] == 0:           # minimised
                time.sleep(0.05)
                continue
            viewer.display_size = glfw.get_window_size(win)
            now = time.monotonic()
            # No glFinish here: the swap hands the frame over; it counts as drawn when the swap returns.
            viewer.frame(ctx.screen, dt=now - t_prev, fb_size=fb, finish=False)
            t_prev = now
            if screenshot and frames is not None and viewer.frames + 1 >= frames:
                w, h = fb
                img = np.frombuffer(ctx.screen.read(viewport=(0, 0, w, h), components=3, alignment=1), np.uint8)
                save_png(screenshot, img.reshape(h, w, 3)[::-1])
                out(f"wrote {screenshot}")
            glfw.swap_buffers(win)
            viewer.drawn()
        st = viewer.loop.stats
        out(f"window: {viewer.frames} frames, {st.fps:.1f} fps, latency p99 {st.pct(st.latency_s, 99) * 1e3:.1f} ms")
    finally:
        if viewer is not None:
            viewer.close()
        glfw.terminate()
    return 1 if viewer.take_failure else 0
