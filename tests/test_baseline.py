"""The IK-only baseline: its whole-body Jacobian against finite differences, and that it reaches."""

import numpy as np
import pytest

from toolpuppet.app.profiles import load_profile
from toolpuppet.core.baseline import IKOnlyAnimator
from toolpuppet.core.motions import motion
from toolpuppet.core.rotations import rotation_log


@pytest.mark.parametrize("tool", ["bat", "hammer"])
def test_jacobian_matches_finite_differences(tool):
    base = IKOnlyAnimator(load_profile(tool))
    rng = np.random.default_rng(7)
    n = 3
    root, local, q = base.rest_state(n)
    # a random, non-trivial state: bent spine, arms inside their limits
    dx0 = np.concatenate([rng.normal(0, 0.05, (n, 3)), rng.normal(0, 0.2, (n, 9)),
                          rng.normal(0, 0.3, (n, 7 * len(base.profile.hands)))], axis=1)
    pos, rot, _ = base.pose((root, local, q))
    state = base.step((root, local, q), dx0, rot)
    for s in state[2]:
        c = base.chains[s]
        state[2][s] = np.clip(state[2][s], c.lower + 0.05, c.upper - 0.05)
    pos, rot, _ = base.pose(state)
    jac = base.jacobian(state, pos, rot)
    hands = base._hand_idx
    eps = 1e-6
    for col in range(jac.shape[2]):
        dx = np.zeros((n, jac.shape[2]))
        dx[:, col] = eps
        p2, r2, _ = base.pose(base.step(state, dx, rot))
        dp = (p2[:, hands] - pos[:, hands]) / eps
        dw = rotation_log(r2[:, hands] @ np.swapaxes(rot[:, hands], -1, -2)) / eps
        fd = np.concatenate([dp, dw], axis=-1).reshape(n, -1)
        np.testing.assert_allclose(jac[:, :, col], fd, atol=2e-5, err_msg=f"column {col}")


def test_baseline_reaches_the_grips_by_dragging_the_trunk():
    profile = load_profile("drill")
    t = np.arange(0, 12, 0.5)
    pos, quat = motion(profile.motions[0])(t)
    pose = IKOnlyAnimator(profile).animate(pos, quat, t)
    assert max(e.max() for e in pose.hand_pos_err.values()) < 2e-3
    pelvis = pose.position("pelvis")
    assert np.ptp(pelvis[:, 0]) > 0.05       # the pelvis slides: the feet are dragged along
