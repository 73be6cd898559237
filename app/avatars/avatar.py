"""A user's avatar, read from VRM 1.0, VRM 0.x or glTF 2.0 (.glb/.gltf), or from a TOML file that
names a model and maps its bones; `load_avatar(path)` → `Avatar`.

The data model (what the viewer and the exporters build on):

* the node tree: `node_names`, `parents` (−1: a scene root), bind local TRS `bind_t` (N, 3),
  `bind_r` (N, 4) quaternions x y z w, `bind_s` (N, 3), and `bind_world` (N, 4, 4) world matrices
  in the file's scene frame (glTF: Y up, metres);
* the humanoid map: `bones` (VRM 1.0 humanoid bone name → node, fingers included) and
  `joint_nodes` (our joint → node, core/skeleton.py names);
* `skins` (`Skin`: joint nodes, inverse bind matrices (K, 4, 4), row-major) and `meshes`
  (`MeshPrimitive`: positions, normals, UVs, JOINTS_0 (as node-independent skin slots) and
  WEIGHTS_0, triangle indices, base-colour factor and texture image bytes with its MIME type);
* `format` (`vrm1`, `vrm0`, `gltf`) and its axis convention `axes` A (3, 3) with `origin` o: a
  point p of our world (Z up, X forward, Y left) is A p + o in the scene. VRM 1.0 and glTF face
  +Z with the model's left on +X; VRM 0.x faces −Z with its left on −X, so A turns a further half
  turn about Y and rotations flip accordingly (R_scene = A R Aᵀ); a plain glTF's facing is read
  off its bind pose (the left upper arm on the model's left);
* `skeleton` — our skeleton fitted to the bind pose (core/bind_pose.py) — and `rig`, the node
  tree as core/node_rig.py drives it;
* `node_locals(pose)` maps our solved pose to the avatar's per-node local rotations (F, N, 4) and
  local translations (F, N, 3) (only the hips' moves; unmapped bones keep their bind locals),
  `node_world(...)` runs them through the avatar's own tree, and `hand_poses(pose)` is where the
  avatar's hand bones put the grip points (our world), which is what `quality --avatar` checks.

The floor is the lowest point of the skinned meshes in the bind pose; our origin is on it between
the feet; stature is the mesh's top above it. Every problem is one `ConfigError` line naming the
file and the bone, key or byte offset.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolpuppet.core.bind_pose import BindFit, fit_skeleton
from toolpuppet.core.errors import ConfigError
from toolpuppet.core.node_rig import NodeRig, node_world, retarget, to_world
from toolpuppet.core.rotations import matrix_to_quat, quat_normalize, quat_to_matrix
from toolpuppet.core.skeleton import JOINT_NAMES, Skeleton

from ..retarget import GLTF_FROM_WORLD
from . import bone_maps
from .gltf_read import GltfFile, read_gltf

STATURE_RANGE = (0.3, 3.0)
FACING = {"+z": GLTF_FROM_WORLD, "-z": np.diag([-1.0, 1.0, -1.0]) @ GLTF_FROM_WORLD}


@dataclass(frozen=True, eq=False)
class Skin:
    name: str
    joints: np.ndarray          # (K,) node indices
    inverse_bind: np.ndarray    # (K, 4, 4)


@dataclass(frozen=True, eq=False)
class MeshPrimitive:
    """One triangle primitive of a mesh node; `joints` index the skin's joint list."""

    node: int
    skin: int | None
    positions: np.ndarray                 # (V, 3) float32
    normals: np.ndarray | None            # (V, 3)
    uvs: np.ndarray | None                # (V, 2)
    joints: np.ndarray | None             # (V, 4) int
    weights: np.ndarray | None            # (V, 4) float32, rows sum to 1
    indices: np.ndarray                   # (T*3,) uint32
    base_color_factor: np.ndarray         # (4,)
    texture: bytes | None
    texture_mime: str | None


@dataclass(frozen=True, eq=False)
class Avatar:
    path: Path
    format: str
    name: str
    node_names: tuple[str, ...]
    parents: np.ndarray
    bind_t: np.ndarray
    bind_r: np.ndarray
    bind_s: np.ndarray
    bind_world: np.ndarray
    bones: dict[str, int]
    joint_nodes: dict[str, int]
    skins: tuple[Skin, ...]
    meshes: tuple[MeshPrimitive, ...]
    axes: np.ndarray
    origin: np.ndarray
    fit: BindFit
    rig: NodeRig

    @property
    def skeleton(self) -> Skeleton:
        return self.fit.skeleton

    @property
    def n_nodes(self) -> int:
        return len(self.node_names)

    def node_locals(self, pose) -> tuple[np.ndarray, np.ndarray]:
        """Local rotations (F, N, 4) x y z w and translations (F, N, 3) of every node for our pose
        (a core `Pose` on `self.skeleton`)."""
        rot, root_t = retarget(self.rig, pose.world_matrices, pose.positions[:, 0])
        t = np.broadcast_to(self.bind_t, (len(root_t), self.n_nodes, 3)).copy()
        t[:, self.rig.root] = root_t
        return matrix_to_quat(rot), t

    def node_world(self, local_rot: np.ndarray, local_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (F, N, 3, 3) and positions (F, N, 3), scene frame, through the avatar's tree."""
        return node_world(self.rig, quat_to_matrix(quat_normalize(local_rot)), local_t[:, self.rig.root])

    def hand_poses(self, pose) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Per side: the rotation (F, 3, 3) and grip point (F, 3), our world, that the avatar's own
        hand bone gives after `node_locals` and its own FK."""
        rot, t = self.node_locals(pose)
        w_rot, w_pos = self.node_world(rot, t)
        out = {}
        for side, p in (("left", "l_"), ("right", "r_")):
            node = self.joint_nodes[p + "wrist"]
            palm = self.fit.bind_pos[JOINT_NAMES.index(p + "hand")]
            out[side] = to_world(self.rig, node, w_rot[:, node], w_pos[:, node], palm)
        return out


def load_avatar(path: str | Path) -> Avatar:
    """Read an avatar file (.vrm, .glb, .gltf, or a .toml naming a model and its bones)."""
    path = map_path = Path(path)
    bone_table, facing = None, None
    if path.suffix.lower() == ".toml":
        path, bone_table, facing = _read_map(map_path)
    f = read_gltf(path)
    ext = f.doc.extensions or {}
    nodes = f.doc.nodes or []
    names = [n.name or f"node{i}" for i, n in enumerate(nodes)]
    if bone_table is not None:
        fmt = "vrm0" if "VRM" in ext else ("vrm1" if "VRMC_vrm" in ext else "gltf")
        bones = bone_maps.toml_bones(bone_table, names, str(map_path), path.name)
        key = "bones"
    elif "VRMC_vrm" in ext:
        fmt, key = "vrm1", "extensions.VRMC_vrm.humanoid.humanBones"
        bones = bone_maps.vrm1_bones(ext["VRMC_vrm"], len(nodes), f)
    elif "VRM" in ext:
        fmt, key = "vrm0", "extensions.VRM.humanoid.humanBones"
        bones = bone_maps.vrm0_bones(ext["VRM"], len(nodes), f)
    else:
        fmt, key = "gltf", "nodes"
        conv, bones = bone_maps.bones_by_name(names)
        key = f"nodes (bones matched by {conv or 'no'} names)"
    bone_maps.check_required(bones, str(map_path), key)
    parents, t, r, s = _node_tree(f)
    _check_uniform_scales(f, names, parents, s, bones["hips"])
    skins, meshes = _skins_and_meshes(f, len(nodes))
    skinned = [m for m in meshes if m.skin is not None]
    if not skinned:
        raise f.error("skins", "the model has no skinned mesh (a humanoid needs a skin binding its mesh to the bones)")
    world = _world_matrices(parents, t, r, s)
    axes = FACING[facing or _facing(f, fmt, world, bones)]
    floor, top = _mesh_extent(skinned, skins, world)
    joint_nodes = {j: bones[b] for j, b in bone_maps.JOINT_BONES.items() if b in bones}
    feet = 0.5 * (world[joint_nodes["l_ankle"], :3, 3] + world[joint_nodes["r_ankle"], :3, 3])
    origin = feet - np.dot(feet, axes[:, 2]) * axes[:, 2] + floor * axes[:, 2]     # on the floor under the feet
    bind = {j: axes.T @ (world[n, :3, 3] - origin) for j, n in joint_nodes.items()}
    for side, p in (("left", "l_"), ("right", "r_")):
        knuckle = bones.get(f"{side}MiddleProximal")
        if knuckle is not None:       # the grip point: 90 % of the way from the wrist to the middle knuckle
            wrist = bind[p + "wrist"]
            bind[p + "hand"] = wrist + 0.9 * (axes.T @ (world[knuckle, :3, 3] - origin) - wrist)
    stature = float(top - floor)
    if not STATURE_RANGE[0] <= stature <= STATURE_RANGE[1]:
        raise f.error(None, f"the model is {stature:.3g} m tall (its mesh's top above its lowest point); glTF is in "
                            f"metres, a humanoid {STATURE_RANGE[0]}–{STATURE_RANGE[1]} m (a model in centimetres needs "
                            "a 0.01 scale on its root)")
    try:
        fit = fit_skeleton(bind, stature)
    except ValueError as e:
        raise f.error(key, str(e)) from None

    driver = np.full(len(nodes), -1)
    for j, n in joint_nodes.items():
        driver[n] = JOINT_NAMES.index(fit.driver[j])
    rig = NodeRig(parents, t, quat_to_matrix(r), s[:, 0], driver, bones["hips"], axes, origin, fit.rest_rot)
    title = _title(f.json, fmt) or path.stem
    return Avatar(path, fmt, title, tuple(names), parents, t, r, s, world, bones, joint_nodes, tuple(skins),
                  tuple(meshes), axes, origin, fit, rig)


def _read_map(path: Path) -> tuple[Path, dict, str | None]:
    """An avatar map file: ``model = "file.glb"``, optional ``facing = "+z"|"-z"``, ``[bones]``."""
    from ..profiles import read_toml

    data = read_toml(path)
    unknown = sorted(set(data) - {"model", "facing", "bones"})
    if unknown:
        raise ConfigError(unknown[0], "unknown key (expected model, facing, bones)", file=str(path))
    model = data.get("model")
    if not isinstance(model, str):
        raise ConfigError("model", "must name the model file (.glb, .gltf or .vrm)", file=str(path))
    facing = data.get("facing")
    if facing is not None and facing not in FACING:
        raise ConfigError("facing", f"must be one of {', '.join(FACING)}, not {facing!r}", file=str(path))
    bones = data.get("bones", {})
    if not isinstance(bones, dict) or not bones:
        raise ConfigError("bones", "must be a table: humanoid bone (or our joint) = node name", file=str(path))
    return (path.parent / model), bones, facing


def _node_tree(f: GltfFile):
    nodes = f.doc.nodes or []
    n = len(nodes)
    parents = np.full(n, -1)
    for i, node in enumerate(nodes):
        for c in node.children or []:
            if not isinstance(c, int) or not 0 <= c < n:
                raise f.error(f"nodes[{i}].children", f"child {c!r} is not a node")
            if parents[c] >= 0:
                raise f.error(f"nodes[{c}]", f"has two parents ({parents[c]} and {i}); a glTF node tree has one")
            parents[c] = i
    for i in range(n):                            # a cycle never reaches a root
        j, steps = i, 0
        while j >= 0 and steps <= n:
            j, steps = parents[j], steps + 1
        if steps > n:
            raise f.error(f"nodes[{i}]", "is in a cycle of children")
    t, r, s = np.zeros((n, 3)), np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)), np.ones((n, 3))
    for i, node in enumerate(nodes):
        if node.matrix is not None and node.matrix != [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]:
            m = np.array(node.matrix, dtype=float).reshape(4, 4).T          # column-major
            t[i] = m[:3, 3]
            s[i] = np.linalg.norm(m[:3, :3], axis=0)
            r[i] = matrix_to_quat(m[:3, :3] / s[i])
        else:
            t[i] = node.translation or (0.0, 0.0, 0.0)
            r[i] = quat_normalize(np.array(node.rotation or (0.0, 0.0, 0.0, 1.0), dtype=float))
            s[i] = node.scale or (1.0, 1.0, 1.0)
    return parents, t, r, s


def _facing(f: GltfFile, fmt: str, world: np.ndarray, bones: dict) -> str:
    """The format's facing, checked against the bind pose: the model's left upper arm must be on
    its left (+X facing +Z, −X facing −Z). A plain glTF has no convention, so it is read off."""
    across = world[bones["leftUpperArm"], 0, 3] - world[bones["rightUpperArm"], 0, 3]
    found = "+z" if across > 0 else "-z"
    expected = {"vrm1": "+z", "vrm0": "-z"}.get(fmt, found)
    if found != expected:
        raise f.error(None, f"leftUpperArm is on the model's right for a {fmt} file (facing {expected}); "
                            f"give facing = \"{found}\" in a bone-map .toml (see README) if the file is right")
    return found


def _check_uniform_scales(f: GltfFile, names, parents, s, hips: int) -> None:
    """The rig (the hips, their ancestors and every node below them) must scale uniformly per node:
    the retarget composes rotations and one scale factor (core/node_rig.py)."""
    rig = {hips}
    j = parents[hips]
    while j >= 0:
        rig.add(j)
        j = parents[j]
    for i in range(len(parents)):
        k = i
        while k >= 0 and k != hips:
            k = parents[k]
        if k == hips:
            rig.add(i)
    for i in sorted(rig):
        if np.ptp(s[i]) > 1e-4 * max(abs(s[i]).max(), 1e-9) or s[i].min() <= 0:
            raise f.error(f"nodes[{i}] ({names[i]})", f"scale {s[i].tolist()}: a bone or its parent must scale "
                                                      "the same positive amount along every axis")


def _world_matrices(parents, t, r, s) -> np.ndarray:
    n = len(parents)
    local = np.tile(np.eye(4), (n, 1, 1))
    local[:, :3, :3] = quat_to_matrix(r) * s[:, None, :]
    local[:, :3, 3] = t
    world = np.empty_like(local)
    done = np.zeros(n, dtype=bool)

    def solve(i):
        if not done[i]:
            world[i] = local[i] if parents[i] < 0 else solve(parents[i]) @ local[i]
            done[i] = True
        return world[i]

    for i in range(n):
        solve(i)
    return world


def _skins_and_meshes(f: GltfFile, n_nodes: int):
    skins = []
    for k, sk in enumerate(f.doc.skins or []):
        joints = np.array(sk.joints or [], dtype=int)
        if len(joints) == 0 or joints.min() < 0 or joints.max() >= n_nodes:
            raise f.error(f"skins[{k}].joints", "must list existing nodes")
        if sk.inverseBindMatrices is None:
            ibm = np.tile(np.eye(4), (len(joints), 1, 1))
        else:
            m = f.accessor(sk.inverseBindMatrices)
            if m.shape != (len(joints), 16):
                raise f.error(f"skins[{k}].inverseBindMatrices", f"must hold {len(joints)} MAT4, not shape {m.shape}")
            ibm = m.astype(float).reshape(-1, 4, 4).transpose(0, 2, 1)     # column-major
        skins.append(Skin(sk.name or f"skin{k}", joints, ibm))
    meshes = []
    for i, node in enumerate(f.doc.nodes or []):
        if node.mesh is None:
            continue
        if not 0 <= node.mesh < len(f.doc.meshes or []):
            raise f.error(f"nodes[{i}].mesh", f"mesh {node.mesh} does not exist")
        skin = node.skin if node.skin is not None and 0 <= node.skin < len(skins) else None
        for p, prim in enumerate(f.doc.meshes[node.mesh].primitives):
            if prim.mode not in (None, 4):
                continue                                   # points and lines are not drawn
            meshes.append(_primitive(f, i, skin, prim, f"meshes[{node.mesh}].primitives[{p}]", skins))
    return skins, meshes


def _primitive(f: GltfFile, node: int, skin: int | None, prim, key: str, skins) -> MeshPrimitive:
    attrs = prim.attributes

    def get(name, width):
        idx = getattr(attrs, name, None)
        if idx is None:
            return None
        a = f.accessor(idx)
        if a.ndim != 2 or a.shape[1] != width:
            raise f.error(f"{key}.attributes.{name}", f"must be VEC{width}")
        return a

    pos = get("POSITION", 3)
    if pos is None:
        raise f.error(f"{key}.attributes", "has no POSITION")
    pos = pos.astype(np.float32)
    idx = np.arange(len(pos), dtype=np.uint32) if prim.indices is None else f.accessor(prim.indices).astype(np.uint32)
    if len(idx) % 3 or (len(idx) and idx.max() >= len(pos)):
        raise f.error(f"{key}.indices", f"must be triangles indexing the {len(pos)} vertices")
    joints, weights = get("JOINTS_0", 4), get("WEIGHTS_0", 4)
    if skin is not None and (joints is None or weights is None):
        skin = None
    if skin is not None:
        joints = joints.astype(np.int64)
        if joints.max() >= len(skins[skin].joints):
            raise f.error(f"{key}.attributes.JOINTS_0", f"names joint slot {int(joints.max())} of a skin with "
                                                      f"{len(skins[skin].joints)}")
        weights = weights.astype(np.float32)
        total = weights.sum(axis=1, keepdims=True)
        weights = np.where(total > 0, weights / np.where(total > 0, total, 1), [[1, 0, 0, 0]]).astype(np.float32)
    factor, tex, mime = np.ones(4), None, None
    mats = f.doc.materials or []
    if prim.material is not None and 0 <= prim.material < len(mats):
        pbr = mats[prim.material].pbrMetallicRoughness
        if pbr is not None:
            factor = np.array(pbr.baseColorFactor or [1.0, 1.0, 1.0, 1.0], dtype=float)
            if pbr.baseColorTexture is not None:
                tex, mime = _texture(f, pbr.baseColorTexture.index)
    normals = get("NORMAL", 3)
    uvs = get("TEXCOORD_0", 2)
    return MeshPrimitive(node, skin, pos, None if normals is None else normals.astype(np.float32),
                         None if uvs is None else uvs.astype(np.float32), joints, weights, idx, factor, tex, mime)


def _texture(f: GltfFile, index: int) -> tuple[bytes | None, str | None]:
    texs = f.doc.textures or []
    if not 0 <= index < len(texs) or texs[index].source is None:
        return None, None
    src = texs[index].source
    imgs = f.doc.images or []
    if not 0 <= src < len(imgs):
        raise f.error(f"textures[{index}].source", f"image {src} does not exist")
    img = imgs[src]
    key = f"images[{src}]"
    if img.bufferView is not None:
        return f.view_bytes(img.bufferView, key), img.mimeType
    if img.uri:
        mime = img.mimeType or ("image/png" if img.uri.lower().endswith(".png") else "image/jpeg")
        return f.uri_bytes(img.uri, key + ".uri"), mime
    return None, None


def _mesh_extent(skinned, skins, world) -> tuple[float, float]:
    """Lowest and highest scene Y of the skinned meshes in the bind pose (linear blend skinning)."""
    lo, hi = np.inf, -np.inf
    for m in skinned:
        sk = skins[m.skin]
        mats = world[sk.joints] @ sk.inverse_bind                         # (K, 4, 4)
        p = np.c_[m.positions.astype(float), np.ones(len(m.positions))]
        y = np.zeros(len(p))
        for k in range(4):
            y += m.weights[:, k] * np.einsum("vj,vj->v", mats[m.joints[:, k], 1], p)
        lo, hi = min(lo, float(y.min())), max(hi, float(y.max()))
    return lo, hi


def _title(doc: dict, fmt: str) -> str | None:
    """The model's name from the VRM meta (1.0: meta.name, 0.x: meta.title)."""
    if fmt == "gltf":
        return None
    ext = doc.get("extensions", {}).get("VRMC_vrm" if fmt == "vrm1" else "VRM", {})
    meta = ext.get("meta", {}) if isinstance(ext, dict) else {}
    name = meta.get("name" if fmt == "vrm1" else "title") if isinstance(meta, dict) else None
    return name if isinstance(name, str) and name else None
