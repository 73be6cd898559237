"""The batch arm IK's walk over targets no arm meets (core.arm_continuity): answers move onto the
cold ones at a bounded joint speed, in bulk, not one warm solve at a time."""

import numpy as np
import pytest

import toolpuppet.core.arm_continuity as ac
from toolpuppet.core.arm import arm_chain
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
    # ... and arrives on them within each hold
    ends = np.arange(59, n, 60)
    assert np.abs(q[ends] - cold.q[ends]).max() < 1e-9
