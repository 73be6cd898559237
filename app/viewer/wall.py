"""The work surface's render passes (the wall of the drill and the rag; its corners come from
scene.work_surface): its matte, lit face, drawn with the cached sky and floor, and each frame the
occlusion of what is near it (tool, hands, forearms) as a small wall-aligned map multiplied on
over its footprint.
"""

from __future__ import annotations

import moderngl
import numpy as np

from . import shaders
from .geometry import srgb
from .gl import UniformCache, set_masks

WALL_AO_SIZE = 64                            # texels of the wall's occlusion map over its footprint
WALL_COLOR = srgb("#e6e2da")                 # light warm grey
MAX_OCCLUDERS = 24                           # spheres summed per texel of the occlusion map


class WallPass:
    """The wall's programs, its occlusion map and the frame's footprint on it; each draw returns
    how many draw calls it made."""

    def __init__(self, ctx: moderngl.Context, uniforms: UniformCache, full_quad: moderngl.Buffer,
                 light: np.ndarray) -> None:
        c = self.ctx = ctx
        self.uniforms = uniforms
        self.light = light
        self.p_wall = c.program(vertex_shader=shaders.WALL_VS, fragment_shader=shaders.WALL_FS)
        self.p_wall_ao = c.program(vertex_shader=shaders.WALL_AO_MAP_VS, fragment_shader=shaders.WALL_AO_FS)
        self.p_wall_shade = c.program(vertex_shader=shaders.WALL_VS, fragment_shader=shaders.WALL_SHADE_FS)
        self.vao_wall_ao = c.vertex_array(self.p_wall_ao, [(full_quad, "2f", "in_xy")])
        self._wall_shade_vbo = c.buffer(reserve=4 * 12, dynamic=True)
        self.vao_wall_shade = c.vertex_array(self.p_wall_shade, [(self._wall_shade_vbo, "3f", "in_pos")])
        self.wall_ao_tex = c.texture((WALL_AO_SIZE, WALL_AO_SIZE), 1)
        self.wall_ao_tex.repeat_x = self.wall_ao_tex.repeat_y = False
        self.wall_ao_fbo = c.framebuffer([self.wall_ao_tex])
        self.corners: np.ndarray | None = None
        self.vao: moderngl.VertexArray | None = None
        self.rect: tuple[float, float, float, float] | None = None

    def set_corners(self, corners: np.ndarray | None) -> None:
        """The wall of a new profile (4 corners, scene.work_surface), or None: no wall."""
        if self.vao is not None:
            self.vao.release()
            self.vao = None
        self.corners = corners
        if corners is not None:
            q = corners[[0, 1, 3, 2]].astype("f4")           # as a triangle strip
            self.vao = self.ctx.vertex_array(self.p_wall, [(self.ctx.buffer(q.tobytes()), "3f", "in_pos")])

    def draw(self, vpb: bytes, eye, fog, id_mode: bool = False) -> int:
        """The work surface, its face toward the person only (seen from behind it is culled). Its
        colour and depth are static for a view: drawn with the sky and floor (cached with them when
        not multisampled); each frame multiplies on the occlusion of what is near it
        (`render_ao`, `draw_shade`). In id mode it is drawn black, with depth."""
        if self.vao is None:
            return 0
        c, u = self.ctx, self.uniforms
        p = self.p_wall
        u.set(p, "u_vp", vpb)
        u.set(p, "u_mode", 1 if id_mode else 0)
        if not id_mode:
            n = np.array([-1.0, 0.0, 0.0])
            L = self.light / np.linalg.norm(self.light)
            # The lit shader's terms for a constant normal (no specular, no rim: a matte wall).
            sky, ground = np.array([0.62, 0.70, 0.82]), np.array([0.34, 0.31, 0.28])
            amb = ground + (sky - ground) * (0.5 + 0.5 * n[2])
            fill = max(float(n @ (np.array([-0.6, 0.7, 0.3]) / np.linalg.norm([-0.6, 0.7, 0.3]))), 0.0)
            lit = WALL_COLOR * (0.78 * amb + 0.85 * max(float(n @ L), 0.0) * np.array([1.0, 0.96, 0.9])
                                + 0.22 * fill * np.array([0.8, 0.85, 1.0]))
            u.set(p, "u_lit", tuple(float(x) for x in lit))
            u.set(p, "u_eye", tuple(float(x) for x in eye))
            u.set(p, "u_fog", tuple(float(x) for x in fog))
        c.enable(moderngl.CULL_FACE)
        self.vao.render(moderngl.TRIANGLE_STRIP)
        c.disable(moderngl.CULL_FACE)
        return 1

    def render_ao(self, caps: np.ndarray) -> int:
        """The occlusion of the capsules near the wall (tool, hands, forearms) over their footprint
        on it, into a small wall-aligned map (it is smooth: Σ (r/d)² · cos from up to 24 spheres
        per texel instead of per pixel); `draw_shade` multiplies it on."""
        self.rect = None
        if self.corners is None:
            return 0
        wall = self.corners
        # Occluders: the capsules within 0.3 m of the wall, as spheres at their ends and middles.
        x = wall[0, 0]
        a, b = caps[:, 0:3], caps[:, 4:7]
        sph = np.vstack([np.hstack([a, caps[:, 3:4]]), np.hstack([b, caps[:, 7:8]]),
                         np.hstack([0.5 * (a + b), 0.5 * (caps[:, 3:4] + caps[:, 7:8])])])
        gap = x - sph[:, 0]
        sph = sph[(gap > -0.02) & (gap < 0.3)]
        if not len(sph):
            return 0
        sph = sph[np.argsort(x - sph[:, 0])][:MAX_OCCLUDERS]
        sph[:, 3] *= 1.6                         # a capsule's shade reaches past its radius
        # Footprint: where Σ (r/d)² exceeds ~1/50 of full shade: d < 7 r around each sphere.
        reach = 7.0 * sph[:, 3]
        y0, y1 = (sph[:, 1] - reach).min(), (sph[:, 1] + reach).max()
        z0, z1 = max((sph[:, 2] - reach).min(), 0.0), min((sph[:, 2] + reach).max(), wall[2, 2])
        y0, y1 = max(y0, wall[1, 1]), min(y1, wall[0, 1])
        if y1 <= y0 or z1 <= z0:
            return 0
        buf = np.zeros((MAX_OCCLUDERS, 4), dtype="f4")
        buf[:len(sph)] = sph
        q, u = self.p_wall_ao, self.uniforms
        q["u_occ"].write(buf.tobytes())
        u.set(q, "u_n_occ", int(len(sph)))
        u.set(q, "u_normal", (-1.0, 0.0, 0.0))
        u.set(q, "u_x", float(x - 0.001))
        self.rect = (float(y0), float(z0), float(y1 - y0), float(z1 - z0))
        u.set(q, "u_rect", self.rect)
        c = self.ctx
        self.wall_ao_fbo.use()
        c.viewport = (0, 0, WALL_AO_SIZE, WALL_AO_SIZE)
        c.enable_only(moderngl.NOTHING)
        self.vao_wall_ao.render(moderngl.TRIANGLE_STRIP)
        return 1

    def draw_shade(self, fbo, vpb: bytes) -> int:
        """The wall's occlusion map multiplied on over its footprint, 1 mm in front of the wall and
        depth-tested (the figure in front stays)."""
        if self.rect is None:
            return 0
        c, u = self.ctx, self.uniforms
        y0, z0, w, h = self.rect
        xf = self.corners[0, 0] - 0.001
        quad = np.array([[xf, y0 + w, z0], [xf, y0, z0], [xf, y0 + w, z0 + h], [xf, y0, z0 + h]], dtype="f4")
        self._wall_shade_vbo.write(quad.tobytes())
        q = self.p_wall_shade
        u.set(q, "u_vp", vpb)
        u.set(q, "u_rect", self.rect)
        self.wall_ao_tex.use(0)
        u.set(q, "u_ao", 0)
        c.enable(moderngl.BLEND | moderngl.CULL_FACE)
        c.blend_func = moderngl.ZERO, moderngl.SRC_COLOR
        set_masks(fbo, depth=False)
        self.vao_wall_shade.render(moderngl.TRIANGLE_STRIP)
        set_masks(fbo, depth=True)
        c.disable(moderngl.BLEND | moderngl.CULL_FACE)
        return 1
