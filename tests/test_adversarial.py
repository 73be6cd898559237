"""Out of reach looks intended (#12), live and offline: every shipped tool driven along the
adversarial trajectories of core.adversarial (random walk, beyond reach in every direction, the
wrist's limits, the shoulder's gimbal, behind the back, teleports; 8 s each at 60 Hz) through
`Animator.animate` one frame per call (live) and in one batch call (offline), judged on what a
viewer sees of each arm:

- finite, never NaN; a hand target beyond the arm's reach (shoulder to target > reach + 1 mm) is
  flagged unreachable, and a hand flagged reachable is on its target (1 mm, 1 deg);
- no elbow flip (core.metrics.elbow_flips: the elbow's swivel about the shoulder-wrist axis turning
  more than 45 deg in a frame) and no pop (no arm segment — upper arm, forearm, hand — turning more
  than STEP_DEG in a frame in its clavicle's frame, beyond what the hand target itself turns there:
  its direction from the shoulder or its orientation; the beyond-reach spiral sweeps ~14 deg a
  frame), except at a teleport: from a sample where the tool moved
  more than a metre (60 m/s: no hand does that) and for TELEPORT_S after it the arm may re-solve
  (offline at once, live at its bounded speed), and only finite and flagged are asserted there;
- the trunk carrying the arms does not pop either: the pelvis and spine joints turn at most
  TRUNK_DEG a frame in the world (away from teleports);
- beyond reach, the arm reaches for the target: where the target has been more than 1.1 reaches
  away for SETTLE_S, moves under 3 m/s (the beyond-reach spiral sweeps ~25 m/s), the shoulder has
  moved under 1 m/s meanwhile (the trunk turning under it is the trunk's check) and the answer's
  shoulder is inside its limits (else the target's direction is outside the shoulder's range, and
  the arm stops at the limit, on the best direction about where it is, as live), the
  shoulder-to-hand direction is within POINT_DEG of the shoulder-to-target one and the elbow bent
  less than ELBOW_DEG;
- entering and leaving reach without a pop: within 5 frames of a change of the reachable flag, the
  hand moves at most POP_M a frame more than its target does (9 m/s above the tool's speed).

The thresholds are what a viewer calls intended, measured on the live path's settled frames
(pointing within ~7 deg p95, elbows within ~3.5 deg of straight, segment steps ~12-30 deg where
its bounded steps move the arm at 0.2 rad a frame). Where a path does not meet one yet, the pair
is a strict xfail (NOT_YET) with the figure measured.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest

from toolpuppet.app.profiles import SHIPPED_TOOLS, load_profile
from toolpuppet.core import adversarial
from toolpuppet.core.animator import SIDE_PREFIX, Animator
from toolpuppet.core.metrics import elbow_flips

FRAMES = 480
FPS = adversarial.FPS
STEP_DEG = 40.0           # a segment's turn in a frame: 2,400 deg/s; an elbow flip is >= 45 deg
TELEPORT_M = 1.0
TELEPORT_S = 0.5
SETTLE_S = 0.25
TRUNK_DEG = 10.0          # the pelvis's or a spine joint's turn in a frame: 600 deg/s
POINT_DEG = 15.0
ELBOW_DEG = 10.0
POP_M = 0.15

# (check, tool, path): the figure measured where a path does not meet a bar yet (strict xfails:
# a pair that meets it fails as XPASS, and its entry goes).
NOT_YET: dict[tuple[str, str, str], str] = {
    ("trunk_without_a_pop", "bat", "live"): "the trunk turns 33 deg in a frame",
    ("trunk_without_a_pop", "bat", "batch"): "the trunk turns 33 deg in a frame",
    ("trunk_without_a_pop", "axe", "live"): "the trunk turns 12 deg in a frame",
    ("trunk_without_a_pop", "axe", "batch"): "the trunk turns 12 deg in a frame",
}


def _angle(rel: np.ndarray) -> np.ndarray:
    """Angle (deg) of rotation matrices (..., 3, 3)."""
    return np.degrees(np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)))


@lru_cache(maxsize=None)
def _arms(tool: str, path: str) -> list[dict]:
    """Per trajectory and arm: what the viewer sees (world positions, segment steps, flags)."""
    profile = load_profile(tool)
    anim = Animator(profile)
    skel = profile.skeleton
    out = []
    for name in adversarial.TRAJECTORIES:
        pos, quat, t = adversarial.trajectory(name, SHIPPED_TOOLS.index(tool), FRAMES, profile.work_target)
        anim.reset()
        if path == "live":
            frames = [anim.animate(pos[i], quat[i], t[i]) for i in range(FRAMES)]
            cat = lambda f: np.concatenate([f(p) for p in frames])  # noqa: E731
        else:
            pose = anim.animate(pos, quat, t)
            cat = lambda f: f(pose)  # noqa: E731
        positions, world = cat(lambda p: p.positions), cat(lambda p: p.world_matrices)
        trunk = world[:, [skel.index(j) for j in ("pelvis", "spine1", "spine2", "spine3")]]
        trunk_step = np.r_[0.0, _angle(np.einsum("njab,njac->njbc", trunk[:-1], trunk[1:])).max(axis=1)]
        moved = np.r_[0.0, np.linalg.norm(np.diff(pos, axis=0), axis=1)]
        teleported = np.zeros(FRAMES, bool)
        for i in np.flatnonzero(moved > TELEPORT_M):
            teleported[i:i + int(TELEPORT_S * FPS) + 1] = True
        for side in profile.hands:
            idx = [skel.index(SIDE_PREFIX[side] + j) for j in ("shoulder", "elbow", "wrist", "hand")]
            # in the clavicle's frame: the arm's own turn, not the trunk's (which carries it)
            clav = world[:, skel.index(SIDE_PREFIX[side] + "clavicle")]
            seg = np.einsum("nba,njbc->njac", clav, world[:, idx[:3]])
            turn = _angle(np.einsum("njab,njac->njbc", seg[:-1], seg[1:]))
            target, target_rot = cat(lambda p: p.hand_targets[side][0]), cat(lambda p: p.hand_targets[side][1])
            ray = np.einsum("nba,nb->na", clav, target - positions[:, idx[0]])
            ray /= np.linalg.norm(ray, axis=1, keepdims=True)
            target_rot = np.einsum("nba,nbc->nac", clav, target_rot)
            own = np.maximum(np.degrees(np.arccos(np.clip(np.sum(ray[1:] * ray[:-1], 1), -1.0, 1.0))),
                             _angle(np.einsum("nab,nac->nbc", target_rot[:-1], target_rot[1:])))
            out.append(dict(
                name=name, side=side, chain=anim.chains[side], teleported=teleported, trunk_step=trunk_step,
                finite=bool(np.isfinite(positions).all() and np.isfinite(world).all()),
                shoulder=positions[:, idx[0]], elbow=positions[:, idx[1]], wrist=positions[:, idx[2]],
                hand=positions[:, idx[3]], target=target,
                q=cat(lambda p: p.arm_q[side]), reachable=cat(lambda p: p.reachable[side]),
                pos_err=cat(lambda p: p.hand_pos_err[side]), rot_err=cat(lambda p: p.hand_rot_err[side]),
                step=np.r_[0.0, turn.max(axis=1) - own]))
    return out


@lru_cache(maxsize=None)
def _figures(tool: str, path: str) -> dict[str, float]:
    """The worst figure of each check over the trajectories and arms (0 where nothing to judge)."""
    worst = dict(unflagged=0, off_target_mm=0.0, flips=0, step_deg=0.0, trunk_deg=0.0, point_deg=0.0, elbow_deg=0.0,
                 pop_m=0.0)
    settle = int(SETTLE_S * FPS)
    for a in _arms(tool, path):
        calm, chain = ~a["teleported"], a["chain"]
        dist = np.linalg.norm(a["target"] - a["shoulder"], axis=1)
        worst["unflagged"] += int((a["reachable"] & (dist > chain.reach + 1e-3)).sum())
        on = a["reachable"]
        if on.any():
            off = max(a["pos_err"][on].max() * 1e3, np.degrees(a["rot_err"][on].max()))
            worst["off_target_mm"] = max(worst["off_target_mm"], off)
        worst["flips"] += int((elbow_flips(a["shoulder"], a["elbow"], a["wrist"]) & calm).sum())
        worst["step_deg"] = max(worst["step_deg"], float(a["step"][calm].max()))
        worst["trunk_deg"] = max(worst["trunk_deg"], float(a["trunk_step"][calm].max()))
        # settled beyond reach: far for the last `settle` frames, slow, the shoulder free
        far = dist > 1.1 * chain.reach
        far_run = np.convolve(far, np.ones(settle), "full")[:len(far)] >= settle
        speed = np.r_[0.0, np.linalg.norm(np.diff(a["target"], axis=0), axis=1)] * FPS
        q = a["q"]
        free = np.all((q[:, :3] > chain.lower[:3] + 1e-3) & (q[:, :3] < chain.upper[:3] - 1e-3), axis=1)
        # ... and the trunk carrying the shoulder slowly (a trunk spinning is its own check's)
        sway = np.r_[0.0, np.linalg.norm(np.diff(a["shoulder"], axis=0), axis=1)] * FPS
        steady = np.convolve(sway > 1.0, np.ones(settle), "full")[:len(far)] == 0
        judged = far_run & steady & (speed < 3.0) & free & calm
        if judged.any():
            u, v = (a["hand"] - a["shoulder"])[judged], (a["target"] - a["shoulder"])[judged]
            cos = np.sum(u * v, 1) / np.linalg.norm(u, axis=1) / np.linalg.norm(v, axis=1)
            worst["point_deg"] = max(worst["point_deg"], float(np.degrees(np.arccos(np.clip(cos, -1, 1))).max()))
            worst["elbow_deg"] = max(worst["elbow_deg"], float(np.degrees(np.abs(q[judged, 3])).max()))
        flag = np.flatnonzero(a["reachable"][1:] != a["reachable"][:-1]) + 1
        near = np.zeros(len(dist), bool)
        for i in flag:
            near[max(1, i - 5):i + 6] = True
        near &= calm
        if near.any():
            excess = (np.linalg.norm(np.diff(a["hand"], axis=0), axis=1)
                      - np.linalg.norm(np.diff(a["target"], axis=0), axis=1))
            worst["pop_m"] = max(worst["pop_m"], float(np.r_[0.0, excess][near].max()))
    return worst


CHECKS = {
    "finite_and_flagged": lambda f: f["unflagged"] == 0 and f["off_target_mm"] <= 1.0,
    "no_flip_no_pop": lambda f: f["flips"] == 0 and f["step_deg"] <= STEP_DEG,
    "trunk_without_a_pop": lambda f: f["trunk_deg"] <= TRUNK_DEG,
    "reaches_for_the_target": lambda f: f["point_deg"] <= POINT_DEG and f["elbow_deg"] <= ELBOW_DEG,
    "reach_changes_without_a_pop": lambda f: f["pop_m"] <= POP_M,
}


def _params():
    for check in CHECKS:
        for tool in SHIPPED_TOOLS:
            for path in ("live", "batch"):
                why = NOT_YET.get((check, tool, path))
                marks = [pytest.mark.xfail(strict=True, reason=why)] if why else []
                yield pytest.param(check, tool, path, marks=marks, id=f"{check}-{tool}-{path}")


@pytest.mark.parametrize("check, tool, path", list(_params()))
def test_out_of_reach_looks_intended(check, tool, path):
    arms = _arms(tool, path)
    assert all(a["finite"] for a in arms)
    fig = _figures(tool, path)
    assert CHECKS[check](fig), fig
