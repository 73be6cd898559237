"""The HUD: Dear ImGui (imgui-bundle) drawn by a small moderngl renderer, in a window or headless.

imgui-bundle is pinned below 1.92 (pyproject.toml): 1.92 replaced the static font atlas
(`get_tex_data_as_rgba32`) with dynamic textures. We draw ImGui's draw lists ourselves, so no
moderngl-window integration is involved (its 3.1.1 imgui integration breaks with imgui-bundle ≥ 1.92).

On a software renderer the panels' ~2,000 small triangles (text, rolling plots) cost ~3 ms a
frame, so `CachedHud` draws them into a texture only when refreshed (the viewer: ~15 times a
second, after a frame is shown) and each frame composites that texture over the panels' bounds
in one draw; the labels that follow 3D points are drawn every frame.
"""

from __future__ import annotations

import ctypes
import textwrap

import moderngl
import numpy as np
from imgui_bundle import imgui

VS = """
#version 330
uniform mat4 u_proj;
in vec2 in_pos; in vec2 in_uv; in vec4 in_col;
out vec2 v_uv; out vec4 v_col;
void main() { v_uv = in_uv; v_col = in_col; gl_Position = u_proj * vec4(in_pos, 0.0, 1.0); }
"""
FS = """
#version 330
uniform sampler2D u_tex;
in vec2 v_uv; in vec4 v_col;
out vec4 f_color;
void main() { f_color = v_col * texture(u_tex, v_uv); }
"""
COMPOSITE_VS = """
#version 330
uniform vec2 u_size;
in vec2 in_px;
void main() { gl_Position = vec4(in_px / u_size * 2.0 - 1.0, 0.0, 1.0); }
"""
COMPOSITE_FS = """
#version 330
uniform sampler2D u_tex;
out vec4 f_color;
void main() { f_color = texelFetch(u_tex, ivec2(gl_FragCoord.xy), 0); }     // premultiplied alpha
"""


class ImGuiRenderer:
    """Renders `imgui.get_draw_data()` into the current moderngl framebuffer."""

    def __init__(self, ctx: moderngl.Context, font_scale: float = 1.0) -> None:
        self.ctx = ctx
        self.imgui_ctx = imgui.create_context()
        imgui.set_current_context(self.imgui_ctx)
        io = imgui.get_io()
        io.set_ini_filename("")
        io.font_global_scale = font_scale
        self.prog = ctx.program(vertex_shader=VS, fragment_shader=FS)
        pixels = io.fonts.get_tex_data_as_rgba32()
        h, w = pixels.shape[:2]
        self.font = ctx.texture((w, h), 4, np.ascontiguousarray(pixels).tobytes())
        self.font.filter = (moderngl.LINEAR, moderngl.LINEAR)
        self._font_scale = font_scale
        io.fonts.tex_id = self.font.glo
        self._textures = {self.font.glo: self.font}
        self.vbo = ctx.buffer(reserve=1 << 20, dynamic=True)
        self.ibo = ctx.buffer(reserve=1 << 18, dynamic=True)
        self.vao = ctx.vertex_array(self.prog, [(self.vbo, "2f 2f 4f1", "in_pos", "in_uv", "in_col")],
                                    self.ibo, index_element_size=imgui.INDEX_SIZE)
        style = imgui.get_style()
        style.window_rounding = 6.0
        style.window_border_size = 0.0
        style.set_color_(imgui.Col_.window_bg, imgui.ImVec4(0.08, 0.09, 0.11, 0.72))
        style.set_color_(imgui.Col_.plot_lines, imgui.ImVec4(1.0, 0.62, 0.15, 1.0))
        style.set_color_(imgui.Col_.frame_bg, imgui.ImVec4(0.2, 0.22, 0.26, 0.6))

    def activate(self) -> None:
        imgui.set_current_context(self.imgui_ctx)

    def new_frame(self, display_size, fb_size, dt: float) -> None:
        self.activate()
        io = imgui.get_io()
        io.display_size = imgui.ImVec2(float(display_size[0]), float(display_size[1]))
        sx = fb_size[0] / max(1.0, display_size[0])
        sy = fb_size[1] / max(1.0, display_size[1])
        io.display_framebuffer_scale = imgui.ImVec2(sx, sy)
        # Drawn at 1:1 (no font or HiDPI scaling) the atlas's texels land on pixels: nearest sampling
        # reads the same and is ~20 % cheaper than bilinear on a software renderer.
        one = sx == 1.0 and sy == 1.0 and self._font_scale == 1.0
        f = (moderngl.NEAREST, moderngl.NEAREST) if one else (moderngl.LINEAR, moderngl.LINEAR)
        if self.font.filter != f:
            self.font.filter = f
        io.delta_time = max(float(dt), 1e-4)
        imgui.new_frame()

    def render(self, premultiplied: bool = False) -> list[tuple[float, float, float, float]]:
        """Draw this frame's ImGui draw data into the bound framebuffer; returns each draw list's
        bounds in framebuffer pixels (x0, y0, x1, y1), y up. `premultiplied`: blend so that the
        target (cleared to transparent) ends up holding premultiplied colour (for `CachedHud`)."""
        imgui.render()
        dd = imgui.get_draw_data()
        io = imgui.get_io()
        sx, sy = io.display_framebuffer_scale.x, io.display_framebuffer_scale.y
        fw, fh = int(dd.display_size.x * sx), int(dd.display_size.y * sy)
        bounds = []
        if fw <= 0 or fh <= 0:
            return bounds
        c = self.ctx
        x0, y0 = dd.display_pos.x, dd.display_pos.y
        L, R, T, B = x0, x0 + dd.display_size.x, y0, y0 + dd.display_size.y
        proj = np.array([[2 / (R - L), 0, 0, (R + L) / (L - R)], [0, 2 / (T - B), 0, (T + B) / (B - T)],
                         [0, 0, -1, 0], [0, 0, 0, 1]], dtype="f4")
        self.prog["u_proj"].write(np.ascontiguousarray(proj.T).tobytes())
        self.prog["u_tex"].value = 0
        c.enable_only(moderngl.BLEND)
        c.blend_func = ((moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA, moderngl.ONE, moderngl.ONE_MINUS_SRC_ALPHA)
                        if premultiplied else (moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA))
        c.scissor = None
        for cl in dd.cmd_lists:
            vb = ctypes.string_at(cl.vtx_buffer.data_address(), cl.vtx_buffer.size() * imgui.VERTEX_SIZE)
            ib = ctypes.string_at(cl.idx_buffer.data_address(), cl.idx_buffer.size() * imgui.INDEX_SIZE)
            if not vb:
                continue
            xy = np.frombuffer(vb, np.float32).reshape(-1, imgui.VERTEX_SIZE // 4)[:, :2]
            (bx0, by0), (bx1, by1) = (xy.min(axis=0) - (x0, y0)), (xy.max(axis=0) - (x0, y0))
            bounds.append((bx0 * sx, fh - by1 * sy, bx1 * sx, fh - by0 * sy))
            if len(vb) > self.vbo.size:
                self.vbo.orphan(len(vb) * 2)
            if len(ib) > self.ibo.size:
                self.ibo.orphan(len(ib) * 2)
            self.vbo.write(vb)
            self.ibo.write(ib)
            for cmd in cl.cmd_buffer:
                tex = self._textures.get(cmd.texture_id, self.font)
                tex.use(0)
                cx, cy, cz, cw = cmd.clip_rect
                cx, cy, cz, cw = (cx - x0) * sx, (cy - y0) * sy, (cz - x0) * sx, (cw - y0) * sy
                if cz <= cx or cw <= cy:
                    continue
                c.scissor = (int(cx), int(fh - cw), int(cz - cx), int(cw - cy))
                self.vao.render(moderngl.TRIANGLES, vertices=cmd.elem_count, first=cmd.idx_offset)
        c.scissor = None
        c.disable(moderngl.BLEND)
        return bounds

    def release(self) -> None:
        self.activate()
        imgui.destroy_context(self.imgui_ctx)


class CachedHud:
    """ImGui panels drawn into a texture by `refresh` and composited over a frame by `composite`
    (one draw over the panels' bounds, the same pixels as drawing them directly)."""

    def __init__(self, ctx: moderngl.Context, gui: ImGuiRenderer) -> None:
        self.ctx, self.gui = ctx, gui
        self.prog = ctx.program(vertex_shader=COMPOSITE_VS, fragment_shader=COMPOSITE_FS)
        self.vbo = ctx.buffer(reserve=64 * 6 * 8, dynamic=True)
        self.vao = ctx.vertex_array(self.prog, [(self.vbo, "2f", "in_px")])
        self.tex = self.fbo = None
        self._vertices = 0
        self.refreshed = False

    def refresh(self, display_size, fb_size, dt: float, build) -> None:
        """Run `build()` (ImGui calls) in a new ImGui frame and draw it into the texture."""
        fb_size = (max(1, int(fb_size[0])), max(1, int(fb_size[1])))
        if self.tex is None or self.tex.size != fb_size:
            if self.fbo is not None:
                self.fbo.release()
                self.tex.release()
            self.tex = self.ctx.texture(fb_size, 4)
            self.fbo = self.ctx.framebuffer([self.tex])
        self.gui.new_frame(display_size, fb_size, dt)
        build()
        self.fbo.use()
        self.ctx.viewport = (0, 0, *fb_size)
        self.fbo.clear(0.0, 0.0, 0.0, 0.0)
        w, h = fb_size
        rects = [(max(0.0, a), max(0.0, b), min(w, c), min(h, d)) for a, b, c, d in self.gui.render(premultiplied=True)]
        rects = [(int(a), int(b), int(np.ceil(c)), int(np.ceil(d))) for a, b, c, d in rects if c > a and d > b][:64]
        tri = np.array([[(a, b), (c, b), (a, d), (c, b), (c, d), (a, d)] for a, b, c, d in rects], dtype="f4")
        self.vbo.write(tri.tobytes())
        self._vertices = 6 * len(rects)
        self.prog["u_size"].value = (float(w), float(h))
        self.refreshed = True

    def composite(self, fb_size) -> None:
        """The last refresh over the bound framebuffer (skipped until one at this size)."""
        if not self._vertices or self.tex.size != tuple(fb_size):
            return
        c = self.ctx
        self.tex.use(0)
        self.prog["u_tex"].value = 0
        c.enable_only(moderngl.BLEND)
        c.blend_func = moderngl.ONE, moderngl.ONE_MINUS_SRC_ALPHA
        self.vao.render(moderngl.TRIANGLES, vertices=self._vertices)
        c.disable(moderngl.BLEND)

    def release(self) -> None:
        if self.fbo is not None:
            self.fbo.release()
            self.tex.release()
        self.gui.release()


DESC_WIDTH, DESC_LINES = 64, 3   # characters a line, lines: about the width of the parameter plots


def description_lines(text: str, width: int = DESC_WIDTH, most: int = DESC_LINES) -> list[str]:
    """A profile's description as the HUD shows it: wrapped at `width` characters, at most `most`
    lines, the last ending in " …" where the text goes on (the panel sizes itself to its widest
    line, so one long line would stretch it over the scene)."""
    return textwrap.wrap(" ".join(text.split()), width, max_lines=most, placeholder=" …")


def _ms(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{x * 1e3:.1f} ms"


def draw_hud(state: dict, labels: list[tuple[float, float, str, tuple]] = ()) -> None:
    """The HUD panels from a plain dict of values (so it is testable without a live loop).

    Keys: fps, source, status, tracking, latency_p50, latency_p99, core, draw, tool, profile_desc,
    params {name: sequence}, keys (help line), paused, recording (the take's directory), vmc
    (its target), notice (the last recording/VMC message).
    """
    flags = (imgui.WindowFlags_.no_decoration | imgui.WindowFlags_.always_auto_resize
             | imgui.WindowFlags_.no_saved_settings | imgui.WindowFlags_.no_focus_on_appearing
             | imgui.WindowFlags_.no_nav | imgui.WindowFlags_.no_move)
    imgui.set_next_window_pos(imgui.ImVec2(10, 10))
    imgui.set_next_window_bg_alpha(0.72)
    imgui.begin("toolpuppet", None, flags)
    imgui.text_colored(imgui.ImVec4(1.0, 0.75, 0.3, 1.0), f"toolpuppet  -  {state.get('tool', '')}")
    if state.get("profile_desc"):
        for line in description_lines(state["profile_desc"]):
            imgui.text_disabled(line)
    imgui.separator()
    imgui.text(f"{state.get('fps', 0.0):5.1f} fps   core {_ms(state.get('core', np.nan))}   draw {_ms(state.get('draw', np.nan))}")
    imgui.text(f"latency sample->frame  p50 {_ms(state.get('latency_p50', np.nan))}  p99 {_ms(state.get('latency_p99', np.nan))}")
    tr = state.get("tracking", "")
    col = {"live": (0.5, 0.95, 0.5, 1), "easing": (1, 0.85, 0.3, 1), "lost": (1, 0.4, 0.35, 1)}.get(tr, (0.8, 0.8, 0.8, 1))
    imgui.text("tracking:")
    imgui.same_line()
    imgui.text_colored(imgui.ImVec4(*col), tr + ("  (paused)" if state.get("paused") else ""))
    if state.get("recording"):
        imgui.text_colored(imgui.ImVec4(1.0, 0.3, 0.25, 1.0), f"REC  {state['recording']}")
    if state.get("vmc"):
        imgui.text(f"VMC -> {state['vmc']}")
    if state.get("notice"):
        imgui.text_disabled(state["notice"][:80])
    status = state.get("status", "")
    if status:
        imgui.push_text_wrap_pos(430.0)
        imgui.text_wrapped(status)
        imgui.pop_text_wrap_pos()
    imgui.separator()
    for name, values in state.get("params", {}).items():
        v = np.asarray(values, dtype=np.float32)
        if v.size == 0:
            continue
        lo, hi = float(v.min()), float(v.max())
        pad = max(1e-3, 0.1 * (hi - lo))
        imgui.plot_lines(f"##{name}", v, scale_min=lo - pad, scale_max=hi + pad, graph_size=imgui.ImVec2(260, 34))
        imgui.same_line()
        imgui.text(f"{name}\n{v[-1]: .3f}")
    imgui.end()
    if state.get("keys"):
        vp = imgui.get_main_viewport()
        imgui.set_next_window_pos(imgui.ImVec2(10, vp.size.y - 10), imgui.Cond_.always, imgui.ImVec2(0.0, 1.0))
        imgui.set_next_window_bg_alpha(0.5)
        imgui.begin("keys", None, flags)
        imgui.text_colored(imgui.ImVec4(0.85, 0.87, 0.9, 1.0), state["keys"])
        imgui.end()
    draw_labels(labels)


def draw_labels(labels: list[tuple[float, float, str, tuple]]) -> None:
    """Text beside screen points: (x, y, text, rgba) in display pixels."""
    dl = imgui.get_foreground_draw_list()
    for x, y, text, rgba in labels:
        col = imgui.get_color_u32(imgui.ImVec4(*rgba))
        dl.add_text(imgui.ImVec2(x + 8, y - 18), col, text)
