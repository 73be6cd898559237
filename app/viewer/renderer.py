"""The scene renderer (moderngl): avatar, tool, ghost, floor with contact shadows, the work surface
(the wall of the drill and the rag), markers, trail.

One `SceneRenderer` draws a `SceneFrame` (scene.py: what a frame shows, the wall, the default
view) into any framebuffer: the window's screen or an offscreen one. Headless use goes through EGL
(gl.py: the context, `gl_flush`, the pass timer, PNG I/O). The wall's passes are in wall.py, the
floor's contact shadows in floor_shadow.py:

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
from .floor_shadow import ContactShadows
from .geometry import capsule_template, srgb, uv_sphere
from .gl import PassTimer, UniformCache, gl_flush, headless_context, set_masks
from .instances import BONE_COLOR, ID_BODY, ID_TOOL, FrameInstances
from .scene import (VIEW_PITCH_DEG, VIEW_YAW_DEFAULT_DEG, VIEW_YAW_DEG, SceneFrame, ghost_offset_for, view_bounds,
                    work_surface)
from .skinned import SkinnedAvatar, SkinnedDrawer
from .tools import tool_mesh
from .wall import WallPass

LIGHT = np.array([-0.45, -0.35, 1.0])        # toward the key light (same tilt as floor_shadow.SHADOW_DIR)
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
        self.p_sky = c.program(vertex_shader=shaders.SKY_VS, fragment_shader=shaders.SKY_FS)
        self.p_trail = c.program(vertex_shader=shaders.TRAIL_VS, fragment_shader=shaders.TRAIL_FS)
        self.uniforms = UniformCache()
        full = c.buffer(np.array([[-1, -1], [1, -1], [-1, 1], [1, 1]], dtype="f4").tobytes())  # a strip over [-1, 1]^2
        self.wall = WallPass(c, self.uniforms, full, LIGHT)
        self.shadows = ContactShadows(c, self.uniforms)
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
        self._vaos["blobs", "all"] = self._instanced(self.shadows.p_blob, (full, None, "2f", ("in_corner",)),
                                                     ("blobs", "all"))
        quad = np.array([[-30, -30], [30, -30], [-30, 30], [30, 30]], dtype="f4") + np.array([1.0, 0.0], dtype="f4")
        self.vao_floor = c.vertex_array(self.p_floor, [(c.buffer(quad.tobytes()), "2f", "in_xy")])
        self.vao_sky = c.vertex_array(self.p_sky, [(full, "2f", "in_xy")])
        self._trail_vbo = c.buffer(reserve=4096 * 16, dynamic=True)
        self.vao_trail = c.vertex_array(self.p_trail, [(self._trail_vbo, "3f 1f", "in_pos", "in_a")])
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
        self.shadows.forget()
        self.wall.set_corners(work_surface(profile.tool.kind, getattr(profile, "work_target", None)))
        self._bg_key = None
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

    # --- drawing helpers --------------------------------------------------------------------------
    def _uniforms(self, vp, eye, mode=0, alpha=1.0, tint=(0, 0, 0, 0)) -> None:
        vpb = vp if isinstance(vp, bytes) else _mat(vp)
        eye = tuple(float(x) for x in eye)
        tint = tuple(float(x) for x in tint)
        for p in (self.p_caps, self.p_ell, self.p_mesh):
            self.uniforms.set(p, "u_vp", vpb)
            self.uniforms.set(p, "u_eye", eye)
            self.uniforms.set(p, "u_light", LIGHT_T)
            self.uniforms.set(p, "u_mode", int(mode))
            self.uniforms.set(p, "u_alpha", float(alpha))
            self.uniforms.set(p, "u_tint", tint)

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
        self.frame_draw_calls += self.wall.draw(_mat(vp), eye, self.fog)

    def _draw_tool(self, model: bytes, override=None) -> None:
        self.uniforms.set(self.p_mesh, "u_model", model)
        self.uniforms.set(self.p_mesh, "u_override", 0 if override is None else 1)
        if override is not None:
            self.uniforms.set(self.p_mesh, "u_color_override", tuple(float(x) for x in override))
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
                self.frame_draw_calls += self.shadows.render_map(blobs, self._vaos["blobs", "all"],
                                                                 self._n.get(("blobs", "all"), 0))
                self.frame_draw_calls += self.wall.render_ao(np.vstack([tool_sh, inst["caps", "hand"],
                                                                        inst["caps", "body"]]))
        out = target if target is not None else self._fbo
        fbo = self._msaa if (self._msaa is not None and not id_mode) else out
        with P("background"):
            fbo.use()
            c.viewport = (0, 0, w, h)
            c.enable_only(moderngl.DEPTH_TEST)
            set_masks(fbo, color=True, depth=True)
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
                self.frame_draw_calls += self.shadows.draw_on_floor(fbo, vpb)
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
                self.frame_draw_calls += self.wall.draw(vpb, eye, self.fog, id_mode=True)
            c.disable(moderngl.CULL_FACE)
        gl_flush()
        with P("tool"):
            self._draw_tool(model, override=ID_TOOL if id_mode else None)
        if not id_mode and self.wall.corners is not None:
            with P("wall shade"):
                self.frame_draw_calls += self.wall.draw_shade(fbo, vpb)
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

    def _draw_trail(self, fbo, trail, vpb: bytes, eye) -> None:
        if trail is None or len(trail) < 2:
            return
        c = self.ctx
        tv = self._trail_vertices(np.asarray(trail[-2048:], float), eye)
        self._trail_vbo.write(tv.tobytes())
        c.enable(moderngl.BLEND)
        c.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        set_masks(fbo, depth=False)
        self.uniforms.set(self.p_trail, "u_vp", vpb)
        self.uniforms.set(self.p_trail, "u_color", TRAIL_COLOR)
        self.vao_trail.render(moderngl.TRIANGLE_STRIP, vertices=len(tv))
        self.frame_draw_calls += 1
        set_masks(fbo, depth=True)
        c.disable(moderngl.BLEND)

    def _draw_ghost(self, fbo, vpb: bytes) -> None:
        """One translucent layer: a depth pre-pass, then colour where the ghost is the nearest of
        its own surfaces."""
        c = self.ctx
        for p in self.p_ghost.values():
            self.uniforms.set(p, "u_vp", vpb)
            self.uniforms.set(p, "u_light", LIGHT_T)
            self.uniforms.set(p, "u_alpha", GHOST_ALPHA)
        c.enable(moderngl.CULL_FACE)
        set_masks(fbo, color=False)
        self._draw("caps", "ghost")
        self._draw("ells", "ghost")
        set_masks(fbo, color=True, depth=False)
        c.depth_func = "<="
        c.enable(moderngl.BLEND)
        c.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        self._draw("caps", "ghost")
        self._draw("ells", "ghost")
        c.disable(moderngl.BLEND | moderngl.CULL_FACE)
        set_masks(fbo, depth=True)
        c.depth_func = "<"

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
