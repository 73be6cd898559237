"""glTF 2.0 binary (.glb) export: the skinned avatar, its animation, and the tool as its own node;
the file is also a VRM 1.0 model (`VRMC_vrm`), so VRM apps and three-vrm load it as a humanoid.

Layout of the file (pygltflib data model, packed from numpy here):

* one node per core joint, in the core's hierarchy, rest translation = the bone's T-pose offset
  (retarget.tpose_offsets), rest rotation identity: the T-pose with world-aligned joint frames that
  VRM 1.0 and Blender's and Unity's humanoid importers expect;
* one skin over those joints: `joints` in core order, `skeleton` = the pelvis node, and
  `inverseBindMatrices` = the inverse rest world transform of each joint (pure translations);
* a skinned mesh node at the scene root (no transform of its own, as the spec asks of skinned
  meshes): a box per bone, every vertex rigidly bound (weight 1) to the joint that moves the bone,
  posed into the T-pose;
* the `VRMC_vrm` extension: a meta block and the humanoid map (retarget.HUMANOID_BONES); the grip
  points `l_hand`/`r_hand` stay unmapped children of the hand bones;
* a `tool` node at the scene root with the tool's mesh (handle along the tool's +x, a head at its
  contact point), animated with the tracked tool pose;
* one animation, LINEAR samplers keyed at the session's frame times (seconds from the first
  exported frame): the pelvis's translation and every joint's rotation, the tool's translation
  and rotation.

Frame: glTF's right-handed +Y up, the character faces +Z, +X its left (glTF 2.0 §3.4), metres;
converted from the core's Z-up world by retarget.GLTF_FROM_WORLD. Floats are float32 as glTF
requires; the JSON and the binary are built in a fixed order, so the same pose gives the same bytes.
"""

from __future__ import annotations

import os

import numpy as np
import pygltflib as g

from toolpuppet.core.rotations import matrix_to_quat

from .retarget import (END_SITES, GLTF_FROM_WORLD, HUMANOID_BONES, convert_rotations, tpose_corrections,
                       tpose_local, tpose_offsets, tpose_rest_positions, vrm_bone_name)

A = GLTF_FROM_WORLD
FLOAT, USHORT, UINT = 5126, 5123, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963

# Half-widths of the bone boxes, fraction of stature, by the joint the bone ends at.
_WIDTH = {"spine1": 0.075, "spine2": 0.08, "spine3": 0.085, "neck": 0.025, "l_clavicle": 0.03,
          "r_clavicle": 0.03, "l_shoulder": 0.03, "r_shoulder": 0.03, "l_elbow": 0.025, "r_elbow": 0.025,
          "l_wrist": 0.02, "r_wrist": 0.02, "l_hand": 0.016, "r_hand": 0.016, "l_hip": 0.05, "r_hip": 0.05,
          "l_knee": 0.035, "r_knee": 0.035, "l_ankle": 0.027, "r_ankle": 0.027, "l_toe": 0.025, "r_toe": 0.025}


def _box(a: np.ndarray, b: np.ndarray, half: float, up: np.ndarray | None = None):
    """A box from point a to point b, `half` wide each side: vertices (24, 3), normals, indices."""
    d = b - a
    length = float(np.linalg.norm(d))
    ax = d / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])
    ref = up if up is not None else (np.array([1.0, 0.0, 0.0]) if abs(ax[0]) < 0.9 else np.array([0.0, 1.0, 0.0]))
    u = np.cross(ax, ref)
    u /= np.linalg.norm(u)
    v = np.cross(ax, u)
    centre = 0.5 * (a + b)
    axes = np.stack([u * half, v * half, ax * max(length, 1e-3) * 0.5])     # rows: the half-axes
    verts, norms, idx = [], [], []
    for k in range(3):                       # faces ±axis k
        for s in (1.0, -1.0):
            n = axes[k] / np.linalg.norm(axes[k]) * s
            i, j = [m for m in range(3) if m != k]
            base = len(verts)
            for ci, cj in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                verts.append(centre + s * axes[k] + ci * axes[i] + cj * axes[j])
                norms.append(n)
            quad = [base, base + 1, base + 2, base, base + 2, base + 3]
            # wind counter-clockwise seen from outside (along +n)
            p0, p1, p2 = verts[base], verts[base + 1], verts[base + 2]
            if np.dot(np.cross(p1 - p0, p2 - p0), n) < 0:
                quad = [base, base + 2, base + 1, base, base + 3, base + 2]
            idx += quad
    return np.array(verts), np.array(norms), np.array(idx)


def rest_world(skel) -> np.ndarray:
    """Rest world positions (J, 3) of the joints, core frame (rest rotations are identities)."""
    p = np.zeros((skel.n_joints, 3))
    for j, par in enumerate(skel.parents):
        p[j] = skel.offsets[j] + (p[par] if par >= 0 else 0.0)
    return p


def avatar_mesh(skel):
    """Boxes for every bone, rest pose, core frame: vertices, normals, indices, joint of each vertex."""
    rest = rest_world(skel)
    h = skel.stature
    parts = []
    for j, par in enumerate(skel.parents):
        if par < 0:
            continue
        name = skel.names[j]
        parts.append((rest[par], rest[j], _WIDTH.get(name, 0.02) * h, par))
    for name, end in END_SITES.items():
        j = skel.index(name)
        half = {"head": 0.055}.get(name, 0.018 if "hand" in name else 0.025) * h
        parts.append((rest[j], rest[j] + np.array(end) * h, half, j))
    # the pelvis block between the hips
    li, ri = skel.index("l_hip"), skel.index("r_hip")
    parts.append((rest[ri] - [0, 0.03 * h, 0], rest[li] + [0, 0.03 * h, 0], 0.06 * h, 0))
    verts, norms, idx, joints = [], [], [], []
    for a, b, half, joint in parts:
        v, n, i = _box(np.asarray(a, float), np.asarray(b, float), half)
        idx.append(i + sum(len(x) for x in verts))
        verts.append(v)
        norms.append(n)
        joints.append(np.full(len(v), joint))
    return np.concatenate(verts), np.concatenate(norms), np.concatenate(idx), np.concatenate(joints)


def tpose_avatar_mesh(skel):
    """avatar_mesh moved rigidly into the T-pose: v′ = p′_j + C_j (v − p_j), n′ = C_j n, for the
    vertex's joint j at rest position p_j (arms down) and p′_j (T-pose), C_j its rest correction."""
    v, n, idx, vj = avatar_mesh(skel)
    c = tpose_corrections(skel)[vj]
    v = tpose_rest_positions(skel)[vj] + np.einsum("nij,nj->ni", c, v - rest_world(skel)[vj])
    return v, np.einsum("nij,nj->ni", c, n), idx, vj


def vrm_extension(skel, name: str = "toolpuppet avatar") -> dict:
    """The `VRMC_vrm` 1.0 block for joint nodes 0..J−1 in core order: meta and humanoid map."""
    bones = {vrm_bone_name(HUMANOID_BONES[j]): {"node": skel.index(j)} for j in HUMANOID_BONES if j in skel.names}
    return {"specVersion": "1.0",
            "meta": {"name": name, "version": "1", "authors": ["toolpuppet"],
                     "licenseUrl": "https://vrm.dev/licenses/1.0/", "avatarPermission": "everyone",
                     "commercialUsage": "corporation", "allowRedistribution": True, "modification": "allowModificationRedistribution"},
            "humanoid": {"humanBones": bones}}


def tool_mesh(tool):
    """The tool in its own frame: a handle along +x of the tool's length, a head at the contact point."""
    length = float(tool.length)
    parts = [_box(np.array([-0.02, 0.0, 0.0]), np.array([length, 0.0, 0.0]), 0.014, up=np.array([0.0, 0.0, 1.0]))]
    c = np.asarray(tool.contact, float)
    parts.append(_box(c - [0, 0, 0.03], c + [0, 0, 0.03], 0.025, up=np.array([1.0, 0.0, 0.0])))
    verts, norms, idx = [], [], []
    for v, n, i in parts:
        idx.append(i + sum(len(x) for x in verts))
        verts.append(v)
        norms.append(n)
    return np.concatenate(verts), np.concatenate(norms), np.concatenate(idx)


def continuous_quats(q: np.ndarray) -> np.ndarray:
    """Flip quaternion signs (N, …, 4) so consecutive keys lie in the same hemisphere."""
    q = q.copy()
    if len(q) < 2:
        return q
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.cumsum(dots < 0.0, axis=0) % 2
    q[1:] *= np.where(flips[..., None] == 1, -1.0, 1.0)
    return q


class Packer:
    """Appends arrays to one binary buffer, one bufferView + accessor each (4-byte aligned)."""

    def __init__(self, gltf: g.GLTF2) -> None:
        self.gltf, self.blob = gltf, bytearray()

    def add(self, arr: np.ndarray, ctype: int, atype: str, *, target: int | None = None,
            minmax: bool = False, normalized: bool | None = None) -> int:
        dtype = {FLOAT: np.float32, USHORT: np.uint16, UINT: np.uint32}[ctype]
        a = np.ascontiguousarray(arr, dtype=dtype)
        while len(self.blob) % 4:
            self.blob.append(0)
        data = a.tobytes()
        self.gltf.bufferViews.append(g.BufferView(buffer=0, byteOffset=len(self.blob), byteLength=len(data), target=target))
        self.blob += data
        flat = a.reshape(len(a), -1)
        acc = g.Accessor(bufferView=len(self.gltf.bufferViews) - 1, componentType=ctype, count=len(a), type=atype,
                         normalized=normalized)
        if minmax:
            if ctype == FLOAT:
                acc.min = [float(x) for x in flat.min(axis=0)]
                acc.max = [float(x) for x in flat.max(axis=0)]
            else:
                acc.min = [int(x) for x in flat.min(axis=0)]
                acc.max = [int(x) for x in flat.max(axis=0)]
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1


def gltf_document(pose, t: np.ndarray, tool) -> g.GLTF2:
    """The glTF document (pygltflib) of `pose` at frame times `t`; `tool` a profile's ToolShape."""
    skel = pose.skeleton
    n, nj = len(pose), skel.n_joints
    gltf = g.GLTF2(asset=g.Asset(version="2.0", generator="toolpuppet"))
    pk = Packer(gltf)
    gltf.materials = [
        g.Material(name="avatar", pbrMetallicRoughness=g.PbrMetallicRoughness(
            baseColorFactor=[0.55, 0.62, 0.72, 1.0], metallicFactor=0.0, roughnessFactor=0.8)),
        g.Material(name="tool", pbrMetallicRoughness=g.PbrMetallicRoughness(
            baseColorFactor=[0.9, 0.45, 0.1, 1.0], metallicFactor=0.0, roughnessFactor=0.6)),
    ]
    # Avatar mesh, skinned.
    v, nrm, idx, vj = tpose_avatar_mesh(skel)
    joints4 = np.zeros((len(v), 4), np.uint16)
    joints4[:, 0] = vj
    weights4 = np.zeros((len(v), 4), np.float32)
    weights4[:, 0] = 1.0
    attrs = g.Attributes(
        POSITION=pk.add(v @ A.T, FLOAT, "VEC3", target=ARRAY_BUFFER, minmax=True),
        NORMAL=pk.add(nrm @ A.T, FLOAT, "VEC3", target=ARRAY_BUFFER),
        JOINTS_0=pk.add(joints4, USHORT, "VEC4", target=ARRAY_BUFFER),
        WEIGHTS_0=pk.add(weights4, FLOAT, "VEC4", target=ARRAY_BUFFER))
    avatar_idx = pk.add(idx, UINT, "SCALAR", target=ELEMENT_ARRAY_BUFFER, minmax=True)
    tv, tn, ti = tool_mesh(tool)
    tool_attrs = g.Attributes(POSITION=pk.add(tv @ A.T, FLOAT, "VEC3", target=ARRAY_BUFFER, minmax=True),
                              NORMAL=pk.add(tn @ A.T, FLOAT, "VEC3", target=ARRAY_BUFFER))
    tool_idx = pk.add(ti, UINT, "SCALAR", target=ELEMENT_ARRAY_BUFFER, minmax=True)
    gltf.meshes = [g.Mesh(name="avatar", primitives=[g.Primitive(attributes=attrs, indices=avatar_idx, material=0)]),
                   g.Mesh(name="tool", primitives=[g.Primitive(attributes=tool_attrs, indices=tool_idx, material=1)])]

    # Joint nodes 0..J-1 in core order; then the avatar mesh node and the tool node.
    rest = tpose_rest_positions(skel) @ A.T
    offsets, _ = tpose_offsets(skel)
    for j, name in enumerate(skel.names):
        kids = [int(c) for c in np.flatnonzero(skel.parents == j)]
        gltf.nodes.append(g.Node(name=name, translation=[float(x) for x in A @ offsets[j]],
                                 children=kids or []))
    ibm = np.broadcast_to(np.eye(4), (nj, 4, 4)).copy()
    ibm[:, :3, 3] = -rest
    ibm_acc = pk.add(np.swapaxes(ibm, -1, -2).reshape(nj, 16), FLOAT, "MAT4")    # column-major
    root = int(np.flatnonzero(skel.parents < 0)[0])
    gltf.skins = [g.Skin(name="avatar", joints=list(range(nj)), skeleton=root, inverseBindMatrices=ibm_acc)]
    gltf.nodes.append(g.Node(name="avatar", mesh=0, skin=0))
    tool_node = len(gltf.nodes)
    gltf.nodes.append(g.Node(name=f"tool_{tool.kind}", mesh=1))
    gltf.scenes = [g.Scene(name="toolpuppet", nodes=[root, nj, tool_node])]
    gltf.scene = 0
    gltf.extensionsUsed = ["VRMC_vrm"]
    gltf.extensions = {"VRMC_vrm": vrm_extension(skel)}

    # Animation.
    if n:
        tt = np.asarray(t, float) - float(t[0])
        time_acc = pk.add(tt, FLOAT, "SCALAR", minmax=True)
        samplers, channels = [], []

        def channel(node: int, path: str, values: np.ndarray, atype: str) -> None:
            samplers.append(g.AnimationSampler(input=time_acc, output=pk.add(values, FLOAT, atype), interpolation="LINEAR"))
            channels.append(g.AnimationChannel(sampler=len(samplers) - 1, target=g.AnimationChannelTarget(node=node, path=path)))

        channel(root, "translation", pose.positions[:, root] @ A.T, "VEC3")
        local_q = continuous_quats(matrix_to_quat(convert_rotations(tpose_local(skel, pose.local_matrices), A)))
        for j in range(nj):
            channel(j, "rotation", local_q[:, j], "VEC4")
        tool_rot = convert_rotations(_tool_matrices(pose.tool_quat), A)
        channel(tool_node, "translation", pose.tool_pos @ A.T, "VEC3")
        channel(tool_node, "rotation", continuous_quats(matrix_to_quat(tool_rot)), "VEC4")
        gltf.animations = [g.Animation(name="session", samplers=samplers, channels=channels)]

    gltf.buffers = [g.Buffer(byteLength=len(pk.blob))]
    gltf.set_binary_blob(bytes(pk.blob))
    return gltf


def _tool_matrices(q: np.ndarray) -> np.ndarray:
    from toolpuppet.core.rotations import quat_normalize, quat_to_matrix
    return quat_to_matrix(quat_normalize(np.asarray(q, float)))


def glb_bytes(pose, t: np.ndarray, tool) -> bytes:
    return b"".join(gltf_document(pose, t, tool).save_to_bytes())


def write_glb(path: str | os.PathLike, pose, t: np.ndarray, tool) -> None:
    with open(path, "wb") as f:
        f.write(glb_bytes(pose, t, tool))
