"""The method, composed: tool pose in, natural whole-body pose out (METHOD.md S101–S107).

Per frame, in one fixed order: grip offsets → hand targets → blend parameters → posture map →
critically damped posture smoothing → sliding grips' hands moved along the handle → upper/lower
blend of the base clips → planted feet → trunk FK → SR-inverse arm IK from the trunk-placed
shoulders → FK of the rest.

`Animator` keeps the little state the method needs between calls (posture smoothing, the arms'
previous solutions for warm starts, the hands' IK weights); `animate` takes one frame or a batch.
Both run the same component formulas (core.rotations' `c_*` functions): one frame on Python floats
(core.animator_one), a batch on (N,) arrays, with the arms solved by core.arm_continuity.
"""

from __future__ import annotations

from itertools import chain
from typing import Mapping

import numpy as np

from .animator_one import OneFrame
from .arm_continuity import Continuity, continuous_arm_ik
from .arm_swivel import _geom
from .balance import sole_offsets
from .blend import ClipBlend, TrunkBlend, blend_ratio, critically_damped, upper_body_weights
from .blend_params import blend_parameter_components
from .body_pose import BodyPose, rotation_angle
from .hand_targets import SIDE_PREFIX, HandTargets, _comps, arm_chains
from .legs import LegSolver
from .motions import motion
from .pivot import FootPivot
from .posture_offsets import PostureOffsets
from .profile import ToolProfile
from .stepping import Stepper
from .rotations import ArrayOps, FloatOps, axis_rotation, c_axes_rotations, c_matmul, c_matvec, c_quat_to_matrix, c_tmatmul, c_tmatvec
from .skeleton import rest_local_rotations

__all__ = ["Animator", "BodyPose", "HandTargets", "SIDE_PREFIX", "arm_chains", "rotation_angle"]

_IDENT = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def _columns(comps, n: int) -> np.ndarray:
    """(n, len(comps)): column i is component i, an (n,) array or a float (one strided write each,
    half the cost of broadcasting and stacking them)."""
    out = np.empty((n, len(comps)))
    for i, c in enumerate(comps):
        out[:, i] = c
    return out



class Animator(OneFrame):
    """Blend + arm IK for one tool profile."""

    def __init__(self, profile: ToolProfile, *, ik_weight_halflife: float = 0.08,
                 tol_pos: float = 1e-4, tol_rot: float = np.radians(0.1),
                 swivel_step: float = np.radians(4.0), swivel_return_halflife: float = 0.5,
                 swivel_smoothing_halflife: float = 0.12) -> None:
        self.profile = profile
        self.skel = skel = profile.skeleton
        self.chains = arm_chains(skel)
        self._geoms = {s: _geom(c, 0.01) for s, c in self.chains.items()}     # the live ease's swivels
        self.targets = HandTargets(profile)
        # the vocabulary's names the map drives, except a half's blend parameter (the rag's
        # side_bend blends its base poses, as before the vocabulary)
        self.offsets = PostureOffsets(skel, set(profile.posture.outputs) - {profile.upper.param, profile.lower.param},
                                      profile.posture_weights,
                                      (1.0, 1.0, 1.0) if profile.workspace is None else profile.workspace.scale)
        # a profile that turns the pelvis shares the turn between the hips' and ankles' ranges
        self.legs = LegSolver(skel, knee_follows_foot=0.5 if "pelvis_yaw" in self.offsets.names else 0.0)
        self._hip_off = tuple(tuple(o) for o in skel.offsets[self.legs.hip].tolist())
        self.stepper = None if profile.stepping is None else Stepper(
            profile.stepping, profile.ankles.tolist(), (skel.offsets[0] + skel.offsets[self.legs.hip].mean(axis=0)).tolist(),
            self.legs.reach, skel.foot_length)
        self.pivot = None if profile.pivot is None else FootPivot(
            profile.pivot, profile.foot_yaw.tolist(), sole_offsets(skel.foot_length, skel.ankle_height)[1])
        self.trunk = TrunkBlend(ClipBlend(profile.poses[profile.upper.pose_min], profile.poses[profile.upper.pose_max]),
                                ClipBlend(profile.poses[profile.lower.pose_min], profile.poses[profile.lower.pose_max]),
                                upper_body_weights(skel, {"spine1": profile.lumbar_upper_weight}))
        self.rest_pelvis = skel.offsets[0].copy()
        self.foot_rot = np.stack([axis_rotation(np.array([0, 0, 1.0]), y) for y in profile.foot_yaw])
        self.feet_mid = np.array([*profile.ankles[:, :2].mean(axis=0), 0.0])
        self.ik_weight_halflife = ik_weight_halflife
        self.tol_pos, self.tol_rot = tol_pos, tol_rot
        self.swivel_return_halflife = swivel_return_halflife
        self.swivel_smoothing_halflife = swivel_smoothing_halflife
        self.continuity = Continuity(swivel_step=swivel_step, swivel_return_halflife=swivel_return_halflife,
                                     tol_pos=tol_pos, tol_rot=tol_rot)
        self._arm_idx = {s: skel.indices([p + "shoulder", p + "elbow", p + "wrist"]) for s, p in SIDE_PREFIX.items()}
        self._arm_idx_l = {s: i.tolist() for s, i in self._arm_idx.items()}
        self._leg_idx = [(int(h), int(k), int(a)) for h, k, a in zip(self.legs.hip, self.legs.knee, self.legs.ankle)]
        self._clav_idx = {s: skel.index(p + "clavicle") for s, p in SIDE_PREFIX.items()}
        self._hand_idx = skel.indices([SIDE_PREFIX[s] + "hand" for s in profile.hands])
        self._hand_idx_l = self._hand_idx.tolist()
        # Constants of the one-frame path as floats.
        self._ankles = tuple(tuple(a) for a in profile.ankles.tolist())
        self._foot_rot = tuple(tuple(m.reshape(-1).tolist()) for m in self.foot_rot)
        self._feet_mid_t = tuple(self.feet_mid.tolist())
        self._target_t = tuple(np.asarray(profile.work_target, dtype=float).tolist())
        self._rest_pelvis_t = tuple(self.rest_pelvis.tolist())
        self._offsets = [tuple(o) for o in skel.offsets.tolist()]
        self._parents = skel.parents.tolist()
        self._nj = len(self._parents)
        # the shoulders' ancestors, parents first (the pelvis's pose is set apart)
        self._pre_chain = sorted({j for s in SIDE_PREFIX for j in self._ancestors(self._clav_idx[s])} - {0})
        self._layouts = {}       # the one frame's record layouts (core.body_pose.FrameLayout) by length
        self.rest_tool = self._rest_tool()
        self._arm_axes = {s: [(int(np.flatnonzero(a)[0]), float(a[np.flatnonzero(a)[0]])) for a in c.axes]
                          for s, c in self.chains.items()}
        self._sides = tuple(profile.hands)
        # Frames whose posture map gave a non-finite value (the trunk then holds its last posture),
        # and the latest such value with the blend parameters that gave it, for the status line.
        self.posture_faults = 0
        self.posture_fault: str | None = None
        self.reset()

    def _rest_tool(self) -> tuple[list, list]:
        """The tool pose held before any valid sample: the profile's first built-in motion at t = 0,
        else the tool level at the work target."""
        if self.profile.motions:
            pos, quat = motion(self.profile.motions[0])(np.zeros(1))
            if self.profile.workspace is not None:
                pos = self.profile.workspace.tool_positions(pos, quat)
            return pos[0].tolist(), quat[0].tolist()
        return np.asarray(self.profile.work_target, dtype=float).tolist(), [0.0, 0.0, 0.0, 1.0]

    def _ancestors(self, j: int) -> list[int]:
        out = []
        while j >= 0:
            out.append(j)
            j = self._parents[j]
        return out

    def reset(self) -> None:
        """Forget the previous frame (smoothing, warm starts, last valid tool pose)."""
        self._smooth_state: tuple[np.ndarray, np.ndarray] | None = None
        self._q_prev: dict[str, np.ndarray] = {}
        self._swivel_prev: dict[str, float] = {}
        self._swivel_f: dict[str, tuple[float, float]] = {}   # live swivel spring: (swivel, rate)
        self._target_prev: dict[str, tuple] = {}     # the previous frame's hand target (shoulder frame): p, R, met
        self._weights: dict[str, float] = {s: 1.0 for s in self.profile.hands}
        self._last_tool: tuple[np.ndarray, np.ndarray] | None = None
        self._last_t: float | None = None
        self._feet = None if self.stepper is None else self.stepper.start()

    def _hold_invalid(self, pos, quat, valid):
        """Forward-fill invalid samples with the last valid pose (the avatar holds; before any valid
        sample it holds `rest_tool`)."""
        if valid.all():
            self._last_tool = (pos[-1].copy(), quat[-1].copy())
            return pos, quat
        pos, quat = pos.copy(), quat.copy()
        last = self._last_tool or tuple(np.array(v) for v in self.rest_tool)
        for i in range(len(valid)):
            if valid[i]:
                last = (pos[i].copy(), quat[i].copy())
            else:
                pos[i], quat[i] = last
        self._last_tool = last
        return pos, quat

    def animate(self, tool_pos, tool_quat, t, *, valid=None,
                gripping: Mapping[str, np.ndarray] | None = None) -> BodyPose:
        """Animate N frames of tool poses (N, 3), (N, 4) at times t (N,) seconds.

        `valid` (N,) marks samples to trust (others hold the last valid pose; so do samples with a
        NaN or infinite component or a zero quaternion; quaternions are normalised); `gripping`
        (side → (N,) bool) says which hands hold the tool — a hand that lets go eases its IK
        weight to 0 (back to the base pose's arm) and eases back in when it grips again.
        One frame (a pose (3) or (1, 3), as live) runs on Python floats, where numpy's per-call
        overhead would dominate; a batch runs on (N,) arrays. Both make the same steps.
        """
        tool_pos = np.asarray(tool_pos, dtype=float)
        ws = self.profile.workspace                        # another body's workspace (core/workspace.py)
        if tool_pos.size == 3:
            grip = None if gripping is None else {s: bool(np.asarray(g).reshape(-1)[-1]) for s, g in gripping.items()}
            p1, q1 = tool_pos.ravel().tolist(), np.asarray(tool_quat, dtype=float).ravel().tolist()
            return self._animate_one(p1 if ws is None else ws.tool_position_floats(p1, q1), q1,
                                     np.asarray(t, dtype=float).ravel().tolist()[0],
                                     True if valid is None else bool(np.asarray(valid).reshape(-1)[0]), grip)
        prof, skel, sides = self.profile, self.skel, self._sides
        if ws is not None:
            tool_pos = ws.tool_positions(tool_pos, tool_quat)
        tool_pos = np.atleast_2d(tool_pos)
        tool_quat = np.atleast_2d(np.asarray(tool_quat, dtype=float))
        t = np.atleast_1d(np.asarray(t, dtype=float))
        n = t.shape[0]
        valid = np.ones(n, bool) if valid is None else np.asarray(valid, bool)
        with np.errstate(invalid="ignore", over="ignore"):
            qn = np.sqrt(np.sum(tool_quat * tool_quat, axis=1))
            usable = np.isfinite(tool_pos).all(axis=1) & np.isfinite(qn) & (qn > 1e-6)
        valid = valid & usable               # NaN, inf or a zero quaternion: held like a lost sample
        tool_quat = tool_quat / np.where(usable, qn, 1.0)[:, None]
        tool_pos, tool_quat = self._hold_invalid(tool_pos, tool_quat, valid)
        dt = np.maximum(np.diff(t, prepend=t[0] if self._last_t is None else self._last_t), 0.0)  # time never runs back
        self._last_t = float(t[-1])

        tool_rot = c_quat_to_matrix(*_comps(tool_quat, False))
        hands_c, contact_c, blend = self._blend_parameters(ArrayOps, _comps(tool_pos, False), tool_rot)
        with np.errstate(all="ignore"):   # a non-finite posture is held below and counted, not warned of
            raw = prof.posture(blend)
        names = list(raw)
        stacked = np.stack([np.broadcast_to(raw[k], (n,)) for k in names], axis=-1)
        x0, v0 = self._smooth_state if self._smooth_state is not None else (None, None)
        bad = ~np.isfinite(stacked)
        if bad.any():
            stacked = self._hold_posture(stacked, bad, x0, names, blend)
        smooth, x, v = critically_damped(stacked, dt, prof.smoothing_halflife, x0, v0)
        self._smooth_state = (x, v)
        posture = {k: smooth[:, i] for i, k in enumerate(names)}
        if self.targets.slides:
            hands_c = self.targets.slid(hands_c, tool_rot, posture)
        root, loc, wr, wp = self._trunk(ArrayOps, posture, t, contact_c, dt, hands_c)

        arm_q, reach, ikw = {}, {}, {}
        for side, (hp, hr, _) in zip(sides, hands_c):
            p_local, r_local = self._arm_target(side, hp, hr, wr, wp)
            q, reachable = self._continuous_ik(side, self.chains[side], np.stack(p_local, axis=-1),
                                               np.stack(r_local, axis=-1).reshape(n, 3, 3), dt)
            w = self._ik_weights(side, gripping, n, dt)
            if w.min() < 1.0:
                q = q * w[:, None]
            self._set_arm(ArrayOps, loc, side, _comps(q, False))
            arm_q[side], reach[side], ikw[side] = q, reachable, w

        local = rest_local_rotations(skel, n)
        flat = local.reshape(n, -1)
        for j, m in loc.items():
            for c in range(9):
                flat[:, 9 * j + c] = m[c]
        nj = len(self._parents)
        self._fk(loc, wr, wp, range(nj))
        pos = _columns(list(chain.from_iterable(wp)), n).reshape(n, nj, 3)
        rot = _columns(list(chain.from_iterable(wr)), n).reshape(n, nj, 3, 3)
        hands = np.stack([np.stack(h[0], axis=-1) for h in hands_c], axis=1)
        hand_rot = np.stack([np.stack(h[1], axis=-1) for h in hands_c], axis=1).reshape(n, len(sides), 3, 3)
        pose = BodyPose(skel, pos, rot, local, tool_pos, tool_quat, np.stack(contact_c, axis=-1), valid, blend, posture)
        err_p = np.sqrt(np.sum((pos[:, self._hand_idx] - hands) ** 2, axis=-1))
        err_r = rotation_angle(rot[:, self._hand_idx], hand_rot)
        for h, side in enumerate(sides):
            pose.hand_targets[side] = (hands[:, h], hand_rot[:, h])
            pose.arm_q[side], pose.reachable[side], pose.ik_weight[side] = arm_q[side], reach[side], ikw[side]
            pose.hand_pos_err[side], pose.hand_rot_err[side] = err_p[:, h], err_r[:, h]
        return pose

    def _hold_posture(self, stacked: np.ndarray, bad: np.ndarray, prev, names, blend) -> np.ndarray:
        """Posture (N, K) with each non-finite value replaced by the last finite one of its column
        (from `prev`, the smoothed posture before this batch, else 0), counted in `posture_faults`."""
        out = stacked.copy()
        last = np.zeros(out.shape[1]) if prev is None else np.where(np.isfinite(prev), prev, 0.0)
        for i in range(out.shape[0]):
            row = bad[i]
            out[i, row] = last[row]
            last = out[i]
        i, j = (int(v[0]) for v in np.nonzero(bad))
        at = ", ".join(f"{k} = {float(np.ravel(v)[min(i, np.size(v) - 1)]):.3g}" for k, v in blend.items())
        self.posture_faults += int(bad.any(axis=1).sum())
        self.posture_fault = f"posture {names[j]} = {stacked[i, j]} at {at}"
        return out

    def posture_note(self) -> str | None:
        """One line for a status or a report when frames held their posture, else None."""
        if not self.posture_faults:
            return None
        return (f"{self.posture_faults} frames held the last posture: the posture map gave "
                f"{self.posture_fault} (check the profile's [posture] for that range)")

    def _blend_parameters(self, xp, tool_pos, tool_rot):
        """S102–S104 on components: each hand's (position, rotation, wrist), the contact point and
        the blend parameters, for the tool at tool_pos (3) with rotation tool_rot (9). The hands are
        at their grips' positions: a slide comes from the posture map these parameters feed."""
        hands_c, contact_c = self.targets.components(tool_pos, tool_rot)
        if len(hands_c) == 1:
            hand_mid, _, wrist_mid = hands_c[0]
        else:
            (a, _, u), (b, _, v) = hands_c
            hand_mid = (0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]), 0.5 * (a[2] + b[2]))
            wrist_mid = (0.5 * (u[0] + v[0]), 0.5 * (u[1] + v[1]), 0.5 * (u[2] + v[2]))
        points = {"wrist_mid": wrist_mid, "hand_mid": hand_mid, "contact": contact_c, "tool": tool_pos}
        blend = blend_parameter_components(xp, self.profile.blend, points, self._feet_mid_t, self._target_t)
        return hands_c, contact_c, blend

    def _trunk(self, xp, posture: dict, t, contact, dt, hands=()):
        """S105 on components: each half blended between its extremes, joined at the lumbar spine,
        the vocabulary's offsets applied (core.posture_offsets), the feet planted or stepping
        (core.stepping, frame by frame over the time steps `dt`); then FK of the
        shoulders' ancestors and the head turned toward the `contact` point where the profile asks.
        Returns the (lowered) pelvis position, the local rotations set so far {joint: (9)} (others
        are the identity) and the world rotations (9) and positions (3) by joint (lists, None where
        not known yet), known for every ancestor of a shoulder."""
        u, lo = self.profile.upper, self.profile.lower
        ru = 0.0 if u.param is None else blend_ratio(posture[u.param], u.p_min, u.p_max)
        rl = 0.0 if lo.param is None else blend_ratio(posture[lo.param], lo.p_min, lo.p_max)
        root_off, loc = self.trunk.local_matrices(xp, ru, rl, t)
        rp = self._rest_pelvis_t
        root = (rp[0] + root_off[0], rp[1] + root_off[1], rp[2] + root_off[2])
        knees = None
        if self.offsets:
            root, pelvis_r = self.offsets.trunk(xp, posture, root, loc)
            knees = self.offsets.knees(posture)
        else:
            pelvis_r = loc.get(0, _IDENT)
        ankles = self._ankles
        if self.stepper is not None:
            root, ankles = self._step(xp, root, pelvis_r, dt, hands)
        feet, shares = self._foot_rot, None
        if self.pivot is not None:
            ankles, feet, shares = self.pivot.feet(xp, pelvis_r, ankles, feet, self.legs.knee_follows_foot)
        root, legs = self.legs.plant_components(xp, root, pelvis_r, ankles, feet, knees, shares)
        wr, wp = [None] * self._nj, [None] * self._nj
        wr[0], wp[0] = pelvis_r, root
        for joints, (rots, worlds, places) in zip(self._leg_idx, legs):
            for j, r, w, p in zip(joints, rots, worlds, places):
                loc[j], wr[j], wp[j] = r, w, p
        self._fk(loc, wr, wp, self._pre_chain)
        if self.offsets.head:
            chest = self.offsets.spine[-1]
            self.offsets.head_turn(xp, posture, wr[chest], wp[chest], contact, loc)
        return root, loc, wr, wp

    def _step(self, xp, root, pelvis_r, dt, hands):
        """The feet for the hips where the posture puts them (core.stepping), and the pelvis moved
        by the step's weight shift: one frame on floats, a batch frame by frame (the steps are a
        causal state machine; its state carries on to the next call)."""
        hips = [(root[0] + o[0], root[1] + o[1], root[2] + o[2]) for o in (c_matvec(pelvis_r, h) for h in self._hip_off)]
        k = 1.0 / len(hands)
        mid = (k * sum(h[0][0] for h in hands), k * sum(h[0][1] for h in hands))
        if xp is FloatOps:
            a, b, (sx, sy), _ = self.stepper.advance(self._feet, hips, dt, mid)
            return (root[0] + sx, root[1] + sy, root[2]), (a, b)
        n = dt.shape[0]
        cols = [np.broadcast_to(np.asarray(c, dtype=float), (n,)).tolist() for h in (*hips, mid) for c in h]
        out = np.empty((n, 8))
        for i, (h, d) in enumerate(zip(zip(*cols), dt.tolist())):
            a, b, shift, _ = self.stepper.advance(self._feet, (h[:3], h[3:6]), d, h[6:])
            out[i] = (*a, *b, *shift)
        ankles = (tuple(out[:, 0:3].T), tuple(out[:, 3:6].T))
        return (root[0] + out[:, 6], root[1] + out[:, 7], root[2]), ankles

    def _arm_target(self, side: str, hp, hr, wr: list, wp: list):
        """A hand's target (position (3), rotation (9)) in its shoulder's frame: the clavicle's
        orientation R_c, placed at the shoulder, R_cᵀ (p − p_c) − o_shoulder."""
        clav = self._clav_idx[side]
        rc, pc = wr[clav], wp[clav]
        ox, oy, oz = self._offsets[int(self._arm_idx[side][0])]
        x, y, z = c_tmatvec(rc, (hp[0] - pc[0], hp[1] - pc[1], hp[2] - pc[2]))
        return (x - ox, y - oy, z - oz), c_tmatmul(rc, hr)

    def _set_arm(self, xp, loc: dict, side: str, q) -> None:
        """The arm's local rotations from its 7 joint angles (components)."""
        i_sh, i_el, i_wr = self._arm_idx[side]
        ax = self._arm_axes[side]
        loc[int(i_sh)] = c_axes_rotations(xp, ax[0:3], q[0:3])
        loc[int(i_el)] = c_axes_rotations(xp, ax[3:4], q[3:4])
        loc[int(i_wr)] = c_axes_rotations(xp, ax[4:7], q[4:7])

    def _fk(self, loc: dict, wr: list, wp: list, joints) -> None:
        """Forward kinematics on components (floats or arrays), in place, of `joints` (parents
        first), where not known yet: p_j = p_parent + R_parent o_j, R_j = R_parent L_j (R_parent
        where L_j is the identity)."""
        parents, offsets = self._parents, self._offsets
        for j in joints:
            p, r = wp[j], wr[j]
            if p is None or r is None:
                par = parents[j]
                rp = wr[par]
                if p is None:       # p_parent + R_parent o_j, c_matvec inlined
                    ox, oy, oz = offsets[j]
                    pp = wp[par]
                    wp[j] = (pp[0] + (rp[0] * ox + rp[1] * oy + rp[2] * oz), pp[1] + (rp[3] * ox + rp[4] * oy + rp[5] * oz),
                             pp[2] + (rp[6] * ox + rp[7] * oy + rp[8] * oz))
                if r is None:
                    m = loc.get(j)
                    wr[j] = rp if m is None else c_matmul(rp, m)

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

    def _continuous_ik(self, side, chain, p_local, r_local, dt):
        """`continuous_arm_ik` of one arm over N frames, continuing this animator's previous frame."""
        q, swivel, reachable = continuous_arm_ik(self.continuity, chain, p_local, r_local, dt,
                                                 self._q_prev.get(side), self._swivel_prev.get(side))
        self._q_prev[side], self._swivel_prev[side] = q[-1].copy(), float(swivel[-1])
        self._target_prev[side] = (tuple(p_local[-1].tolist()), tuple(r_local[-1].ravel().tolist()), bool(reachable[-1]))
        return q, reachable
