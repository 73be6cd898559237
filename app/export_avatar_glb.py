"""The .glb export on a loaded avatar's rig: the avatar's own model (its nodes, skins, meshes,
materials, textures and extensions — a VRM stays a VRM) with the session's animation added and
the tool as its own animated node.

The model is re-read from its file (app/avatars gltf_read: the JSON and every buffer's bytes);
its buffers are joined into the one binary chunk a .glb holds (buffer views re-based), images
given by URI are embedded, and the new accessors are appended. The animation ("session", LINEAR,
keyed at the frame times in seconds from the first) holds, from Avatar.node_locals, a rotation
channel for every node the pose moves (driven by one of our joints, or below one) and the hips'
translation; the tool node (a scene root, mesh from export_gltf.tool_mesh) is placed in the scene
frame: x_s = A (R v + p) + o for the tool's pose (p, R) in our world, A and o the avatar's axes
and origin (so its vertices are stored as A v and its rotation as A R Aᵀ). The model's own
animations are kept after ours.
"""

from __future__ import annotations

import os

import numpy as np
import pygltflib as g

from toolpuppet.core.rotations import matrix_to_quat, quat_normalize, quat_to_matrix

from .export_gltf import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, FLOAT, UINT, Packer, continuous_quats, tool_mesh
from .retarget import convert_rotations


def avatar_gltf_document(avatar, pose, t: np.ndarray, tool) -> g.GLTF2:
    """The avatar's model with `pose` (solved on avatar.skeleton) at times `t` and `tool` (a ToolShape)."""
    from .avatars.gltf_read import read_gltf

    f = read_gltf(avatar.path)          # a fresh parse: its document is ours to extend
    gltf = f.doc
    pk = Packer(gltf)
    # One binary chunk: every buffer's bytes, 4-byte aligned; views re-based onto it.
    base = []
    for b in f.buffers:
        while len(pk.blob) % 4:
            pk.blob.append(0)
        base.append(len(pk.blob))
        pk.blob += b
    for v in gltf.bufferViews:
        v.byteOffset = base[v.buffer] + int(v.byteOffset or 0)
        v.buffer = 0
    for k, img in enumerate(gltf.images or []):
        if img.uri is not None and img.bufferView is None:
            data = f.uri_bytes(img.uri, f"images[{k}].uri")
            while len(pk.blob) % 4:
                pk.blob.append(0)
            gltf.bufferViews.append(g.BufferView(buffer=0, byteOffset=len(pk.blob), byteLength=len(data)))
            pk.blob += data
            img.bufferView, img.uri = len(gltf.bufferViews) - 1, None
            img.mimeType = img.mimeType or ("image/png" if data[:4] == b"\x89PNG" else "image/jpeg")

    a = np.asarray(avatar.axes, float)
    o = np.asarray(avatar.origin, float)
    tv, tn, ti = tool_mesh(tool)
    gltf.materials = list(gltf.materials or [])
    gltf.materials.append(g.Material(name="tool", pbrMetallicRoughness=g.PbrMetallicRoughness(
        baseColorFactor=[0.9, 0.45, 0.1, 1.0], metallicFactor=0.0, roughnessFactor=0.6)))
    attrs = g.Attributes(POSITION=pk.add(tv @ a.T, FLOAT, "VEC3", target=ARRAY_BUFFER, minmax=True),
                         NORMAL=pk.add(tn @ a.T, FLOAT, "VEC3", target=ARRAY_BUFFER))
    prim = g.Primitive(attributes=attrs, indices=pk.add(ti, UINT, "SCALAR", target=ELEMENT_ARRAY_BUFFER, minmax=True),
                       material=len(gltf.materials) - 1)
    gltf.meshes = list(gltf.meshes or []) + [g.Mesh(name="tool", primitives=[prim])]
    tool_node = len(gltf.nodes)
    gltf.nodes.append(g.Node(name=f"tool_{tool.kind}", mesh=len(gltf.meshes) - 1))
    scene = gltf.scene if gltf.scene is not None else 0
    if not gltf.scenes:
        gltf.scenes = [g.Scene(nodes=[int(i) for i in np.flatnonzero(np.asarray(avatar.parents) < 0)])]
    gltf.scenes[scene].nodes = list(gltf.scenes[scene].nodes or []) + [tool_node]
    gltf.scene = scene

    if len(pose):
        rot, trans = avatar.node_locals(pose)
        moved = np.flatnonzero(avatar.rig.anchor >= 0)
        time_acc = pk.add(np.asarray(t, float) - float(t[0]), FLOAT, "SCALAR", minmax=True)
        samplers, channels = [], []

        def channel(node: int, path: str, values: np.ndarray, atype: str) -> None:
            samplers.append(g.AnimationSampler(input=time_acc, output=pk.add(values, FLOAT, atype), interpolation="LINEAR"))
            channels.append(g.AnimationChannel(sampler=len(samplers) - 1, target=g.AnimationChannelTarget(node=node, path=path)))

        root = int(avatar.rig.root)
        channel(root, "translation", trans[:, root], "VEC3")
        q = continuous_quats(quat_normalize(rot[:, moved]))
        for k, node in enumerate(moved):
            channel(int(node), "rotation", q[:, k], "VEC4")
        tool_rot = convert_rotations(quat_to_matrix(quat_normalize(np.asarray(pose.tool_quat, float))), a)
        channel(tool_node, "translation", pose.tool_pos @ a.T + o, "VEC3")
        channel(tool_node, "rotation", continuous_quats(matrix_to_quat(tool_rot)), "VEC4")
        gltf.animations = [g.Animation(name="session", samplers=samplers, channels=channels)] + list(gltf.animations or [])

    gltf.buffers = [g.Buffer(byteLength=len(pk.blob))]
    gltf.set_binary_blob(bytes(pk.blob))
    return gltf


def write_avatar_glb(path: str | os.PathLike, avatar, pose, t: np.ndarray, tool) -> None:
    with open(path, "wb") as fh:
        fh.write(b"".join(avatar_gltf_document(avatar, pose, t, tool).save_to_bytes()))
