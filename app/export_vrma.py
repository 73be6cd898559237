"""VRM Animation (.vrma, `VRMC_vrm_animation` 1.0) export: humanoid bone rotations and the hips'
translation, which VRM apps and three-vrm-animation play on any VRM model.

A .vrma is a glTF binary with no mesh: one node per humanoid bone in the humanoid's hierarchy,
rest rotation identity and rest translation the bone's rest offset from its parent bone (the hips
at their world position): the rest of retarget.HumanoidMotion, world-aligned bone frames; the
`VRMC_vrm_animation` extension maps VRM bone names to those nodes; one animation holds a rotation
channel per bone and the hips' translation. A player turns a channel value q into the normalised
bone rotation P_rest·q·W_rest⁻¹ (P_rest, W_rest: the parent's and the bone's rest world rotations
in the file); with identity rest rotations that is q itself, the bone's rotation against the rest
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
from .retarget import HumanoidMotion, pose_motion


def vrma_document(motion: HumanoidMotion, t: np.ndarray) -> g.GLTF2:
    """The .vrma of a retarget.HumanoidMotion (VRM 1.0 frame) keyed at frame times `t` (seconds)."""
    n, nb = motion.rotations.shape[:2]
    gltf = g.GLTF2(asset=g.Asset(version="2.0", generator="toolpuppet"))
    pk = Packer(gltf)
    for b in range(nb):
        kids = [int(c) for c in np.flatnonzero(motion.parents == b)]
        gltf.nodes.append(g.Node(name=motion.bones[b], translation=[float(x) for x in motion.offsets[b]], children=kids))
    gltf.scenes = [g.Scene(nodes=[0])]
    gltf.scene = 0
    gltf.extensionsUsed = ["VRMC_vrm_animation"]
    gltf.extensions = {"VRMC_vrm_animation": {
        "specVersion": "1.0", "humanoid": {"humanBones": {name: {"node": b} for b, name in enumerate(motion.bones)}}}}
    if n:
        time_acc = pk.add(np.asarray(t, float) - float(t[0]), FLOAT, "SCALAR", minmax=True)
        samplers, channels = [], []

        def channel(node: int, path: str, values: np.ndarray, atype: str) -> None:
            samplers.append(g.AnimationSampler(input=time_acc, output=pk.add(values, FLOAT, atype), interpolation="LINEAR"))
            channels.append(g.AnimationChannel(sampler=len(samplers) - 1, target=g.AnimationChannelTarget(node=node, path=path)))

        channel(0, "translation", motion.hips, "VEC3")
        q = continuous_quats(matrix_to_quat(motion.rotations))
        for b in range(nb):
            channel(b, "rotation", q[:, b], "VEC4")
        gltf.animations = [g.Animation(name="session", samplers=samplers, channels=channels)]
    gltf.buffers = [g.Buffer(byteLength=len(pk.blob))]
    gltf.set_binary_blob(bytes(pk.blob))
    return gltf


def write_vrma(path: str | os.PathLike, motion, t: np.ndarray) -> None:
    """Write a HumanoidMotion, or a BodyPose on our skeleton (retarget.pose_motion), as .vrma."""
    if not isinstance(motion, HumanoidMotion):
        motion = pose_motion(motion)
    with open(path, "wb") as f:
        f.write(b"".join(vrma_document(motion, t).save_to_bytes()))
