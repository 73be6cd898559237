"""core.arm_ik's batch search: the proof and the rules that spare it searches (tips beyond reach, the gimbal)."""

from __future__ import annotations

import numpy as np
import pytest

from toolpuppet.core import arm_ik
from toolpuppet.core.arm import arm_chain
from toolpuppet.core.arm_ik import solve_arm_ik
from toolpuppet.core.arm_ik_batch import _shoulder_off_limits
from toolpuppet.core.arm_swivel import _geom
from toolpuppet.core.rotations import axis_rotation


def _targets(side, n, seed, scale=(1.02, 3.0)):
    """Tips `scale` times the reach away in every direction, hands turned every way."""
    chain = arm_chain(side)
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    p = d * rng.uniform(*scale, (n, 1)) * chain.reach
    r = np.array([axis_rotation(v / np.linalg.norm(v), np.linalg.norm(v)) for v in rng.normal(0, 1.5, (n, 3))])
    return chain, p, r


@pytest.mark.parametrize("side", ["right", "left"])
def test_shoulder_proof_changes_no_answer(side, monkeypatch):
    """The answers with the proof are those of the full swivel search, and the proof spares most of
    the searches where the answer is the straight arm (the line off the shoulder's limits)."""
    chain, p, r = _targets(side, 1500, 21)
    fast = solve_arm_ik(chain, p, r, max_iter=10, restarts=False, tol_pos=1e-4, tol_rot=np.radians(0.1))
    proven = []
    real = arm_ik._shoulder_off_limits
    monkeypatch.setattr(arm_ik, "_shoulder_off_limits", lambda g, K: proven.append(real(g, K)) or
                        np.zeros(K.shape[1], dtype=bool))
    slow = solve_arm_ik(chain, p, r, max_iter=10, restarts=False, tol_pos=1e-4, tol_rot=np.radians(0.1))
    for f in ("q", "swivel", "pos_err", "rot_err", "reachable", "within_limits", "iterations"):
        assert np.array_equal(getattr(fast, f), getattr(slow, f)), f
    straight = np.sum(fast.q[:, 3] == 0.0)
    assert proven and proven[0].sum() > 0.5 * straight


def test_shoulder_proof_is_sound_on_a_fine_swivel_grid():
    """Where the proof says so, no swivel on a 0.05 deg grid puts both q1 and q2 inside their limits
    on either shoulder branch (q1 = atan2(u_x, -u_z), q2 = -asin(u_y) of the upper arm u; branch 2:
    q1 -+ pi, pi - q2), and the proof misses few circles where that holds. The upper arm's circles
    about every direction, of radii up to 60 deg (a tip beyond reach has a near-straight arm: its
    circle is a fraction of a degree; the proof holds for any)."""
    chain = arm_chain("right")
    g = _geom(chain, 0.01)
    rng = np.random.default_rng(22)
    n = 4000
    c = rng.normal(size=(n, 3))
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    a = np.cross(c, rng.normal(size=(n, 3)))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(c, a)
    eps = np.radians(rng.uniform(0.0, 60.0, n)) * (rng.uniform(size=n) < 0.8)   # a fifth of them points
    K = np.zeros((11, n, 3))
    K[0:3, :, 0], K[0:3, :, 1], K[0:3, :, 2] = (c * np.cos(eps)[:, None]).T, (a * np.sin(eps)[:, None]).T, \
        (b * np.sin(eps)[:, None]).T
    proven = _shoulder_off_limits(g, K)
    o = np.radians(np.arange(-180.0, 180.0, 0.05))
    u = K[0:3, :, 0:1] + K[0:3, :, 1:2] * np.cos(o) + K[0:3, :, 2:3] * np.sin(o)
    q1 = np.arctan2(u[0], -u[2])
    q2 = -np.arcsin(np.clip(u[1], -1.0, 1.0))
    lo, hi = chain.lower, chain.upper
    inside = lambda v, j: (v >= lo[j]) & (v <= hi[j])  # noqa: E731
    b1 = inside(q1, 0) & inside(q2, 1)
    b2 = inside(q1 - np.copysign(np.pi, q1), 0) & inside(np.pi - q2, 1)
    somewhere = (b1 | b2).any(axis=1)
    assert not somewhere[proven].any()
    assert proven.sum() > 0.9 * (~somewhere).sum() > 0.1 * n


@pytest.mark.parametrize("side", ["right", "left"])
def test_gimbal_rules_change_no_answer(side, monkeypatch):
    """Near the shoulder's gimbal (abduction ~90 deg) the fine grid counts the wrist alone only at
    grid points within 17.5 deg of it, and the 0.0025 deg grid about it skips wrists far outside
    their limits there: the answers are those of the searches without either rule, for targets
    FK puts there (reachable) and the same with the hand turned away (mostly not), in the cold pass."""
    from toolpuppet.core import arm_ik_batch
    from toolpuppet.core.arm import arm_fk

    chain = arm_chain(side)
    rng = np.random.default_rng(23)
    q = rng.uniform(chain.lower, chain.upper, (1200, 7))
    q[:, 1] = np.radians(rng.uniform(75.0, 105.0, 1200))
    fk = arm_fk(chain, q)
    p, r = fk.points[:, 3], fk.tip_rot.copy()
    turn = np.array([axis_rotation(v / np.linalg.norm(v), np.linalg.norm(v)) for v in rng.normal(0, 0.6, (600, 3))])
    r[600:] = r[600:] @ turn
    kw = dict(max_iter=10, restarts=False, tol_pos=1e-4, tol_rot=np.radians(0.1))
    fast = solve_arm_ik(chain, p, r, **kw)
    skipped = []
    real = arm_ik._wrist_violation
    monkeypatch.setattr(arm_ik, "_wrist_violation", lambda g, K, o: skipped.append((real(g, K, o) >= 0.05).sum()) or
                        np.zeros(o.size))
    monkeypatch.setattr(arm_ik_batch, "_NEAR_GIMBAL_UY", -1.0)
    slow = solve_arm_ik(chain, p, r, **kw)
    for f in ("q", "swivel", "pos_err", "rot_err", "reachable", "within_limits", "iterations"):
        assert np.array_equal(getattr(fast, f), getattr(slow, f)), f
    assert sum(skipped) > 10
