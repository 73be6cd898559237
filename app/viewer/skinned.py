"""An avatar's own skinned mesh in the viewer: linear blend skinning on the GPU, base-colour
textures, MToon approximated (shaders.SKINNED_VS, shaders.TOON_FS).

`SkinnedMesh` is the mesh in its bind pose (any frame: the joint matrices carry it into our world),
`SkinnedAvatar` pairs it with the function that gives, for a frame of a BodyPose, every skin
joint's world transform in our world frame (Z up, metres); the GPU then places each vertex at
Σ_k w_k J_{j_k} B_{j_k} p (J: joint world 4×4, B: its inverse bind matrix). `skin_positions` is the
same sum on the CPU (tests and the CPU-side checks use it).

`own_avatar(skeleton)` is our own avatar as such a mesh (the boxes of export_gltf, T-pose bind),
so the same path draws it and any loaded avatar.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import moderngl
import numpy as np

from toolpuppet.core.errors import ConfigError

from . import shaders

SRGB8_ALPHA8 = 0x8C43          # GL internal format: the sampler decodes sRGB texels to linear
OPAQUE, MASK, BLEND = "OPAQUE", "MASK", "BLEND"


@dataclass(frozen=True)
class MeshPart:
    """A run of triangles with one material: indices [start, start + count) of the index buffer,
    the base-colour factor (linear RGBA), an index into SkinnedMesh.textures or −1, MToon's shade
    colour factor (linear RGB), the glTF alpha mode and cutoff, two-sidedness."""

    start: int
    count: int
    color: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    texture: int = -1
    shade: tuple[float, float, float] = (0.6, 0.55, 0.6)
    alpha_mode: str = OPAQUE
    cutoff: float = 0.5
    double_sided: bool = False


@dataclass(frozen=True, eq=False)
class SkinnedMesh:
    """positions, normals (V, 3) and uv (V, 2) in the bind pose; joints (V, 4) indices into the skin,
    weights (V, 4) summing to 1; indices (3T,); parts; textures: sRGB RGBA images (H, W, 4) uint8,
    rows top-down (as decoded from PNG/JPEG; glTF's uv (0, 0) is the top-left); inverse_bind (K, 4, 4)."""

    positions: np.ndarray
    normals: np.ndarray
    uv: np.ndarray
    joints: np.ndarray
    weights: np.ndarray
    indices: np.ndarray
    parts: tuple[MeshPart, ...]
    inverse_bind: np.ndarray
    textures: tuple[np.ndarray, ...] = ()

    @property
    def n_triangles(self) -> int:
        return len(self.indices) // 3


@dataclass(frozen=True, eq=False)
class SkinnedAvatar:
    """A mesh and `joint_world(pose, i)` → (K, 4, 4): its skin joints' world transforms at frame i;
    `source` the loaded avatar it was made from, if any."""

    mesh: SkinnedMesh
    joint_world: Callable[[object, int], np.ndarray]
    name: str = "avatar"
    source: object = None

    def skin_matrices(self, pose, i: int) -> np.ndarray:
        """J_k B_k (K, 4, 4): what the vertex shader blends."""
        return self.joint_world(pose, i) @ self.mesh.inverse_bind


def skin_positions(mesh: SkinnedMesh, skin: np.ndarray) -> np.ndarray:
    """Linear blend skinning on the CPU: Σ_k w_k (S_{j_k} p) for every vertex (V, 3); skin (K, 4, 4)."""
    p = np.hstack([mesh.positions, np.ones((len(mesh.positions), 1))])
    m = np.einsum("vk,vkij->vij", mesh.weights, skin[mesh.joints])
    return np.einsum("vij,vj->vi", m, p)[:, :3]


def own_avatar(skel) -> SkinnedAvatar:
    """Our avatar's boxes (export_gltf.tpose_avatar_mesh) as a skinned mesh, bound in the T-pose:
    B_j = [I | −p′_j] and J_j = [W_j C_jᵀ | p_j] (W_j, p_j: the joint's world pose, C_j its T-pose
    rest correction), so at W_j = C_j, p_j = p′_j every vertex is where the T-pose put it."""
    from ..export_gltf import tpose_avatar_mesh
    from ..retarget import tpose_corrections, tpose_rest_positions

    v, n, idx, vj = tpose_avatar_mesh(skel)
    k = skel.n_joints
    ibm = np.broadcast_to(np.eye(4), (k, 4, 4)).copy()
    ibm[:, :3, 3] = -tpose_rest_positions(skel)
    joints = np.zeros((len(v), 4), np.int64)
    joints[:, 0] = vj
    weights = np.zeros((len(v), 4))
    weights[:, 0] = 1.0
    mesh = SkinnedMesh(v, n, np.zeros((len(v), 2)), joints, weights, idx.astype(np.int64),
                       (MeshPart(0, len(idx), (0.3, 0.38, 0.5, 1.0), shade=(0.55, 0.55, 0.7)),), ibm)
    ct = np.swapaxes(tpose_corrections(skel), -1, -2)

    def joint_world(pose, i: int) -> np.ndarray:
        m = np.broadcast_to(np.eye(4), (k, 4, 4)).copy()
        m[:, :3, :3] = pose.world_matrices[i] @ ct
        m[:, :3, 3] = pose.positions[i]
        return m

    return SkinnedAvatar(mesh, joint_world, "toolpuppet")


def avatar_skinned(avatar) -> SkinnedAvatar:
    """A loaded avatar's meshes (app/avatars `Avatar.meshes`) as one SkinnedMesh: every skin's
    joints in one list (their inverse bind matrices kept), an unskinned mesh bound rigidly to its
    node (inverse bind identity), base-colour textures decoded once; `joint_world` runs the pose
    through the avatar's own tree (avatar_motion.node_world) and into our world (Aᵀ (x − o))."""
    from io import BytesIO

    from PIL import Image

    from ..avatar_motion import node_world, world_from_scene

    looks = material_looks(avatar)
    slots: list[int] = []                 # node of each joint slot
    ibms: list[np.ndarray] = []
    skin_base: dict[int, int] = {}
    for k, sk in enumerate(avatar.skins):
        skin_base[k] = len(slots)
        slots += [int(n) for n in sk.joints]
        ibms += list(np.asarray(sk.inverse_bind, float))
    pos, nrm, uv, jnt, wgt, idx, parts, textures, tex_of = [], [], [], [], [], [], [], [], {}
    n_v = n_i = 0
    for m in avatar.meshes:
        v = len(m.positions)
        if m.skin is not None:
            j = np.asarray(m.joints, np.int64) + skin_base[m.skin]
            w = np.asarray(m.weights, float)
        else:
            j = np.zeros((v, 4), np.int64) + len(slots)
            slots.append(int(m.node))
            ibms.append(np.eye(4))
            w = np.tile([1.0, 0.0, 0.0, 0.0], (v, 1))
        pos.append(m.positions), jnt.append(j), wgt.append(w)
        nrm.append(m.normals if m.normals is not None else _vertex_normals(m.positions, m.indices))
        uv.append(m.uvs if m.uvs is not None else np.zeros((v, 2)))
        idx.append(np.asarray(m.indices, np.int64) + n_v)
        t = -1
        if m.texture is not None and m.uvs is not None:
            if m.texture not in tex_of:              # one decode per distinct image
                try:
                    with Image.open(BytesIO(m.texture)) as im:
                        textures.append(np.asarray(im.convert("RGBA")))
                except (OSError, ValueError) as e:
                    raise ConfigError(f"nodes[{m.node}].mesh", f"its base-colour texture ({m.texture_mime or 'no MIME type'}) "
                                      f"cannot be decoded: {e}", file=str(avatar.path)) from None
                tex_of[m.texture] = len(textures) - 1
            t = tex_of[m.texture]
        factor = np.asarray(m.base_color_factor, float)
        look = looks.get(id(m), {})
        shade = look.get("shade", 0.62 * factor[:3] + 0.05)
        parts.append(MeshPart(n_i, len(m.indices), tuple(float(x) for x in factor), t, tuple(float(x) for x in shade),
                              look.get("alpha_mode", OPAQUE), look.get("cutoff", 0.5), look.get("double_sided", False)))
        n_v += v
        n_i += len(m.indices)
    mesh = SkinnedMesh(np.concatenate(pos).astype(float), np.concatenate(nrm).astype(float),
                       np.concatenate(uv).astype(float), np.concatenate(jnt), np.concatenate(wgt),
                       np.concatenate(idx), tuple(parts), np.array(ibms), tuple(textures))
    slots_a = np.array(slots)
    to_world = world_from_scene(avatar)
    scale = avatar.rig.world_s[slots_a]

    def joint_world(pose, i: int) -> np.ndarray:
        rot, p = node_world(avatar, pose.world_matrices, pose.positions[:, 0], slice(i, i + 1 if i != -1 else None))
        m = np.broadcast_to(np.eye(4), (len(slots_a), 4, 4)).copy()
        m[:, :3, :3] = rot[0, slots_a] * scale[:, None, None]
        m[:, :3, 3] = p[0, slots_a]
        return to_world @ m

    return SkinnedAvatar(mesh, joint_world, avatar.name, avatar)


def material_looks(avatar) -> dict[int, dict]:
    """Per loaded mesh primitive (keyed by id), what its glTF material says beyond the base colour:
    alpha mode and cutoff, two-sidedness, and MToon's shade colour — VRM 1.0's
    `VRMC_materials_mtoon.shadeColorFactor` (linear) or VRM 0.x's `materialProperties` `_ShadeColor`
    (sRGB). The file's JSON is read again; primitives pair with Avatar.meshes in the loader's order
    (nodes in order, each mesh's triangle primitives in order)."""
    from ..avatars.gltf_read import read_gltf

    doc = read_gltf(avatar.path).json
    mats = doc.get("materials", [])
    vrm0 = {p.get("name"): p for p in doc.get("extensions", {}).get("VRM", {}).get("materialProperties", [])
            if isinstance(p, dict)}
    order = []
    for node in doc.get("nodes", []):
        mesh = node.get("mesh")
        if isinstance(mesh, int) and 0 <= mesh < len(doc.get("meshes", [])):
            order += [p.get("material") for p in doc["meshes"][mesh].get("primitives", []) if p.get("mode", 4) == 4]
    looks = {}
    for m, k in zip(avatar.meshes, order):
        if not isinstance(k, int) or not 0 <= k < len(mats):
            continue
        mat = mats[k]
        look = {"alpha_mode": mat.get("alphaMode", OPAQUE), "cutoff": float(mat.get("alphaCutoff", 0.5)),
                "double_sided": bool(mat.get("doubleSided", False))}
        mtoon = mat.get("extensions", {}).get("VRMC_materials_mtoon", {})
        shade = mtoon.get("shadeColorFactor")
        if shade is None and mat.get("name") in vrm0:
            c = vrm0[mat["name"]].get("vectorProperties", {}).get("_ShadeColor")
            shade = None if c is None else [srgb_to_linear(x) for x in c[:3]]
        if isinstance(shade, list) and len(shade) >= 3:
            look["shade"] = np.array(shade[:3], float)
        looks[id(m)] = look
    return looks


def srgb_to_linear(c: float) -> float:
    """The sRGB transfer function inverted (IEC 61966-2-1)."""
    c = float(c)
    return c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4


def _vertex_normals(positions: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals of a mesh that gives none (glTF asks the client for them)."""
    p = np.asarray(positions, float)
    tri = np.asarray(indices, np.int64).reshape(-1, 3)
    face = np.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]])
    n = np.zeros_like(p)
    for k in range(3):
        np.add.at(n, tri[:, k], face)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(ln > 0, n / np.where(ln > 0, ln, 1.0), [0.0, 1.0, 0.0])


@dataclass
class SkinnedDrawer:
    """The GPU side of one SkinnedAvatar: buffers, textures, the joint texture, one draw per part."""

    ctx: moderngl.Context
    avatar: SkinnedAvatar
    prog: moderngl.Program = field(init=False)

    def __post_init__(self) -> None:
        c, m = self.ctx, self.avatar.mesh
        self.prog = c.program(vertex_shader=shaders.SKINNED_VS, fragment_shader=shaders.TOON_FS)
        verts = np.hstack([m.positions, m.normals, m.uv, m.joints, m.weights]).astype("f4")
        self._vbo = c.buffer(verts.tobytes())
        self._ibo = c.buffer(np.asarray(m.indices, "u4").tobytes())
        self.vao = c.vertex_array(self.prog, [(self._vbo, "3f 3f 2f 4f 4f", "in_pos", "in_n", "in_uv", "in_j", "in_w")],
                                  self._ibo)
        k = len(m.inverse_bind)
        self.joint_tex = c.texture((4, k), 4, dtype="f4")
        self.joint_tex.filter = moderngl.NEAREST, moderngl.NEAREST
        self.textures = []
        for img in m.textures:       # uploaded top row first: glTF's uv (0, 0) is the first texel, GL's too
            h, w = img.shape[:2]
            t = c.texture((w, h), 4, np.ascontiguousarray(img, np.uint8).tobytes(), internal_format=SRGB8_ALPHA8)
            t.build_mipmaps()
            t.filter = moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR
            self.textures.append(t)
        # opaque and masked parts first, blended ones last
        self._order = sorted(m.parts, key=lambda p: p.alpha_mode == BLEND)
        self.prog["u_joints"].value = 0
        self.prog["u_tex"].value = 1

    def upload(self, pose, i: int) -> None:
        """This frame's skin matrices into the joint texture (column-major: a texel per column)."""
        s = self.avatar.skin_matrices(pose, i)
        self.joint_tex.write(np.ascontiguousarray(np.swapaxes(s, -1, -2), "f4").tobytes())

    def draw(self, vpb: bytes, eye, light, *, id_color=None) -> int:
        """Every part, back faces culled where single-sided; returns the draw calls made."""
        c, p = self.ctx, self.prog
        p["u_vp"].write(vpb)
        p["u_eye"].value = tuple(float(x) for x in eye)
        p["u_light"].value = tuple(float(x) for x in light)
        p["u_mode"].value = 0 if id_color is None else 1
        if id_color is not None:
            p["u_id"].value = tuple(float(x) for x in id_color)
        self.joint_tex.use(0)
        draws = 0
        for part in self._order:
            has_tex = 0 <= part.texture < len(self.textures)
            if has_tex:
                self.textures[part.texture].use(1)
            p["u_has_tex"].value = int(has_tex)
            p["u_color"].value = tuple(float(x) for x in part.color)
            p["u_shade"].value = tuple(float(x) for x in part.shade)
            p["u_cutoff"].value = float(part.cutoff) if part.alpha_mode == MASK else -1.0
            blend = part.alpha_mode == BLEND and id_color is None
            if blend:
                c.enable(moderngl.BLEND)
                c.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
            if part.double_sided:
                c.disable(moderngl.CULL_FACE)
            else:
                c.enable(moderngl.CULL_FACE)
            self.vao.render(moderngl.TRIANGLES, vertices=part.count, first=part.start)
            if blend:
                c.disable(moderngl.BLEND)
            draws += 1
        c.enable(moderngl.CULL_FACE)
        return draws

    def release(self) -> None:
        for r in (self.vao, self._vbo, self._ibo, self.joint_tex, self.prog, *self.textures):
            r.release()
