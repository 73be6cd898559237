"""A solved pose on a loaded avatar (app/avatars: `Avatar`, its node tree driven by core/node_rig) as
what the exports write: the avatar's humanoid as a retarget.HumanoidMotion (.vrma, BVH with its
bone names, VMC), and its nodes' world transforms in our world (the viewer's skinned mesh).

Normalised humanoid (VRM's, three-vrm's and UniVRM's): a bone's normalised world rotation is its
world rotation's change from the bind pose, N_w = F R_w B_nᵀ Fᵀ (R_w: the node's world rotation,
B_n: its bind world rotation, both in the scene frame; F: the scene frame → VRM 1.0's, identity
for VRM 1.0 and glTF, a half turn about Y for VRM 0.x, which faces −Z); its local rotation is
N_w(parent bone)ᵀ N_w; the rest offsets are F times the bind positions' differences. The scene's
origin is kept (no shift to our origin): a player puts the hips where the model's own are.
"""

from __future__ import annotations

import numpy as np

from .retarget import GLTF_FROM_WORLD, HumanoidMotion


def scene_to_vrm(avatar) -> np.ndarray:
    """F (3, 3): the avatar's scene frame → VRM 1.0's. The scene point of our p is A p + o, VRM 1.0's
    is G p (retarget.GLTF_FROM_WORLD), so F = G Aᵀ."""
    return GLTF_FROM_WORLD @ np.asarray(avatar.axes, float).T


def node_world(avatar, world_rot: np.ndarray, root_pos: np.ndarray, frames=slice(None)):
    """World rotations (F, N, 3, 3) and positions (F, N, 3) of every node, scene frame, for our
    joints' world rotations (F, J, 3, 3) and the pelvis's positions (F, 3)."""
    from toolpuppet.core.node_rig import node_world as fk, retarget

    local, root_t = retarget(avatar.rig, world_rot[frames], root_pos[frames])
    return fk(avatar.rig, local, root_t)


def humanoid_bones(avatar) -> tuple[list[str], list[int], np.ndarray]:
    """The avatar's humanoid bones ordered parents first (hips first): VRM names, their nodes and
    each one's parent bone (the nearest ancestor node that is a humanoid bone; −1 for the hips)."""
    node_bone = {n: b for b, n in avatar.bones.items()}
    parents = np.asarray(avatar.parents)

    def depth(n: int) -> int:
        d = 0
        while parents[n] >= 0:
            n, d = parents[n], d + 1
        return d

    nodes = sorted(node_bone, key=lambda n: (node_bone[n] != "hips", depth(n), n))
    index = {n: k for k, n in enumerate(nodes)}
    bone_parent = []
    for n in nodes:
        p = parents[n]
        while p >= 0 and p not in index:
            p = parents[p]
        bone_parent.append(index[p] if p >= 0 and node_bone[n] != "hips" else -1)
    return [node_bone[n] for n in nodes], nodes, np.array(bone_parent)


def avatar_motion(avatar, pose) -> HumanoidMotion:
    """`pose` (a BodyPose solved on `avatar.skeleton`) as the avatar's normalised humanoid."""
    f = scene_to_vrm(avatar)
    bones, nodes, parents = humanoid_bones(avatar)
    rot, pos = node_world(avatar, pose.world_matrices, pose.positions[:, 0])
    rig = avatar.rig
    bind_r, bind_p = rig.bind_world_r[nodes], rig.bind_world_p[nodes]
    n_w = f @ rot[:, nodes] @ np.swapaxes(bind_r, -1, -2) @ f.T                # (F, B, 3, 3)
    par = np.where(parents < 0, 0, parents)
    local = np.swapaxes(n_w[:, par], -1, -2) @ n_w
    local[:, parents < 0] = n_w[:, parents < 0]
    offsets = (bind_p - np.where((parents < 0)[:, None], 0.0, bind_p[par])) @ f.T
    return HumanoidMotion(tuple(bones), tuple(avatar.node_names[n] for n in nodes), parents, offsets, local,
                          pos[:, nodes[0]] @ f.T)


def world_from_scene(avatar) -> np.ndarray:
    """The 4×4 taking scene points to our world: p = Aᵀ (x − o)."""
    a = np.asarray(avatar.axes, float)
    m = np.eye(4)
    m[:3, :3] = a.T
    m[:3, 3] = -a.T @ np.asarray(avatar.origin, float)
    return m
