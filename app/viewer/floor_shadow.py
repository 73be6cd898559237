"""The floor's contact shadows: soft blobs under the figure and the tool (built by instances.py,
one per capsule) MIN-blended into a small floor map when the figure moves, then the map multiplied
onto the floor over the blobs' footprint.
"""

from __future__ import annotations

import moderngl
import numpy as np

from . import shaders
from .gl import UniformCache, set_masks

SHADOW_SIZE = 256
SHADOW_RECT = (-1.8, -1.8, 3.6, 3.6)        # floor area (x0, y0, width, height) the shadow map covers
SHADOW_DIR = np.array([0.18, 0.12])          # horizontal shift per metre of height (light from above-front)


def shadow_footprint(blobs: np.ndarray) -> tuple[float, float, float, float]:
    """Floor rectangle (x0, y0, x1, y1) outside which the contact shadow is exactly 1 (no shade):
    the union of the blobs' quads as BLOB_VS places them (the capsule's ends shifted along the
    light, grown by its radius and widest blur), clipped to the map."""
    e = blobs[:, :8].reshape(-1, 2, 4)
    xy = e[..., :2] - SHADOW_DIR * e[..., 2:3]
    blur = np.clip(0.007 + 0.32 * np.maximum(e[..., 2] - e[..., 3], 0.0), 0.025, 0.22)
    reach = (e[..., 3] + blur).max(axis=1)
    lo = (xy.min(axis=1) - reach[:, None]).min(axis=0)
    hi = (xy.max(axis=1) + reach[:, None]).max(axis=0)
    x0, y0, sw, sh = SHADOW_RECT
    return (max(lo[0], x0), max(lo[1], y0), min(hi[0], x0 + sw), min(hi[1], y0 + sh))


class ContactShadows:
    """The shadow map (1 = unshaded) over SHADOW_RECT and its floor pass. `p_blob` draws the blobs:
    the renderer binds it to the blobs' slot of its instance buffer. Each pass returns how many
    draw calls it made."""

    def __init__(self, ctx: moderngl.Context, uniforms: UniformCache) -> None:
        c = self.ctx = ctx
        self.uniforms = uniforms
        self.p_shadowq = c.program(vertex_shader=shaders.FLOOR_VS, fragment_shader=shaders.SHADOW_FS)
        self.p_blob = c.program(vertex_shader=shaders.BLOB_VS, fragment_shader=shaders.BLOB_FS)
        self._shadowq_vbo = c.buffer(reserve=4 * 8, dynamic=True)      # per frame: the shadow's footprint
        self.vao_shadowq = c.vertex_array(self.p_shadowq, [(self._shadowq_vbo, "2f", "in_xy")])
        self.occ_tex = c.texture((SHADOW_SIZE, SHADOW_SIZE), 1)
        self.occ_tex.repeat_x = self.occ_tex.repeat_y = False
        self.occ_fbo = c.framebuffer([self.occ_tex])
        self.forget()
        self._footprint = (0.0, 0.0, 0.0, 0.0)

    def forget(self) -> None:
        """Redraw the map at the next frame (a new profile)."""
        self._key = None

    def render_map(self, blobs: np.ndarray, blob_vao: moderngl.VertexArray, n: int) -> int:
        """The contact-shadow blobs (`n` instances of `blob_vao`) into the floor map, MIN-blended;
        skipped while the figure stands still (the map only changes when it moves)."""
        key = blobs.tobytes()
        if key == self._key:
            return 0
        self._key = key
        self._footprint = shadow_footprint(blobs)
        c, u = self.ctx, self.uniforms
        self.occ_fbo.use()
        c.viewport = (0, 0, SHADOW_SIZE, SHADOW_SIZE)
        self.occ_fbo.clear(1.0, 1.0, 1.0, 1.0)
        c.enable_only(moderngl.BLEND)
        c.blend_equation = moderngl.MIN
        u.set(self.p_blob, "u_rect", SHADOW_RECT)
        u.set(self.p_blob, "u_dir", tuple(float(x) for x in SHADOW_DIR))
        if n:
            blob_vao.render(moderngl.TRIANGLE_STRIP, instances=n)
        c.blend_equation = moderngl.FUNC_ADD
        c.disable(moderngl.BLEND)
        return 1 if n else 0

    def draw_on_floor(self, fbo, vpb: bytes) -> int:
        """The map multiplied onto the floor over its footprint, depth-tested against the wall only
        (the floor behind it stays hidden)."""
        x0, y0, x1, y1 = self._footprint
        if x1 <= x0 or y1 <= y0:
            return 0
        c, u = self.ctx, self.uniforms
        set_masks(fbo, depth=False)
        c.enable(moderngl.BLEND)
        c.blend_func = moderngl.ZERO, moderngl.SRC_COLOR
        self._shadowq_vbo.write(np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]], dtype="f4").tobytes())
        u.set(self.p_shadowq, "u_vp", vpb)
        u.set(self.p_shadowq, "u_shadow_rect", SHADOW_RECT)
        self.occ_tex.use(0)
        u.set(self.p_shadowq, "u_occ", 0)
        self.vao_shadowq.render(moderngl.TRIANGLE_STRIP)
        c.disable(moderngl.BLEND)
        set_masks(fbo, depth=True)
        return 1
