"""One arm target on Python floats, in bounded time: the live loop's solve (`solve_arm_ik_one`,
`ArmTargetOne` for a frame's solve and its swivel spring's re-evaluation, `arm_at_swivel_one`,
`arm_frames_one`), and `solve_arm_ik`'s N = 1 path (`_solve_one`).

Where a swivel near the preferred one puts every joint inside its limits, the answer of the
batched solver's choices on floats (core.arm_ik_scalar); where none does, at most a few
task-priority SR steps from the seed (core.arm_ik_bounded), which converge over the following
frames from their warm start. A left arm is solved as the mirrored right arm, M = diag(1, -1, 1).
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import numpy as np

from .arm import ArmChain
from .arm_ik_bounded import bounded_solve
from .arm_ik_far import _line, _straight_arm_s
from .arm_ik_scalar import _WIDE_OFFSETS, _at_swivel_s, _scalar_prep, _scalar_try
from .arm_swivel import _S, _arm_frames, _geom, _unmirror

__all__ = ["ArmSolution", "ArmTargetOne", "arm_at_swivel_one", "arm_frames_one", "solve_arm_ik_one"]

_BOUNDED_ITERS = 2        # SR steps of a warm one-target solve that no swivel meets (~40 us each)
_BOUNDED_COLD_ITERS = 8   # the same without a seed (a live loop's first frame)
_FAR_JUMP = 0.3           # rad: a warm answer beyond reach further than this from its seed is not taken


def _solve_one(chain, p, rt, q_seed, swivel_seed, tol_pos, tol_rot, soft_reach, bounded=_BOUNDED_ITERS):
    """`solve_arm_ik` of one target on floats (p (3), rt row-major (9) lists, modified; q_seed a
    sequence of 7 or None, swivel_seed a float or None): (q (7), swivel, pos_err, rot_err, frames as
    `ArmSolution`'s), or None where the float path defers to the batched one (non-finite input; no
    feasible swivel, unless `bounded`). `bounded`: where no swivel near the preferred one is
    feasible, at most that many task-priority SR steps from q_seed (`_BOUNDED_COLD_ITERS` from a
    rest pose, or the straight arm for a tip beyond reach, when there is no seed;
    core.arm_ik_bounded), also beyond reach where the swivel's answer would move a joint more than
    `_FAR_JUMP` from q_seed; where they stall short of a target whose wrist is within reach, the
    nearest feasible swivel on the rest of the circle, if any (an elbow jump, as a cold solve would
    make; beyond reach the arm keeps pointing at the target instead). Where the tip target itself
    is beyond reach, the steps never bend the elbow further (`bounded_solve`'s `straight`)."""
    prepared = _prepare_one(chain, p, rt, soft_reach)
    return None if prepared is None else _solve_prepared(prepared, q_seed, swivel_seed, tol_pos, tol_rot, bounded)


def _prepare_one(chain, p, rt, soft_reach):
    """The target p (3), rt row-major (9) lists (modified: mirrored for a left arm) made ready for
    `_solve_prepared`: (geometry, p, rt, `_scalar_prep`, mirrored), or None for a non-finite target."""
    if not math.isfinite(sum(p) + sum(rt)):
        return None
    g = _geom(chain, soft_reach)
    mirror = chain.side == "left"
    if mirror:
        p[1] = -p[1]
        rt[1], rt[3], rt[5], rt[7] = -rt[1], -rt[3], -rt[5], -rt[7]
    return g, p, rt, _scalar_prep(g, p, rt, mirror), mirror


def _solve_prepared(prepared, q_seed, swivel_seed, tol_pos, tol_rot, bounded=_BOUNDED_ITERS):
    """`_solve_one` of a target `_prepare_one` made ready (its arguments as there)."""
    g, p, rt, prep, mirror = prepared
    pref_branch = 1
    phi = swivel_seed
    if q_seed is not None:
        if type(q_seed) is np.ndarray:
            q_seed = q_seed.ravel().tolist()
        q1s, q2s = float(q_seed[0]), float(q_seed[1])
        c2 = math.cos(q2s)
        pref_branch = 1 if c2 >= 0.0 else 2
        if phi is None:  # the seed's elbow direction
            phi = (math.sin(q1s) * c2, -math.sin(q2s), -math.cos(q1s) * c2)
    out = _scalar_try(g, prep, phi, pref_branch, tol_pos, tol_rot, q_seed is not None or swivel_seed is not None)
    if not bounded or (out is not None and out[2] < tol_pos and out[3] < tol_rot):
        return out
    w = (p[0] + g.H * rt[2], p[1] + g.H * rt[5], p[2] + g.H * rt[8])
    in_reach = w[0] * w[0] + w[1] * w[1] + w[2] * w[2] <= g.dmax * g.dmax
    if out is not None:
        if in_reach or q_seed is None or max(abs(a - float(b)) for a, b in zip(out[0], q_seed)) <= _FAR_JUMP:
            return out
        # beyond reach the turned target's answer does not continue the seed's: steps instead
    if q_seed is not None:
        far = not in_reach and _line(g, p, math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]))
        q, pe, re, stalled, phi, frames = bounded_solve(g, p, rt, [float(v) for v in q_seed], bounded, far)
        frames = _unmirror(frames) if mirror else frames
        if stalled and not (pe < tol_pos and re < tol_rot) and in_reach:
            # stuck in a limit corner short of a target in reach: a feasible swivel elsewhere on the
            # circle, if there is one
            wide = _scalar_try(g, prep, phi, pref_branch, tol_pos, tol_rot, True, _WIDE_OFFSETS)
            if wide is not None:
                return wide
    else:
        dd = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        seed = _straight_arm_s(g, p, rt) if not in_reach and _line(g, p, dd) else None
        q, pe, re, _, phi, frames = bounded_solve(g, p, rt, seed, max(bounded, _BOUNDED_COLD_ITERS))
        frames = _unmirror(frames) if mirror else frames
    return q, phi, pe, re, frames


class ArmSolution(NamedTuple):
    """One arm's IK answer on floats (`solve_arm_ik_one`): q (7) rad, swivel rad, pos_err m, rot_err
    rad, reachable, and frames: the upper arm's, forearm's and hand's rotations in the shoulder
    frame (row-major 9-tuples; `arm_frames_one`)."""

    q: tuple
    swivel: float
    pos_err: float
    rot_err: float
    reachable: bool
    frames: tuple


# An ArmSolution from its fields' tuple without the Python-level __new__ (twice an arm and frame)
_solution = partial(tuple.__new__, ArmSolution)


def arm_frames_one(chain: ArmChain, q, soft_reach: float = 0.01) -> tuple:
    """The upper arm's, forearm's and hand's rotations R1R2R3, R1...R4, R1...R7 (row-major 9-tuples)
    of the arm at joint angles q (7 floats), in its shoulder frame."""
    frames, _ = _arm_frames(_S, _geom(chain, soft_reach), *q)
    return _unmirror(frames) if chain.side == "left" else frames


class ArmTargetOne:
    """One arm's target prepared once for the solves of one frame (the live loop's solve and its
    swivel spring's, core.animator): the mirroring, the wrist's geometry and the coefficients of the
    joint angles in the swivel (`_scalar_prep`) are computed here, so `at_swivel` after `solve`
    costs only the angles and frames at one swivel. target_pos (3) and target_rot (9, row-major)
    as float sequences."""

    __slots__ = ("chain", "soft_reach", "_prepared")

    def __init__(self, chain: ArmChain, target_pos, target_rot, soft_reach: float = 0.01) -> None:
        self.chain, self.soft_reach = chain, soft_reach
        self._prepared = _prepare_one(chain, list(target_pos), list(target_rot), soft_reach)

    def solve(self, q_seed=None, swivel_seed: float | None = None, *, tol_pos: float = 1e-3,
              tol_rot: float = math.radians(1.0)) -> ArmSolution:
        """`solve_arm_ik_one` of this target."""
        out = None if self._prepared is None else _solve_prepared(self._prepared, q_seed, swivel_seed, tol_pos, tol_rot)
        q, phi, pe, re, frames = out or _non_finite(self.chain, q_seed, self.soft_reach)
        return _solution((q, phi, pe, re, pe < tol_pos and re < tol_rot, frames))

    def at_swivel(self, q_seed, swivel: float, *, tol_pos: float = 1e-3,
                  tol_rot: float = math.radians(1.0)) -> ArmSolution | None:
        """`arm_at_swivel_one` of this target."""
        if self._prepared is None:
            return None
        q2 = float((q_seed.ravel() if type(q_seed) is np.ndarray else q_seed)[1])
        out = _at_swivel_s(self._prepared[3], swivel, 1 if math.cos(q2) >= 0.0 else 2, tol_pos, tol_rot)
        if out is None:
            return None
        q, phi, pe, re, frames = out
        return _solution((q, phi, pe, re, True, frames))


def solve_arm_ik_one(chain: ArmChain, target_pos, target_rot, q_seed=None, swivel_seed: float | None = None, *,
                     tol_pos: float = 1e-3, tol_rot: float = math.radians(1.0), soft_reach: float = 0.01
                     ) -> ArmSolution:
    """`solve_arm_ik` for one target without arrays, in bounded time (the live loop's call):
    target_pos (3) and target_rot (9, row-major) as float sequences, q_seed (7) and swivel_seed as
    in `solve_arm_ik`. Where a swivel puts every joint inside its limits, `solve_arm_ik`'s answer;
    where none does (beyond the wrist's limits, at the gimbal, out of reach with the hand turned
    away), a few task-priority SR steps from q_seed (position first, then orientation; see
    core.arm_ik_bounded), which converge over the following calls from their warm start.
    (`ArmTargetOne` for several solves of one target.)"""
    return ArmTargetOne(chain, target_pos, target_rot, soft_reach).solve(q_seed, swivel_seed, tol_pos=tol_pos,
                                                                         tol_rot=tol_rot)


def arm_at_swivel_one(chain: ArmChain, target_pos, target_rot, q_seed, swivel: float, *, tol_pos: float = 1e-3,
                      tol_rot: float = math.radians(1.0), soft_reach: float = 0.01) -> ArmSolution | None:
    """The arm meeting one target (as `solve_arm_ik_one`'s arguments) with its elbow at exactly
    `swivel`, on q_seed's shoulder branch, or None where that swivel puts a joint outside its
    limits or misses the tolerances (the live loop's smoothed swivel, core.animator)."""
    return ArmTargetOne(chain, target_pos, target_rot, soft_reach).at_swivel(q_seed, swivel, tol_pos=tol_pos,
                                                                             tol_rot=tol_rot)


def _non_finite(chain, q_seed, soft_reach):
    """The answer to a target with a NaN or infinite component: the seed (else the rest pose) held,
    its errors infinite, never reachable."""
    g = _geom(chain, soft_reach)
    q = (0.0,) * 7 if q_seed is None else tuple(min(max(float(v), g.lo[j]), g.hi[j])
                                                 for j, v in enumerate(np.asarray(q_seed, dtype=float).ravel()))
    return q, 0.0, math.inf, math.inf, arm_frames_one(chain, q, soft_reach)
