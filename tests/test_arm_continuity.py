"""The batch arm IK's walk over targets no arm meets (core.arm_continuity): answers move onto the
cold ones at a bounded joint speed, in bulk, not one warm solve at a time; jumps left are eased;
beyond reach the arm keeps the pointing it has (core.arm_pointing)."""

import numpy as np
import pytest

import toolpuppet.core.arm_continuity as ac
from toolpuppet.app.mocap import import_mocap
from toolpuppet.app.profiles import CALIBRATION_DIR
from toolpuppet.core.animator import SIDE_PREFIX, Animator
from toolpuppet.core.arm import arm_chain, arm_fk
from toolpuppet.core.metrics import elbow_flips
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


def _flip_at(fps: float, seconds: float = 2.0, at: float = 1.0):
    """An arm holding still while its solver's answer flips at `at` s (q1 + 1.5 rad, the target
    unchanged: no motion of the target explains it), sampled at `fps`: targets, dt, q, times."""
    chain = arm_chain("right")
    t = np.arange(int(seconds * fps)) / fps
    q = np.tile([0.3, 0.2, 0.1, 1.0, 0.1, 0.1, 0.1], (t.size, 1))
    fk = arm_fk(chain, q)
    q[t >= at, 0] += 1.5
    return chain, fk.points[:, 3], fk.tip_rot, np.full(t.size, 1.0 / fps), q, t


def test_a_fast_strike_is_motion_and_the_same_joints_against_a_still_target_a_jump():
    """A chopper's elbow opening 30 deg a frame (900 deg/s at 30 fps, 1800 at 60), the targets where
    the arm puts the hand, is the arm's motion at either rate: left as it is and reached. The same
    joints against a target that stays where it was are a jump, eased."""
    chain = arm_chain("right")
    cfg = ac.Continuity()
    q = np.full((40, 7), 0.3)
    q[:, 3] = np.clip(0.2 + np.radians(30.0) * np.clip(np.arange(40) - 10, 0, 4), 0.0, 2.6)
    fk, still = arm_fk(chain, q), arm_fk(chain, np.full((40, 7), 0.3))
    for fps in (30.0, 60.0):
        eased, reach = q.copy(), np.ones(40, bool)
        assert ac._ease_jumps(cfg, chain, fk.points[:, 3], fk.tip_rot, np.full(40, 1 / fps), eased, reach).size == 0
        assert reach.all() and np.array_equal(eased, q)
        changed = ac._ease_jumps(cfg, chain, still.points[:, 3], still.tip_rot, np.full(40, 1 / fps), eased, reach)
        assert changed.min() < 14 and not reach[changed].any()


def test_a_jump_is_eased_over_the_unreached_frames_first_and_a_teleport_is_not():
    """Entering reach on another branch (the first second no arm meets, the next met, the answers
    1.5 rad apart at 1 s): the jump is spread over the unreached frames before it, at most
    ease_rate dt a frame, the reached ones untouched; a jump between two reached frames is spread
    about it, the frames it takes flagged unreachable; where the target itself moved more than
    `teleport` the arm jumps with it."""
    cfg = ac.Continuity()
    chain, p, r, dt, q, t = _flip_at(30.0)
    k = int(np.flatnonzero(t >= 1.0)[0])
    reachable = t >= 1.0
    eased, reach = q.copy(), reachable.copy()
    changed = ac._ease_jumps(cfg, chain, p, r, dt, eased, reach)
    assert np.abs(np.diff(eased, axis=0)).max() <= cfg.ease_rate * dt[0] + 1e-12
    assert changed.min() >= k - 15 and changed.max() == k - 1 and np.array_equal(eased[k:], q[k:])
    assert np.array_equal(reach, reachable)
    both = np.ones(t.size, bool)
    eased, reach = q.copy(), both.copy()
    changed = ac._ease_jumps(cfg, chain, p, r, dt, eased, reach)
    assert np.abs(np.diff(eased, axis=0)).max() <= cfg.ease_rate * dt[0] + 1e-12
    assert changed.min() < k <= changed.max() and not reach[changed].any() and reach.sum() == t.size - changed.size
    p = p.copy()
    p[k:] += [2.0, 0.0, 0.0]
    eased, reach = q.copy(), reachable.copy()
    assert ac._ease_jumps(cfg, chain, p, r, dt, eased, reach).size == 0
    assert np.array_equal(eased, q)


@pytest.mark.parametrize("fps", [15.0, 30.0, 60.0, 120.0])
def test_the_ease_does_not_depend_on_the_frame_rate(fps):
    """The same flip sampled at 15-120 frames/s is eased over the same time (within a frame) at the
    same joint speed; the same fast real motion (6 rad/s at the shoulder, the targets where the arm
    puts the hand: 23 deg a frame at 15 frames/s) is eased at none of them."""
    cfg = ac.Continuity()
    chain, p, r, dt, q, t = _flip_at(fps)
    eased, reach = q.copy(), np.ones(t.size, bool)
    changed = ac._ease_jumps(cfg, chain, p, r, dt, eased, reach)
    span = (changed.size + 1) / fps
    assert span == pytest.approx(1.5 / cfg.ease_rate, abs=1.0 / fps)
    assert np.abs(np.diff(eased, axis=0)).max() * fps <= cfg.ease_rate + 1e-9
    swing = np.tile([0.3, 0.2, 0.1, 1.0, 0.1, 0.1, 0.1], (t.size, 1))
    swing[:, 0] = -1.0 + 1.5 * np.sin(4.0 * t)
    fk = arm_fk(chain, swing)
    moved, reach = swing.copy(), np.ones(t.size, bool)
    assert ac._ease_jumps(cfg, chain, fk.points[:, 3], fk.tip_rot, dt, moved, reach).size == 0
    assert np.array_equal(moved, swing) and reach.all()


def test_a_real_swing_through_a_wrapped_shoulder_stays_on_its_targets_in_batch():
    """The CMU golfer's finish on the bat (frames 40-76 of the clip, 30 frames/s): the lower (left)
    arm's shoulder angles wrap to the equivalent ones (q1 − π, π − q2, q3 + π, a 161 deg joint step
    between frames 59 and 60, its segments turning at most 28 deg as the hands swing through): no
    jump, so the batch keeps every frame it reaches on its target (the ease took 25 of them off),
    and the viewer sees no elbow flip."""
    take = import_mocap(CALIBRATION_DIR / "mocap" / "cmu_64_01_golf_swing.bvh", "bat")
    a = 40
    pose = Animator(take.profile).animate(take.tool_pos[a:], take.tool_quat[a:], take.t[a:])
    q, reach = pose.arm_q["left"], pose.reachable["left"]
    assert np.degrees(np.abs(np.diff(q[19:21], axis=0)).max()) > 120.0     # the wrap is in the slice
    assert reach[16:].all() and pose.hand_pos_err["left"][16:].max() <= 1e-4
    skel = take.profile.skeleton
    shoulder, elbow, wrist = (pose.positions[:, skel.index(SIDE_PREFIX["left"] + j)]
                              for j in ("shoulder", "elbow", "wrist"))
    assert not elbow_flips(shoulder, elbow, wrist).any()


def test_the_live_ease_leaves_a_real_fast_swing_alone():
    """The same golf finish one frame a call (live): its hands turn ~25 deg a frame at 30 frames/s
    and the live answers change branch as the lower hand comes back into reach; the live ease
    (Animator._eased_one) spreads only jumps against a target turning slowly, so every frame is the
    one the live solve gives without it (the hands on the tool: within 1 cm from frame 16 on)."""
    from dataclasses import replace
    take = import_mocap(CALIBRATION_DIR / "mocap" / "cmu_64_01_golf_swing.bvh", "bat")
    runs = []
    for jump in (ac.Continuity().jump, np.inf):
        anim = Animator(take.profile)
        anim.continuity = replace(anim.continuity, jump=jump)
        frames = [anim.animate(take.tool_pos[i], take.tool_quat[i], take.t[i]) for i in range(40, len(take.t))]
        runs.append((np.concatenate([f.arm_q["left"] for f in frames]),
                     np.concatenate([f.hand_pos_err["left"] for f in frames])))
    (q, err), (q_free, _) = runs
    assert np.degrees(np.abs(np.diff(q_free, axis=0)).max()) > 120.0        # a jump the ease could take
    np.testing.assert_array_equal(q, q_free)
    assert err[16:].max() <= 1e-2
