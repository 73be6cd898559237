"""The straight arm's best pointing within the shoulder's limits (core.arm_pointing): the
candidates hold the exact best direction (against a dense grid of the limits' box) and every
local maximum of the grid; the track keeps the maximum the arm is at."""

import numpy as np

from toolpuppet.core.arm import arm_chain
from toolpuppet.core.arm_pointing import _direction, pointing_maxima, pointing_track

CHAIN = arm_chain("right")
LO, HI = CHAIN.lower[:2], CHAIN.upper[:2]


def _grid(step_deg=0.5):
    q1 = np.arange(LO[0], HI[0] + 1e-9, np.radians(step_deg))
    q2 = np.arange(LO[1], HI[1] + 1e-9, np.radians(step_deg))
    a, b = np.meshgrid(q1, q2, indexing="ij")
    return a, b, _direction(a, b)


def test_the_best_candidate_is_the_best_direction_of_the_box():
    rng = np.random.default_rng(0)
    t = rng.normal(size=(300, 3))
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    cands, ok = pointing_maxima(LO, HI, t)
    assert np.all((cands >= LO - 1e-12) & (cands <= HI + 1e-12))
    dots = np.einsum("mkc,mc->mk", _direction(cands[..., 0], cands[..., 1]), t)
    _, _, u = _grid()
    grid_best = np.einsum("abc,mc->mab", u, t).reshape(len(t), -1).max(axis=1)
    assert np.all(dots.max(axis=1) >= grid_best - 1e-12)
    assert np.all(dots.max(axis=1) <= grid_best + 1e-4)          # the grid is 0.5 deg
    # the best is flagged a maximum (its gradient points out of the box where it is on an edge)
    assert np.all((ok & (dots >= dots.max(axis=1, keepdims=True) - 1e-12)).any(axis=1))


def test_every_local_maximum_of_the_grid_is_a_candidate():
    """Targets outside the shoulder's range: each strict local maximum of u . t on a 1 deg grid of
    the box lies within 2 deg of a candidate flagged a maximum."""
    rng = np.random.default_rng(1)
    a, b, u = _grid(1.0)
    found = 0
    for t in rng.normal(size=(40, 3)):
        t /= np.linalg.norm(t)
        f = np.pad(u @ t, 1, constant_values=-np.inf)
        c = f[1:-1, 1:-1]
        peak = np.ones_like(c, bool)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                if di or dj:
                    peak &= c > f[1 + di:f.shape[0] - 1 + di, 1 + dj:f.shape[1] - 1 + dj]
        cands, ok = pointing_maxima(LO, HI, t[None])
        maxima = cands[0][ok[0]]
        for i, j in zip(*np.nonzero(peak)):
            found += 1
            assert np.min(np.abs(maxima - [a[i, j], b[i, j]]).max(axis=1)) < np.radians(2.0)
    assert found >= 40


def test_the_track_keeps_its_maximum_and_takes_the_best_after_a_teleport():
    """A target circling outside the shoulder's range (across the body, then below it): the kept
    angles are a maximum every frame, move less than 5 deg a frame while a maximum is within 5 deg
    of the previous frame's (they leave it only where it vanished), and do leave it somewhere on
    the circle; a fresh frame takes the best."""
    s = np.linspace(0.0, 2.0 * np.pi, 400)
    p = np.stack([0.3 * np.cos(s), 0.9 * np.ones_like(s), 0.3 * np.sin(s)], 1)
    n = len(p)
    first = np.r_[True, np.zeros(n - 1, bool)]
    sh = pointing_track(LO, HI, p, np.zeros((n, 2)), first, np.zeros(n, bool))
    t = p / np.linalg.norm(p, axis=1, keepdims=True)
    cands, ok = pointing_maxima(LO, HI, t)
    assert np.all((ok & (np.abs(cands - sh[:, None]).max(axis=2) < 1e-12)).any(axis=1))
    near = (ok[1:] & (np.abs(cands[1:] - sh[:-1, None]).max(axis=2) < np.radians(5.0))).any(axis=1)
    moved = np.abs(np.diff(sh, axis=0)).max(axis=1)
    assert np.all(moved[near] < np.radians(5.0)) and (moved > np.radians(5.0)).any()
    fresh = pointing_track(LO, HI, p, np.zeros((n, 2)), first, np.ones(n, bool))
    dots = np.einsum("mkc,mc->mk", _direction(cands[..., 0], cands[..., 1]), t)
    np.testing.assert_allclose(np.sum(_direction(fresh[:, 0], fresh[:, 1]) * t, 1), dots.max(axis=1), atol=1e-12)
