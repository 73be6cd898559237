"""The method, composed: tool pose in, natural whole-body pose out (METHOD.md S101–S107).

Per frame, in one fixed order: grip offsets → hand targets → blend parameters → posture map →
critically damped posture smoothing → upper/lower blend of the base clips → planted feet →
trunk FK → SR-inverse arm IK from the trunk-placed shoulders → FK of the rest.

`Animator` keeps the little state the method needs between calls (posture smoothing, the arms'
previous solutions for warm starts, the hands' IK weights); `animate` takes one frame or a batch.
The per-frame path is written for numpy's per-call overhead: rotations stay matrices, quaternions
of the result are computed only when read.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Mapping

import numpy as np

from .arm import ArmChain, arm_chain, segment_rotations
from .arm_ik import solve_arm_ik
from .blend import ClipBlend, TrunkBlend, blend_ratio, critically_damped, upper_body_weights
from .blend_params import blend_parameters, blend_points
from .legs import LegSolver
from .profile import ToolProfile
from .rotations import axis_rotation, matrix_to_quat, quat_to_matrix
from .skeleton import Skeleton, chain_levels, forward_kinematics

SIDE_PREFIX = {"left": "l_", "right": "r_"}


def rotation_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (rad) of the rotation between matrices a and b (…, 3, 3): acos((tr(aᵀb) − 1)/2)."""
    tr = np.sum(a * b, axis=(-2, -1))
    return np.arccos(np.clip(0.5 * (tr - 1.0), -1.0, 1.0))


@dataclass
class BodyPose:
    """A batch of N animated frames: every joint's world pose plus what produced it."""

    skeleton: Skeleton
    positions: np.ndarray                 # (N, J, 3) world
    world_matrices: np.ndarray            # (N, J, 3, 3) world
    local_matrices: np.ndarray            # (N, J, 3, 3) in the parent's frame
    tool_pos: np.ndarray                  # (N, 3)
    tool_quat: np.ndarray                 # (N, 4)
    contact: np.ndarray                   # (N, 3) the tool's contact point
    valid: np.ndarray                     # (N,) the tool sample was valid (else held)
    blend: dict[str, np.ndarray] = field(default_factory=dict)
    posture: dict[str, np.ndarray] = field(default_factory=dict)
    hand_targets: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # (N,3), (N,3,3)
    arm_q: dict[str, np.ndarray] = field(default_factory=dict)            # (N, 7) per side
    hand_pos_err: dict[str, np.ndarray] = field(default_factory=dict)     # (N,) m
    hand_rot_err: dict[str, np.ndarray] = field(default_factory=dict)     # (N,) rad
    reachable: dict[str, np.ndarray] = field(default_factory=dict)        # (N,) bool
    ik_weight: dict[str, np.ndarray] = field(default_factory=dict)        # (N,)

    @cached_property
    def rotations(self) -> np.ndarray:
        """World rotations (N, J, 4), x y z w."""
        return matrix_to_quat(self.world_matrices)

    @cached_property
    def local_rotations(self) -> np.ndarray:
        """Local rotations (N, J, 4), x y z w."""
        return matrix_to_quat(self.local_matrices)

    def position(self, joint: str) -> np.ndarray:
        return self.positions[:, self.skeleton.index(joint)]

    def rotation(self, joint: str) -> np.ndarray:
        """World quaternion (N, 4) of a joint."""
        return matrix_to_quat(self.world_matrices[:, self.skeleton.index(joint)])

    def hand_target_quat(self, side: str) -> np.ndarray:
        return matrix_to_quat(self.hand_targets[side][1])

    def __len__(self) -> int:
        return self.positions.shape[0]


def arm_chains(skel: Skeleton) -> dict[str, ArmChain]:
    """The skeleton's two arms as IK chains (lengths from its bones)."""
    return {
        side: arm_chain(side, skel.length(p + "elbow"), skel.length(p + "wrist"), skel.length(p + "hand"))
        for side, p in SIDE_PREFIX.items()
    }


class HandTargets:
    """Grip offsets of a profile as arrays: tool pose (N, 3), (N, 3, 3) → every hand at once."""

    def __init__(self, profile: ToolProfile) -> None:
        skel = profile.skeleton
        self.sides = profile.hands
        self.grip_pos = np.stack([profile.grips[s].position for s in self.sides])          # (H, 3)
        self.grip_rot = quat_to_matrix(np.stack([profile.grips[s].rotation for s in self.sides]))
        # The wrist centre sits `hand` along the hand frame's +z from the grip point.
        self.hand_len = np.array([skel.length(SIDE_PREFIX[s] + "hand") for s in self.sides])[:, None]
        self.contact = profile.tool.contact

    def __call__(self, tool_pos: np.ndarray, tool_rot: np.ndarray):
        hands = tool_pos[:, None] + np.einsum("nij,hj->nhi", tool_rot, self.grip_pos)
        rots = tool_rot[:, None] @ self.grip_rot
        wrists = hands + self.hand_len * rots[..., :, 2]
        contact = tool_pos + tool_rot @ self.contact
        return hands, rots, wrists, contact


class Animator:
    """Blend + arm IK for one tool profile."""

    def __init__(self, profile: ToolProfile, *, ik_weight_halflife: float = 0.08,
                 tol_pos: float = 1e-4, tol_rot: float = np.radians(0.1),
                 swivel_step: float = np.radians(4.0), swivel_return_halflife: float = 0.5) -> None:
        self.profile = profile
        self.skel = skel = profile.skeleton
        self.chains = arm_chains(skel)
        self.targets = HandTargets(profile)
        self.legs = LegSolver(skel)
        self.trunk = TrunkBlend(ClipBlend(profile.poses[profile.upper.pose_min], profile.poses[profile.upper.pose_max]),
                                ClipBlend(profile.poses[profile.lower.pose_min], profile.poses[profile.lower.pose_max]),
                                upper_body_weights(skel, {"spine1": profile.lumbar_upper_weight}))
        self.rest_pelvis = skel.offsets[0].copy()
        self.foot_rot = np.stack([axis_rotation(np.array([0, 0, 1.0]), y) for y in profile.foot_yaw])
        self.feet_mid = np.array([*profile.ankles[:, :2].mean(axis=0), 0.0])
        self.ik_weight_halflife = ik_weight_halflife
        self.tol_pos, self.tol_rot = tol_pos, tol_rot
        self.swivel_step, self.swivel_return_halflife = swivel_step, swivel_return_halflife
        self.warm_window = 120
        self._shoulder_levels = chain_levels(skel, ["l_shoulder", "r_shoulder"])
        self._arm_idx = {s: skel.indices([p + "shoulder", p + "elbow", p + "wrist"]) for s, p in SIDE_PREFIX.items()}
        self._clav_idx = {s: skel.index(p + "clavicle") for s, p in SIDE_PREFIX.items()}
        self._hand_idx = skel.indices([SIDE_PREFIX[s] + "hand" for s in profile.hands])
        self.reset()

    def reset(self) -> None:
        """Forget the previous frame (smoothing, warm starts, last valid tool pose)."""
        self._smooth_state: tuple[np.ndarray, np.ndarray] | None = None
        self._q_prev: dict[str, np.ndarray] = {}
        self._swivel_prev: dict[str, float] = {}
        self._weights: dict[str, float] = {s: 1.0 for s in self.profile.hands}
        self._last_tool: tuple[np.ndarray, np.ndarray] | None = None
        self._last_t: float | None = None

    def _hold_invalid(self, pos, quat, valid):
        """Forward-fill invalid samples with the last valid pose (the avatar holds)."""
        if valid.all():
            self._last_tool = (pos[-1].copy(), quat[-1].copy())
            return pos, quat
        pos, quat = pos.copy(), quat.copy()
        last = self._last_tool
        for i in range(len(valid)):
            if valid[i]:
                last = (pos[i].copy(), quat[i].copy())
            elif last is not None:
                pos[i], quat[i] = last
        self._last_tool = last
        return pos, quat

    def animate(self, tool_pos, tool_quat, t, *, valid=None,
                gripping: Mapping[str, np.ndarray] | None = None) -> BodyPose:
        """Animate N frames of tool poses (N, 3), (N, 4) at times t (N,) seconds.

        `valid` (N,) marks samples to trust (others hold the last valid pose); `gripping`
        (side → (N,) bool) says which hands hold the tool — a hand that lets go eases its IK
        weight to 0 (back to the base pose's arm) and eases back in when it grips again.
        """
        prof, skel = self.profile, self.skel
        tool_pos = np.atleast_2d(np.asarray(tool_pos, dtype=float))
        tool_quat = np.atleast_2d(np.asarray(tool_quat, dtype=float))
        t = np.atleast_1d(np.asarray(t, dtype=float))
        n = t.shape[0]
        valid = np.ones(n, bool) if valid is None else np.asarray(valid, bool)
        tool_pos, tool_quat = self._hold_invalid(tool_pos, tool_quat, valid)
        dt = np.diff(t, prepend=t[0] if self._last_t is None else self._last_t)
        self._last_t = float(t[-1])

        # S102: hand targets from the grips.
        hands, hand_rot, wrists, contact = self.targets(tool_pos, quat_to_matrix(tool_quat))

        # S104: blend parameters → posture parameters, smoothed over time.
        points = blend_points(wrists, hands, contact, tool_pos)
        blend = blend_parameters(prof.blend, points, self.feet_mid, prof.work_target)
        raw = prof.posture(blend)
        names = list(raw)
        stacked = np.stack([np.broadcast_to(raw[k], (n,)) for k in names], axis=-1)
        x0, v0 = self._smooth_state if self._smooth_state is not None else (None, None)
        smooth, x, v = critically_damped(stacked, dt, prof.smoothing_halflife, x0, v0)
        self._smooth_state = (x, v)
        posture = {k: smooth[:, i] for i, k in enumerate(names)}

        # S105: blend each half between its extremes, join at the lumbar spine, plant the feet.
        u, lo = prof.upper, prof.lower
        root_off, quats = self.trunk(blend_ratio(posture[u.param], u.p_min, u.p_max),
                                     blend_ratio(posture[lo.param], lo.p_min, lo.p_max), t)
        local = quat_to_matrix(quats)
        root = self.legs.plant(self.rest_pelvis + root_off, local, np.broadcast_to(prof.ankles, (n, 2, 3)),
                               np.broadcast_to(self.foot_rot, (n, 2, 3, 3)))
        pos, rot = forward_kinematics(skel, root, local, self._shoulder_levels if n > 32 else None)

        # S106: arm IK from the trunk-placed shoulders, in each clavicle's frame; then the rest.
        pose = BodyPose(skel, pos, rot, local, tool_pos, tool_quat, contact, valid, blend, posture)
        for h, side in enumerate(prof.hands):
            pose.hand_targets[side] = (hands[:, h], hand_rot[:, h])
            self._solve_arm(side, pose, hands[:, h], hand_rot[:, h], gripping, dt)
        pos, rot = forward_kinematics(skel, root, local)
        pose.positions, pose.world_matrices = pos, rot
        err_p = np.sqrt(np.sum((pos[:, self._hand_idx] - hands) ** 2, axis=-1))
        err_r = rotation_angle(rot[:, self._hand_idx], hand_rot)
        for h, side in enumerate(prof.hands):
            pose.hand_pos_err[side], pose.hand_rot_err[side] = err_p[:, h], err_r[:, h]
        return pose

    def _ik_weights(self, side: str, gripping, n: int, dt: np.ndarray) -> np.ndarray:
        """Per-frame IK weight of a hand: eases (exponentially) toward 1 while gripping, 0 if not."""
        goal = np.ones(n) if gripping is None or side not in gripping else np.asarray(gripping[side], float)
        cur = self._weights.get(side, 1.0)
        if self.ik_weight_halflife <= 0.0 or (cur == 1.0 and goal.min() == 1.0):
            self._weights[side] = float(goal[-1])
            return goal
        k = 1.0 - np.exp(-np.log(2.0) * dt / self.ik_weight_halflife)
        w = np.empty(n)
        for i, (g, ki) in enumerate(zip(goal.tolist(), k.tolist())):
            cur += (g - cur) * ki
            w[i] = cur
        self._weights[side] = cur
        return w

    def _solve_arm(self, side, pose: BodyPose, hand_pos, hand_rot, gripping, dt) -> None:
        chain = self.chains[side]
        i_sh, i_el, i_wr = self._arm_idx[side]
        pos, rot, local = pose.positions, pose.world_matrices, pose.local_matrices
        r_clav_t = np.swapaxes(rot[:, self._clav_idx[side]], -1, -2)
        p_local = (r_clav_t @ (hand_pos - pos[:, i_sh])[..., None])[..., 0]
        r_local = r_clav_t @ hand_rot
        q, reachable = self._continuous_ik(side, chain, p_local, r_local, dt)
        w = self._ik_weights(side, gripping, q.shape[0], dt)
        if w.min() < 1.0:
            q = q * w[:, None]
        local[:, i_sh], local[:, i_el], local[:, i_wr] = segment_rotations(chain, q)
        pose.arm_q[side] = q
        pose.reachable[side] = reachable
        pose.ik_weight[side] = w

    def _continuous_ik(self, side, chain, p_local, r_local, dt):
        """Arm IK over N frames that behaves as a warm-started 60 Hz loop, at batch speed.

        Every frame is first solved cold (batched). Walking forward, a frame keeps its cold answer
        when that continues the previous frame's (same shoulder branch, swivel within
        `swivel_step`). Where it would not — the elbow would jump to another feasible swivel —
        the frames ahead are solved in one batch seeded with the previous swivel, eased toward the
        natural elbow (swivel 0) with half-life `swivel_return_halflife`, and kept while they
        continue; a frame neither answer continues is solved warm on its own. So elbows never
        flip between neighbouring frames, yet return to the natural elbow when the hand allows.
        One frame (live) is always solved warm from the previous one.
        """
        tol = dict(tol_pos=self.tol_pos, tol_rot=self.tol_rot)
        prev_q, prev_s = self._q_prev.get(side), self._swivel_prev.get(side)
        n = p_local.shape[0]
        keep = np.exp(-np.log(2.0) * dt / self.swivel_return_halflife)
        if n == 1 and prev_q is not None:
            res = solve_arm_ik(chain, p_local, r_local, q_seed=prev_q[None],
                               swivel_seed=np.array([prev_s * keep[0]]), **tol)
            q, swivel, reachable = res.q, res.swivel, res.reachable
        else:
            cold = solve_arm_ik(chain, p_local, r_local, **tol)
            q, swivel, reachable = cold.q.copy(), cold.swivel.copy(), cold.reachable.copy()
            cold_sw, cold_c2 = cold.swivel.tolist(), np.cos(cold.q[:, 1]).tolist()
            i = 0
            while i < n:
                if prev_q is None or self._continues(cold_sw[i], cold_c2[i], prev_s * keep[i], prev_q):
                    prev_q, prev_s = cold.q[i], cold_sw[i]
                    i += 1
                    continue
                # The elbow would jump here: follow the previous swivel over a window ahead.
                end = min(n, i + self.warm_window)
                seeds = prev_s * np.cumprod(keep[i:end])
                warm = solve_arm_ik(chain, p_local[i:end], r_local[i:end], q_seed=np.broadcast_to(prev_q, (end - i, 7)),
                                    swivel_seed=seeds, **tol)
                w_sw, w_c2 = warm.swivel.tolist(), np.cos(warm.q[:, 1]).tolist()
                k = i
                while k < end and not (k > i and self._continues(cold_sw[k], cold_c2[k], prev_s * keep[k], prev_q)):
                    if self._continues(w_sw[k - i], w_c2[k - i], prev_s * keep[k], prev_q):
                        m = k - i
                        q[k], swivel[k], reachable[k] = warm.q[m], warm.swivel[m], warm.reachable[m]
                    else:
                        r = solve_arm_ik(chain, p_local[k:k + 1], r_local[k:k + 1], q_seed=prev_q[None],
                                         swivel_seed=np.array([prev_s * keep[k]]), **tol)
                        q[k], swivel[k], reachable[k] = r.q[0], r.swivel[0], r.reachable[0]
                    prev_q, prev_s = q[k], float(swivel[k])
                    k += 1
                i = k
        self._q_prev[side], self._swivel_prev[side] = q[-1].copy(), float(swivel[-1])
        return q, reachable

    def _continues(self, swivel: float, cos_q2: float, pref: float, prev_q: np.ndarray) -> bool:
        """Whether an answer continues the previous frame's: same shoulder branch, swivel close."""
        return cos_q2 * np.cos(prev_q[1]) > 0.0 and abs(_wrap(swivel - pref)) < self.swivel_step


def _wrap(a: float) -> float:
    """Angle wrapped to (−π, π]."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi
