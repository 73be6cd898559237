"""The live path of `Animator`: one frame on Python floats, where numpy's per-call overhead would
dominate, with the pose packed into one buffer at the end.

It makes the batch's steps (core.animator) on floats: the same component formulas, the arms solved
warm from the previous frame (core.arm_ik_one) where the batch runs core.arm_continuity, and a
critically damped swivel spring where the batch smooths the swivel over the whole session.
"""

from __future__ import annotations

import math

import numpy as np

from .arm_continuity import _turn_beyond_target
from .arm_ik_bounded import swivel_of
from .arm_ik_one import ArmTargetOne, arm_frames_one
from .blend import spring_step
from .body_pose import BodyPose, FrameLayout
from .rotations import FloatOps, c_matmul, c_quat_to_matrix, c_tmatmul


_IDENT = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


class OneFrame:
    """`Animator`'s one-frame methods (a mixin: the state and the shared steps are Animator's)."""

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

        tool_rot = c_quat_to_matrix(*quat)
        hands_c, contact_c, blend = self._blend_parameters(FloatOps, tuple(p), tool_rot)
        raw = prof.posture.call_floats(blend)
        names = list(raw)
        goal = list(raw.values())
        if not math.isfinite(sum(goal)):
            prev = None if self._smooth_state is None else np.asarray(self._smooth_state[0], dtype=float)
            g = np.array([goal])
            goal = self._hold_posture(g, ~np.isfinite(g), prev, names, blend)[0].tolist()
        if self._smooth_state is None or prof.smoothing_halflife <= 0.0:
            xs, vs = goal, [0.0] * len(goal)
        else:       # the spring steps the state's own lists in place (a batch leaves arrays)
            xs, vs = (a.tolist() if type(a) is np.ndarray else a for a in self._smooth_state)
            spring_step(xs, vs, goal, dt, 2.0 * math.log(2.0) / prof.smoothing_halflife)
        self._smooth_state = (xs, vs)
        posture = dict(zip(names, xs))
        if self.targets.slides:
            hands_c = self.targets.slid(hands_c, tool_rot, posture)
            xs = list(posture.values())
        root, loc, wr, wp = self._trunk(FloatOps, posture, t, contact_c, dt, hands_c)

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
            q, frames, swivel, met = sol.q, sol.frames, sol.swivel, sol.reachable
            eased = prev is not None and self._eased_one(side, prev, q, met, p_local, r_local, dt)
            if eased:
                q = eased
                frames, swivel, met = arm_frames_one(self.chains[side], q), swivel_of(self._geoms[side], q), False
            self._q_prev[side], self._swivel_prev[side], self._target_prev[side] = q, swivel, (p_local, r_local, met)
            w = self._ik_weight_one(side, gripping, dt)
            if w < 1.0:
                q = tuple(v * w for v in q)
                frames = arm_frames_one(self.chains[side], q)
            self._place_arm(loc, wr, side, frames)
            qs.append(q)
            oks.append(met)
            ws.append(w)
            errs.append((sol.pos_err, sol.rot_err) if w == 1.0 and not eased else None)
        self._fk(loc, wr, wp, range(nj))
        for h, (hidx, (hp, hr, _)) in enumerate(zip(self._hand_idx_l, hands_c)):
            if errs[h] is None:      # a hand easing its IK weight: measured on the pose (else the
                a, r = wp[hidx], wr[hidx]   # IK's figures, which are those of the same frames)
                ce = 0.5 * (sum(x * y for x, y in zip(r, hr)) - 1.0)      # cos of the angle of Rᵀ R_target
                errs[h] = (math.sqrt((a[0] - hp[0]) ** 2 + (a[1] - hp[1]) ** 2 + (a[2] - hp[2]) ** 2),
                           math.acos(1.0 if ce > 1.0 else (-1.0 if ce < -1.0 else ce)))
        vals = []                    # the frame's figures in the order of core.body_pose.FrameLayout
        for m in wr:
            vals += m
        for m in wp:
            vals += m
        for j in range(nj):
            vals += loc.get(j, _IDENT)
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
        layout = self._layouts.get(len(vals))
        if layout is None:
            layout = self._layouts[len(vals)] = FrameLayout(nj, len(sides), len(blend) + len(xs))
        vals += oks
        vals.append(valid)
        return layout.pose(self.skel, vals, sides, blend, names)

    def _eased_one(self, side: str, prev, q, met: bool, p_local, r_local, dt: float):
        """The live counterpart of the batch's ease of jumps (core.arm_continuity._ease_jumps): where
        the answer jumps from the previous frame's (a joint moves more than the continuity's `jump`
        and a segment turns more than `jump` beyond the target's own turn and more than twice it)
        as the hand enters or leaves reach (one of the two frames misses its target: entering reach
        on the far side of a wrist limit), and the target did not teleport, the arm moves toward it
        at most `ease_rate` a joint (0.1 rad a frame at 60 Hz; the hand off the target, flagged
        unreachable) and is solved warm from there the next frame; None where it does not jump.
        Between two reached frames, or where the target itself turns more than half of `jump` in
        the frame (a fast real swing: a golf finish at 30 fps turns ~25 deg a frame), live keeps its
        answer and the hand stays on the tool."""
        cfg = self.continuity
        d = [a - float(b) for a, b in zip(q, prev)]
        last = self._target_prev.get(side)
        if (max(abs(v) for v in d) <= cfg.jump or last is None or met and last[2]
                or math.dist(last[0], p_local) > cfg.teleport):
            return None
        turn, own = _turn_beyond_target(self._geoms[side], np.array([last[0], p_local]),
                                        np.array([last[1], r_local]).reshape(2, 3, 3), np.array([prev, q], dtype=float))
        if turn - own <= max(cfg.jump, own) or own > 0.5 * cfg.jump:
            return None         # not a jump, or the target itself sweeps (a fast swing: followed)
        k = cfg.ease_rate * (dt if dt > 0.0 else 1.0 / 60.0)
        return tuple(float(b) + (k if v > k else -k if v < -k else v) for b, v in zip(prev, d))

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
        if alt is None:
            self._swivel_f[side] = (sol.swivel, 0.0)
            return sol
        self._swivel_f[side] = (xs[0], vs[0])
        return alt

    def _place_arm(self, loc: dict, wr: list, side: str, frames) -> None:
        """An arm's local and world rotations from its segments' frames in the shoulder frame
        (S, E, H: upper arm, forearm, hand; `solve_arm_ik_one`): local S, SᵀE, EᵀH; world R_c S,
        R_c E, R_c H with R_c the clavicle's world rotation."""
        i_sh, i_el, i_wr = self._arm_idx_l[side]
        s, e, h = frames
        rc = wr[self._clav_idx[side]]
        loc[i_sh], loc[i_el], loc[i_wr] = s, c_tmatmul(s, e), c_tmatmul(e, h)
        wr[i_sh], wr[i_el], wr[i_wr] = c_matmul(rc, s), c_matmul(rc, e), c_matmul(rc, h)

    def _ik_weight_one(self, side: str, gripping: dict | None, dt: float) -> float:
        """`_ik_weights` of one frame on floats."""
        goal = 1.0 if gripping is None or side not in gripping else float(gripping[side])
        cur = self._weights.get(side, 1.0)
        if not (self.ik_weight_halflife <= 0.0 or (cur == 1.0 and goal == 1.0)):
            goal = cur + (goal - cur) * (1.0 - math.exp(-math.log(2.0) * dt / self.ik_weight_halflife))
        self._weights[side] = goal
        return goal
