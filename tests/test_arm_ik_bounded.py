"""The bounded one-target arm IK (core.arm_ik_bounded) and the live call that uses it: a fixed
number of steps whatever the target, position first, finite, flagged, continuous from frame to
frame out of reach and back into it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from toolpuppet.core import arm_ik_bounded, arm_ik_one
from toolpuppet.core.arm import arm_chain, arm_fk, arm_jacobian
from toolpuppet.core.arm_ik_bounded import bounded_solve, fk_axes, swivel_of
from toolpuppet.core.arm_ik_one import solve_arm_ik_one
from toolpuppet.core.arm_swivel import _geom
from toolpuppet.core.rotations import axis_rotation

RIGHT, LEFT = arm_chain("right"), arm_chain("left")
G = _geom(RIGHT, 0.01)


def _jacobian(q):
    axes, elbow, wrist, tip, _, _ = fk_axes(G, q)
    cols = []
    for i, z in enumerate(axes):
        o = np.zeros(3) if i < 3 else np.array(elbow if i == 3 else wrist)
        cols.append(np.concatenate([np.cross(z, np.array(tip) - o), z]))
    return np.array(cols).T


def test_float_fk_and_jacobian_match_core_arm_and_finite_differences():
    rng = np.random.default_rng(0)
    for q in rng.uniform(RIGHT.lower, RIGHT.upper, (20, 7)):
        fk = arm_fk(RIGHT, q)
        axes, elbow, wrist, tip, cols, (upper, fore) = fk_axes(G, q.tolist())
        np.testing.assert_allclose(np.array(axes), fk.joint_axes[0], atol=1e-12)
        np.testing.assert_allclose([elbow, wrist, tip], fk.points[0, 1:], atol=1e-12)
        np.testing.assert_allclose(np.array(cols).T, fk.tip_rot[0], atol=1e-12)
        np.testing.assert_allclose(np.array(upper).T, fk.frames[0, 2], atol=1e-12)
        np.testing.assert_allclose(np.array(fore).T, fk.frames[0, 3], atol=1e-12)
        j = _jacobian(q.tolist())
        np.testing.assert_allclose(j, arm_jacobian(RIGHT, q)[0], atol=1e-12)
        h = 1e-6
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = h
            a, b = arm_fk(RIGHT, q + dq), arm_fk(RIGHT, q - dq)
            np.testing.assert_allclose((a.points[0, 3] - b.points[0, 3]) / (2 * h), j[:3, i], atol=1e-6)
            w = (a.tip_rot[0] - b.tip_rot[0]) / (2 * h) @ fk.tip_rot[0].T   # [omega]x
            np.testing.assert_allclose([w[2, 1], w[0, 2], w[1, 0]], j[3:, i], atol=1e-6)


def test_bounded_steps_converge_on_reachable_targets():
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(60):
        q = rng.uniform(RIGHT.lower, RIGHT.upper)
        fk = arm_fk(RIGHT, q)
        q0 = np.clip(q + rng.normal(0, 0.1, 7), RIGHT.lower, RIGHT.upper)
        qb, pe, re, *_ = bounded_solve(G, fk.points[0, 3].tolist(), fk.tip_rot[0].ravel().tolist(), q0.tolist(), 30)
        assert np.all(np.array(qb) >= RIGHT.lower) and np.all(np.array(qb) <= RIGHT.upper)
        worst = max(worst, pe)
    assert worst < 1e-3


def test_position_first_when_the_orientation_is_beyond_the_wrist():
    """Tips in front within reach, hands turned at random: where no arm meets the orientation (the
    exhaustive batched solver finds none), the bounded steps from its answer put the tip on the
    target (nearly always; never further off than it was) and stay flagged unreachable."""
    from toolpuppet.core.arm_ik import solve_arm_ik
    rng = np.random.default_rng(2)
    p = np.stack([rng.uniform(0.25, 0.45, 200), rng.uniform(-0.3, 0.1, 200), rng.uniform(-0.3, 0.1, 200)], 1)
    r = np.array([axis_rotation(v / np.linalg.norm(v), np.linalg.norm(v)) for v in rng.normal(0, 2.0, (200, 3))])
    ref = solve_arm_ik(RIGHT, p, r)
    hard = np.flatnonzero(~ref.reachable)
    assert hard.size >= 20
    met = 0
    for i in hard:
        qb, pe, re, *_ = bounded_solve(G, p[i].tolist(), r[i].ravel().tolist(), ref.q[i].tolist(), 40)
        assert pe <= ref.pos_err[i] + 1e-12 and re > math.radians(1.0)
        met += pe < 1e-3
    assert met >= 0.7 * hard.size


def _sweep(chain, p, r, n_iter=None):
    """solve_arm_ik_one over a target sequence, warm from each answer (as the animator)."""
    out, q, sw = [], None, None
    for pi, ri in zip(p, r):
        sol = solve_arm_ik_one(chain, pi.tolist(), ri.ravel().tolist(), q, sw, tol_pos=1e-4, tol_rot=math.radians(0.1))
        q, sw = sol.q, sol.swivel
        out.append(sol)
    return out


def _elbow_dir(q):
    q1, q2 = q[0], q[1]
    return np.array([math.sin(q1) * math.cos(q2), -math.sin(q2), -math.cos(q1) * math.cos(q2)])


@pytest.mark.parametrize("chain", [RIGHT, LEFT], ids=["right", "left"])
def test_out_of_reach_in_every_direction_is_flagged_finite_straight_and_smooth(chain):
    """Seeded random directions, the target swept out to 1.5-3x the reach (~1.5 m/s at 60 Hz) and
    held there: every
    answer finite, inside the limits and flagged unreachable; consecutive frames' joints move a
    bounded step (no elbow flip); the arm ends straight-ish, pointing at the target."""
    rng = np.random.default_rng(3)
    for d in rng.normal(size=(12, 3)):
        d /= np.linalg.norm(d)
        far = rng.uniform(1.5, 3.0) * chain.reach
        s = np.concatenate([np.linspace(0.5 * chain.reach, far, 80), np.full(30, far)])
        p = s[:, None] * d
        r = np.repeat(axis_rotation(rng.normal(size=3) / 2, 1.0)[None], len(s), 0)
        sols = _sweep(chain, p, r)
        q = np.array([x.q for x in sols])
        assert np.isfinite(q).all() and np.all(q >= chain.lower - 1e-12) and np.all(q <= chain.upper + 1e-12)
        assert not any(x.reachable for x in sols[80:])
        settled = q[20:]                                          # past the cold start's convergence
        assert np.degrees(np.abs(np.diff(settled, axis=0))).max() < 25.0
        dots = [float(_elbow_dir(a) @ _elbow_dir(b)) for a, b in zip(settled[:-1], settled[1:])]
        assert min(dots) > math.cos(math.radians(10.0))           # the elbow does not flip
        tip = arm_fk(chain, q[-1]).points[0, 3]
        shoulder_free = np.all(q[-1, :3] > chain.lower[:3] + 1e-6) and np.all(q[-1, :3] < chain.upper[:3] - 1e-6)
        if shoulder_free:      # else the target's direction is outside the shoulder's range
            assert q[-1, 3] < math.radians(10.0)                  # straight-ish
            assert tip @ d / np.linalg.norm(tip) > math.cos(math.radians(10.0))   # pointing at it


def test_entering_reach_hand_error_is_continuous():
    """A target coming back from 2x the reach into reach: the hand error falls continuously (no
    jump larger than the target's own step) and the hand is on target once reachable."""
    rng = np.random.default_rng(4)
    for _ in range(8):
        q = rng.uniform(RIGHT.lower, RIGHT.upper)
        q[3] = max(q[3], 0.6)
        fk = arm_fk(RIGHT, q)
        goal, rot = fk.points[0, 3], fk.tip_rot[0]
        d = goal / np.linalg.norm(goal)
        s = np.linspace(2.0 * RIGHT.reach, np.linalg.norm(goal), 90)
        p = np.concatenate([s[:, None] * d, np.repeat(goal[None], 30, 0)])
        sols = _sweep(RIGHT, p, np.repeat(rot[None], len(p), 0))
        err = np.array([x.pos_err for x in sols])
        step = np.linalg.norm(np.diff(p, axis=0), axis=1)
        assert np.all(np.diff(err) <= step + 1e-3)
        assert sols[-1].reachable and err[-1] < 1e-4


def test_one_target_cost_is_bounded_whatever_the_target(monkeypatch):
    """However hard the target, the live call runs at most the bounded SR steps (core.arm_ik_one
    has no path into the batched solver, whose SR loop and restarts cost ~100 ms where no swivel is
    feasible)."""
    calls = {"fk": 0}
    real_fk = arm_ik_bounded.fk_axes

    def counting(g, q):
        calls["fk"] += 1
        return real_fk(g, q)

    monkeypatch.setattr(arm_ik_bounded, "fk_axes", counting)
    rng = np.random.default_rng(5)
    p = rng.normal(size=(200, 3)) * rng.choice([0.2, 0.6, 2.0], (200, 1))
    r = [axis_rotation(v / np.linalg.norm(v), np.linalg.norm(v)) for v in rng.normal(0, 2.0, (200, 3))]
    q = None
    for pi, ri in zip(p, r):
        calls["fk"] = 0
        sol = solve_arm_ik_one(RIGHT, pi.tolist(), ri.ravel().tolist(), q, None, tol_pos=1e-4)
        assert calls["fk"] <= arm_ik_one._BOUNDED_COLD_ITERS + 2
        assert math.isfinite(sol.pos_err) and math.isfinite(sol.swivel)
        q = sol.q


def test_swivel_of_is_the_swivel_the_analytic_solver_reports():
    from toolpuppet.core.arm_ik import solve_arm_ik
    rng = np.random.default_rng(6)
    q = rng.uniform(RIGHT.lower, RIGHT.upper, (30, 7))
    q[:, 3] = np.clip(q[:, 3], 0.3, None)
    fk = arm_fk(RIGHT, q)
    res = solve_arm_ik(RIGHT, fk.points[:, 3], fk.tip_rot)
    for qi, si in zip(res.q, res.swivel):
        assert abs((swivel_of(G, qi.tolist()) - si + math.pi) % (2 * math.pi) - math.pi) < 1e-6


@pytest.mark.parametrize("hand_roll", [0.0, 0.4, -0.4])
def test_beyond_reach_on_a_shoulder_limit_the_elbow_does_not_bend_further(hand_roll):
    """A tip target beyond reach whose direction lies past the shoulder flexion's limit: the live
    solve holds the shoulder on its limit, and bending the elbow would swing the tip a little nearer
    the target, but an arm reaching for what it cannot reach does not crook; that bend was carried
    on, crooked, when the arm left the limit (the axe's random walk, #12)."""
    seed = [RIGHT.upper[0], math.radians(60.0), 0.0, math.radians(10.0), math.radians(45.0), 0.0, 0.0]
    past = [RIGHT.upper[0] + math.radians(20.0), math.radians(60.0), 0.0, 0.0, math.radians(45.0), 0.0, 0.0]
    _, _, _, tip, cols, _ = fk_axes(G, past)
    target = 2.0 * np.array(tip)
    rot = (np.array(cols).T @ axis_rotation(np.array([1.0, 0.0, 0.0]), hand_roll)).ravel()
    q = seed
    for _ in range(40):
        sol = solve_arm_ik_one(RIGHT, target, rot, q)
        assert not sol.reachable and sol.q[3] <= seed[3] + 1e-9
        q = sol.q
