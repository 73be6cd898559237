"""The batch arm IK's walk over targets no arm meets (core.arm_continuity): answers move onto the
cold ones at a bounded joint speed, in bulk, not one warm solve at a time; jumps left are eased;
beyond reach the arm keeps the pointing it has (core.arm_pointing)."""

import numpy as np
import pytest

import toolpuppet.core.arm_continuity as ac
from toolpuppet.core.arm import arm_chain, arm_fk
from toolpuppet.core.rotations import quat_to_matrix


def _far_teleports(seed: int, n: int = 300, every: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """Targets 1.2-2.5 m from the shoulder (beyond the 0.65 m arm), held still for `every` frames,
    then teleported to another random point and orientation."""
    rng = np.random.default_rng(seed)
    k = n // every
    d = rng.normal(size=(k, 3))
    p = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(1.2, 2.5, (k, 1))
    quat = rng.normal(size=(k, 4))
    r = quat_to_matrix(quat / np.linalg.norm(quat, axis=1, keepdims=True))
    return np.repeat(p, every, axis=0), np.repeat(r, every, axis=0)


@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_teleports_beyond_reach_ramp_at_bounded_speed_without_single_solves(side, seed, monkeypatch):
    chain = arm_chain(side)
    cfg = ac.Continuity()
    p, r = _far_teleports(seed)
    n = p.shape[0]
    singles = []
    solve = ac.solve_arm_ik

    def counting(chain_, tp, tr, *a, **kw):
        if np.asarray(tp).reshape(-1, 3).shape[0] == 1:
            singles.append(1)
        return solve(chain_, tp, tr, *a, **kw)

    monkeypatch.setattr(ac, "solve_arm_ik", counting)
    q, swivel, reachable = ac.continuous_arm_ik(cfg, chain, p, r, np.full(n, 1 / 60))
    assert not singles
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(swivel))
    assert np.all((q >= chain.lower - 1e-12) & (q <= chain.upper + 1e-12))
    assert not reachable.any()
    cold = solve(chain, p, r, max_iter=cfg.cold_iters, restarts=False, tol_pos=cfg.tol_pos, tol_rot=cfg.tol_rot)
    # held targets: the cold answers stand still, so every joint moves at most ramp_step a frame
    assert np.abs(np.diff(q, axis=0)).max() <= cfg.ramp_step + 1e-9
    # ... and comes to rest within each hold, straight, pointing at the target as near as the cold
    # answer does or nearer (core.arm_pointing: the best the shoulder's limits allow after a jump)
    ends = np.arange(59, n, 60)
    assert np.array_equal(q[ends], q[ends - 1]) and np.abs(q[ends, 3]).max() < 1e-6
    assert np.all(_pointing_off(chain, q[ends], p[ends]) <= _pointing_off(chain, cold.q[ends], p[ends]) + 1e-9)


def _pointing_off(chain, q, p):
    """Angle (rad) between the shoulder -> tip and shoulder -> target directions."""
    tip = arm_fk(chain, q).points[:, 3]
    cos = np.sum(tip * p, 1) / np.linalg.norm(tip, axis=1) / np.linalg.norm(p, axis=1)
    return np.arccos(np.clip(cos, -1.0, 1.0))


def test_a_fast_strike_at_30_fps_is_motion_and_a_change_of_branch_is_still_eased():
    """A joint opening 30 deg a frame at 30 fps (900 deg/s: a chopper's elbow at the strike) is the
    arm's motion, left as it is and reached; the same 30 deg a frame at 60 fps (1800 deg/s), or a
    1.5 rad change of branch at 30 fps, is a jump and eased."""
    chain = arm_chain("right")
    cfg = ac.Continuity()
    q = np.full((40, 7), 0.3)
    q[:, 3] = np.clip(0.2 + np.radians(30.0) * np.clip(np.arange(40) - 10, 0, 4), 0.0, 2.6)
    p, both = np.zeros((40, 3)), np.ones(40, bool)
    for fps, eased_some in ((30.0, False), (60.0, True)):
        eased, reach = q.copy(), both.copy()
        changed = ac._ease_jumps(cfg, chain.lower, chain.upper, p, eased, reach, np.full(40, 1 / fps))
        assert (changed.size > 0) == eased_some, fps
        assert reach.all() != eased_some and np.array_equal(eased, q) != eased_some
    q[20:, 0] = 1.8
    eased, reach = q.copy(), both.copy()
    changed = ac._ease_jumps(cfg, chain.lower, chain.upper, p, eased, reach, np.full(40, 1 / 30))
    assert changed.min() < 20 <= changed.max() and not reach[changed].any()


def test_a_jump_is_eased_over_the_unreached_frames_first_and_a_teleport_is_not():
    """Entering reach on another branch (frames 0-29 no arm meets, 30-59 met, the answers 1.5 rad
    apart at frame 30): the jump is spread over the unreached frames before it, at most ease_step a
    frame, the reached ones untouched; a jump between two reached frames is spread about it, the
    frames it takes flagged unreachable; where the target itself moved more than `teleport` the
    arm jumps with it."""
    chain = arm_chain("right")
    cfg = ac.Continuity()
    q = np.full((60, 7), 0.3)
    q[30:, 0] = 1.8
    reachable = np.r_[np.zeros(30, bool), np.ones(30, bool)]
    p, dt = np.zeros((60, 3)), np.full(60, 1 / 60)
    eased, reach = q.copy(), reachable.copy()
    changed = ac._ease_jumps(cfg, chain.lower, chain.upper, p, eased, reach, dt)
    assert np.abs(np.diff(eased, axis=0)).max() <= cfg.ease_step + 1e-12
    assert changed.min() >= 15 and changed.max() == 29 and np.array_equal(eased[30:], q[30:])
    assert np.array_equal(reach, reachable)
    both = np.ones(60, bool)
    eased, reach = q.copy(), both.copy()
    changed = ac._ease_jumps(cfg, chain.lower, chain.upper, p, eased, reach, dt)
    assert np.abs(np.diff(eased, axis=0)).max() <= cfg.ease_step + 1e-12
    assert changed.min() < 30 <= changed.max() and not reach[changed].any() and reach.sum() == 60 - changed.size
    p[30:] = [2.0, 0.0, 0.0]
    eased, reach = q.copy(), reachable.copy()
    assert ac._ease_jumps(cfg, chain.lower, chain.upper, p, eased, reach, dt).size == 0
    assert np.array_equal(eased, q)
