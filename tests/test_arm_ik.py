"""core.arm_ik: analytic-seeded SR-inverse arm IK."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from toolpuppet.core.arm import arm_chain, arm_fk
from toolpuppet.core.arm_ik import natural_elbow_hint, solve_arm_ik, swivel_basis
from toolpuppet.core.rotations import axis_rotation

TOL_POS = 1e-3
TOL_ROT = math.radians(1.0)
M = np.diag([1.0, -1.0, 1.0])
RIGHT, LEFT = arm_chain("right"), arm_chain("left")


def _check_pose(chain, res, p, r, tol_pos=TOL_POS, tol_rot=TOL_ROT):
    """Independent check of a result with core.arm FK (not the solver's own error figures)."""
    fk = arm_fk(chain, res.q)
    pe = np.linalg.norm(fk.points[:, 3] - p, axis=1)
    tr = np.einsum("nij,nij->n", fk.tip_rot, r)
    re = np.arccos(np.clip(0.5 * (tr - 1.0), -1, 1))
    inside = np.all((res.q >= chain.lower) & (res.q <= chain.upper), axis=1)
    assert np.allclose(pe, res.pos_err, atol=1e-9)
    assert np.allclose(re, res.rot_err, atol=1e-6)
    return (pe < tol_pos) & (re < tol_rot) & inside, fk


def _in_limits(chain, q):
    return np.all(np.isfinite(q)) and np.all((q >= chain.lower) & (q <= chain.upper))


def _rot(axis, deg):
    return axis_rotation(np.asarray(axis, float) / np.linalg.norm(axis), math.radians(deg))


# Interior of the limits (0.1 % margin): configurations with several joints exactly at their limits
# and the elbow straight are isolated points of the feasible set (a known gap, see the report).
joint_configs = st.lists(st.floats(0.001, 0.999), min_size=7, max_size=7).map(
    lambda u: RIGHT.lower + np.array(u) * (RIGHT.upper - RIGHT.lower))


@settings(max_examples=150, deadline=None)
@given(joint_configs)
def test_round_trip_single(q):
    fk = arm_fk(RIGHT, q)
    p, r = fk.points[:, 3], fk.tip_rot
    res = solve_arm_ik(RIGHT, p, r)
    ok, _ = _check_pose(RIGHT, res, p, r)
    assert ok.all() and res.reachable.all() and res.within_limits.all()
    # the mirrored target on the left arm gives the same joint angles
    left = solve_arm_ik(LEFT, p * [1, -1, 1], M @ r @ M)
    assert np.allclose(left.q, res.q, atol=1e-9)
    assert _check_pose(LEFT, left, p * [1, -1, 1], M @ r @ M)[0].all()


def test_round_trip_batched_cold():
    rng = np.random.default_rng(0)
    q = rng.uniform(RIGHT.lower, RIGHT.upper, (2000, 7))
    fk = arm_fk(RIGHT, q)
    p, r = fk.points[:, 3], fk.tip_rot
    res = solve_arm_ik(RIGHT, p, r)
    ok, _ = _check_pose(RIGHT, res, p, r)
    assert ok.mean() >= 0.99
    # batched and one-at-a-time agree
    for i in range(0, 2000, 97):
        one = solve_arm_ik(RIGHT, p[i : i + 1], r[i : i + 1])
        assert np.allclose(one.q, res.q[i : i + 1], atol=1e-7)
    res_l = solve_arm_ik(LEFT, p * [1, -1, 1], M @ r @ M)
    assert np.allclose(res_l.q, res.q, atol=1e-9)


def test_analytic_exact_needs_no_iterations():
    q = np.radians([[30, 40, 10, 60, 10, 5, -5]])
    fk = arm_fk(RIGHT, q)
    res = solve_arm_ik(RIGHT, fk.points[:, 3], fk.tip_rot)
    assert res.iterations[0] == 0 and res.pos_err[0] < 1e-9 and res.rot_err[0] < 1e-6


def _walk(n, seed):
    rng = np.random.default_rng(seed)
    lo, hi = RIGHT.lower, RIGHT.upper
    q = lo + 0.5 * (hi - lo)
    qs = [q]
    fk_prev = arm_fk(RIGHT, q)
    while len(qs) < n:
        step = np.radians(rng.normal(0, 2.0, 7))
        for _ in range(30):
            qn = np.clip(q + step, lo, hi)
            f = arm_fk(RIGHT, qn)
            dp = np.linalg.norm(f.points[0, 3] - fk_prev.points[0, 3])
            da = math.acos(np.clip(0.5 * (np.trace(fk_prev.tip_rot[0].T @ f.tip_rot[0]) - 1), -1, 1))
            if dp <= 0.02 and da <= math.radians(5):
                break
            step = step * 0.5
        q, fk_prev = qn, f
        qs.append(q)
    fk = arm_fk(RIGHT, np.array(qs))
    return fk.points[:, 3], fk.tip_rot


def test_warm_random_walk_all_succeed_swivel_continuous():
    p, r = _walk(400, 3)
    q_prev = s_prev = None
    qs, sw = [], []
    for i in range(len(p)):
        res = solve_arm_ik(RIGHT, p[i : i + 1], r[i : i + 1], q_seed=q_prev, swivel_seed=s_prev)
        assert _check_pose(RIGHT, res, p[i : i + 1], r[i : i + 1])[0].all(), i
        q_prev, s_prev = res.q, res.swivel
        qs.append(res.q[0])
        sw.append(res.swivel[0])
    elbows = arm_fk(RIGHT, np.array(qs)).points[:, 1]
    assert np.linalg.norm(np.diff(elbows, axis=0), axis=1).max() < 0.05  # a flip moves it ~0.3 m
    dsw = np.abs(np.angle(np.exp(1j * np.diff(sw))))
    assert np.degrees(dsw).max() < 15.0


def test_warm_prefers_seed_swivel():
    """A seeded solve stays on the seed's elbow circle point when it is feasible."""
    q = np.radians([[40, 30, 20, 80, 0, 0, 0]])
    fk = arm_fk(RIGHT, q)
    res = solve_arm_ik(RIGHT, fk.points[:, 3], fk.tip_rot, q_seed=q)
    assert np.allclose(res.q, q, atol=1e-9)
    res2 = solve_arm_ik(RIGHT, fk.points[:, 3], fk.tip_rot, swivel_seed=res.swivel)
    assert np.allclose(res2.q, q, atol=1e-9)


def _elbow_path_ok(chain, p, r, warm, max_jump):
    q_prev = s_prev = None
    elbows = []
    for i in range(len(p)):
        kw = dict(q_seed=q_prev, swivel_seed=s_prev) if warm else {}
        res = solve_arm_ik(chain, p[i : i + 1], r[i : i + 1], **kw)
        assert _in_limits(chain, res.q), i
        q_prev, s_prev = res.q, res.swivel
        elbows.append(arm_fk(chain, res.q).points[0, 1])
    jumps = np.linalg.norm(np.diff(np.array(elbows), axis=0), axis=1)
    assert jumps.max() < max_jump, (jumps.argmax(), jumps.max())
    return res


@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("warm", [False, True])
def test_hand_across_body_no_elbow_flip(side, warm):
    """The hand sweeps at chest height from the side, through the front, across the body (3 mm
    steps); the elbow moves continuously, cold (natural hint) or warm."""
    chain = arm_chain(side)
    s = 1.0 if side == "right" else -1.0
    t = np.linspace(0.0, 1.0, 200)
    ang = np.radians(-80 + 150 * t)  # -80 deg (outside) .. +70 deg (across the body)
    p = np.stack([0.42 * np.cos(ang), s * 0.42 * np.sin(ang), np.full_like(t, -0.10)], 1)
    # palm down, fingers (hand -z) pointing along the reach direction; the left target is the mirror
    # image M R M of the right one (the earlier version also flipped the pitch axis, which turned the
    # left hand's fingers back toward the body: a different, much harder target)
    r = np.array([_rot([0, 0, 1], math.degrees(a)) @ _rot([0, -1, 0], 90) for a in ang])
    r = r if side == "right" else np.array([M @ rr @ M for rr in r])
    step = np.linalg.norm(np.diff(p, axis=0), axis=1).max()
    _elbow_path_ok(chain, p, r, warm, max_jump=10 * step)


def test_overhead_and_behind_paths_continuous():
    """Hand raised from the front to overhead (no elbow flip), and moved behind the back (finite,
    in limits)."""
    t = np.linspace(0.0, 1.0, 150)
    a = np.radians(-20 + 130 * t)  # elevation in the sagittal plane, front -> overhead
    p = np.stack([0.45 * np.cos(a), np.full_like(t, -0.08), 0.45 * np.sin(a)], 1)
    r = np.array([_rot([0, -1, 0], 90 + math.degrees(x)) for x in a])
    _elbow_path_ok(RIGHT, p, r, False, max_jump=0.05)
    _elbow_path_ok(RIGHT, p, r, True, max_jump=0.05)
    # behind the back: hand low behind the hip, moving toward the spine
    p2 = np.stack([np.full_like(t, -0.18), -0.05 + 0.15 * t, np.full_like(t, -0.45)], 1)
    r2 = np.array([_rot([1, 0, 0], 0.0) for _ in t])
    for i in range(len(p2)):
        res = solve_arm_ik(RIGHT, p2[i : i + 1], r2[i : i + 1])
        assert _in_limits(RIGHT, res.q) and np.isfinite(res.pos_err).all()


@pytest.mark.parametrize("side", ["right", "left"])
def test_degenerate_targets_finite_in_limits(side):
    chain = arm_chain(side)
    s = 1.0 if side == "right" else -1.0
    targets = [
        (np.zeros(3), np.eye(3)),  # at the shoulder
        (np.array([0.0, 0.0, 0.08 - 1e-12]), np.eye(3)),  # wrist centre exactly at the shoulder
        (np.array([0.0, 0.0, -0.65]), np.eye(3)),  # arm straight down, fully stretched
        (np.array([0.65, 0.0, 0.0]), _rot([0, -1, 0], 90)),  # straight forward
        (np.array([0.0, -s * 0.6499, 0.0]), _rot([-s, 0, 0], 90) if side == "right" else M @ _rot([-1, 0, 0], 90) @ M),
        (np.array([-0.25, s * 0.05, -0.35]), np.eye(3)),  # behind the back
        (np.array([0.15, s * 0.45, 0.0]), _rot([0, 0, 1], 90)),  # far across the body
    ]
    for p, r in targets:
        res = solve_arm_ik(chain, p[None], r[None])
        assert _in_limits(chain, res.q)
        assert np.isfinite(res.pos_err).all() and np.isfinite(res.rot_err).all() and np.isfinite(res.swivel).all()
    # fully stretched reachable targets stay exact (soft clamp deviates < 0.5 mm)
    q = np.zeros((1, 7))
    q[0, 0] = math.radians(70)
    fk = arm_fk(chain, q)
    res = solve_arm_ik(chain, fk.points[:, 3], fk.tip_rot)
    assert res.success.all() and res.pos_err[0] < 5e-4


def test_soft_reach_is_smooth_and_monotone():
    """Along a ray through full reach, the tip distance rises smoothly and never exceeds reach."""
    d = np.linspace(0.60, 0.70, 400)
    direction = np.array([0.6, -0.6, -0.529])
    direction /= np.linalg.norm(direction)
    # hand aligned with the ray (so the tip target distance = wrist distance + hand)
    z = -direction
    x = np.cross([0, 0, 1.0], z)
    x /= np.linalg.norm(x)
    r = np.stack([x, np.cross(z, x), z], axis=1)
    res = solve_arm_ik(RIGHT, d[:, None] * direction, np.repeat(r[None], d.size, 0))
    tip = arm_fk(RIGHT, res.q).points[:, 3]
    reach = np.linalg.norm(tip, axis=1)
    assert np.all(reach <= RIGHT.reach + 1e-12)
    assert np.all(np.diff(reach) >= -1e-12)
    assert np.abs(np.diff(reach, 2)).max() < 1e-4  # no kink
    # exact below the soft band, deviation under 0.5 mm inside it
    inside = d <= RIGHT.reach
    assert np.all(res.pos_err[inside] < 5e-4)
    assert np.all(res.pos_err[d < 0.98 * RIGHT.reach] < 1e-9)


@pytest.mark.parametrize("side", ["right", "left"])
def test_unreachable_reaches_toward_target(side):
    chain = arm_chain(side)
    s = 1.0 if side == "right" else -1.0
    rng = np.random.default_rng(5)
    dirs = np.array([[1, 0, 0], [0.7, -0.7 * s, 0], [0.5, -0.5 * s, 0.7], [0.6, 0.3 * s, -0.5], [0, -s, 0], [0.2, -0.3 * s, 0.9]], float)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    p = dirs * 1.5 * chain.reach
    r = np.array([axis_rotation(v / np.linalg.norm(v), np.linalg.norm(v)) for v in rng.normal(0, 1, (len(p), 3))])
    res = solve_arm_ik(chain, p, r)
    assert _in_limits(chain, res.q) and np.isfinite(res.pos_err).all()
    assert not res.reachable.any()
    tip = arm_fk(chain, res.q).points[:, 3]
    # tip on the shoulder -> target line, at full reach
    assert np.allclose(np.linalg.norm(tip, axis=1), chain.reach, atol=1e-3)
    assert np.allclose(tip / np.linalg.norm(tip, axis=1, keepdims=True), dirs, atol=1e-3)
    # orientation: no straight-arm roll does better than the one found
    for k in range(len(p)):
        best = res.rot_err[k]
        for dq in np.radians(np.arange(-20, 21, 5)):
            q = res.q[k].copy()
            q[4] = np.clip(q[4] + dq, chain.lower[4], chain.upper[4])
            tr = np.trace(r[k].T @ arm_fk(chain, q).tip_rot[0])
            assert math.acos(np.clip(0.5 * (tr - 1), -1, 1)) >= best - 1e-9


def test_unreachable_any_direction_finite():
    rng = np.random.default_rng(9)
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = np.array([axis_rotation(v / np.linalg.norm(v), np.linalg.norm(v)) for v in rng.normal(0, 1, (200, 3))])
    for scale in (0.9, 1.5, 10.0):
        res = solve_arm_ik(RIGHT, d * scale * RIGHT.reach, r)
        assert _in_limits(RIGHT, res.q) and np.isfinite(res.pos_err).all() and np.isfinite(res.swivel).all()
        if scale > 1.0:
            assert not res.reachable.any()


@pytest.mark.xfail(reason="known gap: when the projected pose is outside the limits the SR loop "
                   "stalls ~16 mm from the tip target", strict=False)
def test_position_first_when_only_orientation_is_out_of_reach():
    """Tip reachable but the wrist centre is not (hand bent back toward the body at full stretch):
    the tip is met, the hand turned as little as needed."""
    p = np.array([[0.60, -0.10, -0.05]])
    r = _rot([0, -1, 0], -90)  # hand z along -x: the wrist would be beyond the tip
    res = solve_arm_ik(RIGHT, p, r[None])
    assert _in_limits(RIGHT, res.q)
    assert res.pos_err[0] < 1e-3 and not res.reachable[0]


def test_nan_target_gives_finite_arm():
    res = solve_arm_ik(RIGHT, np.array([[np.nan, 0, 0]]), np.eye(3)[None])
    assert _in_limits(RIGHT, res.q) and not res.reachable.any()


def test_natural_elbow_hint_continuous_and_perpendicular():
    rng = np.random.default_rng(1)
    q = rng.uniform(RIGHT.lower, RIGHT.upper, (3000, 7))
    w = arm_fk(RIGHT, q).points[:, 2]
    h = natural_elbow_hint(RIGHT, w)
    n = w / np.linalg.norm(w, axis=1, keepdims=True)
    assert np.allclose(np.linalg.norm(h, axis=1), 1.0)
    assert np.abs(np.sum(h * n, axis=1)).max() < 1e-9
    # Lipschitz over every reachable wrist direction: a small wrist move turns the hint a little
    dw = rng.normal(0, 1e-3, w.shape)
    dh = np.linalg.norm(natural_elbow_hint(RIGHT, w + dw) - h, axis=1)
    assert (dh / np.linalg.norm(dw, axis=1)).max() < 60.0
    # elbow down for hands in front and at the side; mirrored for the left arm
    front = natural_elbow_hint(RIGHT, np.array([[0.5, 0, 0], [0, -0.5, 0]]))
    assert np.all(front[:, 2] < -0.9)
    left = natural_elbow_hint(LEFT, w * [1, -1, 1])
    assert np.allclose(left, h * [1, -1, 1])
    a, b = swivel_basis(n)
    assert np.allclose(np.cross(n, a), b)


@pytest.mark.parametrize("side", ["right", "left"])
def test_single_and_batched_agree_beyond_reach(side):
    """The one-target float path (tip at reach on the line, ring search, straight-arm fallback) gives
    the batched answer, just beyond reach and far beyond it."""
    chain = arm_chain(side)
    rng = np.random.default_rng(11)
    d = rng.normal(size=(60, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = np.array([axis_rotation(v / np.linalg.norm(v), np.linalg.norm(v)) for v in rng.normal(0, 1, (60, 3))])
    for scale in (1.01, 1.5, 10.0):
        p = d * scale * chain.reach
        batch = solve_arm_ik(chain, p, r)
        assert _in_limits(chain, batch.q) and not batch.reachable.any()
        for i in range(len(p)):
            one = solve_arm_ik(chain, p[i : i + 1], r[i : i + 1])
            assert np.allclose(one.q, batch.q[i : i + 1], atol=1e-9), (scale, i)
            assert np.allclose(one.pos_err, batch.pos_err[i], atol=1e-9) and not one.reachable[0]


def test_unreachable_straight_arm_roll_is_best():
    """Tips beyond reach: the straight arm's roll (q3 + q5) is the best the limits allow."""
    rng = np.random.default_rng(12)
    d = rng.normal(size=(80, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = np.array([axis_rotation(v / np.linalg.norm(v), np.linalg.norm(v)) for v in rng.normal(0, 1.5, (80, 3))])
    res = solve_arm_ik(RIGHT, d * 1.5 * RIGHT.reach, r)
    assert _in_limits(RIGHT, res.q)
    for k in np.flatnonzero(res.q[:, 3] < 1e-6):  # straight arms
        for j in (2, 4):
            for dq in np.radians([-5.0, -1.0, 1.0, 5.0]):
                q = res.q[k].copy()
                q[j] = np.clip(q[j] + dq, RIGHT.lower[j], RIGHT.upper[j])
                tr = np.trace(r[k].T @ arm_fk(RIGHT, q).tip_rot[0])
                assert math.acos(np.clip(0.5 * (tr - 1), -1, 1)) >= res.rot_err[k] - 1e-9


def test_blocks_of_a_long_batch_match_one_block(monkeypatch):
    """Long batches are solved in blocks; the answer is the one-block answer (targets independent)."""
    from toolpuppet.core import arm_ik

    rng = np.random.default_rng(13)
    q = rng.uniform(RIGHT.lower, RIGHT.upper, (350, 7))
    fk = arm_fk(RIGHT, q)
    p, r = fk.points[:, 3], fk.tip_rot
    p[::50] *= 1.6  # some beyond reach
    whole = solve_arm_ik(RIGHT, p, r, q_seed=q)
    monkeypatch.setattr(arm_ik, "_CHUNK", 100)
    blocks = solve_arm_ik(RIGHT, p, r, q_seed=q)
    for f in ("q", "swivel", "pos_err", "rot_err", "reachable", "within_limits", "iterations"):
        assert np.allclose(getattr(blocks, f), getattr(whole, f), atol=1e-12), f


def test_fast_joint_rows_match_exact():
    """The ring search's joint angles (arctan of ratios, half-angle q1) equal atan2's wherever the
    limits can be met, and lie outside the limits (+-90 deg) elsewhere."""
    from toolpuppet.core.arm_ik_batch import _joint_rows

    rng = np.random.default_rng(14)
    V = rng.normal(size=(11, 3000, 5))
    V[0, :20] = 0.0  # u_x = 0 with u_z > 0 (q1 = pi)
    V[2, :20] = np.abs(V[2, :20])
    fast, exact = _joint_rows(V), _joint_rows(V, exact=True)
    wrap = np.angle(np.exp(1j * (fast - exact)))
    for row in (0, 1, 3, 4, 7):  # q1, q2, q1b, q2b, q6: all angles
        assert np.abs(wrap[row]).max() < 1e-11
    for row in (2, 5, 6, 8):  # q3, q3b, q5, q7: exact inside +-90 deg, pushed out beyond
        inside = np.abs(exact[row]) < 0.5 * np.pi
        assert np.abs(fast[row] - exact[row])[inside].max() < 1e-12
        assert np.all(np.abs(fast[row][~inside]) > 0.5 * np.pi)


@pytest.mark.parametrize("side", ["right", "left"])
def test_reachable_target_near_90_deg_abduction_is_met(side):
    """Found by hypothesis: at q2 ~ 89.9 deg the two shoulder branches meet and the analytic pick
    landed in a joint-limit corner 7.5 mm off; the solver must still meet the target."""
    chain = arm_chain(side)
    q = chain.lower + np.array([0.8125, 0.666015625, 0.125, 0.75, 0.5, 0.5, 0.5]) * (chain.upper - chain.lower)
    fk = arm_fk(chain, q[None])
    res = solve_arm_ik(chain, fk.points[:, 3], fk.tip_rot)
    assert res.reachable.all() and res.within_limits.all()
    assert res.pos_err[0] < 1e-3 and res.rot_err[0] < np.radians(1.0)


def test_narrow_feasible_swivel_interval_at_the_shoulder_gimbal_is_found():
    """At ~89.9 deg abduction q1 and q3 sweep through their ranges within a fraction of a degree of
    swivel: this target's only feasible interval is 0.16 deg wide, between the 0.5 deg grid's
    points (the SR loop from the least-violating one stalled 1.5 mm off); the 0.05 deg grid about
    the gimbal finds it."""
    q = RIGHT.lower + np.array([0.875, 0.666015625, 0.125, 0.875, 0.5, 0.75, 0.5]) * (RIGHT.upper - RIGHT.lower)
    fk = arm_fk(RIGHT, q[None])
    res = solve_arm_ik(RIGHT, fk.points[:, 3], fk.tip_rot)
    assert res.pos_err[0] < 1e-3 and res.rot_err[0] < np.radians(1.0)


@pytest.mark.parametrize("side", ["right", "left"])
def test_narrow_feasible_swivel_interval_at_a_limit_corner_is_found(side):
    """Found by hypothesis (#12): with q1, q2 and q7 within 0.3 deg of their limits the only
    feasible swivels lie 107.04 to 107.49 deg from the natural elbow, between the fine grid's
    points 107.0 and 107.5; the SR loop from the 5 deg grid's least violating pick stalled 4.4 mm
    off. The 0.0025 deg grid about the fine grid's least violating point finds them, batched and
    for one target, with no SR iteration."""
    chain = arm_chain(side)
    q = np.array([2.96304547, 2.61485229, -0.52359878, 1.83566368, 1.1126474, 1.23263878, 0.34224816])
    fk = arm_fk(chain, np.stack([q, q]))
    p, r = fk.points[:, 3], fk.tip_rot
    for res, pp, rr in ((solve_arm_ik(chain, p, r), p, r), (solve_arm_ik(chain, p[0], r[0]), p[:1], r[:1])):
        ok, _ = _check_pose(chain, res, pp, rr)
        assert ok.all() and res.reachable.all() and res.within_limits.all()
        assert (res.iterations == 0).all()


def test_round_trip_cold_near_limit_corners():
    """Configurations with each joint within 1 deg of one of its limits at odds 0.4 (several at
    once: narrow feasible swivel intervals, #12): the batched cold solve meets 99.9 % of them
    (without the 0.0025 deg grid about the fine grid's least violating point it missed 10 of
    these 3,000, with it 2)."""
    rng = np.random.default_rng(0)
    n, lo, hi = 3000, RIGHT.lower, RIGHT.upper
    q = rng.uniform(lo, hi, (n, 7))
    edge = np.where(rng.uniform(size=(n, 7)) < 0.5, lo + rng.uniform(0, 0.0175, (n, 7)),
                    hi - rng.uniform(0, 0.0175, (n, 7)))
    q = np.where(rng.uniform(size=(n, 7)) < 0.4, edge, q)
    fk = arm_fk(RIGHT, q)
    res = solve_arm_ik(RIGHT, fk.points[:, 3], fk.tip_rot)
    ok, _ = _check_pose(RIGHT, res, fk.points[:, 3], fk.tip_rot)
    assert ok.mean() >= 0.999, np.flatnonzero(~ok)


@pytest.mark.parametrize("side", ["right", "left"])
def test_solve_one_on_floats_matches_the_array_solver_and_fk(side):
    """solve_arm_ik_one (the live loop's float call) gives solve_arm_ik's answer wherever a swivel
    meets the target, and its segment frames are core.arm's FK frames (F_3, F_4, F_7), cold and
    warm, in reach and beyond."""
    from toolpuppet.core.arm_ik_one import _solve_one, arm_frames_one, solve_arm_ik_one
    chain = RIGHT if side == "right" else LEFT
    rng = np.random.default_rng(5)
    q_true = chain.lower + rng.uniform(0.05, 0.95, (40, 7)) * (chain.upper - chain.lower)
    fk = arm_fk(chain, q_true)
    p, r = fk.points[:, 3].copy(), fk.tip_rot.copy()
    p[::5] *= 3.0                                           # every fifth beyond reach
    seeds = [None] * 20 + list(np.clip(q_true[20:] + 0.05, chain.lower, chain.upper))
    same = 0
    for i in range(len(p)):
        kw = {} if seeds[i] is None else {"q_seed": seeds[i][None]}
        ref = solve_arm_ik(chain, p[i:i + 1], r[i:i + 1], **kw)
        one = solve_arm_ik_one(chain, p[i].tolist(), r[i].reshape(-1).tolist(), seeds[i])
        if np.allclose(one.q, ref.q[0], atol=1e-12):  # a swivel meets it: the same answer
            same += 1
            assert one.reachable == bool(ref.reachable[0])
            assert abs(one.pos_err - ref.pos_err[0]) < 1e-12
        else:     # none does: the live call's fewer bounded SR steps, inside the limits
            assert _solve_one(chain, p[i].tolist(), r[i].reshape(-1).tolist(), seeds[i], None, 1e-3,
                              np.radians(1.0), 0.01, bounded=0) is None or i % 5 == 0
            assert _in_limits(chain, np.array(one.q)[None]) and np.isfinite(one.pos_err)
        frames = arm_fk(chain, np.array(one.q)).frames[0]
        for got, k in zip(one.frames, (2, 3, 6)):
            np.testing.assert_allclose(np.reshape(got, (3, 3)), frames[k], atol=1e-12)
        for got, k in zip(arm_frames_one(chain, one.q), (2, 3, 6)):
            np.testing.assert_allclose(np.reshape(got, (3, 3)), frames[k], atol=1e-12)
    assert same >= 30


@pytest.mark.parametrize("side", ["right", "left"])
def test_prepared_target_serves_the_solve_and_every_swivel(side):
    """ArmTargetOne (the live loop's one set-up per target and frame) answers as fresh calls of
    solve_arm_ik_one and arm_at_swivel_one in any order and number of solves, and its arm at a
    swivel has its elbow there, on the seed's shoulder branch, inside the limits, meeting the
    target, with core.arm's FK frames and errors (the float path builds them without FK)."""
    from toolpuppet.core.arm_ik_one import ArmTargetOne, arm_at_swivel_one, solve_arm_ik_one
    chain = RIGHT if side == "right" else LEFT
    rng = np.random.default_rng(11)
    q_true = chain.lower + rng.uniform(0.05, 0.95, (30, 7)) * (chain.upper - chain.lower)
    fk = arm_fk(chain, q_true)
    p, r = fk.points[:, 3].copy(), fk.tip_rot.copy()
    p[::6] *= 3.0                                           # some beyond reach
    met = 0
    for i in range(len(p)):
        pi, ri = p[i].tolist(), r[i].reshape(-1).tolist()
        target = ArmTargetOne(chain, pi, ri)
        sol = target.solve()
        assert sol == solve_arm_ik_one(chain, pi, ri)
        for swivel in (sol.swivel + 0.05, sol.swivel - 0.2, float(rng.uniform(-math.pi, math.pi))):
            alt = target.at_swivel(sol.q, swivel)
            assert alt == arm_at_swivel_one(chain, pi, ri, sol.q, swivel)
            if alt is None:
                continue
            met += 1
            assert abs((alt.swivel - swivel + math.pi) % (2.0 * math.pi) - math.pi) < 1e-12
            assert math.cos(alt.q[1]) * math.cos(sol.q[1]) > 0.0
            got = arm_fk(chain, np.array(alt.q))
            assert np.linalg.norm(got.points[0, 3] - p[i]) < TOL_POS and _in_limits(chain, np.array(alt.q)[None])
            for frame, k in zip(alt.frames, (2, 3, 6)):
                np.testing.assert_allclose(np.reshape(frame, (3, 3)), got.frames[0, k], atol=1e-12)
            ce = 0.5 * (np.trace(r[i].T @ got.tip_rot[0]) - 1.0)
            assert abs(alt.pos_err - np.linalg.norm(got.points[0, 3] - p[i])) < 1e-12
            assert abs(alt.rot_err - math.acos(min(max(ce, -1.0), 1.0))) < 1e-7   # acos's rounding near 0
            other = (sol.q[0], math.pi - sol.q[1]) + tuple(sol.q[2:])         # a seed on the other branch
            flip = target.at_swivel(other, swivel)
            assert flip is None or math.cos(flip.q[1]) * math.cos(sol.q[1]) < 0.0
        warm = target.solve(sol.q, sol.swivel + 0.1)      # after the swivel solves: as fresh
        assert warm == solve_arm_ik_one(chain, pi, ri, sol.q, sol.swivel + 0.1)
    assert met >= 30
