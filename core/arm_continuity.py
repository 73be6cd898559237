"""Arm IK over a batch of frames that behaves as a warm-started live loop, at batch speed.

`continuous_arm_ik` solves every frame cold (batched), then walks forward keeping each cold answer
that continues the previous frame's (same shoulder branch, swivel within `swivel_step`); where the
elbow would jump to another feasible swivel, frames are solved warm one at a time from the previous
one (as live), or in seeded windows (`_walk`); where no arm meets the target, the arm instead
ramps in joint space onto the cold answers at a bounded speed, a few float operations a frame
(`_ramp`). Offline,
one more thing is possible that live is not: where a jump is forced — the feasible swivel
interval the elbow is in closes as the hand moves (a wrist limit, typically) — the answer after the jump is continued backwards in time, and where
that backward path meets the forward one the frames between take it, so the elbow moves into the
surviving interval before the old one closes instead of flipping (`_splice_forced_jumps`), and
the swivel sequence is low-passed over time and the arms solved again at it, which takes out the
frame-to-frame wobble of the per-frame swivel pick (`_smooth_swivel`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .arm import ArmChain
from .arm_ik import _mirror_rot, solve_arm_ik
from .arm_ik_beyond import _straight_arm_at
from .arm_ik_bounded import swivel_of
from .arm_pointing import pointing_track
from .arm_swivel import _A, _arm_frames, _basis, _fk_components, _geom, _soft_reach


_POINTING_KEEP = 0.2    # rad: a cold answer this near the kept pointing's shoulder angles is kept


@dataclass(frozen=True)
class Continuity:
    """Settings of `continuous_arm_ik`: a swivel step (rad) two frames' answers must stay within to
    continue one another; the half-life (s) of the warm seed's ease toward the natural elbow; the
    seeded window length and the single warm solves before one (frames); the look-back (frames)
    over which a forced jump — a swivel change above `flip` (rad) or a change of shoulder branch —
    is spliced away; the IK tolerances; the SR iterations of the cold pass where no swivel meets a
    target (without restarts: the walk's warm solves take those frames on from their neighbours);
    the largest joint change (rad) with which a target no arm meets continues the previous frame's
    answer (its swivel is no measure there: a straight arm pointing away has none to speak of);
    the standard deviation (s) of the Gaussian the swivel sequence is smoothed with (0: off); the
    largest joint change (rad a frame, beyond the cold answers' own) of the ramp that takes an arm
    onto the cold answers of targets no arm meets; the jumps left (`_ease_jumps`): the joint step
    and the segment turn beyond the target's own (rad) that make one, the joint speed (rad/s) it
    is eased at, and the fastest (rad/s) at which unreached frames alone take it; the target move
    in a frame (m) that is a teleport."""

    swivel_step: float = math.radians(4.0)
    swivel_return_halflife: float = 0.5
    warm_window: int = 120
    warm_rent: int = 48
    look_back: int = 600
    flip: float = math.radians(20.0)
    tol_pos: float = 1e-4
    tol_rot: float = math.radians(0.1)
    cold_iters: int = 10
    unreach_step: float = 0.15
    swivel_smoothing: float = 0.08
    ramp_step: float = 0.2
    jump: float = math.radians(20.0)
    ease_rate: float = 6.0
    ease_rush: float = 12.0
    teleport: float = 0.5


def _continues(sw, c2, sw_prev, c2_prev, keep, step):
    """The answer (swivel, cos q2) continues the previous one (arrays or floats): the same shoulder
    branch and the swivel within `step` of the previous one eased by `keep`."""
    return (c2 * c2_prev > 0.0) & (np.abs((sw - sw_prev * keep + np.pi) % (2.0 * np.pi) - np.pi) < step)


def continuous_arm_ik(cfg: Continuity, chain: ArmChain, p_local: np.ndarray, r_local: np.ndarray, dt: np.ndarray,
                      prev_q: np.ndarray | None = None, prev_s: float | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arm IK of N frames (targets (N, 3), (N, 3, 3) in the shoulder frame, time steps dt (N,)),
    continuing a previous frame's answer (q (7), swivel) when given: q (N, 7), swivel (N,),
    reachable (N,).

    Every frame is first solved cold (batched). Walking forward, a frame keeps its cold answer
    when that continues the previous frame's (a target no arm meets: when no joint moves more than
    `unreach_step`). Where it would not and no arm meets the target, the arm ramps onto the cold
    answers at `ramp_step` a frame (`_ramp`). Elsewhere frames are solved warm one
    at a time from the previous one (as live), until a cold answer continues again or the tip's
    target goes beyond reach (a ramp from there); once
    `warm_rent` of them ran in a row, the frames ahead (`warm_window`) are solved in one batch
    seeded with the previous swivel, eased toward the natural elbow (swivel 0) with half-life
    `swivel_return_halflife`, and its answers are kept while they continue (single warm solves
    where they do not). A window whose answers were mostly not kept doubles the run of single
    solves before the next. Jumps that remain are forced ones, spliced away where the
    backward continuation of the answer after them meets the forward path. So elbows do not
    flip between neighbouring frames, yet return to the natural elbow when the hand allows.
    """
    tol = dict(tol_pos=cfg.tol_pos, tol_rot=cfg.tol_rot)
    keep = np.exp(-np.log(2.0) * np.asarray(dt, dtype=float) / cfg.swivel_return_halflife)
    cold = solve_arm_ik(chain, p_local, r_local, max_iter=cfg.cold_iters, restarts=False, **tol)
    line = _line_targets(_geom(chain, 0.01), p_local, r_local, cold.reachable)
    cold = _pointing_beyond_range(cfg, chain, p_local, r_local, line, cold, prev_q)
    q, swivel, reachable = cold.q.copy(), cold.swivel.copy(), cold.reachable.copy()
    _walk(cfg, chain, p_local, r_local, keep, cold, line, prev_q, prev_s, q, swivel, reachable, tol)
    _splice_forced_jumps(cfg, chain, p_local, r_local, keep, prev_q is None, q, swivel, reachable, tol)
    if cfg.swivel_smoothing > 0.0:
        _smooth_swivel(cfg, chain, p_local, r_local, dt, q, swivel, reachable, tol)
    eased = _ease_jumps(cfg, chain, p_local, r_local, dt, q, reachable)
    if eased.size:
        swivel[eased] = _swivel_batch(_geom(chain, 0.01), q[eased])
    return q, swivel, reachable


def _line_targets(g, p_local, r_local, reachable) -> np.ndarray:
    """Targets no arm meets whose tip itself is beyond reach (core.arm_ik: the arm straight along
    the shoulder -> target line), (N,) bool."""
    dd = np.linalg.norm(p_local + g.H * r_local[:, :, 2], axis=1)
    return ~reachable & (np.linalg.norm(p_local, axis=1) > _soft_reach(_A, dd, g.dmax, g.band) + g.H) & (dd > g.dmax)


def _pointing_beyond_range(cfg, chain, p_local, r_local, line, cold, prev_q):
    """The cold answers of targets whose tip is beyond reach (`line`: the straight arm toward the
    target) kept, run after run of them, on the local best pointing nearest the frame before
    (core.arm_pointing): where a cold answer's shoulder is elsewhere (the other branch of the same
    line, picked for the hand's roll, or the limits' opposite corner when the line is outside the
    shoulder's range) it is replaced by the straight arm there, so the answers do not take turns
    between branches as the target moves (the walk would ramp the arm between them through
    directions far from the target); where the tool teleported (`teleport`), the best."""
    if not line.any():
        return cold
    g = _geom(chain, 0.01)
    p, rt = p_local, r_local
    if chain.mirror:
        p, rt = p_local * [1.0, -1.0, 1.0], _mirror_rot(r_local)
    idx = np.flatnonzero(line)
    begin = np.r_[True, np.diff(idx) > 1]
    before = cold.q[np.maximum(idx - 1, 0), :2]
    if prev_q is not None and idx[0] == 0:
        before[0] = np.asarray(prev_q)[:2]
    jumped = np.r_[prev_q is None, np.linalg.norm(np.diff(p_local, axis=0), axis=1) > cfg.teleport]
    sh = pointing_track(g.lo_arr[:2], g.hi_arr[:2], p[idx], before, begin, jumped[idx])
    moved = np.abs(sh - cold.q[idx, :2]).max(axis=1) > _POINTING_KEEP
    if not moved.any():
        return cold
    q = cold.q.copy()
    q[idx[moved]] = _straight_arm_at(g, sh[moved, 0], sh[moved, 1], rt[idx[moved]])[0]
    return replace(cold, q=q)


def _ease_jumps(cfg, chain, p_local, r_local, dt, q, reachable) -> np.ndarray:
    """Jumps that remain spread over the frames about them (in place); returns the frames changed.

    A jump is where the arm itself turns between frames k − 1 and k more than its target explains
    (`_turn_beyond_target`): a joint moves more than `jump`, and a segment turns by more than `jump`
    beyond the target's own turn and by more than twice that turn (entering reach on another
    branch, a forced flip no splice joined). Shoulder angles that wrap to nearly equivalent ones
    (q1 and q3 by about π, q2 to about π − q2: the upper arm turning little) and real fast motion
    (the segments turning with their target, at whatever frame rate it was sampled) are no jumps. The difference
    d = q_k − q_{k−1} is spread over the m = ceil(max |d| / (`ease_rate` dt_k)) − 1 frames about
    k, so no joint moves faster than `ease_rate` (rad/s) beyond the answers' own motion: frame
    j < k takes q_j + d (j − s + 1) / (e − s + 1), frame j ≥ k takes q_j − d (e − j) / (e − s + 1),
    [s, e) the frames changed, clipped to the limits. The frames whose targets no arm meets are
    taken first (their hands are off the target already: before k when entering reach, after it
    when leaving), and where they can take the jump at `ease_rush` they alone do (fewer than m:
    the ease is faster), so the frames the solution reaches stay on their targets. Otherwise (a
    forced flip between reached frames, or between them and a blip out of reach) the reached
    frames on both sides are taken too, and flagged unreachable: their hands leave the target for
    the ease (offline, the arm moves over before the tool comes back instead of snapping onto
    it). Where the target itself moved more than
    `teleport` in that frame the tool teleported, and the arm goes with it at once; no ease
    reaches across a teleport."""
    n = q.shape[0]
    changed = np.zeros(n, dtype=bool)
    if n < 2:
        return np.flatnonzero(changed)
    g = _geom(chain, 0.01)
    dt = np.asarray(dt, dtype=float)
    dt_k = np.where(dt > 0.0, dt, np.median(dt[dt > 0.0]) if (dt > 0.0).any() else 1.0)
    calm = np.linalg.norm(np.diff(p_local, axis=0), axis=1) <= cfg.teleport     # frame k: calm[k - 1]
    teleports = np.flatnonzero(~calm) + 1
    k = 1
    while k < n:
        big = np.flatnonzero((np.abs(q[k:] - q[k - 1:-1]).max(axis=1) > cfg.jump) & calm[k - 1:])
        if not big.size:
            break
        k += int(big[0])
        turn, own = _turn_beyond_target(g, p_local[k - 1:k + 1], r_local[k - 1:k + 1], q[k - 1:k + 1])
        if turn - own <= max(cfg.jump, own):
            k += 1
            continue
        d = q[k] - q[k - 1]
        m, rushed = (math.ceil(float(np.abs(d).max()) / (rate * dt_k[k])) - 1
                     for rate in (cfg.ease_rate, cfg.ease_rush))
        before = _run_length(~reachable[k - 1::-1], m)
        after = _run_length(~reachable[k:], m - before)
        # reached frames are taken only where the unreached ones would ease faster than `ease_rush`
        rest = m - before - after if before + after < rushed else 0
        # the ease stays between the teleports about k (the tool was elsewhere beyond them)
        i = np.searchsorted(teleports, k, side="right")
        first, stop = (int(teleports[i - 1]) if i else 0), (int(teleports[i]) if i < teleports.size else n)
        before = min(k - first, before + (rest + 1) // 2)
        after = min(stop - k, after + rest // 2)
        s, e = k - before, k + after
        j = np.arange(s, e)
        w = np.where(j < k, (j - s + 1.0) / (e - s + 1.0), -(e - j) / (e - s + 1.0))
        q[s:e] = np.clip(q[s:e] + w[:, None] * d, chain.lower, chain.upper)
        reachable[s:e] = False
        changed[s:e] = True
        k = max(e, k) + 1        # the step into e is the ease's own last one
    return np.flatnonzero(changed)


def _turn_beyond_target(g, p_local, r_local, q) -> tuple[float, float]:
    """Of two frames: the largest turn (rad) of the upper arm, forearm and hand between the arms q
    (2, 7) (FK in the answers' right-arm convention; a turn's angle is the same mirrored), and the
    target's own turn, the larger of the shoulder → target direction's and the hand target's."""
    segs, _ = _arm_frames(np, g, *q.T)
    turn = max(_angle_of(sum(a[0] * a[1] for a in seg)) for seg in segs)
    u = p_local / np.maximum(np.linalg.norm(p_local, axis=1, keepdims=True), 1e-12)
    ray = math.acos(min(1.0, max(-1.0, float(u[0] @ u[1]))))
    return turn, max(ray, _angle_of(float(np.sum(r_local[0] * r_local[1]))))


def _angle_of(trace: float) -> float:
    """Angle (rad) of the rotation R_aᵀ R_b, from tr(R_aᵀ R_b) (the sum of R_a ∘ R_b)."""
    return math.acos(min(1.0, max(-1.0, 0.5 * (float(trace) - 1.0))))


def _run_length(flags: np.ndarray, cap: int) -> int:
    """How many of the leading entries of `flags` are true, at most `cap`."""
    if cap <= 0:
        return 0
    head = flags[:cap]
    stop = np.flatnonzero(~head)
    return int(stop[0]) if stop.size else int(head.size)


def _smooth_swivel(cfg, chain, p_local, r_local, dt, q, swivel, reachable, tol) -> None:
    """The batch's elbow swivel low-passed over time, the arms solved again at it (in place).

    Each frame's swivel is picked for joint-limit margin on a 5 deg grid refined by one parabolic
    step, or by a bounded descent, so it wobbles by fractions of a degree from frame to frame, and
    the elbow's jerk (a third difference) magnifies that wobble. Offline the whole sequence is
    known: within each run of reachable frames on one shoulder branch without a jump above `flip`,
    the unwrapped swivel is convolved with a Gaussian of `swivel_smoothing` seconds (the run's ends
    padded with their values), and every frame is solved analytically at its smoothed swivel
    (`solve_arm_ik(at_swivel=True)`: exact hands); a frame keeps its answer where that swivel puts
    a joint outside its limits or misses the tolerances."""
    n = q.shape[0]
    pos_dt = np.asarray(dt, dtype=float)[np.asarray(dt) > 0.0]
    if n < 3 or pos_dt.size == 0:
        return
    sigma = cfg.swivel_smoothing / float(np.median(pos_dt))      # in frames
    half = int(math.ceil(3.0 * sigma))
    if half < 1:
        return
    k = np.arange(-half, half + 1)
    kern = np.exp(-0.5 * (k / sigma) ** 2)
    kern /= kern.sum()
    c2 = np.cos(q[:, 1])
    jump = np.abs((np.diff(swivel) + np.pi) % (2.0 * np.pi) - np.pi) > cfg.flip
    brk = ~reachable[1:] | ~reachable[:-1] | (c2[1:] * c2[:-1] <= 0.0) | jump
    starts = np.concatenate([[0], np.flatnonzero(brk) + 1])
    ends = np.concatenate([starts[1:], [n]])
    smooth = swivel.copy()
    for a, b in zip(starts.tolist(), ends.tolist()):
        if b - a < 3 or not reachable[a]:
            continue
        u = np.unwrap(swivel[a:b])
        smooth[a:b] = np.convolve(np.pad(u, half, mode="edge"), kern, mode="valid")
    moved = np.flatnonzero(smooth != swivel)
    if moved.size == 0:
        return
    res = solve_arm_ik(chain, p_local[moved], r_local[moved], q_seed=q[moved], swivel_seed=smooth[moved],
                       at_swivel=True, max_iter=0, restarts=False, **tol)
    want = (smooth[moved] + np.pi) % (2.0 * np.pi) - np.pi
    take = (res.reachable & (np.cos(res.q[:, 1]) * c2[moved] > 0.0)
            & (np.abs((res.swivel - want + np.pi) % (2.0 * np.pi) - np.pi) < 1e-9))
    idx = moved[take]
    q[idx], swivel[idx] = res.q[take], res.swivel[take]


def _splice_forced_jumps(cfg, chain, p_local, r_local, keep, free_start, q, swivel, reachable, tol) -> None:
    """Where frame k's answer flips from frame k − 1's (both reachable: the swivel moved by more
    than `flip`, or the shoulder branch changed), solve frames k − 1, k − 2, … warm backwards from
    frame k's answer, each seeded by the one after it, for up to `look_back` frames and while they
    continue one another and stay reachable; at the first frame j where the forward answer of
    j − 1 continues the backward answer of j (or at frame 0 when the batch starts free, with no
    previous frame to continue), frames j … k − 1 take the backward answers. In place."""
    n = q.shape[0]
    if n < 2:
        return
    step = cfg.swivel_step
    c2 = np.cos(q[:, 1])
    ok = _continues(swivel[1:], c2[1:], swivel[:-1], c2[:-1], keep[1:], cfg.flip)
    for k in (np.flatnonzero(~ok & reachable[1:] & reachable[:-1]) + 1).tolist():
        if _continues(swivel[k], math.cos(q[k, 1]), swivel[k - 1], math.cos(q[k - 1, 1]), keep[k], cfg.flip):
            continue        # an earlier splice already joined it
        bq, bs = q[k], float(swivel[k])
        back_q, back_s = [], []
        for j in range(k - 1, max(-1, k - 1 - cfg.look_back), -1):
            r = solve_arm_ik(chain, p_local[j], r_local[j], q_seed=bq, swivel_seed=np.array([bs]), **tol)
            sj, qj = r.swivel.item(0), r.q[0]
            if not r.reachable[0] or not _continues(bs, math.cos(bq[1]), sj, math.cos(qj[1]), keep[j + 1], step):
                break
            back_q.append(qj)
            back_s.append(sj)
            bq, bs = qj, sj
            meets = j == 0 and free_start or j > 0 and _continues(
                sj, math.cos(qj[1]), swivel[j - 1], math.cos(q[j - 1, 1]), keep[j], step)
            if meets:
                q[j:k] = np.array(back_q[::-1])
                swivel[j:k] = back_s[::-1]
                break


def _walk(cfg, chain, p_local, r_local, keep, cold, line, prev_q, prev_s, q, swivel, reachable, tol) -> None:
    """The forward walk of `continuous_arm_ik`, filling q, swivel, reachable (cold copies) in place.

    Python floats per frame; runs of answers that continue one another are found with array
    ops and taken in bulk (a cold run up to the first cold answer that does not continue its
    predecessor; in a window, up to the first seeded answer that does not continue its
    predecessor or the first cold answer that continues it). A batched seeded solve costs
    about as much as ~60 single warm ones whatever its length, hence the run of singles
    (`warm_rent`, doubled after a window that did not pay) before one is bought.
    """
    n = p_local.shape[0]
    step, pi, two_pi = cfg.swivel_step, math.pi, 2.0 * math.pi
    keep_l = keep.tolist()
    cold_sw_a, cold_c2_a = cold.swivel, np.cos(cold.q[:, 1])
    cold_sw, cold_c2 = cold_sw_a.tolist(), cold_c2_a.tolist()

    # cold_brk: frames whose cold answer does not continue the previous frame's cold answer
    cont = np.zeros(n, dtype=bool)
    if n > 1:
        # a target no arm meets continues by its joints alone (a straight arm's swivel says nothing)
        cont[1:] = np.where(cold.reachable[1:],
                            _continues(cold_sw_a[1:], cold_c2_a[1:], cold_sw_a[:-1], cold_c2_a[:-1], keep[1:], step),
                            np.abs(np.diff(cold.q, axis=0)).max(axis=1) <= cfg.unreach_step)
    cold_miss = (~cold.reachable).tolist()
    g = _geom(chain, 0.01)
    # the tip's target beyond reach (`line`) and the cold answer's shoulder off its limits (the
    # straight arm toward the target, not turned away by a limit), where the warm walk hands over
    # to a ramp
    beyond_a = line & np.all((cold.q[:, :2] > g.lo_arr[:2]) & (cold.q[:, :2] < g.hi_arr[:2]), axis=1)
    beyond = beyond_a.tolist()
    near = lambda k, pq: cold_miss[k] and float(np.abs(cold.q[k] - pq).max()) <= cfg.unreach_step  # noqa: E731
    cold_brk = np.flatnonzero(~cont)
    # the ramps' stops: for each frame the next one whose cold answer breaks or meets its target
    stops = np.union1d(cold_brk, np.flatnonzero(cold.reachable))
    k = np.searchsorted(stops, np.arange(1, n + 1))
    next_stop = np.where(k < stops.size, stops[np.minimum(k, stops.size - 1)], n).tolist()
    is_brk, cold_q = (~cont).tolist(), cold.q.tolist()
    ramped = []
    # walk state: the previous frame's swivel, cos q2, and its q (an array row, read when seeding)
    if prev_q is None:
        i, ps, pc2, pq = 1, cold_sw[0], cold_c2[0], cold.q[0]
    else:
        i, ps, pc2, pq = 0, prev_s, math.cos(float(prev_q[1])), prev_q
    prev_cold = prev_q is None          # the previous frame took its cold answer
    rent = cfg.warm_rent
    while i < n:
        if prev_cold:
            # take cold answers up to the next one that does not continue its predecessor
            j = int(cold_brk[np.searchsorted(cold_brk, i)]) if cold_brk.size and cold_brk[-1] >= i else n
            if j > i:
                i = j
                ps, pc2, pq = cold_sw[i - 1], cold_c2[i - 1], cold.q[i - 1]
                if i >= n:
                    break
        pref = ps * keep_l[i]
        if (not cold_miss[i] and cold_c2[i] * pc2 > 0.0 and abs((cold_sw[i] - pref + pi) % two_pi - pi) < step
                or near(i, pq)):
            ps, pc2, pq = cold_sw[i], cold_c2[i], cold.q[i]
            prev_cold = True
            i += 1
            continue
        if cold_miss[i]:
            # no arm meets this target and its cold answer is far from the previous answer: a ramp
            # onto the cold answers instead of single warm solves (`_ramp`)
            rows = []
            e, done = _ramp(cfg, g.lo, g.hi, cold_q, cold_miss, is_brk, next_stop, i, [float(v) for v in pq], rows)
            q[i:e] = rows
            reachable[i:e] = False
            ramped.append((i, e))
            pq = q[e - 1]
            if done:
                ps, pc2 = cold_sw[e - 1], cold_c2[e - 1]
            else:
                ps, pc2 = swivel_of(g, pq.tolist()), math.cos(pq.item(1))
            prev_cold = done
            i = e
            continue
        # The elbow would jump here. Solve warm one frame at a time (each from the previous
        # frame's answer, as live) until a cold answer continues again or the tip's target goes
        # beyond reach (the straight arm toward it is the answer there: a ramp onto it, above,
        # where the warm solves' bounded steps crawled toward it ~0.3 ms a frame); after `rent` of them
        # in a row, a window ahead seeded with the previous swivel, its answers taken while
        # they continue, single solves where they do not.
        k, run, w0, end = i, 0, -1, i
        while k < n:
            pref = ps * keep_l[k]
            if k > i and (beyond[k] or not cold_miss[k] and cold_c2[k] * pc2 > 0.0
                          and abs((cold_sw[k] - pref + pi) % two_pi - pi) < step or near(k, pq)):
                break       # a cold answer continues again, or the tip's target is beyond reach
            if k >= end and run >= rent:
                # a window from here: the previous swivel eased toward 0
                w0, end = k, min(n, k + cfg.warm_window)
                seeds = ps * np.cumprod(keep[k:end])
                warm = solve_arm_ik(chain, p_local[k:end], r_local[k:end],
                                    q_seed=np.broadcast_to(pq, (end - k, 7)), swivel_seed=seeds,
                                    max_iter=cfg.cold_iters, restarts=False, **tol)
                w_q, w_sw, w_reach = warm.q, warm.swivel, warm.reachable
                w_c2 = np.cos(w_q[:, 1])
                w_sw_l, w_c2_l = w_sw.tolist(), w_c2.tolist()
                taken = 0
            if k < end:
                m = k - w0
                sw, c2 = w_sw_l[m], w_c2_l[m]
                if c2 * pc2 > 0.0 and abs((sw - pref + pi) % two_pi - pi) < step:
                    # bulk: up to the first answer that does not continue its predecessor or the
                    # first cold answer that continues it
                    m1 = end - w0
                    j = k + 1
                    if m + 1 < m1:
                        wa, wb, ca, kp = slice(m + 1, m1), slice(m, m1 - 1), slice(k + 1, end), keep[k + 1:end]
                        ev = ~_continues(w_sw[wa], w_c2[wa], w_sw[wb], w_c2[wb], kp, step)
                        ev |= _continues(cold_sw_a[ca], cold_c2_a[ca], w_sw[wb], w_c2[wb], kp, step)
                        ev |= beyond_a[ca]
                        hit = np.flatnonzero(ev)
                        j = k + 1 + (int(hit[0]) if hit.size else m1 - m - 1)
                    q[k:j], swivel[k:j], reachable[k:j] = w_q[m:j - w0], w_sw[m:j - w0], w_reach[m:j - w0]
                    taken += j - k
                    k = j
                    m = k - w0 - 1
                    ps, pc2, pq = w_sw_l[m], w_c2_l[m], w_q[m]
                    run = 0
                    if k >= end and k < n:
                        run = rent      # the window paid: the next one at once
                    continue
            in_window = k < end
            r = solve_arm_ik(chain, p_local[k], r_local[k], q_seed=pq, swivel_seed=np.array([pref]), **tol)
            pq = r.q[0]
            q[k], reachable[k] = pq, r.reachable[0]
            swivel[k] = ps = r.swivel.item(0)
            pc2 = math.cos(pq.item(1))
            run += 1
            k += 1
            if in_window and (k >= end or run >= 2 * rent):
                end = k             # the window is over, or given up (its seeds went stale)
                if taken < rent:    # it did not pay: solve single longer before the next
                    rent, run = 2 * rent, 0
        i = k
        prev_cold = False
    if ramped:
        idx = np.concatenate([np.arange(a, b) for a, b in ramped])
        swivel[idx] = _swivel_batch(g, q[idx])


def _ramp(cfg, lo, hi, cold_q, cold_miss, is_brk, next_stop, i, pq, rows) -> tuple[int, bool]:
    """Frames i, i + 1, ... (whose targets no arm meets) move from the previous answer pq onto their
    cold answers in joint space: frame i + j takes cold q + (1 - (j + 1) / L) (pq - cold q_i),
    clipped to the limits, L = ceil(max |pq - cold q_i| / ramp_step), so no joint moves more than
    `ramp_step` a frame beyond the cold answers' own motion (as the live loop's bounded steps move
    the arm at a bounded speed, 0.2 rad a frame). The ramp stops early at the next cold answer
    that does not continue its predecessor or the next target a cold answer meets (`next_stop`);
    where that frame is another target no arm meets, its cold answer far from the ramp's, a new ramp
    starts there at once (targets sweeping beyond reach break every frame). On Python floats (the
    ramps are often a frame or two long), the rows appended to `rows`; cold_q, pq lists. Returns
    (the end frame, whether the last ramp arrived)."""
    n = len(cold_q)
    while True:
        d = [a - b for a, b in zip(pq, cold_q[i])]
        steps = max(1, math.ceil(max(abs(v) for v in d) / cfg.ramp_step))
        e = min(i + steps, next_stop[i])
        for j in range(i, e):
            w = 1.0 - (j - i + 1) / steps
            rows.append([min(max(c + w * v, a), b) for c, v, a, b in zip(cold_q[j], d, lo, hi)])
        done = e == i + steps
        if e >= n or not cold_miss[e] or done and not is_brk[e]:
            return e, done
        pq = rows[-1]
        if max(abs(a - b) for a, b in zip(cold_q[e], pq)) <= cfg.unreach_step:
            return e, done      # the walk takes the cold answer there
        i = e


def _swivel_batch(g, q):
    """Swivel (N,) of arms q (N, 7): the elbow direction in the swivel basis of the wrist direction
    (right-arm frame, the answers' convention; `swivel_of` on arrays)."""
    tip, cols = _fk_components(_A, g, *q.T)
    w = np.stack(tip, 1) + g.H * np.stack(cols[6:], 1)
    nw = w / np.maximum(np.linalg.norm(w, axis=1, keepdims=True), 1e-12)
    ax, ay, az, bx, by, bz = _basis(_A, nw[:, 0], nw[:, 1], nw[:, 2])
    c2 = np.cos(q[:, 1])
    u = np.stack([np.sin(q[:, 0]) * c2, -np.sin(q[:, 1]), -np.cos(q[:, 0]) * c2], axis=1)
    return np.arctan2(u[:, 0] * bx + u[:, 1] * by + u[:, 2] * bz, u[:, 0] * ax + u[:, 1] * ay + u[:, 2] * az)
