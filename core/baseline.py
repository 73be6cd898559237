"""The IK-only baseline: the contrast the method is built on (METHOD.md, "The problem").

No blending: the whole upper body is one kinematic tree solved by damped least squares (the same
SR-inverse) toward the hand targets — horizontal pelvis translation, three spine joints and both 7-DoF
arms, legs rigid under the pelvis. This is what "driving the whole body with IK from the tool" does: the
trunk bends and the pelvis slides wherever the hands pull it, so the person looks dragged.

Each frame starts from the rest pose (batched over all frames at once, so no frame depends on the
previous one), iterating Δx = W⁻¹Jᵀ(J W⁻¹ Jᵀ + λI)⁻¹ e with the pelvis translation weighted as
costly, so the trunk bends before the body slides.
"""

from __future__ import annotations

import numpy as np

from .animator import SIDE_PREFIX, BodyPose, arm_chains, rotation_angle
from .arm import arm_jacobian, segment_rotations
from .grip import hand_pose, tool_point
from .profile import ToolProfile
from .rotations import cross, quat_from_rotvec, quat_to_matrix, rotation_log
from .skeleton import forward_kinematics, rest_local_rotations

SPINE = ("spine1", "spine2", "spine3")


class IKOnlyAnimator:
    """Whole-upper-body damped least-squares IK to the grips, no posture blending."""

    def __init__(self, profile: ToolProfile, *, iterations: int = 60, damping: float = 1e-3,
                 root_cost: float = 6.0) -> None:
        self.profile = profile
        self.skel = profile.skeleton
        self.chains = arm_chains(self.skel)
        self.iterations = iterations
        self.damping = damping
        n_arm = 7 * len(profile.hands)
        self.inv_w = np.concatenate([np.full(3, 1.0 / root_cost), np.ones(3 * len(SPINE) + n_arm)])
        skel = self.skel
        self._spine_idx = skel.indices(SPINE)
        self._arm_idx = {s: skel.indices([SIDE_PREFIX[s] + j for j in ("shoulder", "elbow", "wrist")]) for s in profile.hands}
        self._hand_idx = skel.indices([SIDE_PREFIX[s] + "hand" for s in profile.hands])
        self._clav_idx = {s: skel.index(SIDE_PREFIX[s] + "clavicle") for s in profile.hands}

    def reset(self) -> None:
        """Stateless: every frame starts from the rest pose."""

    def animate(self, tool_pos, tool_quat, t, *, valid=None, gripping=None) -> BodyPose:
        prof, skel = self.profile, self.skel
        tool_pos = np.atleast_2d(np.asarray(tool_pos, dtype=float))
        tool_quat = np.atleast_2d(np.asarray(tool_quat, dtype=float))
        if prof.workspace is not None:
            tool_pos = prof.workspace.tool_positions(tool_pos, tool_quat)
        n = tool_pos.shape[0]
        # a sliding grip's hand at its position: the slide is a posture output, and no map runs here
        targets = {s: hand_pose(tool_pos, tool_quat, prof.grips[s]) for s in prof.hands}
        t_pos = np.stack([targets[s][0] for s in prof.hands], 1)
        t_rot = quat_to_matrix(np.stack([targets[s][1] for s in prof.hands], 1))

        state = self.rest_state(n)
        for _ in range(self.iterations):
            pos, rot, local = self.pose(state)
            p_h, r_h = pos[:, self._hand_idx], rot[:, self._hand_idx]
            err = np.concatenate([t_pos - p_h, rotation_log(t_rot @ np.swapaxes(r_h, -1, -2))], axis=-1)
            jac = self.jacobian(state, pos, rot)                                # (N, 6H, D)
            jw = jac * self.inv_w
            a = jw @ np.swapaxes(jac, -1, -2) + self.damping * np.eye(jac.shape[1])
            dx = (jw.swapaxes(-1, -2) @ np.linalg.solve(a, err.reshape(n, -1)[..., None]))[..., 0]
            state = self.step(state, dx, rot)
        pos, rot, local = self.pose(state)

        pose = BodyPose(skel, pos, rot, local, tool_pos, tool_quat,
                        tool_point(tool_pos, tool_quat, prof.tool.contact),
                        np.ones(n, bool) if valid is None else np.asarray(valid, bool))
        for k, s in enumerate(prof.hands):
            pose.hand_targets[s] = (t_pos[:, k], t_rot[:, k])
            pose.arm_q[s] = state[2][s]
            pose.hand_pos_err[s] = np.linalg.norm(pos[:, self._hand_idx[k]] - t_pos[:, k], axis=-1)
            pose.hand_rot_err[s] = rotation_angle(rot[:, self._hand_idx[k]], t_rot[:, k])
            pose.reachable[s] = pose.hand_pos_err[s] < 1e-3
            pose.ik_weight[s] = np.ones(n)
        return pose

    # The solver's state: (pelvis position (N, 3), local rotations (N, J, 3, 3), arm angles {side: (N, 7)}).
    def rest_state(self, n: int):
        skel = self.skel
        return (np.broadcast_to(skel.offsets[0], (n, 3)).copy(), rest_local_rotations(skel, n),
                {s: np.zeros((n, 7)) for s in self.profile.hands})

    def pose(self, state):
        """FK of a state: world positions, world rotations and the local rotations used."""
        root, local, q = state
        local = local.copy()
        for s, arm in q.items():
            i_sh, i_el, i_wr = self._arm_idx[s]
            local[:, i_sh], local[:, i_el], local[:, i_wr] = segment_rotations(self.chains[s], arm)
        pos, rot = forward_kinematics(self.skel, root, local)
        return pos, rot, local

    def step(self, state, dx, rot):
        """Apply an increment: pelvis x, y; spine world-frame rotation vectors; arm angles (clipped)."""
        root, local, q = state
        root = root.copy()
        root[:, :2] += dx[:, :2]
        local = local.copy()
        for k, j in enumerate(self._spine_idx):
            delta = quat_to_matrix(quat_from_rotvec(dx[:, 3 + 3 * k: 6 + 3 * k]))
            r_par = rot[:, self.skel.parents[j]]
            local[:, j] = np.swapaxes(r_par, -1, -2) @ delta @ r_par @ local[:, j]
        off = 3 + 3 * len(SPINE)
        q = {s: np.clip(q[s] + dx[:, off + 7 * k: off + 7 * k + 7], self.chains[s].lower, self.chains[s].upper)
             for k, s in enumerate(self.profile.hands)}
        return root, local, q

    def jacobian(self, state, pos, rot):
        """(N, 6H, D) — rows: each hand's (linear, angular) velocity in the world; columns: pelvis
        x, y, z (z held: its column is zero), spine world-frame rotation vectors, each arm's 7
        joints: J_v = ω × (p_hand − p_joint), J_ω = ω for a rotation, J_v = I for the pelvis."""
        q = state[2]
        spine_idx, clav_idx = self._spine_idx, self._clav_idx
        p_h = pos[:, self._hand_idx]
        n, hands = pos.shape[0], self.profile.hands
        cols = 3 + 3 * len(spine_idx) + 7 * len(hands)  # pelvis z stays: its column is zero
        jac = np.zeros((n, 6 * len(hands), cols))
        eye = np.eye(3)
        for k, s in enumerate(hands):
            r0 = 6 * k
            jac[:, r0:r0 + 2, 0:2] = eye[:2, :2]
            for m, j in enumerate(spine_idx):
                lever = p_h[:, k] - pos[:, j]
                c = 3 + 3 * m
                jac[:, r0:r0 + 3, c:c + 3] = cross(eye[None], lever[:, None, :]).swapaxes(-1, -2)
                jac[:, r0 + 3:r0 + 6, c:c + 3] = eye
            r_c = rot[:, clav_idx[s]]
            ja = arm_jacobian(self.chains[s], q[s])
            c = 3 + 3 * len(spine_idx) + 7 * k
            jac[:, r0:r0 + 3, c:c + 7] = r_c @ ja[:, :3]
            jac[:, r0 + 3:r0 + 6, c:c + 7] = r_c @ ja[:, 3:]
        return jac
