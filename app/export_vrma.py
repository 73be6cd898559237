"""VRM Animation (.vrma, `VRMC_vrm_animation` 1.0) export: humanoid bone rotations and the hips'
translation, which VRM apps and three-vrm-animation play on any VRM model.

A .vrma is a glTF binary with no mesh: one node per humanoid bone in the humanoid's hierarchy,
rest rotation identity and rest translation the bone's T-pose offset from its parent bone (the hips
at their world position), so the rest is a T-pose with world-aligned bone frames; the
`VRMC_vrm_animation` extension maps VRM bone names to those nodes; one animation holds a rotation
channel per bone and the hips' translation. A player turns a channel value q into the normalised
bone rotation P_rest·q·W_rest⁻¹ (P_rest, W_rest: the parent's and the bone's rest world rotations
in the file); with identity rest rotations that is q itself, the bone's rotation against the T-pose
in its parent bone's frame. VRM 1.0 frame: +Y up, the character faces +Z, +X its left, metres
(three-vrm mirrors it for VRM 0.x models, which face −Z). The hips' track is scaled by the player by
the model's hips height over the file's, so the file's rest is the avatar's own: played on that
avatar, its bones land where the solve put them.
"""

from __future__ import annotations

import os

import numpy as np
import pygltflib as g

from toolpuppet.core.rotations import matrix_to_quat

from .export_gltf import FLOAT, Packer, continuous_quats
from .retarget import GLTF_FROM_WORLD, convert_rotations, normalized_humanoid, vrm_bone_name


def vrma_document(bones: list[str], parents: np.ndarray, offsets: np.ndarray, rotations: np.ndarray,
                  hips: np.ndarray, t: np.ndarray) -> g.GLTF2:
    """The .vrma of a humanoid's motion, VRM 1.0 frame.

    bones: VRM bone names ("hips", "leftUpperArm", …), the hips first; parents (B,): each bone's
    parent bone (index into bones, −1 for the hips); offsets (B, 3): T-pose offset from the parent
    bone (the hips': their rest world position); rotations (N, B, 4) x y z w against the T-pose in
    the parent bone's frame; hips (N, 3) the hips' world positions; t (N,) seconds.
    """
    n, nb = rotations.shape[:2]
    if bones[0] != "hips" or parents[0] >= 0:
        raise ValueError("the hips must be the first bone and the humanoid's root")
    gltf = g.GLTF2(asset=g.Asset(version="2.0", generator="toolpuppet"))
    pk = Packer(gltf)
    for b in range(nb):
        kids = [int(c) for c in np.flatnonzero(parents == b)]
        gltf.nodes.append(g.Node(name=bones[b], translation=[float(x) for x in offsets[b]], children=kids))
    gltf.scenes = [g.Scene(nodes=[0])]
    gltf.scene = 0
    gltf.extensionsUsed = ["VRMC_vrm_animation"]
    gltf.extensions = {"VRMC_vrm_animation": {
        "specVersion": "1.0", "humanoid": {"humanBones": {name: {"node": b} for b, name in enumerate(bones)}}}}
    if n:
        time_acc = pk.add(np.asarray(t, float) - float(t[0]), FLOAT, "SCALAR", minmax=True)
        samplers, channels = [], []

        def channel(node: int, path: str, values: np.ndarray, atype: str) -> None:
            samplers.append(g.AnimationSampler(input=time_acc, output=pk.add(values, FLOAT, atype), interpolation="LINEAR"))
            channels.append(g.AnimationChannel(sampler=len(samplers) - 1, target=g.AnimationChannelTarget(node=node, path=path)))

        channel(0, "translation", hips, "VEC3")
        q = continuous_quats(rotations)
        for b in range(nb):
            channel(b, "rotation", q[:, b], "VEC4")
        gltf.animations = [g.Animation(name="session", samplers=samplers, channels=channels)]
    gltf.buffers = [g.Buffer(byteLength=len(pk.blob))]
    gltf.set_binary_blob(bytes(pk.blob))
    return gltf


def pose_vrma_document(pose, t: np.ndarray) -> g.GLTF2:
    """The .vrma of a BodyPose on our skeleton (the humanoid of retarget.HUMANOID_BONES); the hips'
    T-pose offset is the pelvis's rest position, the root's offset."""
    idx, names, off, local, hips = normalized_humanoid(pose)
    parents = np.array([idx.index(p) if p in idx else -1 for p in pose.skeleton.parents[idx]])
    q = matrix_to_quat(convert_rotations(local, GLTF_FROM_WORLD))
    return vrma_document([vrm_bone_name(b) for b in names], parents, off @ GLTF_FROM_WORLD.T, q,
                         hips @ GLTF_FROM_WORLD.T, t)


def write_vrma(path: str | os.PathLike, pose, t: np.ndarray) -> None:
    with open(path, "wb") as f:
        f.write(b"".join(pose_vrma_document(pose, t).save_to_bytes()))
