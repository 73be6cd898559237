"""The method, composed: tool pose in, natural whole-body pose out (METHOD.md S101–S107).

Per frame, in one fixed order: grip offsets → hand targets → blend parameters → posture map →
critically damped posture smoothing → upper/lower blend of the base clips → planted feet →
trunk FK → SR-inverse arm IK from the trunk-placed shoulders → FK of the rest.

`Animator` keeps the little state the method needs between calls (posture smoothing, the arms'
previous solutions for warm starts, the hands' IK weights); `animate` takes one frame or a batch.
Both run the same component formulas (core.rotations' `c_*` functions): one frame on Python floats,
where numpy's per-call overhead would dominate, and packs the pose into one buffer at the end; a
batch on (N,) arrays, with the arms solved by core.arm_continuity. Rotations stay matrices;
quaternions of the result are computed only when read.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from functools import cached_property
from typing import Mapping

import numpy as np

from .arm import ArmChain, arm_chain
from .arm_continuity import Continuity, continuous_arm_ik
from .arm_ik_one import ArmTargetOne, arm_frames_one
from .balance import sole_offsets
from .blend import ClipBlend, TrunkBlend, blend_ratio, critically_damped, spring_step, upper_body_weights
from .blend_params import blend_parameter_components
from .legs import LegSolver
from .motions import motion
from .pivot import FootPivot
from .posture_offsets import PostureOffsets
from .profile import ToolProfile
from .stepping import Stepper
from .rotations import (ArrayOps, FloatOps, axis_rotation, c_axes_rotations, c_matmul, c_matvec, c_quat_to_matrix,
                        c_tmatmul, c_tmatvec, matrix_to_quat)
from .skeleton import Skeleton, rest_local_rotations

SIDE_PREFIX = {"left": "l_", "right": "r_"}
_IDENT = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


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

    def __len__(self) -> int:
        return self.positions.shape[0]


def arm_chains(skel: Skeleton) -> dict[str, ArmChain]:
    """The skeleton's two arms as IK chains (lengths from its bones)."""
    return {
        side: arm_chain(side, skel.length(p + "elbow"), skel.length(p + "wrist"), skel.length(p + "hand"))
        for side, p in SIDE_PREFIX.items()
    }


def _comps(a: np.ndarray, one: bool) -> tuple:
    """Components of a batch (N, …): floats of its one frame, or the trailing entries' (N,) arrays."""
    if one:
        return tuple(a.reshape(-1).tolist())
    return tuple(a.reshape(a.shape[0], -1).T)


class HandTargets:
    """Grip offsets of a profile: tool pose → every hand's target, on components.

    p_h = p_t + R_t p_g, R_h = R_t R_g, wrist = p_h + hand · R_h ẑ (the wrist centre sits `hand`
    along the hand frame's +z from the grip point), contact = p_t + R_t c.
    """

    def __init__(self, profile: ToolProfile) -> None:
        skel = profile.skeleton
        self.sides = profile.hands
        self._grips = tuple(
            (tuple(profile.grips[s].position.tolist()),
             tuple(c_quat_to_matrix(*profile.grips[s].rotation.tolist())),
             skel.length(SIDE_PREFIX[s] + "hand"))
            for s in self.sides)
        self.contact = profile.tool.contact
        self._contact = tuple(self.contact.tolist())

    def components(self, p, r):
        """Per hand (position (3), rotation (9), wrist (3)) and the contact point (3) for the tool
        at p (3) with rotation r (9) (floats or arrays (N,))."""
        out = []
        for gp, gr, hl in self._grips:
            ox, oy, oz = c_matvec(r, gp)
            hx, hy, hz = p[0] + ox, p[1] + oy, p[2] + oz
            rot = c_matmul(r, gr)
            out.append(((hx, hy, hz), rot, (hx + hl * rot[2], hy + hl * rot[5], hz + hl * rot[8])))
        cx, cy, cz = c_matvec(r, self._contact)
        return out, (p[0] + cx, p[1] + cy, p[2] + cz)

    def __call__(self, tool_pos: np.ndarray, tool_rot: np.ndarray):
        """Arrays: hands (N, H, 3), rotations (N, H, 3, 3), wrists (N, H, 3), contact (N, 3)."""
        n = tool_pos.shape[0]
        hands, contact = self.components(_comps(tool_pos, False), _comps(tool_rot, False))
        pack = lambda k, shape: np.stack([np.stack(h[k], axis=-1) for h in hands], axis=1).reshape((n, len(hands)) + shape)  # noqa: E731
        return pack(0, (3,)), pack(1, (3, 3)), pack(2, (3,)), np.stack(contact, axis=-1)


class Animator:
    """Blend + arm IK for one tool profile."""

    def __init__(self, profile: ToolProfile, *, ik_weight_halflife: float = 0.08,
                 tol_pos: float = 1e-4, tol_rot: float = np.radians(0.1),
                 swivel_step: float = np.radians(4.0), swivel_return_halflife: float = 0.5,
                 swivel_smoothing_halflife: float = 0.12) -> None:
        self.profile = profile
        self.skel = skel = profile.skeleton
        self.chains = arm_chains(skel)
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
        # the shoulders' ancestors, parents first (the pelvis's pose is set apart)
        self._pre_chain = sorted({j for s in SIDE_PREFIX for j in self._ancestors(self._clav_idx[s])} - {0})
        self._ident_flat = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0] * len(self._parents)
        self._pack: dict[int, struct.Struct] = {}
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
            p1, q1 = tool_pos.reshape(-1).tolist(), np.asarray(tool_quat, dtype=float).reshape(-1).tolist()
            return self._animate_one(p1 if ws is None else ws.tool_position_floats(p1, q1), q1,
                                     float(np.asarray(t, dtype=float).reshape(-1)[0]),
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

        hands_c, contact_c, blend = self._blend_parameters(ArrayOps, _comps(tool_pos, False),
                                                           c_quat_to_matrix(*_comps(tool_quat, False)))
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
        rot, pos = self._fk(loc, wr, wp, range(nj))
        pos = np.stack(np.broadcast_arrays(*pos), axis=-1).reshape(n, nj, 3)
        rot = np.stack(np.broadcast_arrays(*rot), axis=-1).reshape(n, nj, 3, 3)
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

    def _animate_one(self, p: list, quat: list, t: float, valid: bool, gripping: dict | None) -> BodyPose:
        """`animate` of one frame on Python floats; arrays are made only for the returned pose.

        The arms are solved warm from the previous frame's answer (its swivel eased toward the
        natural elbow), cold on the first frame; the elbow then follows the solved swivel through
        a critically damped spring (`swivel_smoothing_halflife` s), the live counterpart of the
        batch's swivel smoothing (the arm solved exactly at the spring's swivel where it can be)."""
        prof, sides, nj = self.profile, self._sides, len(self._parents)
        if valid:
            n2 = quat[0] * quat[0] + quat[1] * quat[1] + quat[2] * quat[2] + quat[3] * quat[3]
            valid = n2 > 1e-12 and math.isfinite(n2 + p[0] + p[1] + p[2])   # else held as a lost sample
            if valid:
                k = 1.0 / math.sqrt(n2)
                quat = [quat[0] * k, quat[1] * k, quat[2] * k, quat[3] * k]
                self._last_tool = (p, quat)
        if not valid:
            p, quat = ([float(x) for x in v] for v in (self._last_tool or self.rest_tool))
        dt = 0.0 if self._last_t is None else max(t - self._last_t, 0.0)       # time never runs back
        self._last_t = t

        hands_c, contact_c, blend = self._blend_parameters(FloatOps, tuple(p), c_quat_to_matrix(*quat))
        raw = prof.posture.call_floats(blend)
        names = list(raw)
        goal = [raw[k] for k in names]
        if not math.isfinite(sum(goal)):
            prev = None if self._smooth_state is None else np.asarray(self._smooth_state[0], dtype=float)
            g = np.array([goal])
            goal = self._hold_posture(g, ~np.isfinite(g), prev, names, blend)[0].tolist()
        if self._smooth_state is None or prof.smoothing_halflife <= 0.0:
            xs, vs = goal, [0.0] * len(goal)
        else:
            xs, vs = (a.tolist() if isinstance(a, np.ndarray) else list(a) for a in self._smooth_state)
            spring_step(xs, vs, goal, dt, 2.0 * math.log(2.0) / prof.smoothing_halflife)
        self._smooth_state = (xs, vs)
        root, loc, wr, wp = self._trunk(FloatOps, dict(zip(names, xs)), t, contact_c, dt, hands_c)

        keep = math.exp(-math.log(2.0) * dt / self.swivel_return_halflife)
        qs, oks, ws, errs = [], [], [], []
        for side, (hp, hr, _) in zip(sides, hands_c):
            p_local, r_local = self._arm_target(side, hp, hr, wr, wp)
            prev = self._q_prev.get(side)
            seed = () if prev is None else (prev, self._swivel_prev[side] * keep)
            target = ArmTargetOne(self.chains[side], p_local, r_local)
            sol = target.solve(*seed, tol_pos=self.tol_pos, tol_rot=self.tol_rot)
            if prev is not None:
                sol = self._smooth_swivel_one(side, target, sol, dt)
            q, frames = sol.q, sol.frames
            self._q_prev[side], self._swivel_prev[side] = q, sol.swivel
            w = self._ik_weight_one(side, gripping, dt)
            if w < 1.0:
                q = tuple(v * w for v in q)
                frames = arm_frames_one(self.chains[side], q)
            self._place_arm(loc, wr, side, frames)
            qs.append(q)
            oks.append(sol.reachable)
            ws.append(w)
            errs.append((sol.pos_err, sol.rot_err) if w == 1.0 else None)
        rot, pos = self._fk(loc, wr, wp, range(nj))
        for h, (hidx, (hp, hr, _)) in enumerate(zip(self._hand_idx_l, hands_c)):
            if errs[h] is None:      # a hand easing its IK weight: measured on the pose (else the
                a, r = wp[hidx], wr[hidx]   # IK's figures, which are those of the same frames)
                ce = 0.5 * (sum(x * y for x, y in zip(r, hr)) - 1.0)      # cos of the angle of Rᵀ R_target
                errs[h] = (math.sqrt((a[0] - hp[0]) ** 2 + (a[1] - hp[1]) ** 2 + (a[2] - hp[2]) ** 2),
                           math.acos(1.0 if ce > 1.0 else (-1.0 if ce < -1.0 else ce)))
        # Every figure of the frame in one float64 buffer, handed out as views: world rotations
        # (9 J), positions (3 J), local rotations (9 J), then per hand (22) its target (12), arm
        # angles (7), errors (2) and IK weight, the tool pose and contact point (10), the blend and
        # posture parameters. struct packs Python floats ~4x faster than np.array converts them.
        vals = rot + pos
        vals += self._ident_flat
        base = 12 * nj
        for j, m in loc.items():
            vals[base + 9 * j:base + 9 * j + 9] = m
        for (hp, hr, _), q, w, e in zip(hands_c, qs, ws, errs):
            vals += hp
            vals += hr
            vals += q
            vals += e
            vals.append(w)
        vals += p
        vals += quat
        vals += contact_c
        vals += blend.values()
        vals += xs
        fmt = self._pack.get(len(vals))
        if fmt is None:
            fmt = self._pack[len(vals)] = struct.Struct(f"{len(vals)}d")
        v = np.frombuffer(bytearray(fmt.pack(*vals)))
        nh = len(sides)
        k = 21 * nj + 22 * nh
        post = k + 10 + len(blend)
        hv = v[21 * nj:k].reshape(nh, 22)
        reach = np.array(oks)
        hand_targets, arm_q, reachable, pos_err, rot_err, ik_w = {}, {}, {}, {}, {}, {}
        for h, side in enumerate(sides):
            row = hv[h:h + 1]
            hand_targets[side] = (row[:, :3], row[:, 3:12].reshape(1, 3, 3))
            arm_q[side], reachable[side] = row[:, 12:19], reach[h:h + 1]
            pos_err[side], rot_err[side], ik_w[side] = row[:, 19], row[:, 20], row[:, 21]
        return BodyPose(self.skel, v[9 * nj:base].reshape(1, nj, 3), v[:9 * nj].reshape(1, nj, 3, 3),
                        v[base:21 * nj].reshape(1, nj, 3, 3), v[k:k + 3].reshape(1, 3), v[k + 3:k + 7].reshape(1, 4),
                        v[k + 7:k + 10].reshape(1, 3), np.array([valid]),
                        {n: v[k + 10 + i:k + 11 + i] for i, n in enumerate(blend)},
                        {n: v[post + i:post + i + 1] for i, n in enumerate(names)},
                        hand_targets, arm_q, pos_err, rot_err, reachable, ik_w)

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

    def _smooth_swivel_one(self, side: str, target: ArmTargetOne, sol, dt: float):
        """The live counterpart of the batch's swivel smoothing: the elbow follows the solved swivel
        through a critically damped spring of half-life `swivel_smoothing_halflife` and the arm is
        taken at the spring's swivel where that meets the target on the same shoulder branch
        (exact hands; `ArmTargetOne.at_swivel`, sharing the solve's set-up of the target), else at the
        solved one (the spring restarts there)."""
        st = self._swivel_f.get(side)
        if not sol.reachable or st is None or self.swivel_smoothing_halflife <= 0.0:
            self._swivel_f[side] = (sol.swivel, 0.0)
            return sol
        x, v = st
        goal = x + (sol.swivel - x + math.pi) % (2.0 * math.pi) - math.pi
        xs, vs = [x], [v]
        spring_step(xs, vs, (goal,), dt, 2.0 * math.log(2.0) / self.swivel_smoothing_halflife)
        alt = target.at_swivel(sol.q, (xs[0] + math.pi) % (2.0 * math.pi) - math.pi, tol_pos=self.tol_pos,
                               tol_rot=self.tol_rot)
        if alt is None or math.cos(alt.q[1]) * math.cos(sol.q[1]) <= 0.0:
            self._swivel_f[side] = (sol.swivel, 0.0)
            return sol
        self._swivel_f[side] = (xs[0], vs[0])
        return alt

    def _blend_parameters(self, xp, tool_pos, tool_rot):
        """S102–S104 on components: each hand's (position, rotation, wrist), the contact point and
        the blend parameters, for the tool at tool_pos (3) with rotation tool_rot (9)."""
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
        are the identity) and the world rotations {joint: (9)} and positions {joint: (3)} of every
        ancestor of a shoulder."""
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
        feet, follow = self._foot_rot, None
        if self.pivot is not None:
            ankles, feet, follow = self.pivot.feet(xp, pelvis_r, ankles, feet, self.legs.knee_follows_foot)
        root, legs = self.legs.plant_components(xp, root, pelvis_r, ankles, feet, knees, follow)
        wr, wp = {0: pelvis_r}, {0: root}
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

    def _arm_target(self, side: str, hp, hr, wr: dict, wp: dict):
        """A hand's target (position (3), rotation (9)) in its shoulder's frame: the clavicle's
        orientation R_c, placed at the shoulder, R_cᵀ (p − p_c) − o_shoulder."""
        clav = self._clav_idx[side]
        rc, pc = wr[clav], wp[clav]
        ox, oy, oz = self._offsets[int(self._arm_idx[side][0])]
        x, y, z = c_tmatvec(rc, (hp[0] - pc[0], hp[1] - pc[1], hp[2] - pc[2]))
        return (x - ox, y - oy, z - oz), c_tmatmul(rc, hr)

    def _place_arm(self, loc: dict, wr: dict, side: str, frames) -> None:
        """An arm's local and world rotations from its segments' frames in the shoulder frame
        (S, E, H: upper arm, forearm, hand; `solve_arm_ik_one`): local S, SᵀE, EᵀH; world R_c S,
        R_c E, R_c H with R_c the clavicle's world rotation."""
        i_sh, i_el, i_wr = self._arm_idx_l[side]
        s, e, h = frames
        rc = wr[self._clav_idx[side]]
        loc[i_sh], loc[i_el], loc[i_wr] = s, c_tmatmul(s, e), c_tmatmul(e, h)
        wr[i_sh], wr[i_el], wr[i_wr] = c_matmul(rc, s), c_matmul(rc, e), c_matmul(rc, h)

    def _set_arm(self, xp, loc: dict, side: str, q) -> None:
        """The arm's local rotations from its 7 joint angles (components)."""
        i_sh, i_el, i_wr = self._arm_idx[side]
        ax = self._arm_axes[side]
        loc[int(i_sh)] = c_axes_rotations(xp, ax[0:3], q[0:3])
        loc[int(i_el)] = c_axes_rotations(xp, ax[3:4], q[3:4])
        loc[int(i_wr)] = c_axes_rotations(xp, ax[4:7], q[4:7])

    def _fk(self, loc: dict, wr: dict, wp: dict, joints) -> tuple[list, list]:
        """Forward kinematics on components (floats or arrays), in place, of `joints` (parents
        first), where not known yet: p_j = p_parent + R_parent o_j, R_j = R_parent L_j (R_parent
        where L_j is the identity). Returns the world rotations (9 per joint) and positions (3 per
        joint) of `joints`, concatenated."""
        parents, offsets = self._parents, self._offsets
        rots, poss = [], []
        for j in joints:
            p, r = wp.get(j), wr.get(j)
            if p is None or r is None:
                par = parents[j]
                rp = wr[par]
                if p is None:       # p_parent + R_parent o_j, c_matvec inlined
                    ox, oy, oz = offsets[j]
                    pp = wp[par]
                    wp[j] = p = (pp[0] + (rp[0] * ox + rp[1] * oy + rp[2] * oz), pp[1] + (rp[3] * ox + rp[4] * oy + rp[5] * oz),
                                 pp[2] + (rp[6] * ox + rp[7] * oy + rp[8] * oz))
                if r is None:
                    m = loc.get(j)
                    wr[j] = r = rp if m is None else c_matmul(rp, m)
            rots += r
            poss += p
        return rots, poss

    def _ik_weight_one(self, side: str, gripping: dict | None, dt: float) -> float:
        """`_ik_weights` of one frame on floats."""
        goal = 1.0 if gripping is None or side not in gripping else float(gripping[side])
        cur = self._weights.get(side, 1.0)
        if not (self.ik_weight_halflife <= 0.0 or (cur == 1.0 and goal == 1.0)):
            goal = cur + (goal - cur) * (1.0 - math.exp(-math.log(2.0) * dt / self.ik_weight_halflife))
        self._weights[side] = goal
        return goal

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
        return q, reachable
