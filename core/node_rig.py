"""An avatar's node tree driven by our solved pose: per-node local rotations and the root's
translation, and the tree's forward kinematics (to check where the avatar's own bones land).

Frames. The avatar lives in its scene frame (glTF: Y up, metres); a point of our world maps to
it by p_s = A p + o, with A a rotation (the format's axis convention: VRM 1.0 and glTF face +Z,
VRM 0.x faces −Z) and o the scene point under our origin (the bind pose's feet midpoint on the
floor). Nodes keep glTF's local TRS; scales must be uniform per node (σ), so a node's world
transform is [σ_w R_w | p_w] with p_w(n) = p_w(parent) + σ_w(parent) R_w(parent) t(n).

Driving. A node mapped to our joint j (through its `driver`, core/bind_pose.py) takes the world
rotation R_w(n) = A W_j K_n with K_n = R_jᵀ Aᵀ B_n: W_j our joint's world rotation, R_j its rest
rotation, B_n the node's bind world rotation — identity at the bind pose (W_j = R_j) and, as our
offsets are R_parentᵀ times the bind offsets, every mapped node then sits on its joint. A node
driven by nobody keeps its bind local rotation: below a driven "anchor" a it turns with it,
R_w(n) = R_w(a) B_aᵀ B_n; above the hips (an armature node) it stays at its bind world rotation.
The locals follow as R_w(parent)ᵀ R_w(n). Only the root (the hips) is translated: its local
translation puts it on A p_pelvis + o. Batched over frames; three array products per call.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class NodeRig:
    """The tree (N nodes) and how J joints drive it; see the module docstring.

    parents (N,) −1 for scene roots; bind_t (N, 3), bind_r (N, 3, 3), bind_s (N,) local TRS;
    driver (N,) the joint index whose world rotation drives each node, −1 for none; root the node
    placed at our pelvis; axes A (3, 3) and origin o (3,) from our world to the scene; rest_rot
    (J, 3, 3) our joints' rest rotations."""

    parents: np.ndarray
    bind_t: np.ndarray
    bind_r: np.ndarray
    bind_s: np.ndarray
    driver: np.ndarray
    root: int
    axes: np.ndarray
    origin: np.ndarray
    rest_rot: np.ndarray
    # derived in __post_init__: levels (nodes, their parents) root first; ancestor tables; bind world rotations,
    # positions and scales; each node's anchor (nearest driven node at or above it, −1 none),
    # B_aᵀ B_n, and K_n
    order: tuple = field(init=False, repr=False)
    jumps: tuple = field(init=False, repr=False)
    bind_world_r: np.ndarray = field(init=False, repr=False)
    bind_world_p: np.ndarray = field(init=False, repr=False)
    world_s: np.ndarray = field(init=False, repr=False)
    anchor: np.ndarray = field(init=False, repr=False)
    rel: np.ndarray = field(init=False, repr=False)
    k_corr: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n = len(self.parents)
        order = []
        depth = np.full(n, -1)
        for k in range(n):                       # depth of each node; the tree is checked by the reader
            chain, j = [], k
            while j >= 0 and depth[j] < 0:
                chain.append(j)
                j = self.parents[j]
            d = -1 if j < 0 else depth[j]
            for c in reversed(chain):
                d += 1
                depth[c] = d
        for d in range(int(depth.max()) + 1):
            idx = np.flatnonzero(depth == d)
            order.append((idx, self.parents[idx]))
        sc_w = self.bind_s.astype(float).copy()
        for idx, par in order[1:]:
            sc_w[idx] *= sc_w[par]
        # ancestor tables for pointer-jumping FK (as core/skeleton.py): index n stands for the scene
        anc = np.append(np.where(self.parents < 0, n, self.parents), n)
        jumps = []
        while (anc[:n] != n).any():
            jumps.append(anc[:n].copy())
            anc = anc[anc]
        object.__setattr__(self, "jumps", tuple(jumps))
        object.__setattr__(self, "world_s", sc_w)
        rot_w, pos_w = node_world(self, self.bind_r[None], self.bind_t[None, self.root])
        anchor = np.full(n, -1)
        for idx, _ in order:
            for k in idx:
                p = self.parents[k]
                anchor[k] = k if self.driver[k] >= 0 else (anchor[p] if p >= 0 else -1)
        a = np.where(anchor >= 0, anchor, np.arange(n))
        rel = np.swapaxes(rot_w[0, a], -1, -2) @ rot_w[0]               # B_aᵀ B_n (identity where a = n)
        k_corr = np.zeros((n, 3, 3))
        drv = self.driver >= 0
        k_corr[drv] = np.swapaxes(self.rest_rot[self.driver[drv]], -1, -2) @ self.axes.T @ rot_w[0, drv]
        extra = {"order": tuple(order), "bind_world_r": rot_w[0], "bind_world_p": pos_w[0],
                 "anchor": anchor, "rel": rel, "k_corr": k_corr}
        for key, value in extra.items():
            object.__setattr__(self, key, value)

    @property
    def n_nodes(self) -> int:
        return len(self.parents)


def retarget(rig: NodeRig, joint_rot: np.ndarray, pelvis_pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Our pose → the avatar's local rotations (F, N, 3, 3) and the root's local translation (F, 3).

    `joint_rot` (F, J, 3, 3) our joints' world rotations, `pelvis_pos` (F, 3) the pelvis's world
    position (our frame). Undriven nodes get their bind local rotation back (to rounding)."""
    f = joint_rot.shape[0]
    n = rig.n_nodes
    drv = rig.driver >= 0
    driven = rig.axes @ joint_rot[:, rig.driver[drv]] @ rig.k_corr[drv]        # A W_j K_n
    world = np.broadcast_to(rig.bind_world_r, (f, n, 3, 3)).copy()
    world[:, drv] = driven
    anch = rig.anchor >= 0
    world[:, anch] = world[:, rig.anchor[anch]] @ rig.rel[anch]
    par = rig.parents
    has_p = par >= 0
    local = np.broadcast_to(rig.bind_r, (f, n, 3, 3)).copy()
    local[:, has_p] = np.swapaxes(world[:, par[has_p]], -1, -2) @ world[:, has_p]
    local[:, ~has_p] = world[:, ~has_p]
    r, p = rig.root, par[rig.root]
    target = pelvis_pos @ rig.axes.T + rig.origin
    if p < 0:
        root_t = target
    else:
        d = target - rig.bind_world_p[p]
        root_t = np.einsum("ji,fj->fi", rig.bind_world_r[p], d) / rig.world_s[p]
    return local, root_t


def node_world(rig: NodeRig, local_rot: np.ndarray, root_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward kinematics through the avatar's own tree: world rotations (F, N, 3, 3) and positions
    (F, N, 3), scene frame, from local rotations (F, N, 3, 3) and the root's translation (F, 3).

    The transforms [σ R | t] are composed by pointer jumping (each round composes every node with
    its current ancestor, then doubles the step: ⌈log₂(depth + 1)⌉ batched 4×4 products), the
    world rotation is the linear part over the world scale."""
    f, n = local_rot.shape[0], rig.n_nodes
    m = np.zeros((f, n + 1, 4, 4))
    m[:, :n, :3, :3] = local_rot * rig.bind_s[:, None, None]
    m[:, :n, :3, 3] = rig.bind_t
    m[:, rig.root, :3, 3] = root_t
    m[:, :, 3, 3] = 1.0
    m[:, n, :3, :3] = np.eye(3)                                  # index n: the scene, an identity ancestor
    for anc in rig.jumps:
        m[:, :n] = m[:, anc] @ m[:, :n]
    return m[:, :n, :3, :3] / rig.world_s[:, None, None], m[:, :n, :3, 3]


def to_world(rig: NodeRig, node: int, rot_s: np.ndarray, pos_s: np.ndarray, point_bind: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """Where a point fixed to `node` is, and the rotation of the joint driving it, in OUR world:
    `rot_s` (F, 3, 3), `pos_s` (F, 3) the node's scene-frame world pose; `point_bind` (3,) the
    point's bind position in our world. Returns (F, 3, 3) Aᵀ R_w K_nᵀ and (F, 3) positions."""
    a = rig.axes
    u = rig.bind_world_r[node].T @ (a @ point_bind + rig.origin - rig.bind_world_p[node]) / rig.world_s[node]
    p_s = pos_s + rig.world_s[node] * np.einsum("fij,j->fi", rot_s, u)
    return a.T @ rot_s @ rig.k_corr[node].T, (p_s - rig.origin) @ a
