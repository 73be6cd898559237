"""The scene renderer (moderngl): avatar, tool, ghost, floor with contact shadows, the work surface
(the wall of the drill and the rag), markers, trail.

One `SceneRenderer` draws a `SceneFrame` (scene.py: what a frame shows, the wall, the default
view) into any framebuffer: the window's screen or an offscreen one. Headless use goes through EGL
(gl.py: the context, `gl_flush`, the pass timer, PNG I/O):

    r = SceneRenderer.headless((1280, 720))          # gl.headless_context(): EGL, OpenGL 3.3
    r.set_profile(profile)
    img = r.render_image(SceneFrame(pose))           # (H, W, 3) uint8, rows top-down
    save_png("out.png", img)

Per frame, in order (the names of `SceneRenderer.passes`): "upload" (every primitive of the frame
built on the CPU by instances.py, one instance-buffer write), "shadow" (contact-shadow blobs into
a small floor map, when the figure moved; the wall's occlusion map), "background" (cached sky,
floor and wall, colour and depth), "floor shadow" (the map multiplied onto the floor), "avatar"
(opaque body, hands, markers), "tool",
"wall shade" (the tool's and hands' occlusion on the wall), "trail", "ghost" (the IK-only baseline:
depth pre-pass, then one translucent layer), "markers" (x-ray contact point and T, skeleton), and
an optional "hud" callback drawn over the image.

Limbs, hands, markers and the ghost are instanced capsules and ellipsoids at a level of detail per
role (smooth limbs and torso, coarse fingers, shoes and ghost): one draw per role. The frame is
flushed after the floor, after the avatar and at its end (`gl_flush`): a software renderer then
rasterises the first parts while the rest is submitted, and the caller's work before its
glFinish or buffer swap overlaps the last part.
"""

from __future__ import annotations

from typing import Callable

import moderngl
import numpy as np

from toolpuppet.core.rotations import quat_to_matrix

from . import shaders
from .camera import OrbitCamera
from .geometry import capsule_template, srgb, uv_sphere
from .gl import PassTimer, gl_flush, headless_context
from .instances import BONE_COLOR, ID_BODY, ID_TOOL, FrameInstances
from .scene import (VIEW_PITCH_DEG, VIEW_YAW_DEFAULT_DEG, VIEW_YAW_DEG, SceneFrame, ghost_offset_for, view_bounds,
                    work_surface)
from .skinned import SkinnedAvatar, SkinnedDrawer
from .tools import tool_mesh

SHADOW_SIZE = 256
WALL_AO_SIZE = 64                            # texels of the wall's occlusion map over its footprint
SHADOW_RECT = (-1.8, -1.8, 3.6, 3.6)        # floor area (x0, y0, width, height) the shadow map covers
SHADOW_DIR = np.array([0.18, 0.12])          # horizontal shift per metre of height (light from above-front)
LIGHT = np.array([-0.45, -0.35, 1.0])        # toward the key light (same tilt as the shadow)
LIGHT_T = tuple(float(x) for x in LIGHT / np.linalg.norm(LIGHT))
# The instance buffer: one slot per (kind, role) with its capacity; its floats per instance by kind.
SLOTS = {("caps", "body"): 32, ("caps", "hand"): 64, ("caps", "marks"): 16, ("caps", "ghost"): 96,
         ("caps", "bones"): 64, ("ells", "body"): 16, ("ells", "small"): 16, ("ells", "ghost"): 32,
         ("blobs", "all"): 160}
INSTANCE_ATTRS = {"caps": (("i_a", 4), ("i_b", 4), ("i_col", 3)),
                  "ells": (("i_c", 3), ("i_ax", 3), ("i_ay", 3), ("i_az", 3), ("i_col", 3)),
                  "blobs": (("i_a", 4), ("i_b", 4))}
# Level of detail per role: capsule (half-sphere rows, sides) and sphere (rows, sides) templates.
# llvmpipe pays ~0.35 µs per triangle: fingers 1 cm thick (a few pixels) and the translucent ghost
# (drawn twice: depth, then colour; its hands are mittens) do not need the limbs' 12 sides.
LOD = {("caps", "body"): (3, 12), ("caps", "hand"): (1, 6), ("caps", "marks"): (2, 8), ("caps", "ghost"): (2, 12),
       ("caps", "bones"): (2, 8), ("ells", "body"): (8, 16), ("ells", "small"): (5, 8), ("ells", "ghost"): (6, 12)}
GHOST_ALPHA = 0.32
TRAIL_COLOR = (1.0, 0.55, 0.05)
WALL_COLOR = srgb("#e6e2da")                 # light warm grey


def _mat(m: np.ndarray) -> bytes:
    return np.ascontiguousarray(m.T, dtype="f4").tobytes()


class SceneRenderer:
    def __init__(self, ctx: moderngl.Context, size=(1280, 720), *, samples: int = 4) -> None:
        self.ctx = ctx
        self.samples = samples
        self.camera = OrbitCamera()
        self.passes = PassTimer(ctx)
        self._fbo = self._msaa = self._bg = None
        self._size = None
        self.resize(size)
        self._profile = None
        c = ctx
        lit = shaders.LIT_FS
        self.p_caps = c.program(vertex_shader=shaders.CAPSULE_VS, fragment_shader=lit)
        self.p_ell = c.program(vertex_shader=shaders.ELLIPSOID_VS, fragment_shader=lit)
        self.p_mesh = c.program(vertex_shader=shaders.MESH_VS, fragment_shader=lit)
        self.p_ghost = {"caps": c.program(vertex_shader=shaders.CAPSULE_VS, fragment_shader=shaders.GHOST_FS),
                        "ells": c.program(vertex_shader=shaders.ELLIPSOID_VS, fragment_shader=shaders.GHOST_FS)}
        self.p_floor = c.program(vertex_shader=shaders.FLOOR_VS, fragment_shader=shaders.FLOOR_FS)
        self.p_shadowq = c.program(vertex_shader=shaders.FLOOR_VS, fragment_shader=shaders.SHADOW_FS)
        self.p_blob = c.program(vertex_shader=shaders.BLOB_VS, fragment_shader=shaders.BLOB_FS)
        self.p_sky = c.program(vertex_shader=shaders.SKY_VS, fragment_shader=shaders.SKY_FS)
        self.p_trail = c.program(vertex_shader=shaders.TRAIL_VS, fragment_shader=shaders.TRAIL_FS)
        self.p_wall = c.program(vertex_shader=shaders.WALL_VS, fragment_shader=shaders.WALL_FS)
        self.p_wall_ao = c.program(vertex_shader=shaders.WALL_AO_MAP_VS, fragment_shader=shaders.WALL_AO_FS)
        self.p_wall_shade = c.program(vertex_shader=shaders.WALL_VS, fragment_shader=shaders.WALL_SHADE_FS)
        full = c.buffer(np.array([[-1, -1], [1, -1], [-1, 1], [1, 1]], dtype="f4").tobytes())  # a strip over [-1, 1]^2
        self.vao_wall_ao = c.vertex_array(self.p_wall_ao, [(full, "2f", "in_xy")])
        self._wall_shade_vbo = c.buffer(reserve=4 * 12, dynamic=True)
        self.vao_wall_shade = c.vertex_array(self.p_wall_shade, [(self._wall_shade_vbo, "3f", "in_pos")])
        self.wall_ao_tex = c.texture((WALL_AO_SIZE, WALL_AO_SIZE), 1)
        self.wall_ao_tex.repeat_x = self.wall_ao_tex.repeat_y = False
        self.wall_ao_fbo = c.framebuffer([self.wall_ao_tex])
        self._wall_rect = None
        self.wall_vao = None
        self.wall = None
        # Every instance of the frame lives in one buffer, a slot per role, written once per frame
        # before the first draw (orphaned first, so the write never waits on the previous frame).
        self._slots, off = {}, 0
        for key, cap in SLOTS.items():
            width = sum(n for _, n in INSTANCE_ATTRS[key[0]])
            self._slots[key] = (off, cap, width)
            off += cap * width
        self._stage = np.zeros(off, dtype="f4")
        self._inst = c.buffer(self._stage.tobytes(), dynamic=True)
        self._n: dict = {}
        templates: dict = {}
        self._vaos = {}
        for key, lod in LOD.items():
            kind = key[0]
            if (kind, lod) not in templates:
                if kind == "caps":
                    v, idx = capsule_template(*lod)
                    templates[kind, lod] = (c.buffer(v.tobytes()), c.buffer(idx.astype("u4").tobytes()), "3f 1f", ("in_dir", "in_end"))
                else:
                    sph = uv_sphere(*lod)
                    templates[kind, lod] = (c.buffer(np.hstack([sph.positions, sph.normals]).astype("f4").tobytes()),
                                            c.buffer(sph.indices.astype("u4").tobytes()), "3f 3f", ("in_pos", "in_n"))
            prog = self.p_ghost[kind] if key[1] == "ghost" else self.p_caps if kind == "caps" else self.p_ell
            self._vaos[key] = self._instanced(prog, templates[kind, lod], key)
        self._vaos["blobs", "all"] = self._instanced(self.p_blob, (full, None, "2f", ("in_corner",)), ("blobs", "all"))
        self._ucache: dict = {}
        quad = np.array([[-30, -30], [30, -30], [-30, 30], [30, 30]], dtype="f4") + np.array([1.0, 0.0], dtype="f4")
        self.vao_floor = c.vertex_array(self.p_floor, [(c.buffer(quad.tobytes()), "2f", "in_xy")])
        self._shadowq_vbo = c.buffer(reserve=4 * 8, dynamic=True)      # per frame: the shadow's footprint
        self.vao_shadowq = c.vertex_array(self.p_shadowq, [(self._shadowq_vbo, "2f", "in_xy")])
        self.vao_sky = c.vertex_array(self.p_sky, [(full, "2f", "in_xy")])
        self._trail_vbo = c.buffer(reserve=4096 * 16, dynamic=True)
        self.vao_trail = c.vertex_array(self.p_trail, [(self._trail_vbo, "3f 1f", "in_pos", "in_a")])
        # Contact shadows: the floor's brightness factor over SHADOW_RECT (1 = unshaded).
        self.occ_tex = c.texture((SHADOW_SIZE, SHADOW_SIZE), 1)
        self.occ_tex.repeat_x = self.occ_tex.repeat_y = False
        self.occ_fbo = c.framebuffer([self.occ_tex])
        self._shadow_key = None
        self._footprint = (0.0, 0.0, 0.0, 0.0)
        self.p_sky["u_top"].value = (0.56, 0.67, 0.80)          # sRGB
        self.p_sky["u_bottom"].value = (0.913, 0.925, 0.937)    # the fog's colour at the horizon
        self.fog = tuple(srgb("#e9ecef"))
        self.tool_vao = None
        self.skinned: SkinnedDrawer | None = None
        self.frame_draw_calls = 0

    def _instanced(self, prog, template, key) -> moderngl.VertexArray:
        """A VAO drawing `template` once per instance of slot `key` of the instance buffer."""
        vbo, ibo, fmt, names = template
        vao = self.ctx.vertex_array(prog, [(vbo, fmt, *names)], ibo)
        off, _, width = self._slots[key]
        pos = off * 4
        for name, n in INSTANCE_ATTRS[key[0]]:
            attr = prog.get(name, None)
            if attr is not None:
                vao.bind(attr.location, "f", self._inst, f"{n}f", offset=pos, stride=width * 4, divisor=1)
            pos += n * 4
        return vao

    # --- set-up ----------------------------------------------------------------------------------
    @classmethod
    def headless(cls, size=(1280, 720), *, samples: int = 4) -> "SceneRenderer":
        return cls(headless_context(), size, samples=samples)

    def resize(self, size) -> None:
        size = (max(1, int(size[0])), max(1, int(size[1])))
        if size == self._size:
            return
        for f in (self._fbo, self._msaa, self._bg):
            if f is not None:
                for a in f.color_attachments:
                    a.release()
                if f.depth_attachment is not None:
                    f.depth_attachment.release()
                f.release()
        c = self.ctx
        self._size = size
        self._fbo = c.framebuffer([c.renderbuffer(size, 4)], c.depth_renderbuffer(size))
        self._bg = c.framebuffer([c.renderbuffer(size, 4)], c.depth_renderbuffer(size))
        self._bg_key = None
        s = min(self.samples, c.max_samples) if self.samples > 1 else 0
        self._msaa = (c.framebuffer([c.renderbuffer(size, 4, samples=s)], c.depth_renderbuffer(size, samples=s))
                      if s > 1 else None)
        if getattr(self, "_profile", None) is not None and self.camera.at_home():
            self.fit_view(self._ghost_beside)       # a window resized: the default view re-fits its aspect

    @property
    def size(self) -> tuple[int, int]:
        return self._size

    def set_profile(self, profile) -> None:
        """Draw `profile`'s tool and body: a loaded avatar's own skinned mesh where the profile is
        on one (`extras["avatar"]`, app/profiles.on_avatar), else the mannequin."""
        if profile is self._profile:
            return
        self._profile = profile
        avatar = profile.extras.get("avatar")
        if avatar is None:
            self.set_avatar(None)
        elif self.skinned is None or self.skinned.avatar.source is not avatar:    # built once per avatar
            from .skinned import avatar_skinned
            self.set_avatar(avatar_skinned(avatar))
        self.instances = FrameInstances(profile)
        mesh = tool_mesh(profile.tool.kind)
        if self.tool_vao is not None:
            self.tool_vao.release()
        vbo = self.ctx.buffer(mesh.interleaved().tobytes())
        ibo = self.ctx.buffer(mesh.indices.astype("u4").tobytes())
        self.tool_vao = self.ctx.vertex_array(self.p_mesh, [(vbo, "3f 3f 3f", "in_pos", "in_n", "in_col")], ibo)
        self.tool_mesh = mesh
        self._shadow_key = None
        if self.wall_vao is not None:
            self.wall_vao.release()
            self.wall_vao = None
        self.wall = work_surface(profile.tool.kind, getattr(profile, "work_target", None))
        self._bg_key = None
        if self.wall is not None:
            q = self.wall[[0, 1, 3, 2]].astype("f4")           # as a triangle strip
            self.wall_vao = self.ctx.vertex_array(self.p_wall, [(self.ctx.buffer(q.tobytes()), "3f", "in_pos")])
        self.fit_view()

    def set_avatar(self, avatar: SkinnedAvatar | None) -> None:
        """Draw `avatar`'s own skinned mesh instead of the mannequin (None: the mannequin again);
        its shadows, wall shade and the ghost stay the mannequin's, placed from the same pose."""
        if self.skinned is not None:
            if self.skinned.avatar is avatar:
                return
            self.skinned.release()
        self.skinned = SkinnedDrawer(self.ctx, avatar) if avatar is not None else None

    def fit_view(self, ghost_beside: bool = False) -> None:
        """Default view (and key R's) framing the avatar, the tool's reach around T, the ghost when
        it stands beside, for this size's aspect."""
        p = self._profile
        kind = p.tool.kind
        self._ghost_beside = ghost_beside
        off = ghost_offset_for(kind) if ghost_beside else None
        w, h = self._size
        self.camera.fit(view_bounds(p, ghost_offset=off), w / max(1, h),
                        yaw_deg=VIEW_YAW_DEG.get(kind, VIEW_YAW_DEFAULT_DEG), pitch_deg=VIEW_PITCH_DEG)

    def _draw_wall(self, vpb: bytes, eye, id_mode: bool = False) -> None:
        """The work surface, its face toward the person only (seen from behind it is culled). Its
        colour and depth are static for a view: drawn with the sky and floor (cached with them when
        not multisampled); each frame multiplies on the occlusion of what is near it
        (`_render_wall_ao`, `_draw_wall_shade`). In id mode it is drawn black, with depth."""
        if self.wall_vao is None:
            return
        c = self.ctx
        p = self.p_wall
        self._set(p, "u_vp", vpb)
        self._set(p, "u_mode", 1 if id_mode else 0)
        if not id_mode:
            n = np.array([-1.0, 0.0, 0.0])
            L = LIGHT / np.linalg.norm(LIGHT)
            # The lit shader's terms for a constant normal (no specular, no rim: a matte wall).
            sky, ground = np.array([0.62, 0.70, 0.82]), np.array([0.34, 0.31, 0.28])
            amb = ground + (sky - ground) * (0.5 + 0.5 * n[2])
            fill = max(float(n @ (np.array([-0.6, 0.7, 0.3]) / np.linalg.norm([-0.6, 0.7, 0.3]))), 0.0)
            lit = WALL_COLOR * (0.78 * amb + 0.85 * max(float(n @ L), 0.0) * np.array([1.0, 0.96, 0.9])
                                + 0.22 * fill * np.array([0.8, 0.85, 1.0]))
            self._set(p, "u_lit", tuple(float(x) for x in lit))
            self._set(p, "u_eye", tuple(float(x) for x in eye))
            self._set(p, "u_fog", tuple(float(x) for x in self.fog))
        c.enable(moderngl.CULL_FACE)
        self.wall_vao.render(moderngl.TRIANGLE_STRIP)
        c.disable(moderngl.CULL_FACE)
        self.frame_draw_calls += 1

    def _render_wall_ao(self, caps: np.ndarray) -> None:
        """The occlusion of the capsules near the wall (tool, hands, forearms) over their footprint
        on it, into a small wall-aligned map (it is smooth: Σ (r/d)² · cos from up to 24 spheres
        per texel instead of per pixel); `_draw_wall_shade` multiplies it on."""
        self._wall_rect = None
        if self.wall is None:
            return
        # Occluders: the capsules within 0.3 m of the wall, as spheres at their ends and middles.
        x = self.wall[0, 0]
        a, b = caps[:, 0:3], caps[:, 4:7]
        sph = np.vstack([np.hstack([a, caps[:, 3:4]]), np.hstack([b, caps[:, 7:8]]),
                         np.hstack([0.5 * (a + b), 0.5 * (caps[:, 3:4] + caps[:, 7:8])])])
        gap = x - sph[:, 0]
        sph = sph[(gap > -0.02) & (gap < 0.3)]
        if not len(sph):
            return
        sph = sph[np.argsort(x - sph[:, 0])][:24]
        sph[:, 3] *= 1.6                         # a capsule's shade reaches past its radius
        # Footprint: where Σ (r/d)² exceeds ~1/50 of full shade: d < 7 r around each sphere.
        reach = 7.0 * sph[:, 3]
        y0, y1 = (sph[:, 1] - reach).min(), (sph[:, 1] + reach).max()
        z0, z1 = max((sph[:, 2] - reach).min(), 0.0), min((sph[:, 2] + reach).max(), self.wall[2, 2])
        y0, y1 = max(y0, self.wall[1, 1]), min(y1, self.wall[0, 1])
        if y1 <= y0 or z1 <= z0:
            return
        buf = np.zeros((24, 4), dtype="f4")
        buf[:len(sph)] = sph
        q = self.p_wall_ao
        q["u_occ"].write(buf.tobytes())
        self._set(q, "u_n_occ", int(len(sph)))
        self._set(q, "u_normal", (-1.0, 0.0, 0.0))
        self._set(q, "u_x", float(x - 0.001))
        self._wall_rect = (float(y0), float(z0), float(y1 - y0), float(z1 - z0))
        self._set(q, "u_rect", self._wall_rect)
        c = self.ctx
        self.wall_ao_fbo.use()
        c.viewport = (0, 0, WALL_AO_SIZE, WALL_AO_SIZE)
        c.enable_only(moderngl.NOTHING)
        self.vao_wall_ao.render(moderngl.TRIANGLE_STRIP)
        self.frame_draw_calls += 1

    def _draw_wall_shade(self, fbo, vpb: bytes) -> None:
        """The wall's occlusion map multiplied on over its footprint, 1 mm in front of the wall and
        depth-tested (the figure in front stays)."""
        if self._wall_rect is None:
            return
        c = self.ctx
        y0, z0, w, h = self._wall_rect
        xf = self.wall[0, 0] - 0.001
        quad = np.array([[xf, y0 + w, z0], [xf, y0, z0], [xf, y0 + w, z0 + h], [xf, y0, z0 + h]], dtype="f4")
        self._wall_shade_vbo.write(quad.tobytes())
        q = self.p_wall_shade
        self._set(q, "u_vp", vpb)
        self._set(q, "u_rect", self._wall_rect)
        self.wall_ao_tex.use(0)
        self._set(q, "u_ao", 0)
        c.enable(moderngl.BLEND | moderngl.CULL_FACE)
        c.blend_func = moderngl.ZERO, moderngl.SRC_COLOR
        self._masks(fbo, depth=False)
        self.vao_wall_shade.render(moderngl.TRIANGLE_STRIP)
        self._masks(fbo, depth=True)
        c.disable(moderngl.BLEND | moderngl.CULL_FACE)
        self.frame_draw_calls += 1

    # --- drawing helpers --------------------------------------------------------------------------
    def _set(self, prog, name: str, value) -> None:
        """Set a uniform only when its value changed (moderngl uniform writes cost Python time)."""
        key = (prog.glo, name)
        if self._ucache.get(key) == value:
            return
        self._ucache[key] = value
        if isinstance(value, bytes):
            prog[name].write(value)
        else:
            prog[name].value = value

    def _uniforms(self, vp, eye, mode=0, alpha=1.0, tint=(0, 0, 0, 0)) -> None:
        vpb = vp if isinstance(vp, bytes) else _mat(vp)
        eye = tuple(float(x) for x in eye)
        tint = tuple(float(x) for x in tint)
        for p in (self.p_caps, self.p_ell, self.p_mesh):
            self._set(p, "u_vp", vpb)
            self._set(p, "u_eye", eye)
            self._set(p, "u_light", LIGHT_T)
            self._set(p, "u_mode", int(mode))
            self._set(p, "u_alpha", float(alpha))
            self._set(p, "u_tint", tint)

    def _upload(self, inst: dict) -> None:
        """The frame's instances, each role into its slot of one staging array, then one write."""
        self._n = {}
        for key, a in inst.items():
            off, cap, width = self._slots[key]
            n = min(len(a), cap)
            self._n[key] = n
            self._stage[off:off + n * width] = a[:n, :width].ravel()
        self._inst.orphan()
        self._inst.write(self._stage)

    def _draw(self, kind: str, role: str) -> None:
        n = self._n.get((kind, role), 0)
        if n:
            self._vaos[kind, role].render(moderngl.TRIANGLE_STRIP if kind == "blobs" else moderngl.TRIANGLES,
                                          instances=n)
            self.frame_draw_calls += 1

    def _draw_background(self, vp, eye) -> None:
        """Sky gradient and floor grid without depth (everything drawn stands on or above the floor),
        then the wall with its depth (the floor's shadow behind it and the drill bit in it hide)."""
        c = self.ctx
        c.disable(moderngl.DEPTH_TEST)
        self.p_floor["u_vp"].write(_mat(vp))
        self.p_floor["u_eye"].value = tuple(eye)
        self.p_floor["u_fog"].value = self.fog
        far = eye + 500.0 * np.array([*(self.camera.target - eye)[:2], 0.0])
        hz = vp @ np.array([*far, 1.0])
        self.p_sky["u_horizon"].value = float(np.clip(hz[1] / hz[3], -1.0, 1.0)) if hz[3] > 0 else -1.0
        self.vao_sky.render(moderngl.TRIANGLE_STRIP)
        self.vao_floor.render(moderngl.TRIANGLE_STRIP)
        self.frame_draw_calls += 2
        c.enable(moderngl.DEPTH_TEST)
        self._draw_wall(_mat(vp), eye)

    def _draw_tool(self, model: bytes, override=None) -> None:
        self._set(self.p_mesh, "u_model", model)
        self._set(self.p_mesh, "u_override", 0 if override is None else 1)
        if override is not None:
            self._set(self.p_mesh, "u_color_override", tuple(float(x) for x in override))
        self.tool_vao.render()
        self.frame_draw_calls += 1



    def _trail_vertices(self, trail: np.ndarray, eye: np.ndarray) -> np.ndarray:
        n = len(trail)
        tan = np.gradient(trail, axis=0)
        view = eye - trail
        side = np.cross(tan, view)
        ln = np.linalg.norm(side, axis=-1, keepdims=True)
        side = np.where(ln > 1e-9, side / np.maximum(ln, 1e-12), 0.0)
        age = np.linspace(0.0, 1.0, n)
        w = (0.002 + 0.006 * age)[:, None]
        a = 0.9 * age ** 1.6
        v = np.empty((n, 2, 4), dtype="f4")
        v[:, 0, :3], v[:, 1, :3] = trail + side * w, trail - side * w
        v[:, :, 3] = a[:, None]
        return v.reshape(-1, 4)


    @staticmethod
    def _shadow_footprint(blobs: np.ndarray) -> tuple[float, float, float, float]:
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


    # --- the frame ------------------------------------------------------------------------------
    def view_projection(self) -> np.ndarray:
        return self.camera.view_projection(*self._size)

    def render(self, frame: SceneFrame, target: moderngl.Framebuffer | None = None, *,
               id_mode: bool = False, hud: Callable[[], None] | None = None) -> None:
        """Draw `frame` into `target` (default: the renderer's offscreen framebuffer)."""
        if self._profile is None:
            raise RuntimeError("SceneRenderer.set_profile(profile) first")
        c, P = self.ctx, self.passes
        self.frame_draw_calls = 0
        pose, i = frame.pose, frame.index
        w, h = self._size
        with P("upload"):
            vp = self.view_projection()
            vpb = _mat(vp)
            eye = self.camera.eye
            inst, tool_sh, blobs = self.instances.build(frame, id_mode)
            self._upload(inst)
            if self.skinned is not None:
                self.skinned.upload(pose, i)
            m = np.eye(4)
            m[:3, :3] = quat_to_matrix(pose.tool_quat[i])
            m[:3, 3] = pose.tool_pos[i]
            model = _mat(m)
        if not id_mode:
            with P("shadow"):
                self._render_shadow(blobs)
                self._render_wall_ao(np.vstack([tool_sh, inst["caps", "hand"], inst["caps", "body"]]))
        out = target if target is not None else self._fbo
        fbo = self._msaa if (self._msaa is not None and not id_mode) else out
        with P("background"):
            fbo.use()
            c.viewport = (0, 0, w, h)
            c.enable_only(moderngl.DEPTH_TEST)
            self._masks(fbo, color=True, depth=True)
            if id_mode:
                fbo.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
            elif fbo is self._msaa:          # a multisampled target cannot be blitted into: draw it
                fbo.clear(*self.fog, 1.0, depth=1.0)
                self._draw_background(vp, eye)
            else:                            # cached sky, floor and wall (colour and depth), redrawn when the view changes
                key = (vpb, self._size)
                if key != self._bg_key:
                    self._bg.use()
                    self._bg.clear(*self.fog, 1.0, depth=1.0)
                    self._draw_background(vp, eye)
                    self._bg_key = key
                c.copy_framebuffer(fbo, self._bg)
        if not id_mode:
            with P("floor shadow"):
                self._draw_floor_shadow(fbo, vpb)
        gl_flush()

        # Opaque: avatar (closed surfaces: back faces culled), tool (two-sided: the rag), markers.
        with P("avatar"):
            self._uniforms(vpb, eye, mode=1 if id_mode else 0)
            c.enable(moderngl.CULL_FACE)
            c.cull_face = "back"
            if self.skinned is not None:
                self.frame_draw_calls += self.skinned.draw(vpb, eye, LIGHT_T, id_color=ID_BODY if id_mode else None)
            else:
                self._draw("ells", "body")
                self._draw("caps", "body")
                self._draw("ells", "small")
                self._draw("caps", "hand")
            if not id_mode:
                self._draw("caps", "marks")
            else:
                self._draw_wall(vpb, eye, id_mode=True)
            c.disable(moderngl.CULL_FACE)
        gl_flush()
        with P("tool"):
            self._draw_tool(model, override=ID_TOOL if id_mode else None)
        if not id_mode and self.wall is not None:
            with P("wall shade"):
                self._draw_wall_shade(fbo, vpb)
        if not id_mode:
            with P("trail"):
                self._draw_trail(fbo, frame.trail, vpb, eye)
            if self._n.get(("caps", "ghost")):
                with P("ghost"):
                    self._draw_ghost(fbo, vpb)
            with P("markers"):
                # X-ray markers: the contact point and T stay visible behind the tool and body.
                c.disable(moderngl.DEPTH_TEST)
                c.enable(moderngl.BLEND | moderngl.CULL_FACE)
                c.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
                self._uniforms(vpb, eye, alpha=0.58)     # front faces only: 0.35 over 0.35 of two faces before
                self._draw("caps", "marks")
                if frame.show_skeleton:
                    self._uniforms(vpb, eye, alpha=0.95, tint=(*BONE_COLOR, 0.6))
                    self._draw("caps", "bones")
                c.disable(moderngl.BLEND | moderngl.CULL_FACE)
                c.enable(moderngl.DEPTH_TEST)
                self._uniforms(vpb, eye)
        if fbo is not out:
            c.copy_framebuffer(out, fbo)
        if hud is not None and not id_mode:
            with P("hud"):
                out.use()
                c.viewport = (0, 0, w, h)
                hud()
        gl_flush()

    def _draw_floor_shadow(self, fbo, vpb: bytes) -> None:
        """The contact-shadow map multiplied onto the floor over its footprint, depth-tested against
        the wall only (the floor behind it stays hidden)."""
        x0, y0, x1, y1 = self._footprint
        if x1 <= x0 or y1 <= y0:
            return
        c = self.ctx
        self._masks(fbo, depth=False)
        c.enable(moderngl.BLEND)
        c.blend_func = moderngl.ZERO, moderngl.SRC_COLOR
        self._shadowq_vbo.write(np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]], dtype="f4").tobytes())
        self._set(self.p_shadowq, "u_vp", vpb)
        self._set(self.p_shadowq, "u_shadow_rect", SHADOW_RECT)
        self.occ_tex.use(0)
        self._set(self.p_shadowq, "u_occ", 0)
        self.vao_shadowq.render(moderngl.TRIANGLE_STRIP)
        self.frame_draw_calls += 1
        c.disable(moderngl.BLEND)
        self._masks(fbo, depth=True)

    def _draw_trail(self, fbo, trail, vpb: bytes, eye) -> None:
        if trail is None or len(trail) < 2:
            return
        c = self.ctx
        tv = self._trail_vertices(np.asarray(trail[-2048:], float), eye)
        self._trail_vbo.write(tv.tobytes())
        c.enable(moderngl.BLEND)
        c.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        self._masks(fbo, depth=False)
        self._set(self.p_trail, "u_vp", vpb)
        self._set(self.p_trail, "u_color", TRAIL_COLOR)
        self.vao_trail.render(moderngl.TRIANGLE_STRIP, vertices=len(tv))
        self.frame_draw_calls += 1
        self._masks(fbo, depth=True)
        c.disable(moderngl.BLEND)

    def _draw_ghost(self, fbo, vpb: bytes) -> None:
        """One translucent layer: a depth pre-pass, then colour where the ghost is the nearest of
        its own surfaces."""
        c = self.ctx
        for p in self.p_ghost.values():
            self._set(p, "u_vp", vpb)
            self._set(p, "u_light", LIGHT_T)
            self._set(p, "u_alpha", GHOST_ALPHA)
        c.enable(moderngl.CULL_FACE)
        self._masks(fbo, color=False)
        self._draw("caps", "ghost")
        self._draw("ells", "ghost")
        self._masks(fbo, color=True, depth=False)
        c.depth_func = "<="
        c.enable(moderngl.BLEND)
        c.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        self._draw("caps", "ghost")
        self._draw("ells", "ghost")
        c.disable(moderngl.BLEND | moderngl.CULL_FACE)
        self._masks(fbo, depth=True)
        c.depth_func = "<"

    @staticmethod
    def _masks(fbo, color: bool | None = None, depth: bool | None = None) -> None:
        """Set write masks and re-bind, so GL state follows even after a framebuffer blit."""
        if color is not None:
            fbo.color_mask = (color,) * 4
        if depth is not None:
            fbo.depth_mask = depth
        fbo.use()

    def _render_shadow(self, blobs: np.ndarray) -> None:
        """The contact-shadow blobs (uploaded in the "blobs" slot) into the floor map, MIN-blended;
        skipped while the figure stands still (the map only changes when it moves)."""
        key = blobs.tobytes()
        if key == self._shadow_key:
            return
        self._shadow_key = key
        self._footprint = self._shadow_footprint(blobs)
        c = self.ctx
        self.occ_fbo.use()
        c.viewport = (0, 0, SHADOW_SIZE, SHADOW_SIZE)
        self.occ_fbo.clear(1.0, 1.0, 1.0, 1.0)
        c.enable_only(moderngl.BLEND)
        c.blend_equation = moderngl.MIN
        self._set(self.p_blob, "u_rect", SHADOW_RECT)
        self._set(self.p_blob, "u_dir", tuple(float(x) for x in SHADOW_DIR))
        self._draw("blobs", "all")
        c.blend_equation = moderngl.FUNC_ADD
        c.disable(moderngl.BLEND)

    def read(self, fbo: moderngl.Framebuffer | None = None) -> np.ndarray:
        """The offscreen image (H, W, 3) uint8, rows top-down."""
        fbo = fbo or self._fbo
        w, h = fbo.size
        img = np.frombuffer(fbo.read(components=3, alignment=1), np.uint8).reshape(h, w, 3)
        return img[::-1].copy()

    def render_image(self, frame: SceneFrame, *, id_mode: bool = False, hud=None) -> np.ndarray:
        self.render(frame, id_mode=id_mode, hud=hud)
        return self.read()

    def release(self) -> None:
        self.ctx.release()
